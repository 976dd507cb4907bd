//! Shared by the fuzz targets: a scratch folder of this process and the repository's fixtures.

#![allow(dead_code)]

use std::path::{Path, PathBuf};

/// The repository's test fixtures.
pub fn fixtures() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("../tests/fixtures")
}

/// A scratch folder of this process (in memory where /dev/shm exists), created once.
pub fn scratch(name: &str) -> PathBuf {
    let base = if Path::new("/dev/shm").is_dir() { PathBuf::from("/dev/shm") } else { std::env::temp_dir() };
    let dir = base.join(format!("mimic-fuzz-{}-{name}", std::process::id()));
    std::fs::create_dir_all(&dir).expect("scratch folder");
    dir
}

/// The one file of this process the target writes its input into (named `name`, in a scratch
/// folder made on first use), for readers that take a path.
pub fn input_file(name: &str) -> &'static Path {
    static P: std::sync::OnceLock<PathBuf> = std::sync::OnceLock::new();
    P.get_or_init(|| scratch("input").join(name))
}

/// Copies `src` into `dst` recursively, leaving out folders named in `skip`.
pub fn copy_dir(src: &Path, dst: &Path, skip: &[&str]) {
    std::fs::create_dir_all(dst).expect("mkdir");
    for e in std::fs::read_dir(src).expect("read_dir") {
        let e = e.expect("entry");
        let name = e.file_name();
        if skip.iter().any(|s| name == *s) {
            continue;
        }
        let to = dst.join(&name);
        if e.file_type().expect("type").is_dir() {
            copy_dir(&e.path(), &to, skip);
        } else {
            std::fs::write(&to, std::fs::read(e.path()).expect("read")).expect("write");
        }
    }
}
