#!/usr/bin/env bash
# Per-layer convolution speed, mimic beside PyTorch (the LeRobot venv's) on this machine: each of
# ACT's ResNet18 convolutions at 120x160, a training pass at batch 8 and a single-image forward.
# The two alternate ROUNDS times (default 2); read the rounds side by side (one run can be 30% off
# another on a shared VM). What `scripts/bench/act.sh` measures whole, this splits by layer.
#   LEROBOT_VENV=... scripts/bench/conv_layers.sh [REPS]   (default 7)
set -euo pipefail
cd "$(dirname "${BASH_SOURCE[0]}")/../.."
reps="${1:-7}" rounds="${ROUNDS:-2}"
venv="${LEROBOT_VENV:-third_party/venv-lerobot}"
[ -x "$venv/bin/python" ] || { echo "no Python venv at $venv (scripts/bench/act.sh creates one, or set LEROBOT_VENV)" >&2; exit 1; }
cargo build --locked -q -p mimic-policies --example conv_layers
bin="${CARGO_TARGET_DIR:-target}/debug/examples/conv_layers"
for r in $(seq "$rounds"); do
  echo "== round $r: mimic"
  "$bin" all "$reps"
  echo "== round $r: PyTorch"
  "$venv/bin/python" scripts/bench/conv_layers_torch.py "$reps"
done
