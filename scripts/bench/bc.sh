#!/usr/bin/env bash
# BC MLP training speed and act() latency, mimic (burn flex) beside PyTorch on this machine in
# the same run, on the same model, optimizer, clipping and batch.
#   scripts/bench/bc.sh [OBS ACT HIDDEN BATCH STEPS CALLS]   (default 21 14 256,256 256 1000 2000)
# PyTorch runs from the venv named by TORCH_VENV (default third_party/venv-torch, created with
# `pip install torch` from the CPU index when missing). The two alternate ROUNDS times (default 3)
# and the medians are compared: on a shared VM one run can be 30% off another. Both run on 2
# threads (mimic: `--threads ${MIMIC_THREADS:-2}`). MIMIC_BIN runs a built `mimic` instead of
# building one.
set -euo pipefail
cd "$(dirname "${BASH_SOURCE[0]}")/../.."
obs="${1:-21}" act="${2:-14}" hidden="${3:-256,256}" batch="${4:-256}" steps="${5:-1000}" calls="${6:-2000}" rounds="${ROUNDS:-3}"
source scripts/bench/torch_setup.sh
ours=() theirs=()
for _ in $(seq "$rounds"); do
  ours+=("$("$bin" --threads "${MIMIC_THREADS:-2}" bench bc --obs "$obs" --act "$act" --hidden "$hidden" --batch "$batch" --steps "$steps" --calls "$calls" --json)")
  theirs+=("$("$venv/bin/python" scripts/bench/bc_torch.py "$obs" "$act" "$hidden" "$batch" "$steps" "$calls" | tail -n 1)")
  echo "mimic:   ${ours[-1]}"
  echo "pytorch: ${theirs[-1]}"
done
python3 - "$rounds" "${MIMIC_THREADS:-2}" "${ours[@]}" "${theirs[@]}" <<'PY'
import json, statistics, sys
n, threads = int(sys.argv[1]), sys.argv[2]
a = [json.loads(x) for x in sys.argv[3:3 + n]]
b = [json.loads(x) for x in sys.argv[3 + n:3 + 2 * n]]
med = lambda rows, k: statistics.median(r[k] for r in rows)
sa, sb = med(a, "steps_per_s"), med(b, "steps_per_s")
la, lb = med(a, "act_median_us"), med(b, "act_median_us")
print(f"medians of {n} alternating rounds:")
print(f"training steps/s: mimic {sa:.0f} ({threads} thread(s)), PyTorch {sb:.0f} ({b[0]['torch']}, {b[0]['threads']} threads): {sa / sb:.2f}x")
print(f"act() median: mimic {la:.0f} us, PyTorch forward {lb:.0f} us: {lb / la:.2f}x")
PY
