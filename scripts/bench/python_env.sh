#!/usr/bin/env bash
# The Python package beside its peers, in the same run, alternating rounds (medians printed):
#   - gymnasium steps/s of mimic/AlohaInsertion-v0 against gym_aloha/AlohaInsertion-v0, both with
#     obs_type "pixels_agent_pos" at 480x640 and mimic at its reference render quality (gym-aloha's
#     look); and mimic's native vector env with 2 envs (env steps/s);
#   - loader samples/s from Python: mimic.Loader against LeRobot 0.4.4's LeRobotDataset in a torch
#     DataLoader with 2 workers, batches of 8 with a 100-step action chunk, on a 480x640 AV1 dataset
#     (datasets/bench_480x640, written by `mimic bench data --synthesize` when missing).
#   scripts/bench/python_env.sh [STEPS] [SAMPLES] [ROUNDS]      (defaults 100 200 3)
# mimic runs from the test venv (third_party/venv, package installed from this checkout), the
# peers from PEER_VENV (default third_party/venv-lerobot, `pip install lerobot==0.4.4
# gym-aloha==0.1.5` when missing).
set -euo pipefail
cd "$(dirname "${BASH_SOURCE[0]}")/../.."
steps="${1:-100}"; samples="${2:-200}"; rounds="${3:-3}"
bash scripts/bootstrap.sh
cargo build --locked -q --workspace --all-targets
bin="${CARGO_TARGET_DIR:-target}/debug/mimic"
venv="$PWD/third_party/venv"
PATH="$venv/bin:$PATH" "$venv/bin/pip" install --quiet --disable-pip-version-check --no-build-isolation --no-deps .
peer="${PEER_VENV:-third_party/venv-lerobot}"
# The venv `act.sh` creates has LeRobot without gym-aloha: install what is missing.
if ! { [ -x "$peer/bin/python" ] && "$peer/bin/python" -c "import lerobot, gym_aloha" 2> /dev/null; }; then
  [ -x "$peer/bin/python" ] || python3 -m venv "$peer"
  "$peer/bin/pip" install -q lerobot==0.4.4 gym-aloha==0.1.5
fi
data=datasets/bench_480x640
[ -f "$data/meta/info.json" ] || "$bin" bench data "$data" --synthesize --samples 8 --json >/dev/null
export MUJOCO_GL=egl SVT_LOG=1
log=$(mktemp)
for r in $(seq "$rounds"); do
  echo "round $r of $rounds" >&2
  "$venv/bin/python" scripts/bench/python.py env mimic AlohaInsertion-v0 "$steps" >>"$log"
  "$peer/bin/python" scripts/bench/python.py env gym_aloha AlohaInsertion-v0 "$steps" 2>/dev/null | tail -n 1 >>"$log"
  "$venv/bin/python" scripts/bench/python.py env mimic AlohaInsertion-v0 "$steps" 2 >>"$log"
  # Each loader timed, then its peak memory from one more run under the sampler (which slows what
  # it watches): PSS of the process tree (the DataLoader's workers are processes).
  "$venv/bin/python" scripts/bench/python.py loader mimic "$data" "$samples" >>"$log"
  "$peer/bin/python" scripts/bench/python.py loader lerobot "$data" "$samples" 2>/dev/null | tail -n 1 >>"$log"
  python3 scripts/bench/peak_mem.py "$log.mem" -- "$venv/bin/python" scripts/bench/python.py loader mimic "$data" "$samples" >/dev/null
  echo "{\"loader_mem\": \"mimic\", $(cut -c2- "$log.mem")" >>"$log"
  python3 scripts/bench/peak_mem.py "$log.mem" -- "$peer/bin/python" scripts/bench/python.py loader lerobot "$data" "$samples" >/dev/null 2>&1
  echo "{\"loader_mem\": \"lerobot\", $(cut -c2- "$log.mem")" >>"$log"
done
python3 - "$log" <<'PY'
import json, statistics, sys
rows = [json.loads(l) for l in open(sys.argv[1]) if l.strip().startswith("{")]
def vals(pred, key):
    return [r[key] for r in rows if pred(r)]
def show(v):
    return f"{statistics.median(v):.1f} (rounds {', '.join(f'{x:.1f}' for x in v)})"
ours = vals(lambda r: r.get("env", "").startswith("mimic") and r["num_envs"] == 1, "env_steps_per_s")
theirs = vals(lambda r: r.get("env", "").startswith("gym_aloha"), "env_steps_per_s")
vec = vals(lambda r: r.get("env", "").startswith("mimic") and r["num_envs"] == 2, "env_steps_per_s")
lm = vals(lambda r: r.get("side") == "mimic" and "loader" in r, "samples_per_s")
ll = vals(lambda r: r.get("side") == "lerobot", "samples_per_s")
print(f"env steps/s, AlohaInsertion-v0, pixels_agent_pos 480x640: mimic {show(ours)}, gym-aloha {show(theirs)}, ratio {statistics.median(ours) / statistics.median(theirs):.2f}x")
print(f"  mimic vector env, 2 envs: {show(vec)} env steps/s, {statistics.median(vec) / statistics.median(theirs):.2f}x gym-aloha's single env, {statistics.median(vec) / statistics.median(ours):.2f}x mimic's")
print(f"loader samples/s (batch 8, chunk 100, 2 workers, 480x640 AV1): mimic {show(lm)}, LeRobot DataLoader {show(ll)}, ratio {statistics.median(lm) / statistics.median(ll):.2f}x")
mm = vals(lambda r: r.get("loader_mem") == "mimic", "peak_pss_mb")
ml = vals(lambda r: r.get("loader_mem") == "lerobot", "peak_pss_mb")
print(f"loader peak memory (PSS of the process tree, MB): mimic {show(mm)}, LeRobot DataLoader {show(ml)}, ratio {statistics.median(mm) / statistics.median(ml):.2f}x")
PY
rm -f "$log" "$log.mem"
