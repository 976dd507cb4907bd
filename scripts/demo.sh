#!/usr/bin/env bash
# The main job on small embedded defaults. Today: fetch the native dependencies, build mimic,
# check the installation (MuJoCo, ALOHA scenes, headless rendering, FFmpeg, LASA) and validate
# the shipped experiment configs. Training and evaluation join here as they land.
set -euo pipefail
cd "$(dirname "${BASH_SOURCE[0]}")/.."

bash scripts/bootstrap.sh
cargo build --locked -p mimic-cli --bin mimic
bin="${CARGO_TARGET_DIR:-target}/debug/mimic"

echo "== mimic doctor"
"$bin" doctor
for cfg in configs/*.toml; do
  echo "== mimic config check $cfg"
  "$bin" config check "$cfg" >/dev/null
done
echo "demo: done"
