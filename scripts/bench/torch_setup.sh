# Sourced by the benchmarks beside PyTorch (bench/bc.sh, bench/ibc.sh): sets `bin`, the `mimic`
# to run (MIMIC_BIN, else the build scripts/test.sh makes, with its one feature set so burn
# compiles once for both), and `venv`, PyTorch's venv (TORCH_VENV, default
# third_party/venv-torch, created with `pip install torch` from the CPU index when missing).
if [ -z "${MIMIC_BIN:-}" ]; then
  cargo build --locked -q --workspace --all-targets
fi
bin="${MIMIC_BIN:-${CARGO_TARGET_DIR:-target}/debug/mimic}"
venv="${TORCH_VENV:-third_party/venv-torch}"
if [ ! -x "$venv/bin/python" ]; then
  python3 -m venv "$venv"
  "$venv/bin/pip" install -q torch --index-url https://download.pytorch.org/whl/cpu || "$venv/bin/pip" install -q torch
fi
