#!/usr/bin/env bash
# ACT speed, mimic (burn flex) beside LeRobot 0.4.4 (PyTorch) on this machine in the same run:
# training step (batch, AdamW, clip 10) and single-observation inference, same config.
#   scripts/bench_act.sh [H W DIM FF CHUNK BATCH STEPS CALLS]   (default 120 160 256 1024 100 8 3 5)
# LeRobot runs from the venv named by LEROBOT_VENV (default third_party/venv-lerobot, created
# with `pip install lerobot==0.4.4` when missing). The two alternate ROUNDS times (default 3) and
# the medians are compared: on a shared VM one run can be 30% off another.
set -euo pipefail
cd "$(dirname "${BASH_SOURCE[0]}")/.."
h="${1:-120}" w="${2:-160}" dim="${3:-256}" ff="${4:-1024}" chunk="${5:-100}" batch="${6:-8}" steps="${7:-3}" calls="${8:-5}" rounds="${ROUNDS:-3}"
# The same build as scripts/test.sh (one feature set: burn compiles once for both).
cargo build --locked -q --workspace --all-targets
bin="${CARGO_TARGET_DIR:-target}/debug/mimic"
venv="${LEROBOT_VENV:-third_party/venv-lerobot}"
if [ ! -x "$venv/bin/python" ]; then
  python3 -m venv "$venv"
  "$venv/bin/pip" install -q lerobot==0.4.4
fi
ours=() theirs=()
for _ in $(seq "$rounds"); do
  ours+=("$("$bin" bench act --size "${h}x${w}" --dim "$dim" --ff "$ff" --chunk "$chunk" --batch "$batch" --steps "$steps" --calls "$calls")")
  theirs+=("$("$venv/bin/python" scripts/bench_act_lerobot.py "$h" "$w" "$dim" "$ff" "$chunk" "$batch" "$steps" "$calls" 2>/dev/null | tail -n 1)")
  echo "mimic:   ${ours[-1]}"
  echo "lerobot: ${theirs[-1]}"
done
python3 - "$rounds" "${ours[@]}" "${theirs[@]}" <<'PY'
import json, statistics, sys
n = int(sys.argv[1])
a = [json.loads(x) for x in sys.argv[2:2 + n]]
b = [json.loads(x) for x in sys.argv[2 + n:2 + 2 * n]]
med = lambda rows, k: statistics.median(r[k] for r in rows)
ta, tb = med(a, "train_ms_per_step"), med(b, "train_ms_per_step")
ia, ib = med(a, "inference_ms"), med(b, "inference_ms")
print(f"medians of {n} alternating rounds; params: mimic {a[0]['params']}, LeRobot {b[0]['params']}")
print(f"training step: mimic {ta:.0f} ms, LeRobot {tb:.0f} ms: mimic {tb / ta:.2f}x LeRobot's speed")
print(f"inference: mimic {ia:.1f} ms, LeRobot {ib:.1f} ms: mimic {ib / ia:.2f}x")
PY
