#!/bin/bash
# A self-resubmitting chain of jobs that runs one scene to the end, across time limits
# and node failures: each job resumes from the newest good checkpoint in OUT.
#
#   sbatch --export=ALL,SCENE=bouchut-lake,OUT=runs/lake slurm/chain.sbatch
#   sbatch --ntasks=8 --time=12:00:00 --partition=big --export=ALL,SCENE=s.toml slurm/chain.sbatch
#
# At its start a job submits its successor, held until it ends (afterany), so the
# chain goes on even if this job is killed.  The successor gets this job's tasks,
# CPUs per task, nodes, partition, account and time limit (from SLURM's environment
# and squeue), and CHAIN_SBATCH_ARGS (e.g. "--qos=long --mail-type=END") on top.
# 300 s before the limit SLURM sends SIGUSR1 (--signal=B:USR1@300); the run
# checkpoints and stops ("checkpointed").  When OUT/summary.json says "completed" the
# job cancels its successor; "failed" cancels it too and the chain stops with an
# error, as does an exit status of 2 (parsph refused its input or the output folder:
# the error is in the job's log).  A summary counts only if this job's run wrote it
# or the run exited 0 (with nothing to do): a run that ended otherwise without writing
# one, unless this job had forwarded SLURM's stop signal to it, crashed, and the chain
# stops with an error, whatever an earlier job's summary says.  A job whose
# successor could not be queued, or the last of CHAIN_MAX jobs (20), exits 1 when its
# run did not finish.  A completed run
# resubmitted with a later end time (--set scene.t_end=T in PARSPH_ARGS) goes on from
# its newest checkpoint; with the same end time parsph does nothing.
#
# Environment: as slurm/run.sbatch (SCENE, OUT, PARSPH, PARSPH_ARGS), plus
# CHAIN_MAX, CHAIN_SBATCH_ARGS, CHAIN_SCRIPT (this file: by default the script the
# job was submitted with, from scontrol, since SLURM runs a copy that it deletes when
# the job ends) and CHAIN_INDEX (set by the chain).
#SBATCH --job-name=parsph-chain
#SBATCH --nodes=1
#SBATCH --ntasks=2
#SBATCH --cpus-per-task=4
#SBATCH --time=04:00:00
#SBATCH --signal=B:USR1@300
#SBATCH --output=parsph-chain-%j.log

set -uo pipefail
SCENE="${SCENE:-dam-break-dry}"
OUT="${OUT:-runs/${SCENE%.toml}}"
PARSPH="${PARSPH:-parsph}"
CHAIN_MAX="${CHAIN_MAX:-20}"
CHAIN_INDEX="${CHAIN_INDEX:-1}"
CHAIN_SBATCH_ARGS="${CHAIN_SBATCH_ARGS:-}"
if [ -z "${CHAIN_SCRIPT:-}" ]; then  # the submitted file, not SLURM's copy of it
    CHAIN_SCRIPT=$(scontrol show job "${SLURM_JOB_ID:-0}" 2>/dev/null |
        sed -n 's/^ *Command=\([^ ]*\).*/\1/p' | head -n 1)
    [ -f "${CHAIN_SCRIPT:-}" ] || CHAIN_SCRIPT=$0
fi
case "$CHAIN_SCRIPT" in /*) ;; *) CHAIN_SCRIPT="$PWD/$CHAIN_SCRIPT" ;; esac
threads="${SLURM_CPUS_PER_TASK:-1}"
export OMP_NUM_THREADS="$threads" NUMBA_NUM_THREADS="$threads"

status() {  # the run's status from OUT/summary.json, "none" without one
    python3 -c 'import json, sys; print(json.load(open(sys.argv[1]))["status"])' \
        "$OUT/summary.json" 2>/dev/null || echo none
}

# the successor asks for what this job got (options given to the first sbatch do not
# carry over by themselves)
resources=()
[ -n "${SLURM_NTASKS:-}" ] && resources+=("--ntasks=$SLURM_NTASKS")
[ -n "${SLURM_CPUS_PER_TASK:-}" ] && resources+=("--cpus-per-task=$SLURM_CPUS_PER_TASK")
[ -n "${SLURM_JOB_NUM_NODES:-}" ] && resources+=("--nodes=$SLURM_JOB_NUM_NODES")
[ -n "${SLURM_JOB_PARTITION:-}" ] && resources+=("--partition=$SLURM_JOB_PARTITION")
[ -n "${SLURM_JOB_ACCOUNT:-}" ] && resources+=("--account=$SLURM_JOB_ACCOUNT")
limit=$(squeue -h -j "${SLURM_JOB_ID:-0}" -o %l 2>/dev/null | head -n 1)
case "$limit" in "" | UNLIMITED | INVALID | NOT_SET) ;; *) resources+=("--time=$limit") ;; esac

next=
queued=yes
if [ "$CHAIN_INDEX" -lt "$CHAIN_MAX" ]; then
    # shellcheck disable=SC2086  # CHAIN_SBATCH_ARGS is a word list
    next=$(sbatch --parsable --dependency="afterany:${SLURM_JOB_ID}" ${resources[@]+"${resources[@]}"} \
        $CHAIN_SBATCH_ARGS \
        --export="ALL,SCENE=$SCENE,OUT=$OUT,CHAIN_INDEX=$((CHAIN_INDEX + 1)),CHAIN_SCRIPT=$CHAIN_SCRIPT" \
        "$CHAIN_SCRIPT")
    rc_sbatch=$?
    next="${next%%;*}"
    if [ "$rc_sbatch" -ne 0 ] || [ -z "$next" ]; then
        echo "parsph chain: ERROR: could not queue a successor (sbatch exited with" \
            "$rc_sbatch, script $CHAIN_SCRIPT); this job runs, the chain ends with it"
        next=
        queued=no
    else
        echo "parsph chain: job $CHAIN_INDEX of at most $CHAIN_MAX; successor $next queued"
    fi
else
    echo "parsph chain: job $CHAIN_INDEX is the last one allowed (CHAIN_MAX=$CHAIN_MAX)"
    queued=no
fi

pid=
signalled=no
forward() {
    echo "parsph chain: SIG$1, asking the run to checkpoint and stop"
    signalled=yes
    [ -n "$pid" ] && kill "-$1" "$pid" 2>/dev/null
}
trap 'forward USR1' USR1
trap 'forward TERM' TERM

stamp=$(mktemp)  # a summary older than this is an earlier job's
trap 'rm -f "$stamp"' EXIT
# shellcheck disable=SC2086
srun --ntasks="${SLURM_NTASKS:-1}" --cpus-per-task="$threads" \
    $PARSPH run "$SCENE" --out "$OUT" --threads "$threads" --resume ${PARSPH_ARGS:-} &
pid=$!
rc=0
while true; do
    wait "$pid"
    rc=$?
    kill -0 "$pid" 2>/dev/null || break
done

s=$(status)
if [ "$rc" -ne 0 ] && ! [ "$OUT/summary.json" -nt "$stamp" ]; then
    s=none  # the summary there is an earlier job's: it says nothing of this run
fi
echo "parsph chain: run exited with $rc, status $s"
if [ "$rc" -eq 2 ]; then  # parsph refused its input: every successor would too
    [ -n "$next" ] && scancel "$next"
    exit 2
fi
if [ "$s" = none ] && [ "$rc" -ne 0 ] && [ "$signalled" = no ]; then
    # a crash (a traceback, an MPI abort, a segmentation fault, out of memory), not a
    # stop this job asked for: a successor would resume from the same checkpoint
    # and crash alike
    echo "parsph chain: ERROR: the run crashed (exit $rc) without writing a summary;" \
        "the chain stops: the error is above in this log"
    [ -n "$next" ] && scancel "$next"
    exit 1
fi
case "$s" in
    completed | failed)
        [ -n "$next" ] && scancel "$next"
        [ "$s" = completed ] && exit 0
        exit 1
        ;;
    *)
        if [ "$queued" = no ]; then
            echo "parsph chain: ERROR: the run is not finished and no successor is queued:" \
                "resubmit the chain to go on from the newest checkpoint"
            exit 1
        fi
        exit 0  # checkpointed (or killed): the successor resumes
        ;;
esac
