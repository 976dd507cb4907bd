#!/usr/bin/env bash
# Loader throughput, mimic beside LeRobot 0.4.4 on the same 480x640 AV1 files in the same run.
#   scripts/bench/data.sh [SAMPLES] [HEIGHTxWIDTH]
# The dataset (synthetic, written by mimic's v3.0 writer, AV1 with a keyframe every 2 frames as
# LeRobot writes them) goes to datasets/bench_480x640. LeRobot runs from the venv named by
# LEROBOT_VENV (default third_party/venv-lerobot, created with `pip install lerobot==0.4.4` when
# missing: a few GB).
set -euo pipefail
cd "$(dirname "${BASH_SOURCE[0]}")/../.."
samples="${1:-200}"
size="${2:-}"
bash scripts/bootstrap.sh
# The same build as scripts/test.sh (one feature set: burn compiles once for both); MIMIC_BIN runs a
# built `mimic` instead.
if [ -z "${MIMIC_BIN:-}" ]; then
  cargo build --locked -q --workspace --all-targets
fi
bin="${MIMIC_BIN:-${CARGO_TARGET_DIR:-target}/debug/mimic}"
mem=$(mktemp -d)
trap 'rm -rf "$mem"' EXIT
data=datasets/bench_480x640
venv="${LEROBOT_VENV:-third_party/venv-lerobot}"
if [ ! -x "$venv/bin/python" ]; then
  python3 -m venv "$venv"
  "$venv/bin/pip" install -q lerobot==0.4.4
fi
export SVT_LOG=1
args=(bench data "$data" --synthesize --samples "$samples" --chunk 100 --batch 8 --workers 2 --json)
[ -n "$size" ] && args+=(--size "$size")
# The synthetic dataset is written first, outside the measured runs.
[ -f "$data/meta/info.json" ] || "$bin" bench data "$data" --synthesize --samples 8 --json >/dev/null
theirs_cmd=("$venv/bin/python" scripts/bench/data_lerobot.py "$data" "$samples" 100 $size)
# The timed runs go without the memory sampler (it slows what it watches: docs/performance.md).
ours=$("$bin" "${args[@]}")
theirs=$("${theirs_cmd[@]}" 2>/dev/null | tail -n 1)
echo "mimic:   $ours"
echo "lerobot: $theirs"
# Peak memory, from one more run of each: the proportional set size of each side's whole process
# tree (LeRobot's DataLoader workers are processes), so pages its workers share are counted once.
python3 scripts/bench/peak_mem.py "$mem/ours" -- "$bin" "${args[@]}" > /dev/null
python3 scripts/bench/peak_mem.py "$mem/theirs" -- "${theirs_cmd[@]}" > /dev/null 2>&1
python3 - "$ours" "$theirs" "$mem/ours" "$mem/theirs" <<'PY'
import json, sys
a, b = json.loads(sys.argv[1]), json.loads(sys.argv[2])
ma, mb = json.load(open(sys.argv[3])), json.load(open(sys.argv[4]))
print(f"frames/s: mimic {a['frames_per_s']:.1f}, LeRobot {b['frames_per_s']:.1f}, ratio {a['frames_per_s'] / b['frames_per_s']:.1f}x")
print(f"peak memory (PSS of the process tree): mimic {ma['peak_pss_mb']:.0f} MB, LeRobot {mb['peak_pss_mb']:.0f} MB: mimic {ma['peak_pss_mb'] / mb['peak_pss_mb']:.2f}x")
PY
