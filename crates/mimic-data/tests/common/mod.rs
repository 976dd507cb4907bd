//! Shared by the integration tests: where the LeRobot fixtures are.

use std::path::PathBuf;

/// `shared/fixtures/lerobot/<name>` beside the checkout, or under `MIMIC_SHARED_DIR`.
pub fn fixture(name: &str) -> PathBuf {
    match std::env::var_os("MIMIC_SHARED_DIR") {
        Some(d) => PathBuf::from(d).join("fixtures/lerobot").join(name),
        None => PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../../../shared/fixtures/lerobot").join(name),
    }
}
