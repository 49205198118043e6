#!/bin/bash
# Run one parsph scene on a cluster node with SLURM.
#
#   sbatch --export=ALL,SCENE=dam-break-dry slurm/run_scene.sbatch
#
# This release runs on one rank with Numba threads (the MPI strip
# decomposition, checkpoints and the self-resubmitting chain come with
# issues 6 and 7). Adjust the partition, account and time to your site.
#SBATCH --job-name=parsph
#SBATCH --nodes=1
#SBATCH --ntasks=1
#SBATCH --cpus-per-task=4
#SBATCH --time=01:00:00
#SBATCH --output=parsph-%j.log

set -euo pipefail
SCENE="${SCENE:-dam-break-dry}"
OUT="${OUT:-runs/${SCENE}-${SLURM_JOB_ID:-local}}"
export NUMBA_NUM_THREADS="${SLURM_CPUS_PER_TASK:-1}"
srun parsph run "$SCENE" --out "$OUT" --threads "$NUMBA_NUM_THREADS"
