#!/usr/bin/env bash
# The main job on small embedded defaults: fetch the native dependencies, build mimic, check the
# installation, record scripted transfer-cube demonstrations into a LeRobot v3.0 dataset, train
# a BC policy on them (the fastest policy that succeeds on this CPU), evaluate it on held-out
# episodes and in closed loop in simulation (seeds disjoint from the demos), with a video.
# About a minute after the first build on a 2-core machine (49 s measured: BC trains in 15 s
# and succeeds in 16 of the 30 closed-loop episodes, 53%).
set -euo pipefail
cd "$(dirname "${BASH_SOURCE[0]}")/.."

bash scripts/bootstrap.sh
# The same build as scripts/test.sh (one feature set: burn compiles once for both).
cargo build --locked --workspace --all-targets
bin="${CARGO_TARGET_DIR:-target}/debug/mimic"
export SVT_LOG=1  # keep the AV1 encoder's banner off the terminal
out=datasets/demo_transfer_cube
run=checkpoints/demo_bc
rm -rf "$out" "$run" checkpoints/demo_eval.mp4

echo "== mimic doctor"
"$bin" doctor
for cfg in configs/*.toml; do
  "$bin" config check "$cfg" >/dev/null
done
echo "== configs: all valid"

echo "== mimic record: 30 scripted transfer-cube episodes (state and object poses)"
"$bin" record --task transfer_cube --episodes 30 --seed 0 --no-images --out "$out"
"$bin" dataset info "$out" > "$out.info.txt"
head -n 6 "$out.info.txt"

echo "== mimic train: BC (MLP on state + object pose), 6000 steps"
"$bin" train configs/bc_transfer_cube.toml --set dataset.path="$out" --set run.name=demo_bc \
  --set train.steps=6000 --set train.schedule.warmup_steps=300 --set train.checkpoint_every=2000 --set train.eval_every=1000

echo "== mimic eval offline: the held-out demonstrations"
"$bin" eval offline --checkpoint "$run" > "$run/offline_eval.txt"
head -n 3 "$run/offline_eval.txt"

echo "== mimic eval sim: 30 episodes in closed loop"
"$bin" eval sim --task transfer_cube --episodes 30 --checkpoint "$run" --workers 2 \
  --video checkpoints/demo_eval.mp4 --video-episodes 1 --width 320 --height 240 > "$run/eval_sim.txt"
head -n 3 "$run/eval_sim.txt"
echo "demo: done (dataset $out, run $run with loss.svg and offline_eval.svg, video checkpoints/demo_eval.mp4)"
