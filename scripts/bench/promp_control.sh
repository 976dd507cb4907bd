#!/usr/bin/env bash
# The ProMP policy acting two ways on the ALOHA tasks, on the same checkpoints and evaluation
# episodes: playing the conditioned mean (`policy.control = "mean"`, the results table's rows)
# against the ProMP's feedback controller (`policy.control = "stochastic_feedback"`) over a grid
# of its covariance loading (`policy.feedback_reg`) and horizon (`policy.feedback_horizon`).
#
#   scripts/bench/promp_control.sh                    # transfer_cube and insertion
#   TASKS=transfer_cube EPISODES=20 scripts/bench/promp_control.sh
#
# Demos: 50 scripted state-only episodes, recording seed 0 (as scripts/reproduce.sh's seed-0
# rows); the configs/promp_<task>.toml fit; evaluation seed 0 (episodes disjoint from the demos).
# Writes results/primitives/promp_control_<task>.json (committed) and prints one line a setting.
# Environment: TASKS, EPISODES (50), WORKERS (2), GRID ("reg:horizon ..."), OUT
# (checkpoints/promp_control), MIMIC_BIN (a built binary; default: build one).
set -euo pipefail
cd "$(dirname "${BASH_SOURCE[0]}")/../.."

TASKS=${TASKS:-transfer_cube insertion}
EPISODES=${EPISODES:-50}
WORKERS=${WORKERS:-2}
GRID=${GRID:-1e-6:1 1e-6:10 1e-4:10 1e-3:10 1e-2:10 1e-2:20 1e-1:10 1:10}
OUT=${OUT:-checkpoints/promp_control}
if [ -z "${MIMIC_BIN:-}" ]; then
  cargo build --locked --workspace --all-targets >&2
  MIMIC_BIN="${CARGO_TARGET_DIR:-target}/debug/mimic"
fi
bin=$MIMIC_BIN
mkdir -p "$OUT" results/primitives

for task in $TASKS; do
  dir="$OUT/$task"
  rm -rf "$dir"
  mkdir -p "$dir"
  "$bin" record --task "$task" --episodes 50 --no-images --seed 0 --out "$dir/demos" > /dev/null 2>&1
  "$bin" train "configs/promp_$task.toml" --set "dataset.path=$dir/demos" --set "run.output_dir=$dir" --set run.name=promp > /dev/null 2>&1
  common=(eval sim --task "$task" --episodes "$EPISODES" --workers "$WORKERS" --seed 0 --checkpoint "$dir/promp" --json)
  "$bin" "${common[@]}" > "$dir/mean.json" 2> /dev/null
  for cell in $GRID; do
    reg=${cell%%:*}; h=${cell##*:}
    "$bin" "${common[@]}" --set policy.control=stochastic_feedback --set "policy.feedback_reg=$reg" --set "policy.feedback_horizon=$h" \
      > "$dir/feedback_${reg}_$h.json" 2> /dev/null
  done
  python3 - "$dir" "$task" "$EPISODES" "$GRID" <<'PY'
import json, os, sys
sys.path.insert(0, "scripts")
from reproduce_table import cpu_model, git_commit
d, task, episodes, grid = sys.argv[1:]
def row(f, **kw):
    r = json.load(open(os.path.join(d, f)))
    return {**kw, "policy": r["policy"], "episodes": r["episodes"], "successes": sum(e["success"] for e in r["per_episode"]),
            "success_ci95": r["success_ci95"], "reached_stage": r["reached_stage"], "seconds": round(r["seconds"], 1),
            "outcomes": [int(e["success"]) for e in r["per_episode"]]}
rows = [row("mean.json", control="mean")]
for cell in grid.split():
    reg, h = cell.split(":")
    rows.append(row(f"feedback_{reg}_{h}.json", control="stochastic_feedback", feedback_reg=float(reg), feedback_horizon=int(h)))
mean = rows[0]["outcomes"]
for r in rows[1:]:
    # Paired over the same episodes: won by feedback only, by mean only.
    r["paired_vs_mean"] = {"feedback_only": sum(1 for a, b in zip(r["outcomes"], mean) if a and not b), "mean_only": sum(1 for a, b in zip(r["outcomes"], mean) if b and not a)}
rec = {
    "what": f"ProMP on {task} (50 scripted state-only demos, recording seed 0; configs/promp_{task}.toml), playing the conditioned mean against the ProMP's feedback controller on the 12 arm joints (grippers play the mean), same checkpoint and evaluation episodes (eval seed 0)",
    "command": "scripts/bench/promp_control.sh",
    "commit": git_commit(),
    "machine": {"cpu": cpu_model(), "cores": os.cpu_count()},
    "rows": rows,
}
json.dump(rec, open(f"results/primitives/promp_control_{task}.json", "w"), indent=1)
for r in rows:
    how = r["control"] if r["control"] == "mean" else f"feedback reg {r['feedback_reg']:g} horizon {r['feedback_horizon']}"
    extra = f"  (paired: +{r['paired_vs_mean']['feedback_only']} -{r['paired_vs_mean']['mean_only']})" if "paired_vs_mean" in r else ""
    print(f"{task:14s} {how:34s} {r['successes']:3d}/{r['episodes']}  stages {[round(100 * s) for s in r['reached_stage']]}{extra}", flush=True)
PY
done
