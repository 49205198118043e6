#!/bin/bash
# Run one parsph scene with SLURM; checkpoint and stop cleanly before the time limit.
#
#   sbatch --export=ALL,SCENE=bouchut-lake,OUT=runs/lake slurm/run.sbatch
#   sbatch --ntasks=4 --time=12:00:00 --export=ALL,SCENE=my_scene.toml slurm/run.sbatch
#
# 300 s before the limit SLURM sends SIGUSR1 to this batch shell (--signal=B:USR1@300),
# which passes it to srun and so to every rank: the run writes a checkpoint at the end
# of the current step and exits 0 with status "checkpointed" in OUT/summary.json.
# Resubmitting the same job continues it (--resume); slurm/chain.sbatch does that
# automatically.  Adjust partition, account and time to your site.
#
# Environment: SCENE (built-in name or TOML file), OUT (output folder),
# PARSPH (the command, default "parsph"), PARSPH_ARGS (more options, e.g.
# "--set water.spacing=0.01 --checkpoint-every-wall 1800").
#SBATCH --job-name=parsph
#SBATCH --nodes=1
#SBATCH --ntasks=2
#SBATCH --cpus-per-task=4
#SBATCH --time=01:00:00
#SBATCH --signal=B:USR1@300
#SBATCH --output=parsph-%j.log

set -uo pipefail
SCENE="${SCENE:-dam-break-dry}"
OUT="${OUT:-runs/${SCENE%.toml}}"
PARSPH="${PARSPH:-parsph}"
threads="${SLURM_CPUS_PER_TASK:-1}"
export OMP_NUM_THREADS="$threads" NUMBA_NUM_THREADS="$threads"

pid=
forward() {  # pass a batch-shell signal on to srun, which relays it to the ranks
    echo "parsph job: SIG$1, asking the run to checkpoint and stop"
    [ -n "$pid" ] && kill "-$1" "$pid" 2>/dev/null
}
trap 'forward USR1' USR1
trap 'forward TERM' TERM

# shellcheck disable=SC2086  # PARSPH and PARSPH_ARGS are word lists
srun --ntasks="${SLURM_NTASKS:-1}" --cpus-per-task="$threads" \
    $PARSPH run "$SCENE" --out "$OUT" --threads "$threads" --resume ${PARSPH_ARGS:-} &
pid=$!
rc=0
while true; do  # wait returns early when a trapped signal arrives
    wait "$pid"
    rc=$?
    kill -0 "$pid" 2>/dev/null || break
done
echo "parsph job: run exited with $rc"
exit "$rc"
