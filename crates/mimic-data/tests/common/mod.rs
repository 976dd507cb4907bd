//! Shared by the integration tests: where the LeRobot fixtures are.

use std::path::PathBuf;

/// `tests/fixtures/lerobot/<name>` of the repository (see `tests/fixtures/README.md`).
pub fn fixture(name: &str) -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../../tests/fixtures/lerobot").join(name)
}
