#!/usr/bin/env bash
# ACT speed, mimic (burn flex) beside LeRobot 0.4.4 (PyTorch) on this machine in the same run:
# training step (batch, AdamW, clip 10) and single-observation inference, same config.
#   scripts/bench/act.sh [H W DIM FF CHUNK BATCH STEPS CALLS]   (default 120 160 256 1024 100 8 3 5)
# LeRobot runs from the venv named by LEROBOT_VENV (default third_party/venv-lerobot, created
# with `pip install lerobot==0.4.4` when missing). The two alternate ROUNDS times (default 3) and
# the medians are compared: on a shared VM one run can be 30% off another. Beside the ratios:
# each side's achieved GFLOP/s (the operations PyTorch's FlopCounterMode counts in LeRobot's step
# and forward, the same shapes as ours) and its share of the matrix-product peak `mimic bench
# gemm` measures at the start of the run; and each side's peak memory, from one more run of each
# under scripts/bench/peak_mem.py after the timed rounds.
set -euo pipefail
cd "$(dirname "${BASH_SOURCE[0]}")/../.."
h="${1:-120}" w="${2:-160}" dim="${3:-256}" ff="${4:-1024}" chunk="${5:-100}" batch="${6:-8}" steps="${7:-3}" calls="${8:-5}" rounds="${ROUNDS:-3}"
# The same build as scripts/test.sh (one feature set: burn compiles once for both); MIMIC_BIN runs a
# built `mimic` instead.
if [ -z "${MIMIC_BIN:-}" ]; then
  cargo build --locked -q --workspace --all-targets
fi
bin="${MIMIC_BIN:-${CARGO_TARGET_DIR:-target}/debug/mimic}"
mem=$(mktemp -d)
trap 'rm -rf "$mem"' EXIT
venv="${LEROBOT_VENV:-third_party/venv-lerobot}"
if [ ! -x "$venv/bin/python" ]; then
  python3 -m venv "$venv"
  "$venv/bin/pip" install -q lerobot==0.4.4
fi
ours_cmd=("$bin" bench act --size "${h}x${w}" --dim "$dim" --ff "$ff" --chunk "$chunk" --batch "$batch" --steps "$steps" --calls "$calls")
theirs_cmd=("$venv/bin/python" scripts/bench/act_lerobot.py "$h" "$w" "$dim" "$ff" "$chunk" "$batch" "$steps" "$calls")
gemm=$("$bin" bench gemm --json)
echo "gemm:    $gemm"
# The timed rounds run without the memory sampler: reading a process's smaps every 20 ms made
# both sides' steps a third or more longer on a 2-core machine (docs/performance.md).
ours=() theirs=()
for r in $(seq "$rounds"); do
  ours+=("$("${ours_cmd[@]}")")
  theirs+=("$("${theirs_cmd[@]}" 2>/dev/null | tail -n 1)")
  echo "mimic:   ${ours[-1]}"
  echo "lerobot: ${theirs[-1]}"
done
# Each side's peak memory (the process tree's proportional set size): one more run of each under
# scripts/bench/peak_mem.py, its times not used.
python3 scripts/bench/peak_mem.py "$mem/ours" -- "${ours_cmd[@]}" > /dev/null
python3 scripts/bench/peak_mem.py "$mem/theirs" -- "${theirs_cmd[@]}" > /dev/null 2>&1
echo "memory:  mimic $(cat "$mem/ours"), LeRobot $(cat "$mem/theirs")"
python3 - "$rounds" "$gemm" "${ours[@]}" "${theirs[@]}" "$mem/ours" "$mem/theirs" <<'PY'
import json, statistics, sys
n = int(sys.argv[1])
peak = json.loads(sys.argv[2])["peak_gflops"]
a = [json.loads(x) for x in sys.argv[3:3 + n]]
b = [json.loads(x) for x in sys.argv[3 + n:3 + 2 * n]]
mem_a, mem_b = (json.load(open(p)) for p in sys.argv[3 + 2 * n:5 + 2 * n])
spread = lambda rows, k: ", ".join(f"{r[k]:.1f}" for r in rows)
med = lambda rows, k: statistics.median(r[k] for r in rows)
ta, tb = med(a, "train_ms_per_step"), med(b, "train_ms_per_step")
ia, ib = med(a, "inference_ms"), med(b, "inference_ms")
print(f"medians of {n} alternating rounds; params: mimic {a[0]['params']}, LeRobot {b[0]['params']}")
print(f"training step: mimic {ta:.0f} ms (rounds {spread(a, 'train_ms_per_step')}), LeRobot {tb:.0f} ms (rounds {spread(b, 'train_ms_per_step')}): mimic {tb / ta:.2f}x LeRobot's speed")
print(f"inference: mimic {ia:.1f} ms (rounds {spread(a, 'inference_ms')}), LeRobot {ib:.1f} ms (rounds {spread(b, 'inference_ms')}): mimic {ib / ia:.2f}x")
tf, inf = b[0]["train_flops"], b[0]["inference_flops"]
rate = lambda flops, ms: flops / ms / 1e6
print(f"achieved GFLOP/s ({tf / 1e9:.1f} GFLOP a training step, {inf / 1e9:.2f} a forward; gemm peak {peak:.1f} GFLOP/s): "
      f"training mimic {rate(tf, ta):.1f} ({100 * rate(tf, ta) / peak:.0f}% of peak), LeRobot {rate(tf, tb):.1f} ({100 * rate(tf, tb) / peak:.0f}%); "
      f"inference mimic {rate(inf, ia):.1f} ({100 * rate(inf, ia) / peak:.0f}%), LeRobot {rate(inf, ib):.1f} ({100 * rate(inf, ib) / peak:.0f}%)")
ma, mb = mem_a["peak_pss_mb"], mem_b["peak_pss_mb"]
print(f"peak memory (PSS of the process tree, training then inference): mimic {ma:.0f} MB, LeRobot {mb:.0f} MB: mimic {ma / mb:.2f}x")
PY
