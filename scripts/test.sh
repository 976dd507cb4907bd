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
