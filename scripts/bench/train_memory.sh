#!/usr/bin/env bash
# Peak memory of a real training run (`mimic train`: loader threads, checkpoints and all), not of
# the synthetic step `mimic bench act` times: records EPISODES scripted transfer-cube demos at
# HxW (PNG frames, so no FFmpeg is needed), writes a config for the ACT of scripts/bench/act.sh
# (ResNet18 with frozen batch norm, width DIM, feed-forward FF, chunk 100, 4 encoder layers, 1
# decoder layer, 4 VAE layers, batch 8) and trains it for STEPS steps, ROUNDS times (default 3),
# each under scripts/bench/peak_mem.py. Prints each run's peak PSS and its speed. With
# MIMIC_BIN_BEFORE set, that build's runs alternate with MIMIC_BIN's (an A/B of two builds).
#   scripts/bench/train_memory.sh [H W DIM FF STEPS EPISODES]   (default 120 160 256 1024 30 3)
set -euo pipefail
cd "$(dirname "${BASH_SOURCE[0]}")/../.."
h="${1:-120}" w="${2:-160}" dim="${3:-256}" ff="${4:-1024}" steps="${5:-30}" episodes="${6:-3}" rounds="${ROUNDS:-3}"
if [ -z "${MIMIC_BIN:-}" ]; then
  cargo build --locked -q --workspace --all-targets
fi
# Absolute paths: the runs go in a scratch folder.
bin=$(realpath "${MIMIC_BIN:-${CARGO_TARGET_DIR:-target}/debug/mimic}")
scripts=$PWD/scripts/bench
tmp=$(mktemp -d)
trap 'rm -rf "$tmp"' EXIT
if ! "$bin" record --task transfer_cube --episodes "$episodes" --width "$w" --height "$h" --render-quality draft --workers 2 --frames png --out "$tmp/demos" > "$tmp/record.log" 2>&1; then
  cat "$tmp/record.log" >&2
  exit 1
fi
cat > "$tmp/train.toml" <<EOF
[run]
name = "train_memory"
seed = 0

[dataset]
path = "$tmp/demos"
held_out_fraction = 0.0
image_size = [$h, $w]

[policy]
type = "act"
cameras = ["top"]
chunk_size = 100
backbone = "resnet18"
dim_model = $dim
n_heads = 8
dim_feedforward = $ff
n_encoder_layers = 4
n_decoder_layers = 1
n_vae_encoder_layers = 4

[train]
steps = $steps
batch_size = 8
grad_clip_norm = 10.0
log_every = 10
checkpoint_every = 10
eval_every = 0

[train.optimizer]
type = "adamw"
lr = 1e-5
weight_decay = 1e-4
EOF
builds=("$bin")
[ -n "${MIMIC_BIN_BEFORE:-}" ] && builds=("$(realpath "$MIMIC_BIN_BEFORE")" "$bin")
cd "$tmp"
for r in $(seq "$rounds"); do
  for b in "${builds[@]}"; do
    rm -rf checkpoints
    done_line=$(python3 "$scripts/peak_mem.py" mem.json -- "$b" train train.toml 2>&1 >/dev/null | grep "^done at" || true)
    echo "round $r, $b: $(cat mem.json); ${done_line:-the run did not finish}"
  done
done
