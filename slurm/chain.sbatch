#!/bin/bash
# A self-resubmitting chain of jobs that runs one scene to the end, across time limits
# and node failures: each job resumes from the newest good checkpoint in OUT.
#
#   sbatch --export=ALL,SCENE=bouchut-lake,OUT=runs/lake slurm/chain.sbatch
#
# At its start a job submits its successor, held until it ends (afterany), so the
# chain goes on even if this job is killed.  300 s before the limit SLURM sends
# SIGUSR1 (--signal=B:USR1@300); the run checkpoints and stops ("checkpointed").
# When OUT/summary.json says "completed" the job cancels its successor; "failed"
# cancels it too and the chain stops with an error, as does an exit status of 2 (parsph
# refused its input or the output folder: the error is in the job's log).  At most
# CHAIN_MAX jobs (20).
#
# Environment: as slurm/run.sbatch (SCENE, OUT, PARSPH, PARSPH_ARGS), plus
# CHAIN_MAX, CHAIN_SCRIPT (this file, default $0) and CHAIN_INDEX (set by the chain).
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
CHAIN_SCRIPT="${CHAIN_SCRIPT:-$0}"
threads="${SLURM_CPUS_PER_TASK:-1}"
export OMP_NUM_THREADS="$threads" NUMBA_NUM_THREADS="$threads"

status() {  # the run's status from OUT/summary.json, "none" without one
    python3 -c 'import json, sys; print(json.load(open(sys.argv[1]))["status"])' \
        "$OUT/summary.json" 2>/dev/null || echo none
}

if [ "$(status)" = completed ]; then
    echo "parsph chain: $OUT is already completed"
    exit 0
fi
next=
if [ "$CHAIN_INDEX" -lt "$CHAIN_MAX" ]; then
    next=$(sbatch --parsable --dependency="afterany:${SLURM_JOB_ID}" \
        --export="ALL,SCENE=$SCENE,OUT=$OUT,CHAIN_INDEX=$((CHAIN_INDEX + 1)),CHAIN_SCRIPT=$CHAIN_SCRIPT" \
        "$CHAIN_SCRIPT")
    next="${next%%;*}"
    echo "parsph chain: job $CHAIN_INDEX of at most $CHAIN_MAX; successor $next queued"
else
    echo "parsph chain: job $CHAIN_INDEX is the last one allowed (CHAIN_MAX=$CHAIN_MAX)"
fi

pid=
forward() {
    echo "parsph chain: SIG$1, asking the run to checkpoint and stop"
    [ -n "$pid" ] && kill "-$1" "$pid" 2>/dev/null
}
trap 'forward USR1' USR1
trap 'forward TERM' TERM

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
echo "parsph chain: run exited with $rc, status $s"
if [ "$rc" -eq 2 ]; then  # parsph refused its input: every successor would too
    [ -n "$next" ] && scancel "$next"
    exit 2
fi
case "$s" in
    completed | failed)
        [ -n "$next" ] && scancel "$next"
        [ "$s" = completed ] && exit 0
        exit 1
        ;;
    *)
        exit 0  # checkpointed (or killed): the successor resumes
        ;;
esac
