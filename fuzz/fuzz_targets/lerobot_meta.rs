//! LeRobot metadata: `meta/info.json`, then (after a NUL byte) v2.x `meta/episodes.jsonl`, in a
//! folder that holds both fixtures' other files (v2.1 and v3.0 paths do not collide). Opening,
//! verifying (without videos: their absence is a reported problem) and sampling must fail
//! cleanly, never panic.
#![no_main]

use std::path::PathBuf;
use std::sync::OnceLock;

use libfuzzer_sys::fuzz_target;

#[path = "common.rs"]
mod common;

fn template() -> &'static (PathBuf, Vec<u8>) {
    static T: OnceLock<(PathBuf, Vec<u8>)> = OnceLock::new();
    T.get_or_init(|| {
        let root = common::scratch("meta").join("ds");
        let f = common::fixtures().join("lerobot");
        common::copy_dir(&f.join("tiny_v30_a"), &root, &["videos"]);
        common::copy_dir(&f.join("tiny_v21_a"), &root, &["videos"]);
        let episodes = std::fs::read(root.join("meta/episodes.jsonl")).expect("episodes.jsonl");
        (root, episodes)
    })
}

fuzz_target!(|data: &[u8]| {
    let (root, episodes) = template();
    let (info, eps) = match data.iter().position(|&b| b == 0) {
        Some(i) => (&data[..i], &data[i + 1..]),
        None => (data, episodes.as_slice()),
    };
    std::fs::write(root.join("meta/info.json"), info).expect("write");
    std::fs::write(root.join("meta/episodes.jsonl"), eps).expect("write");
    if let Ok(ds) = mimic_data::LeRobotDataset::open(root) {
        let _ = mimic_data::verify::verify(root, false);
        for i in [0, ds.len() / 2, ds.len().saturating_sub(1)] {
            let _ = ds.sample(i, 5, false);
        }
    }
});
