//! Shared by the integration tests (the data crate's, and the binary's `tests/faults.rs`): where
//! the LeRobot fixtures are, and writable copies of them.

#![allow(dead_code)]

use std::path::{Path, PathBuf};

/// `tests/fixtures/lerobot/<name>` of the repository (see `tests/fixtures/README.md`); the same
/// path from every crate's folder.
pub fn fixture(name: &str) -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../../tests/fixtures/lerobot").join(name)
}

/// Copies `src` into `dst` recursively, the copies writable (fixtures may be read-only in a
/// read-only checkout).
pub fn copy_dir(src: &Path, dst: &Path) {
    std::fs::create_dir_all(dst).expect("mkdir");
    for e in std::fs::read_dir(src).expect("read_dir") {
        let e = e.expect("entry");
        let to = dst.join(e.file_name());
        if e.file_type().expect("type").is_dir() {
            copy_dir(&e.path(), &to);
        } else {
            std::fs::copy(e.path(), &to).expect("copy");
            let mut p = std::fs::metadata(&to).expect("meta").permissions();
            #[allow(clippy::permissions_set_readonly_false)]
            p.set_readonly(false);
            std::fs::set_permissions(&to, p).expect("chmod");
        }
    }
}
