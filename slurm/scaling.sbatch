#!/bin/bash
# Strong scaling: one job-array task per rank count, the same scene in each.
#
#   sbatch --export=ALL,SCENE=dam-break-wet,RANKS="1 2 4 8" --array=0-3 slurm/scaling.sbatch
#
# Task i runs on the i-th entry of RANKS (--ntasks must be at least the largest)
# into OUT/n<ranks>; compare OUT/n*/summary.json (wall_s, particle_steps_per_s).
# Environment: SCENE, OUT (default runs/scaling-SCENE), RANKS, PARSPH, PARSPH_ARGS.
# An OUT/n<ranks> that holds an earlier run is refused (exit 2); to measure again
# there, add --overwrite to PARSPH_ARGS.
#SBATCH --job-name=parsph-scaling
#SBATCH --nodes=1
#SBATCH --ntasks=8
#SBATCH --cpus-per-task=1
#SBATCH --time=01:00:00
#SBATCH --array=0-3
#SBATCH --signal=B:USR1@120
#SBATCH --output=parsph-scaling-%A_%a.log

set -uo pipefail
SCENE="${SCENE:-dam-break-wet}"
OUT="${OUT:-runs/scaling-${SCENE%.toml}}"
PARSPH="${PARSPH:-parsph}"
read -r -a ranks <<< "${RANKS:-1 2 4 8}"
i="${SLURM_ARRAY_TASK_ID:-0}"
if [ "$i" -ge "${#ranks[@]}" ]; then
    echo "parsph scaling: array index $i has no entry in RANKS=(${ranks[*]})" >&2
    exit 2
fi
n="${ranks[$i]}"
threads="${SLURM_CPUS_PER_TASK:-1}"
export OMP_NUM_THREADS="$threads" NUMBA_NUM_THREADS="$threads"

pid=
trap '[ -n "$pid" ] && kill -USR1 "$pid" 2>/dev/null' USR1
# shellcheck disable=SC2086
srun --ntasks="$n" --cpus-per-task="$threads" \
    $PARSPH run "$SCENE" --out "$OUT/n$n" --threads "$threads" --quiet ${PARSPH_ARGS:-} &
pid=$!
rc=0
while true; do
    wait "$pid"
    rc=$?
    kill -0 "$pid" 2>/dev/null || break
done
echo "parsph scaling: $n ranks, exit $rc, summary in $OUT/n$n/summary.json"
exit "$rc"
