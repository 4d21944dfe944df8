#!/usr/bin/env bash
# Rig every head in a folder (or the examples) with toporig, N assets in parallel.
#
#   examples/batch_rig.sh [INPUT_DIR] [OUT_DIR] [JOBS]
#
# Each output is OUT_DIR/<stem>_rigged.glb with a contact sheet OUT_DIR/previews/<stem>_rigged.png.
# A failing asset does not stop the batch; the summary table lists it and the exit code is 1.
# Extra toporig options can be passed through TOPORIG_ARGS, e.g.
#   TOPORIG_ARGS="--names arkit --weights my.safetensors" examples/batch_rig.sh heads/ out/ 2
set -euo pipefail
IN="${1:-$(dirname "$0")}"
OUT="${2:-rigged}"
JOBS="${3:-2}"
# torch threads per process: the cores shared between the jobs
export OMP_NUM_THREADS="${OMP_NUM_THREADS:-$(( $(nproc) / JOBS > 0 ? $(nproc) / JOBS : 1 ))}"
# shellcheck disable=SC2086
toporig rig "$IN" --out-dir "$OUT" --jobs "$JOBS" --preview "$OUT/previews" ${TOPORIG_ARGS:-}
