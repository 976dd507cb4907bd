#!/usr/bin/env bash
# DMPs on all 210 LASA demos, mimic beside dfki movement_primitives 0.9.1 in the same run, at 10
# and 50 weights per dimension: mean reproduction RMSE and fit + rollout time per demo (ours with
# and without the cache of basis features shared by demos sampled on the same grid; our rollout is
# the exact integrator, dfki's its default RK4 at 1 ms).
# The peer runs from the venv named by DFKI_VENV (default third_party/venv-dfki, created with
# `pip install movement-primitives==0.9.1 pytransform3d scipy` when missing).
set -euo pipefail
cd "$(dirname "${BASH_SOURCE[0]}")/../.."
bash scripts/bootstrap.sh
# The same build as scripts/test.sh (one feature set: burn compiles once for both).
cargo build --locked -q --workspace --all-targets
bin="${CARGO_TARGET_DIR:-target}/debug/mimic"
venv="${DFKI_VENV:-third_party/venv-dfki}"
if [ ! -x "$venv/bin/python" ]; then
  python3 -m venv "$venv"
  "$venv/bin/pip" install -q movement-primitives==0.9.1 pytransform3d scipy
fi
for w in 10 50; do
  ours=$("$bin" primitives lasa --method dmp --weights "$w" --json)
  cold=$("$bin" primitives lasa --method dmp --weights "$w" --no-cache --json)
  theirs=$("$venv/bin/python" scripts/bench/lasa_dfki.py third_party/lasa "$w" | tail -n 1)
  python3 - "$ours" "$cold" "$theirs" <<'PY'
import json, sys
a, c, b = (json.loads(x) for x in sys.argv[1:4])
ta = a["fit_ms_per_demo"] + a["rollout_ms_per_demo"]
tc = c["fit_ms_per_demo"] + c["rollout_ms_per_demo"]
tb = b["fit_ms_per_demo"] + b["rollout_ms_per_demo"]
print(f"{a['weights_per_dim']} weights/dim, {a['demos']} demos: RMSE mimic {a['rmse_mean']:.3f} (median {a['rmse_median']:.3f}), "
      f"dfki {b['rmse_mean']:.3f} (median {b['rmse_median']:.3f})")
print(f"  fit+rollout per demo: mimic {ta:.3f} ms ({tb / ta:.0f}x faster than dfki), "
      f"without the shared-grid cache {tc:.3f} ms ({tb / tc:.0f}x), dfki {tb:.1f} ms")
PY
done
