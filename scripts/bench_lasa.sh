#!/usr/bin/env bash
# DMPs on all 210 LASA demos, mimic beside dfki movement_primitives 0.9.1 in the same run, at 10
# and 50 weights per dimension: mean reproduction RMSE and fit + rollout time per demo.
# The peer runs from the venv named by DFKI_VENV (default third_party/venv-dfki, created with
# `pip install movement-primitives==0.9.1 pytransform3d scipy` when missing).
set -euo pipefail
cd "$(dirname "${BASH_SOURCE[0]}")/.."
bash scripts/bootstrap.sh
cargo build --locked -q -p mimic-cli --bin mimic
bin="${CARGO_TARGET_DIR:-target}/debug/mimic"
venv="${DFKI_VENV:-third_party/venv-dfki}"
if [ ! -x "$venv/bin/python" ]; then
  python3 -m venv "$venv"
  "$venv/bin/pip" install -q movement-primitives==0.9.1 pytransform3d scipy
fi
for w in 10 50; do
  ours=$("$bin" primitives lasa --method dmp --weights "$w" --json)
  theirs=$("$venv/bin/python" scripts/bench_lasa_dfki.py third_party/lasa "$w" | tail -n 1)
  python3 - "$ours" "$theirs" <<'PY'
import json, sys
a, b = json.loads(sys.argv[1]), json.loads(sys.argv[2])
ta = a["fit_ms_per_demo"] + a["rollout_ms_per_demo"]
tb = b["fit_ms_per_demo"] + b["rollout_ms_per_demo"]
print(f"{a['weights_per_dim']} weights/dim, {a['demos']} demos: RMSE mimic {a['rmse_mean']:.3f} (median {a['rmse_median']:.3f}), "
      f"dfki {b['rmse_mean']:.3f} (median {b['rmse_median']:.3f}); fit+rollout per demo mimic {ta:.2f} ms, dfki {tb:.1f} ms, {tb / ta:.0f}x faster")
PY
done
