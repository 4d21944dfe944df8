#!/usr/bin/env bash
# SLURM array job: one head per array task, for studio farms.
#
#   ls /shared/heads/*.glb > heads.txt
#   sbatch --array=1-$(wc -l < heads.txt)%50 examples/slurm_rig.sbatch heads.txt /shared/rigged
#
# Each task rigs line $SLURM_ARRAY_TASK_ID of the list on CPU (add --gres=gpu:1 and
# TOPORIG_DEVICE=cuda for GPU nodes). Tasks are independent: a failed head fails only its task
# (see `sacct -j JOBID`), and re-running the array skips finished outputs (no --force).
#SBATCH --job-name=toporig-rig
#SBATCH --cpus-per-task=2
#SBATCH --mem=6G
#SBATCH --time=00:10:00
#SBATCH --output=toporig-rig-%A_%a.log
set -euo pipefail
LIST="$1"
OUT="$2"
HEAD="$(sed -n "${SLURM_ARRAY_TASK_ID}p" "$LIST")"
[ -n "$HEAD" ] || { echo "no line ${SLURM_ARRAY_TASK_ID} in $LIST" >&2; exit 2; }
mkdir -p "$OUT/previews"
STEM="$(basename "${HEAD%.*}")"
if [ -f "$OUT/${STEM}_rigged.glb" ]; then
  echo "$OUT/${STEM}_rigged.glb exists, skipping"
  exit 0
fi
export OMP_NUM_THREADS="${SLURM_CPUS_PER_TASK:-2}"
# shellcheck disable=SC2086
toporig rig "$HEAD" -o "$OUT/${STEM}_rigged.glb" --preview "$OUT/previews/${STEM}_rigged.png" \
  --device "${TOPORIG_DEVICE:-cpu}" ${TOPORIG_ARGS:-}
