#!/usr/bin/env bash
# BC MLP training speed and act() latency, mimic (burn flex) beside PyTorch on this machine in
# the same run, on the same model, optimizer, clipping and batch.
#   scripts/bench_bc.sh [OBS ACT HIDDEN BATCH STEPS CALLS]   (default 21 14 256,256 256 300 2000)
# PyTorch runs from the venv named by TORCH_VENV (default third_party/venv-torch, created with
# `pip install torch` from the CPU index when missing).
set -euo pipefail
cd "$(dirname "${BASH_SOURCE[0]}")/.."
obs="${1:-21}" act="${2:-14}" hidden="${3:-256,256}" batch="${4:-256}" steps="${5:-300}" calls="${6:-2000}"
cargo build --locked -q -p mimic-cli --bin mimic
bin="${CARGO_TARGET_DIR:-target}/debug/mimic"
venv="${TORCH_VENV:-third_party/venv-torch}"
if [ ! -x "$venv/bin/python" ]; then
  python3 -m venv "$venv"
  "$venv/bin/pip" install -q torch --index-url https://download.pytorch.org/whl/cpu || "$venv/bin/pip" install -q torch
fi
ours=$("$bin" bench bc --obs "$obs" --act "$act" --hidden "$hidden" --batch "$batch" --steps "$steps" --calls "$calls" --json)
theirs=$("$venv/bin/python" scripts/bench_bc_torch.py "$obs" "$act" "$hidden" "$batch" "$steps" "$calls" | tail -n 1)
echo "mimic:   $ours"
echo "pytorch: $theirs"
python3 - "$ours" "$theirs" <<'PY'
import json, sys
a, b = json.loads(sys.argv[1]), json.loads(sys.argv[2])
print(f"training steps/s: mimic {a['steps_per_s']:.0f}, PyTorch {b['steps_per_s']:.0f} ({b['torch']}, {b['threads']} threads): {a['steps_per_s'] / b['steps_per_s']:.2f}x")
print(f"act() median: mimic {a['act_median_us']:.0f} us, PyTorch forward {b['act_median_us']:.0f} us: {b['act_median_us'] / a['act_median_us']:.2f}x")
PY
