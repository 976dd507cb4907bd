#!/usr/bin/env bash
# MSE BC against implicit BC on the N-D particle task (IBC paper, sec. 5): the same expert
# demonstrations for both, closed-loop success over 100 episodes with seeds disjoint from the
# demos. Usage: scripts/bench/particle.sh [DIMS...]   (default: 2 8)
# Policies: MSE BC, IBC with uniform counter-examples and DFO, IBC trained and run with Langevin
# MCMC (configs/ibc_langevin_particle.toml).
# Environment: EPISODES (demos, 500), STEPS_BC (5000), STEPS_IBC (3000), STEPS_IBC_LANGEVIN (6000),
# OUT (target/particle).
set -euo pipefail
cd "$(dirname "$0")/../.."
DIMS=("${@:-2 8}")
read -r -a DIMS <<< "${DIMS[*]}"
EPISODES=${EPISODES:-500}
STEPS_BC=${STEPS_BC:-5000}
STEPS_IBC=${STEPS_IBC:-3000}
STEPS_IBC_LANGEVIN=${STEPS_IBC_LANGEVIN:-6000}
OUT=${OUT:-target/particle}
# The dev profile builds dependencies at opt-level 3 (see Cargo.toml): no second, release build
# of burn is needed.
cargo build --locked --workspace --all-targets >&2
M=${CARGO_TARGET_DIR:-target}/debug/mimic
mkdir -p "$OUT"
for n in "${DIMS[@]}"; do
  data="$OUT/data_${n}d"
  [ -d "$data" ] || "$M" record --task particle --dims "$n" --episodes "$EPISODES" --out "$data"
  for p in bc ibc ibc_langevin; do
    steps=$STEPS_BC; [ "$p" = ibc ] && steps=$STEPS_IBC; [ "$p" = ibc_langevin ] && steps=$STEPS_IBC_LANGEVIN
    run="${p}_particle_${n}d"
    [ -d "$OUT/runs/$run/best" ] || "$M" train "configs/${p}_particle.toml" --set dataset.path="$data" \
      --set run.name="$run" --set run.output_dir="$OUT/runs" --set train.steps="$steps"
    "$M" eval sim --task particle --dims "$n" --episodes 100 --workers 2 --checkpoint "$OUT/runs/$run" --json > "$OUT/${run}_eval.json"
    python3 -c "import json,sys; r=json.load(open(sys.argv[1])); print(f\"{sys.argv[2]:>22}: success {100*r['success_rate']:.0f}% over {r['episodes']} episodes (95% CI {100*r['success_ci95'][0]:.0f}-{100*r['success_ci95'][1]:.0f}%), {r['seconds']:.1f} s\")" "$OUT/${run}_eval.json" "$run"
  done
done
