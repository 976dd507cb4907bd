#!/usr/bin/env bash
# The test command: fetches the native dependencies (idempotent), then builds and runs every test
# of the workspace. Set CARGO_TARGET_DIR to share a build folder between checkouts.
set -euo pipefail
cd "$(dirname "${BASH_SOURCE[0]}")/.."

bash scripts/bootstrap.sh
# Tests run in parallel processes; keep each one's burn thread pool to the machine's cores.
export RAYON_NUM_THREADS="${RAYON_NUM_THREADS:-$(nproc)}"
start=$(date +%s)
cargo build --workspace --all-targets --locked
echo "test.sh: build took $(( $(date +%s) - start )) s" >&2
start=$(date +%s)
cargo test --workspace --locked
echo "test.sh: tests took $(( $(date +%s) - start )) s" >&2
# The Python package: maturin builds the wheel with the same profile and target folder (burn is
# not compiled again), pip installs it into the test venv that bootstrap.sh made, pytest runs
# python/tests.
venv="$PWD/third_party/venv"
start=$(date +%s)
PATH="$venv/bin:$PATH" "$venv/bin/pip" install --quiet --disable-pip-version-check --no-build-isolation --no-deps .
echo "test.sh: the Python package built and installed in $(( $(date +%s) - start )) s" >&2
start=$(date +%s)
"$venv/bin/python" -m pytest -q -p no:cacheprovider python/tests
echo "test.sh: Python tests took $(( $(date +%s) - start )) s" >&2
# One MPI job across two network namespaces (TCP between them) against one process: needs root
# to make the namespaces.
if [ "$(id -u)" = 0 ]; then
  MIMIC_BIN="${CARGO_TARGET_DIR:-target}/debug/mimic" bash scripts/check/two_hosts.sh
else
  echo "test.sh: scripts/check/two_hosts.sh not run (it needs root for its network namespaces)" >&2
fi
