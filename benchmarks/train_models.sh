#!/usr/bin/env bash
# Reproduces the models shipped in meshlab_rnn/models/ (see docs/models.md).
# Run from the repository root with ../shared/data/train present and the
# "train" extra installed (pip install torch==2.13.0 && pip install -e ".[train]").
# Training data: the 10 clean meshes of ../shared/data/train plus 40 procedural
# CAD-like shapes (meshlab_rnn.shapes); no benchmark mesh or object.
set -euo pipefail
cd "$(dirname "$0")/.."
TRAIN=../shared/data/train
COMMON=(--procedural 40 --procedural-faces 8000 --seed 0
        --param loss=norm --param stage_input=mesh --param stage_vertex_iterations=5 --param residual=true
        --param final_vertex_iterations=40 --param 'descriptor={"frame_axis": "feature"}' --overwrite)
export OMP_NUM_THREADS=${OMP_NUM_THREADS:-1}

which=${1:-all}
if [[ $which == all || $which == default ]]; then
  meshlab-rnn train "$TRAIN" -o meshlab_rnn/models/default.npz \
    --noise gaussian --levels 0.1 0.2 0.3 0.5 0.7 "${COMMON[@]}" "${@:2}"
fi
if [[ $which == all || $which == scan ]]; then
  meshlab-rnn train "$TRAIN" -o meshlab_rnn/models/scan.npz \
    --noise scan --levels 0.2 0.4 0.6 0.8 1.0 "${COMMON[@]}" "${@:2}"
fi
