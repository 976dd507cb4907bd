#!/usr/bin/env bash
# IBC training speed and inference latency, mimic beside PyTorch on this machine in the same run,
# on the same energy MLP, InfoNCE loss, optimizer, clipping and batch (configs/ibc_particle.toml's
# shape by default: 8 observation and 2 action values, width 128, 2 residual blocks, 256 uniform
# counter-examples, batch 64), then DFO and Langevin inference on one observation.
#   scripts/bench/ibc.sh [OBS ACT WIDTH BLOCKS COUNTER_EXAMPLES BATCH STEPS CALLS]
#                        (default 8 2 128 2 256 64 30 20)
# PyTorch runs from TORCH_VENV (default third_party/venv-torch, created with `pip install torch`
# from the CPU index when missing), with 2 threads; mimic with --threads ${MIMIC_THREADS:-2}. The
# two alternate ROUNDS times (default 3) and the medians are compared.
set -euo pipefail
cd "$(dirname "${BASH_SOURCE[0]}")/../.."
obs="${1:-8}" act="${2:-2}" width="${3:-128}" blocks="${4:-2}" k="${5:-256}" batch="${6:-64}" steps="${7:-30}" calls="${8:-20}" rounds="${ROUNDS:-3}"
source scripts/bench/torch_setup.sh
ours=() theirs=()
for _ in $(seq "$rounds"); do
  ours+=("$("$bin" --threads "${MIMIC_THREADS:-2}" bench ibc --obs "$obs" --act "$act" --width "$width" --blocks "$blocks" --counter-examples "$k" --batch "$batch" --steps "$steps" --calls "$calls" --json)")
  theirs+=("$("$venv/bin/python" scripts/bench/ibc_torch.py "$obs" "$act" "$width" "$blocks" "$k" "$batch" "$steps" "$calls" | tail -n 1)")
  echo "mimic:   ${ours[-1]}"
  echo "pytorch: ${theirs[-1]}"
done
python3 - "$rounds" "${MIMIC_THREADS:-2}" "${ours[@]}" "${theirs[@]}" <<'PY'
import json, statistics, sys
n, threads = int(sys.argv[1]), sys.argv[2]
a = [json.loads(x) for x in sys.argv[3:3 + n]]
b = [json.loads(x) for x in sys.argv[3 + n:3 + 2 * n]]
med = lambda rows, k: statistics.median(r[k] for r in rows)
spread = lambda rows, k: ", ".join(f"{r[k]:.1f}" for r in rows)
sa, sb = med(a, "steps_per_s"), med(b, "steps_per_s")
print(f"medians of {n} alternating rounds:")
print(f"training steps/s: mimic {sa:.1f} ({threads} threads; rounds {spread(a, 'steps_per_s')}), PyTorch {sb:.1f} ({b[0]['torch']}, {b[0]['threads']} threads; rounds {spread(b, 'steps_per_s')}): {sa / sb:.2f}x")
for key, name in (("dfo_median_ms", "DFO"), ("langevin_median_ms", "Langevin")):
    la, lb = med(a, key), med(b, key)
    print(f"{name} act() median: mimic {la:.1f} ms, PyTorch {lb:.1f} ms: {lb / la:.2f}x")
PY
