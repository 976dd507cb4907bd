#!/usr/bin/env bash
# The two scripted experts on the ALOHA tasks, unperturbed and perturbed, on the same evaluation
# episodes: the open-loop expert (`--policy scripted`: planned once from the objects at reset,
# replayed by time step) against the re-planning expert (`--policy replanning`: decides every
# step from the state). Perturbations: Gaussian noise of NOISE rad on every arm joint of the
# executed action for the first NOISE_STEPS steps; the cube or peg moved PUSH m on the table at
# step PUSH_STEP (a direction drawn per episode). Both are drawn from each episode's seed, so
# the two experts meet the same perturbations.
#
#   scripts/bench/replanning_expert.sh
#   TASKS=insertion EPISODES=20 scripts/bench/replanning_expert.sh
#   EXPERTS="scripted hybrid" RESULT=results/experts/hybrid_expert.json scripts/bench/replanning_expert.sh
#
# Writes RESULT (results/experts/replanning_expert.json, committed) and prints one line a setting.
# Environment: TASKS, EXPERTS ("scripted replanning": the first is the one the others are paired
# against; `hybrid` is the plan on the plan, re-planning off it), EPISODES (50), WORKERS (2),
# NOISE (0.05), NOISE_STEPS (100), PUSH (0.03), PUSH_STEP (60), PERTURBATIONS (which of "none
# noise push" to run; all three), RESULT, MIMIC_BIN (a built binary; default: build one).
set -euo pipefail
cd "$(dirname "${BASH_SOURCE[0]}")/../.."

TASKS=${TASKS:-transfer_cube insertion}
EXPERTS=${EXPERTS:-scripted replanning}
RESULT=${RESULT:-results/experts/replanning_expert.json}
EPISODES=${EPISODES:-50}
WORKERS=${WORKERS:-2}
NOISE=${NOISE:-0.05}
NOISE_STEPS=${NOISE_STEPS:-100}
PUSH=${PUSH:-0.03}
PUSH_STEP=${PUSH_STEP:-60}
PERTURBATIONS=${PERTURBATIONS:-none noise push}
if [ -z "${MIMIC_BIN:-}" ]; then
  cargo build --locked --workspace --all-targets >&2
  MIMIC_BIN="${CARGO_TARGET_DIR:-target}/debug/mimic"
fi
work=$(mktemp -d)
trap 'rm -rf "$work"' EXIT
mkdir -p results/experts

for task in $TASKS; do
  for expert in $EXPERTS; do
    common=(eval sim --task "$task" --policy "$expert" --episodes "$EPISODES" --workers "$WORKERS" --seed 0 --json)
    for p in $PERTURBATIONS; do
      case "$p" in
        none) extra=() ;;
        noise) extra=(--perturb-noise "$NOISE" --perturb-steps "$NOISE_STEPS") ;;
        push) extra=(--push "$PUSH" --push-step "$PUSH_STEP") ;;
        *) echo "replanning_expert.sh: unknown perturbation $p (none, noise or push)" >&2; exit 2 ;;
      esac
      "$MIMIC_BIN" "${common[@]}" "${extra[@]}" > "$work/${task}_${expert}_$p.json" 2> /dev/null
    done
  done
done
python3 - "$work" "$TASKS" "$NOISE" "$NOISE_STEPS" "$PUSH" "$PUSH_STEP" "$EXPERTS" "$RESULT" "$PERTURBATIONS" <<'PY'
import json, os, sys
sys.path.insert(0, "scripts")
from reproduce_table import cpu_model, git_commit
work, tasks, noise, noise_steps, push, push_step, experts, result, chosen = sys.argv[1:]
experts = experts.split()
base = experts[0]
perturbations = {
    "none": "unperturbed",
    "noise": f"noise {noise} rad on the arm joints, steps 0-{int(noise_steps) - 1}",
    "push": f"object moved {push} m at step {push_step}",
}
rows = []
for task in tasks.split():
    for p, what in perturbations.items():
        if p not in chosen.split():
            continue
        pair = {}
        for expert in experts:
            r = json.load(open(os.path.join(work, f"{task}_{expert}_{p}.json")))
            pair[expert] = [int(e["success"]) for e in r["per_episode"]]
            rows.append({"task": task, "expert": expert, "perturbation": what, "episodes": r["episodes"],
                         "successes": sum(pair[expert]), "success_ci95": r["success_ci95"], "reached_stage": r["reached_stage"],
                         "seconds": round(r["seconds"], 1), "outcomes": pair[expert]})
            # Paired with the first expert over the same episodes and perturbations.
            if expert != base:
                rows[-1][f"paired_vs_{base}"] = {
                    f"{expert}_only": sum(1 for a, b in zip(pair[expert], pair[base]) if a and not b),
                    f"{base}_only": sum(1 for a, b in zip(pair[expert], pair[base]) if b and not a)}
rec = {
    "what": f"the experts {', '.join(experts)}, unperturbed and perturbed, same evaluation episodes (eval seed 0) and perturbations",
    "command": f"TASKS='{tasks}' EXPERTS='{' '.join(experts)}' NOISE={noise} NOISE_STEPS={noise_steps} PUSH={push} PUSH_STEP={push_step} PERTURBATIONS='{chosen}' RESULT={result} scripts/bench/replanning_expert.sh",
    "commit": git_commit(),
    "machine": {"cpu": cpu_model(), "cores": os.cpu_count()},
    "rows": rows,
}
json.dump(rec, open(result, "w"), indent=1)
for r in rows:
    p = r.get(f"paired_vs_{base}")
    extra = f"  (paired with {base}: +{p[r['expert'] + '_only']} -{p[base + '_only']})" if p else ""
    print(f"{r['task']:14s} {r['expert']:11s} {r['perturbation']:44s} {r['successes']:3d}/{r['episodes']}  stages {[round(100 * s) for s in r['reached_stage']]}{extra}", flush=True)
PY
