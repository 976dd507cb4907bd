#!/usr/bin/env bash
# ACT speed, mimic (burn flex) beside LeRobot 0.4.4 (PyTorch) on this machine in the same run:
# training step (batch, AdamW, clip 10) and single-observation inference, same config.
#   scripts/bench_act.sh [H W DIM FF CHUNK BATCH STEPS CALLS]   (default 120 160 256 1024 100 8 3 5)
# LeRobot runs from the venv named by LEROBOT_VENV (default third_party/venv-lerobot, created
# with `pip install lerobot==0.4.4` when missing).
set -euo pipefail
cd "$(dirname "${BASH_SOURCE[0]}")/.."
h="${1:-120}" w="${2:-160}" dim="${3:-256}" ff="${4:-1024}" chunk="${5:-100}" batch="${6:-8}" steps="${7:-3}" calls="${8:-5}"
cargo build --locked -q -p mimic-cli --bin mimic
bin="${CARGO_TARGET_DIR:-target}/debug/mimic"
venv="${LEROBOT_VENV:-third_party/venv-lerobot}"
if [ ! -x "$venv/bin/python" ]; then
  python3 -m venv "$venv"
  "$venv/bin/pip" install -q lerobot==0.4.4
fi
ours=$("$bin" bench act --size "${h}x${w}" --dim "$dim" --ff "$ff" --chunk "$chunk" --batch "$batch" --steps "$steps" --calls "$calls")
theirs=$("$venv/bin/python" scripts/bench_act_lerobot.py "$h" "$w" "$dim" "$ff" "$chunk" "$batch" "$steps" "$calls" 2>/dev/null | tail -n 1)
echo "mimic:   $ours"
echo "lerobot: $theirs"
python3 - "$ours" "$theirs" <<'PY'
import json, sys
a, b = json.loads(sys.argv[1]), json.loads(sys.argv[2])
print(f"params: mimic {a['params']}, LeRobot {b['params']}")
print(f"training step: mimic {a['train_ms_per_step']:.0f} ms, LeRobot {b['train_ms_per_step']:.0f} ms: mimic {b['train_ms_per_step'] / a['train_ms_per_step']:.2f}x LeRobot's speed")
print(f"inference: mimic {a['inference_ms']:.1f} ms, LeRobot {b['inference_ms']:.1f} ms: mimic {b['inference_ms'] / a['inference_ms']:.2f}x")
PY
