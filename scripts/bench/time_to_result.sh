#!/usr/bin/env bash
# Time to result: from an empty folder, record scripted camera demonstrations of the transfer
# cube, train the camera ACT, evaluate it in closed loop; wall minutes of each part and the
# success, per training seed. Seed S records its demos with `--seed 1000*S` (as
# scripts/reproduce.sh does) and is evaluated on episodes disjoint from every demo.
#
#   scripts/bench/time_to_result.sh                 # seeds 0 1 2, configs/act_transfer_cube.toml as committed
#   SEEDS=0 QUALITY=draft WIDTH=64 HEIGHT=48 SET="dataset.image_size=[48,64] train.steps=8000" \
#     NAME=draft48_8k scripts/bench/time_to_result.sh    # a lever: draft rendering, 64x48, 8000 steps
#   SEEDS=0 CURVE=1 scripts/bench/time_to_result.sh # also the success of every kept checkpoint (not timed)
#   IMAGES=0 CONFIG=configs/act_state_transfer_cube.toml scripts/bench/time_to_result.sh
#                                                   # the state ACT: demos recorded with --no-images
#   SELECT=50 CONFIG=configs/act_transfer_cube_fast.toml QUALITY=draft scripts/bench/time_to_result.sh
#                                                   # pick the kept checkpoint that succeeds most on 50
#                                                   # validation episodes, then evaluate that one
#
# Environment: CONFIG (configs/act_transfer_cube.toml), SEEDS ("0 1 2"), DEMOS (50),
# WIDTH x HEIGHT (128 x 96: the camera images recorded; the config's dataset.image_size must
# match), QUALITY (fast: the --render-quality of record and eval), IMAGES (1; 0: record no camera,
# for a config without cameras), EPISODES (50 evaluation
# episodes), WORKERS (2: record and eval worker processes),
# SET (extra `train --set` arguments, space-separated KEY=VALUE), NAME (the record's name),
# OUT (checkpoints/time_to_result), CURVE (1: eval sim --all-checkpoints after the timed run),
# SELECT (0; N: checkpoint selection, timed as its own part: every kept checkpoint is evaluated on
# N validation episodes from base seed SELECT_SEED (1000; the evaluation's own episodes start at
# base seed 0, so the two sets are disjoint), and the most successful one, the latest on a tie,
# is the one evaluated),
# MIMIC_BIN (a built binary; default: build one). Writes one JSON record per seed to
# results/time_to_result/NAME_sS.json (committed: figures, part times, the machine).
set -euo pipefail
cd "$(dirname "${BASH_SOURCE[0]}")/../.."

CONFIG=${CONFIG:-configs/act_transfer_cube.toml}
SEEDS=${SEEDS:-0 1 2}
DEMOS=${DEMOS:-50}
WIDTH=${WIDTH:-128}
HEIGHT=${HEIGHT:-96}
EPISODES=${EPISODES:-50}
QUALITY=${QUALITY:-fast}
WORKERS=${WORKERS:-2}
IMAGES=${IMAGES:-1}
SET=${SET:-}
NAME=${NAME:-$(basename "$CONFIG" .toml)}
OUT=${OUT:-checkpoints/time_to_result}
CURVE=${CURVE:-0}
SELECT=${SELECT:-0}
SELECT_SEED=${SELECT_SEED:-1000}
RESULTS=${RESULTS:-results/time_to_result}
if [ -z "${MIMIC_BIN:-}" ]; then
  cargo build --locked --workspace --all-targets >&2
  MIMIC_BIN="${CARGO_TARGET_DIR:-target}/debug/mimic"
fi
bin=$MIMIC_BIN
export SVT_LOG=1
mkdir -p "$OUT" "$RESULTS"

now() { date +%s.%N; }
minutes() { python3 -c "print(f'{($2 - $1) / 60:.2f}')"; }

for seed in $SEEDS; do
  dir="$OUT/${NAME}_s$seed"
  rm -rf "$dir"
  mkdir -p "$dir"
  sets=(--set "dataset.path=$dir/demos" --set "run.output_dir=$dir" --set "run.name=run" --set "run.seed=$seed")
  for kv in $SET; do sets+=(--set "$kv"); done
  t0=$(now)
  if [ "$IMAGES" = 0 ]; then
    cams=(--no-images)
  else
    cams=(--width "$WIDTH" --height "$HEIGHT" --render-quality "$QUALITY")
  fi
  "$bin" record --task transfer_cube --episodes "$DEMOS" --seed $((1000 * seed)) "${cams[@]}" \
    --workers "$WORKERS" --out "$dir/demos" > "$dir/record.txt" 2> "$dir/record.log"
  t1=$(now)
  "$bin" train "$CONFIG" "${sets[@]}" > "$dir/train.txt" 2> "$dir/train.log"
  t2=$(now)
  chosen="$dir/run"
  if [ "$SELECT" != 0 ]; then
    "$bin" eval sim --task transfer_cube --episodes "$SELECT" --seed "$SELECT_SEED" --render-quality "$QUALITY" --workers "$WORKERS" \
      --checkpoint "$dir/run" --all-checkpoints --json > "$dir/select.json" 2> "$dir/select.log"
    mv "$dir/run/success_curve.json" "$dir/run/validation_curve.json"
    mv "$dir/run/success_curve.svg" "$dir/run/validation_curve.svg"
    chosen=$(python3 -c 'import json, sys; print(json.load(open(sys.argv[1]))["most_successful"]["path"])' "$dir/select.json")
  fi
  t2s=$(now)
  "$bin" eval sim --task transfer_cube --episodes "$EPISODES" --render-quality "$QUALITY" --workers "$WORKERS" \
    --checkpoint "$chosen" --json > "$dir/eval.json" 2> "$dir/eval.log"
  t3=$(now)
  if [ "$CURVE" = 1 ]; then
    "$bin" eval sim --task transfer_cube --episodes "$EPISODES" --render-quality "$QUALITY" --workers "$WORKERS" \
      --checkpoint "$dir/run" --all-checkpoints --json > "$dir/curve.json" 2> "$dir/curve.log"
  fi
  python3 - "$dir" "$seed" "$t0" "$t1" "$t2" "$t3" "$NAME" "$CONFIG" "$DEMOS" "$WIDTH" "$HEIGHT" "$SET" "$RESULTS" "$QUALITY" "$IMAGES" "$t2s" "$SELECT" "$SELECT_SEED" "$chosen" <<'PY'
import json, os, sys
sys.path.insert(0, "scripts")
from reproduce_table import cpu_model, git_commit
d, seed, t0, t1, t2, t3, name, config, demos, w, h, sets, results, quality, images, t2s, select, select_seed, chosen = sys.argv[1:]
images = images != "0"
t0, t1, t2, t3, t2s = map(float, (t0, t1, t2, t3, t2s))
ev = json.load(open(os.path.join(d, "eval.json")))
summary = json.load(open(os.path.join(d, "run", "train_summary.json")))
flags = open("/proc/cpuinfo").read()
rec = {
    "name": name, "config": config, "set": sets.split(), "train_seed": int(seed), "demo_seed": 1000 * int(seed),
    "demos": int(demos), "image": [int(h), int(w)] if images else None, "render_quality": quality if images else None,
    "minutes": {"record": round((t1 - t0) / 60, 2), "train": round((t2 - t1) / 60, 2), "evaluate": round((t3 - t2s) / 60, 2), "total": round((t3 - t0) / 60, 2)},
    "train_steps": summary["steps"], "steps_per_second": round(summary["steps_per_second"], 2),
    "episodes": ev["episodes"], "successes": sum(e["success"] for e in ev["per_episode"]), "success_rate": ev["success_rate"],
    "success_ci95": ev["success_ci95"], "reached_stage": ev["reached_stage"],
    "per_episode": [[e["seed"], e["success"], e["max_reward"]] for e in ev["per_episode"]],
    "resolved_config": open(os.path.join(d, "run", "config.toml")).read(),
    "commit": git_commit(),
    "machine": {"cpu": cpu_model(), "cores": os.cpu_count(), "avx512": "avx512f" in flags},
}
if select != "0":
    rec["minutes"]["select"] = round((t2s - t2) / 60, 2)
    val = json.load(open(os.path.join(d, "select.json")))
    rec["selection"] = {"episodes": int(select), "base_seed": int(select_seed), "chosen": os.path.basename(chosen),
                        "success_by_checkpoint": [[r["checkpoint"], r["step"], r["success_rate"]] for r in val["checkpoints"]]}
curve = os.path.join(d, "curve.json")
if os.path.exists(curve):
    rec["success_by_checkpoint"] = [[r["checkpoint"], r["step"], r["success_rate"]] for r in json.load(open(curve))["checkpoints"]]
json.dump(rec, open(os.path.join(results, f"{name}_s{seed}.json"), "w"), indent=1)
m = rec["minutes"]
sel = f", select {m['select']:.1f} ({rec['selection']['chosen']})" if "select" in m else ""
print(f"{name} seed {seed}: {rec['successes']}/{rec['episodes']} ({100 * rec['success_rate']:.0f}%) in {m['total']:.1f} min "
      f"(record {m['record']:.1f}, train {m['train']:.1f} at {rec['steps_per_second']} steps/s{sel}, evaluate {m['evaluate']:.1f})", flush=True)
PY
done
python3 - "$RESULTS" "$NAME" $SEEDS <<'PY'
import json, os, sys
results, name, *seeds = sys.argv[1:]
recs = [json.load(open(os.path.join(results, f"{name}_s{s}.json"))) for s in seeds]
rates = [r["success_rate"] for r in recs]
mins = [r["minutes"]["total"] for r in recs]
print(f"{name}: mean {100 * sum(rates) / len(rates):.0f}% (range {100 * min(rates):.0f}-{100 * max(rates):.0f}%) over seeds {' '.join(seeds)}, "
      f"{min(mins):.1f}-{max(mins):.1f} min each from an empty folder")
PY
