#!/bin/bash
# Render one scene as a SLURM job array of N shards, then merge them (docs/scale.md).
#
#   sbatch --array=1-16 tools/slurm_render.sh scenes/bunny.json out/bunny.h5
#   # when every task has finished (or chain it: see docs/scale.md):
#   nlos merge out/bunny.shard-*-of-16.rows -o out/bunny.h5 --remove-shards
#
# Each array task renders shard K = $SLURM_ARRAY_TASK_ID of N = $SLURM_ARRAY_TASK_COUNT.
# A task that is pre-empted or hits its time limit is simply resubmitted: --resume=if-present picks
# its checkpoint (OUT-stem.shard-K-of-N.rows.partial) up where it stopped, and a shard that
# is already complete is left alone. The result is bit-identical to `nlos render` on one
# machine with the same seed, whatever N and whatever the thread counts.
#
#SBATCH --job-name=nlos-render
#SBATCH --cpus-per-task=8
#SBATCH --mem=4G
#SBATCH --time=04:00:00
#SBATCH --requeue
#SBATCH --output=nlos-%A_%a.log
set -euo pipefail

scene=${1:?usage: sbatch --array=1-N $0 SCENE.json OUT.h5}
out=${2:?usage: sbatch --array=1-N $0 SCENE.json OUT.h5}
k=${SLURM_ARRAY_TASK_ID:?run this as a job array: sbatch --array=1-N}
n=${SLURM_ARRAY_TASK_COUNT:?run this as a job array: sbatch --array=1-N}
# Array indices must run 1..N (not 0-based) so that K/N names the shard.
if [ "${SLURM_ARRAY_TASK_MIN:-1}" != 1 ]; then
  echo "use --array=1-N (got a minimum index of ${SLURM_ARRAY_TASK_MIN})" >&2
  exit 2
fi

exec nlos --quiet render "$scene" -o "$out" \
  --shard "$k/$n" --threads "${SLURM_CPUS_PER_TASK:-0}" --resume=if-present \
  --memory-limit "${NLOS_MEMORY_LIMIT:-2G}"
