//! Parquet files as the dataset reader opens them. The first byte picks the file the rest
//! replaces: the v3.0 fixture's data file, its episodes table, its tasks table, or a v2.1 episode
//! file. Opening and sampling every row must fail cleanly, never panic.
#![no_main]

use std::path::PathBuf;
use std::sync::OnceLock;

use libfuzzer_sys::fuzz_target;

#[path = "common.rs"]
mod common;

const TARGETS: [(&str, &str); 4] = [
    ("v30", "data/chunk-000/file-000.parquet"),
    ("v30", "meta/episodes/chunk-000/file-000.parquet"),
    ("v30", "meta/tasks.parquet"),
    ("v21", "data/chunk-000/episode_000000.parquet"),
];

fn roots() -> &'static (PathBuf, PathBuf) {
    static R: OnceLock<(PathBuf, PathBuf)> = OnceLock::new();
    R.get_or_init(|| {
        let dir = common::scratch("parquet");
        let f = common::fixtures().join("lerobot");
        common::copy_dir(&f.join("tiny_v30_a"), &dir.join("v30"), &["videos"]);
        common::copy_dir(&f.join("tiny_v21_a"), &dir.join("v21"), &["videos"]);
        (dir.join("v30"), dir.join("v21"))
    })
}

fuzz_target!(|data: &[u8]| {
    let Some((&pick, bytes)) = data.split_first() else { return };
    let (which, file) = TARGETS[pick as usize % TARGETS.len()];
    let (v30, v21) = roots();
    let root = if which == "v30" { v30 } else { v21 };
    let path = root.join(file);
    let original = std::fs::read(&path).expect("read");
    std::fs::write(&path, bytes).expect("write");
    if let Ok(ds) = mimic_data::LeRobotDataset::open(root) {
        for i in 0..ds.len() {
            let _ = ds.sample(i, 5, false);
        }
    }
    std::fs::write(&path, original).expect("restore");
});
