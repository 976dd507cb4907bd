//! The CLI's build script: the MuJoCo rpath every binary that loads libmujoco records
//! (`../mujoco_rpath.rs`), and the commit the binary is built from, for `mimic --version` (so a
//! result can name the build that produced it, not only the checkout beside it).

#[path = "../mujoco_rpath.rs"]
mod mujoco_rpath;

use std::path::Path;
use std::process::Command;

fn git(root: &Path, args: &[&str]) -> Option<String> {
    let out = Command::new("git").arg("-C").arg(root).args(args).output().ok()?;
    out.status.success().then(|| String::from_utf8_lossy(&out.stdout).trim().to_string())
}

fn main() {
    mujoco_rpath::main();
    let root = Path::new(env!("CARGO_MANIFEST_DIR")).join("../..");
    // A commit moves HEAD's reflog; a change to the sources can make the tree dirty. The paths
    // are relative to this crate, so that a second checkout sharing the target folder (a CI
    // clone) is watched in its own tree, not in the one that built first.
    for watched in [".git/HEAD", ".git/logs/HEAD", "crates", "Cargo.lock"] {
        println!("cargo::rerun-if-changed=../../{watched}");
    }
    // Outside a git checkout (an unpacked archive) the version names no commit.
    let commit = match git(&root, &["rev-parse", "--short", "HEAD"]) {
        Some(c) if !c.is_empty() => {
            let dirty = git(&root, &["status", "--porcelain", "--untracked-files=no"]).is_some_and(|s| !s.is_empty());
            format!(" (commit {c}{})", if dirty { "+changes" } else { "" })
        }
        _ => String::new(),
    };
    println!("cargo::rustc-env=MIMIC_VERSION={}{commit}", env!("CARGO_PKG_VERSION"));
}
