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
# One MPI job across two network namespaces (TCP between them) against one process: needs root
# to make the namespaces.
if [ "$(id -u)" = 0 ]; then
  MIMIC_BIN="${CARGO_TARGET_DIR:-target}/debug/mimic" bash scripts/two_hosts.sh
else
  echo "test.sh: scripts/two_hosts.sh not run (it needs root for its network namespaces)" >&2
fi
