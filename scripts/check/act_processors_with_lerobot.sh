#!/usr/bin/env bash
# The LeRobot round trip of a mimic-trained ACT, through LeRobot 0.4.4's processors: mimic trains
# a small camera ACT (ResNet18 trunk on 48x64 frames of 3 scripted transfer-cube episodes, 150
# steps; or give a trained run: RUN=checkpoints/...), exports it with `mimic export lerobot-act`
# (weights, config and the normalization processors), computes `chunk` for 8 unnormalized
# observations with the Python package, and LeRobot's predict_action_chunk through its
# processors must give the same actions within 1e-4.
#   scripts/check/act_processors_with_lerobot.sh [OUT]       (default OUT: target/act_processors)
# LeRobot runs from LEROBOT_VENV (default third_party/venv-lerobot, made with
# `pip install lerobot==0.4.4` when missing: a few GB); mimic's package from the test venv
# (third_party/venv, with `pip install .` done by scripts/test.sh).
set -euo pipefail
cd "$(dirname "${BASH_SOURCE[0]}")/../.."
out="${1:-target/act_processors}"
bash scripts/bootstrap.sh
cargo build --locked -q --workspace --all-targets
bin="${CARGO_TARGET_DIR:-target}/debug/mimic"
venv="$PWD/third_party/venv"
PATH="$venv/bin:$PATH" "$venv/bin/pip" install --quiet --disable-pip-version-check --no-build-isolation --no-deps .
lerobot="${LEROBOT_VENV:-third_party/venv-lerobot}"
if [ ! -x "$lerobot/bin/python" ]; then
  python3 -m venv "$lerobot"
  "$lerobot/bin/pip" install -q lerobot==0.4.4
fi
rm -rf "$out"; mkdir -p "$out"
run="${RUN:-}"
if [ -z "$run" ]; then
  "$bin" record --task transfer_cube --episodes 3 --seed 90 --width 64 --height 48 --render-quality fast --out "$out/data"
  cat > "$out/act_small.toml" <<TOML
[run]
name = "act_small"
seed = 5
output_dir = "$out/runs"
[dataset]
path = "$out/data"
held_out_episodes = [2]
[policy]
type = "act"
cameras = ["top"]
backbone = "resnet18"
chunk_size = 10
n_action_steps = 10
dim_model = 64
n_heads = 4
dim_feedforward = 128
n_encoder_layers = 2
n_decoder_layers = 1
n_vae_encoder_layers = 2
latent_dim = 8
dropout = 0.1
[train]
steps = 150
batch_size = 4
log_every = 50
checkpoint_every = 150
eval_every = 150
[train.optimizer]
type = "adamw"
lr = 1e-4
TOML
  "$bin" train "$out/act_small.toml"
  run="$out/runs/act_small"
fi
"$bin" export lerobot-act "$run" --out "$out/exported"
"$venv/bin/python" - "$run" "$out/cases.npz" <<'PY'
import json, sys
from pathlib import Path
import numpy as np
import mimic
run, dest = sys.argv[1], sys.argv[2]
policy = mimic.load_policy(run)
exported = json.loads((Path(dest).parent / "exported" / "config.json").read_text())
_, h, w = exported["input_features"]["observation.images.top"]["shape"]
rng = np.random.default_rng(1)
states, images, chunks = [], [], []
for i in range(8):
    state = rng.normal(0, 0.5, 14)
    image = rng.integers(0, 256, (h, w, 3), dtype=np.uint8)
    chunks.append(policy.chunk({"agent_pos": state, "pixels": {"top": image}}))
    states.append(state); images.append(image)
np.savez(dest, state=np.array(states, np.float32), image=np.array(images), mimic_chunk=np.array(chunks))
PY
result=$("$lerobot/bin/python" scripts/check/act_processors_with_lerobot.py "$out/exported" "$out/cases.npz" 2>/dev/null | tail -n 1)
echo "$result"
python3 - "$result" <<'PY'
import json, sys
r = json.loads(sys.argv[1])
ok = r["max_abs_err_unnormalized_chunk"] <= 1e-4
print(("PASS" if ok else "FAIL") + f": LeRobot through the exported processors vs mimic's chunk, largest difference {r['max_abs_err_unnormalized_chunk']:.2e} over {r['cases']} observations (actions up to {r['action_scale']:.2f})")
sys.exit(0 if ok else 1)
PY
