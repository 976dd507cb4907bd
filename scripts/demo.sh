#!/usr/bin/env bash
# The main job on small embedded defaults: fetch the native dependencies, build mimic, check the
# installation, record scripted transfer-cube demonstrations into a LeRobot v3.0 dataset, read it
# back, and evaluate the scripted expert in closed loop with a video of its first episode.
# About 3 minutes after the first build on a 2-core machine (rendering is most of it). Training joins here as it lands.
set -euo pipefail
cd "$(dirname "${BASH_SOURCE[0]}")/.."

bash scripts/bootstrap.sh
cargo build --locked -p mimic-cli --bin mimic
bin="${CARGO_TARGET_DIR:-target}/debug/mimic"
export SVT_LOG=1  # keep the AV1 encoder's banner off the terminal
out=datasets/demo_transfer_cube
rm -rf "$out" checkpoints/demo_eval.mp4

echo "== mimic doctor"
"$bin" doctor
for cfg in configs/*.toml; do
  "$bin" config check "$cfg" >/dev/null
done
echo "== configs: all valid"

echo "== mimic record: 5 scripted transfer-cube episodes, 120x160 top camera"
"$bin" record --task transfer_cube --episodes 5 --seed 0 --width 160 --height 120 --out "$out"
echo "== mimic dataset info"
"$bin" dataset info "$out"
echo "== mimic dataset sample (frame 100, 10-step action chunk)"
"$bin" dataset sample "$out" --index 100 --chunk 10 --pixel 60,80 --json | cut -c1-300; echo " ..."

echo "== mimic eval sim: the scripted expert, 20 episodes on seeds disjoint from the recording"
"$bin" eval sim --task transfer_cube --episodes 20 --policy scripted --workers 2 \
  --video checkpoints/demo_eval.mp4 --video-episodes 1 --width 160 --height 120 | head -4
echo "demo: done (dataset $out, video checkpoints/demo_eval.mp4)"
