//! Inputs that crashed the `lerobot_meta` and `parquet_data` fuzz targets (`scripts/check/fuzz.sh`),
//! kept in `tests/fixtures/fuzz/`, replayed as the targets run them: opening the dataset (and
//! sampling it) must be a result, never a panic, and an error names its file.

use std::path::{Path, PathBuf};

use mimic_data::LeRobotDataset;

mod common;
use common::{copy_dir, fixture};

fn inputs(target: &str) -> Vec<PathBuf> {
    let dir = Path::new(env!("CARGO_MANIFEST_DIR")).join("../../tests/fixtures/fuzz").join(target);
    let v: Vec<PathBuf> = std::fs::read_dir(&dir).expect("the regression folder").map(|e| e.expect("entry").path()).collect();
    assert!(!v.is_empty(), "no inputs in {}", dir.display());
    v
}

/// Opens `root` and samples a few rows, as the targets do; panics are failures.
fn open_and_sample(root: &Path, input: &Path) {
    let outcome = std::panic::catch_unwind(|| match LeRobotDataset::open(root) {
        Ok(ds) => {
            for i in [0, ds.len() / 2, ds.len().saturating_sub(1)] {
                let _ = ds.sample(i, 5, false);
            }
            let _ = mimic_data::verify::verify(root, false);
            None
        }
        Err(e) => Some(e.to_string()),
    });
    match outcome {
        Err(_) => panic!("{}: opening the dataset panicked", input.display()),
        Ok(Some(message)) => assert!(message.contains(&*root.to_string_lossy()), "{}: the error names a file of the dataset: {message}", input.display()),
        Ok(None) => {}
    }
}

#[test]
fn metadata_that_crashed_the_fuzzer() {
    let tmp = tempfile::tempdir().expect("tempdir");
    let root = tmp.path().join("ds");
    copy_dir(&fixture("tiny_v30_a"), &root);
    copy_dir(&fixture("tiny_v21_a"), &root);
    std::fs::remove_dir_all(root.join("videos")).expect("no videos, as in the target");
    let episodes = std::fs::read(root.join("meta/episodes.jsonl")).expect("episodes.jsonl");
    for input in inputs("lerobot_meta") {
        let data = std::fs::read(&input).expect("read");
        let (info, eps) = match data.iter().position(|&b| b == 0) {
            Some(i) => (&data[..i], &data[i + 1..]),
            None => (data.as_slice(), episodes.as_slice()),
        };
        std::fs::write(root.join("meta/info.json"), info).expect("write");
        std::fs::write(root.join("meta/episodes.jsonl"), eps).expect("write");
        open_and_sample(&root, &input);
    }
}

#[test]
fn parquet_files_that_crashed_the_fuzzer() {
    const TARGETS: [(&str, &str); 4] = [
        ("tiny_v30_a", "data/chunk-000/file-000.parquet"),
        ("tiny_v30_a", "meta/episodes/chunk-000/file-000.parquet"),
        ("tiny_v30_a", "meta/tasks.parquet"),
        ("tiny_v21_a", "data/chunk-000/episode_000000.parquet"),
    ];
    for input in inputs("parquet_data") {
        let data = std::fs::read(&input).expect("read");
        let (pick, bytes) = data.split_first().expect("a selector byte");
        let (name, file) = TARGETS[*pick as usize % TARGETS.len()];
        let tmp = tempfile::tempdir().expect("tempdir");
        let root = tmp.path().join(name);
        copy_dir(&fixture(name), &root);
        std::fs::remove_dir_all(root.join("videos")).expect("no videos, as in the target");
        std::fs::write(root.join(file), bytes).expect("write");
        open_and_sample(&root, &input);
    }
}
