#!/usr/bin/env bash
# One command: set up the Python environment (.venv, pinned) and train Multimodal DEFINET.
#
#   training/train.sh DATASET_DIR[,DATASET_DIR...] MODEL_DIR [definet.py train options...]
#   training/train.sh DATA/ds OUT/my-model --epochs 30
#   training/train.sh DATA/ds1,DATA/ds2 OUT/my-model-noft --no-ft
#
# The dataset comes from `cargo run -p vservo -- collect --pairs N --seed S --out DATASET_DIR`.
# Training uses 2 CPU threads (--threads to change); it writes checkpoint.pt, encoder.onnx, head.onnx,
# full.onnx, spec.json, metrics.json and fixture/ (reference outputs for perception's parity test).
set -euo pipefail
root="$(cd "$(dirname "$0")/.." && pwd)"
if [ $# -lt 2 ]; then
    sed -n '2,10p' "$0"
    exit 2
fi
IFS=',' read -r -a data <<< "$1"; out="$2"; shift 2
if [ ! -x "$root/.venv/bin/python" ]; then
    python3 -m venv "$root/.venv"
fi
if ! "$root/.venv/bin/python" -c "import torch, onnx, onnxruntime, numpy, PIL" 2>/dev/null; then
    "$root/.venv/bin/pip" install -q -r "$root/training/requirements.txt"
fi
exec "$root/.venv/bin/python" "$root/training/definet.py" train --data "${data[@]}" --out "$out" "$@"
