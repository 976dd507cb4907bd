#!/usr/bin/env bash
# Loader throughput, mimic beside LeRobot 0.4.4 on the same 480x640 AV1 files in the same run.
#   scripts/bench_data.sh [SAMPLES] [HEIGHTxWIDTH]
# The dataset (synthetic, written by mimic's v3.0 writer, AV1 with a keyframe every 2 frames as
# LeRobot writes them) goes to datasets/bench_480x640. LeRobot runs from the venv named by
# LEROBOT_VENV (default third_party/venv-lerobot, created with `pip install lerobot==0.4.4` when
# missing: a few GB).
set -euo pipefail
cd "$(dirname "${BASH_SOURCE[0]}")/.."
samples="${1:-200}"
size="${2:-}"
bash scripts/bootstrap.sh
# The same build as scripts/test.sh (one feature set: burn compiles once for both).
cargo build --locked -q --workspace --all-targets
bin="${CARGO_TARGET_DIR:-target}/debug/mimic"
data=datasets/bench_480x640
venv="${LEROBOT_VENV:-third_party/venv-lerobot}"
if [ ! -x "$venv/bin/python" ]; then
  python3 -m venv "$venv"
  "$venv/bin/pip" install -q lerobot==0.4.4
fi
export SVT_LOG=1
args=(bench data "$data" --synthesize --samples "$samples" --chunk 100 --batch 8 --workers 2 --json)
[ -n "$size" ] && args+=(--size "$size")
ours=$("$bin" "${args[@]}")
theirs=$("$venv/bin/python" scripts/bench_data_lerobot.py "$data" "$samples" 100 $size 2>/dev/null | tail -n 1)
echo "mimic:   $ours"
echo "lerobot: $theirs"
python3 - "$ours" "$theirs" <<'PY'
import json, sys
a, b = json.loads(sys.argv[1]), json.loads(sys.argv[2])
print(f"frames/s: mimic {a['frames_per_s']:.1f}, LeRobot {b['frames_per_s']:.1f}, ratio {a['frames_per_s'] / b['frames_per_s']:.1f}x")
PY
