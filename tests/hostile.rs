//! Hostile inputs end to end through the `mimic` binary, of the kind a dataset or checkpoint
//! downloaded from a hub can carry: sizes that would size a buffer of gigabytes or terabytes,
//! and paths that lead out of the dataset folder. Each must end in a one-line `error:` naming
//! the file and the key, exit 1 or 2, no panic, no abort, and nothing written.

use std::path::{Path, PathBuf};
use std::process::{Command, Output};

#[path = "../crates/mimic-data/tests/common/mod.rs"]
mod common;
use common::{copy_dir, fixture};

fn mimic(args: &[&str]) -> Output {
    Command::new(env!("CARGO_BIN_EXE_mimic"))
        .args(args)
        .env_remove("MIMIC_THIRD_PARTY")
        .env_remove("MIMIC_LOG")
        .env_remove("MIMIC_FAULT")
        .output()
        .expect("the mimic binary runs")
}

fn s(p: &Path) -> &str {
    p.to_str().expect("utf-8 path")
}

/// A refusal: exit 1 or 2 (not a signal, not 134), one `error:` line naming `file` and `key`,
/// no panic or allocation failure text; returns the error line.
fn refused(out: &Output, file: &str, key: &str) -> String {
    let stderr = String::from_utf8_lossy(&out.stderr).into_owned();
    assert!(matches!(out.status.code(), Some(1 | 2)), "exit 1 or 2, got {:?}: {stderr}", out.status);
    for bad in ["panicked", "memory allocation", "backtrace", "RUST_BACKTRACE"] {
        assert!(!stderr.contains(bad), "`{bad}` in: {stderr}");
    }
    let errors: Vec<&str> = stderr.lines().filter(|l| l.starts_with("error: ")).collect();
    assert_eq!(errors.len(), 1, "one error line: {stderr}");
    let line = errors[0].to_string();
    assert!(line.contains(file), "the error names {file}: {line}");
    assert!(line.contains(key), "the error names {key}: {line}");
    line
}

fn edit_json(path: &Path, f: impl FnOnce(&mut serde_json::Value)) {
    let mut v: serde_json::Value = serde_json::from_str(&std::fs::read_to_string(path).expect("read")).expect("json");
    f(&mut v);
    std::fs::write(path, serde_json::to_string_pretty(&v).expect("ser")).expect("write");
}

/// Every file under `dir`, relative, sorted.
fn tree(dir: &Path) -> Vec<PathBuf> {
    fn walk(root: &Path, dir: &Path, out: &mut Vec<PathBuf>) {
        for e in std::fs::read_dir(dir).into_iter().flatten().flatten() {
            let p = e.path();
            if p.is_dir() {
                walk(root, &p, out);
            } else {
                out.push(p.strip_prefix(root).expect("under root").to_path_buf());
            }
        }
    }
    let mut v = Vec::new();
    walk(dir, dir, &mut v);
    v.sort();
    v
}

#[test]
fn a_billion_wide_feature_is_an_error_not_an_abort() {
    let tmp = tempfile::tempdir().expect("tempdir");
    for name in ["tiny_v30_a", "tiny_v21_a"] {
        let root = tmp.path().join(name);
        copy_dir(&fixture(name), &root);
        edit_json(&root.join("meta/info.json"), |v| v["features"]["observation.state"]["shape"] = serde_json::json!([1_000_000_000]));
        for args in [vec!["dataset", "info", s(&root)], vec!["dataset", "sample", s(&root), "--index", "3", "--json"]] {
            let line = refused(&mimic(&args), "meta/info.json", "features.observation.state.shape");
            assert!(line.contains("1000000000"), "the value: {line}");
        }
        // verify reports problems as its output, one per line, and exits 1.
        let out = mimic(&["dataset", "verify", s(&root)]);
        let stdout = String::from_utf8_lossy(&out.stdout);
        assert_eq!(out.status.code(), Some(1), "{stdout}");
        assert!(stdout.lines().any(|l| l.starts_with("problem: ") && l.contains("meta/info.json") && l.contains("features.observation.state.shape")), "{stdout}");
        assert!(stdout.contains("1 problem\n"), "singular: {stdout}");
    }
}

#[test]
fn a_lerobot_config_with_terabyte_layers_is_an_error_not_an_abort() {
    let tmp = tempfile::tempdir().expect("tempdir");
    let policy = tmp.path().join("policy");
    copy_dir(&Path::new(env!("CARGO_MANIFEST_DIR")).join("../../tests/fixtures/act/act_tiny_a/policy"), &policy);
    edit_json(&policy.join("config.json"), |v| {
        v["dim_model"] = 1_048_576.into();
        v["dim_feedforward"] = 4_194_304.into();
    });
    let out_dir = tmp.path().join("imported");
    refused(&mimic(&["import", "lerobot-act", s(&policy), "--out", s(&out_dir)]), "config.json", "dim_model");
    assert!(!out_dir.exists(), "nothing written");
    // Within the bounds but not the checkpoint's size: the weights' header says so.
    edit_json(&policy.join("config.json"), |v| {
        v["dim_model"] = 128.into();
        v["dim_feedforward"] = 3200.into();
    });
    refused(&mimic(&["import", "lerobot-act", s(&policy), "--out", s(&out_dir)]), "config.json", "dim_model");
    assert!(!out_dir.exists(), "nothing written");
    let names: Vec<String> = std::fs::read_dir(tmp.path()).expect("ls").flatten().map(|e| e.file_name().to_string_lossy().into_owned()).collect();
    assert_eq!(names, ["policy"], "nothing beside the input either");
}

#[test]
fn a_dataset_cannot_read_outside_its_folder() {
    let tmp = tempfile::tempdir().expect("tempdir");
    let outside = tmp.path().join("outside/x");
    copy_dir(&fixture("tiny_v30_a"), &outside);
    std::fs::copy(outside.join("data/chunk-000/file-000.parquet"), outside.join("stolen.parquet")).expect("copy");
    let root = tmp.path().join("ds");
    copy_dir(&fixture("tiny_v30_a"), &root);
    std::fs::remove_dir_all(root.join("data")).expect("rm data");
    edit_json(&root.join("meta/info.json"), |v| v["data_path"] = "../outside/x/stolen.parquet".into());
    for args in [vec!["dataset", "info", s(&root)], vec!["dataset", "sample", s(&root), "--index", "0", "--json"]] {
        refused(&mimic(&args), "meta/info.json", "`data_path`");
    }
    // The same through a symbolic link in place of the data folder.
    edit_json(&root.join("meta/info.json"), |v| v["data_path"] = "data/chunk-{chunk_index:03d}/file-{file_index:03d}.parquet".into());
    std::os::unix::fs::symlink(outside.join("data"), root.join("data")).expect("symlink");
    refused(&mimic(&["dataset", "info", s(&root)]), "file-000.parquet", "symbolic link");
    std::fs::remove_file(root.join("data")).expect("rm link");
    copy_dir(&fixture("tiny_v30_a").join("data"), &root.join("data"));
    // video_path is the same kind of template.
    edit_json(&root.join("meta/info.json"), |v| v["video_path"] = "/tmp/{video_key}/chunk-{chunk_index:03d}/file-{file_index:03d}.mp4".into());
    refused(&mimic(&["dataset", "sample", s(&root), "--index", "0", "--json"]), "meta/info.json", "`video_path`");
}

#[test]
fn convert_writes_nothing_outside_its_destination() {
    let tmp = tempfile::tempdir().expect("tempdir");
    let src = tmp.path().join("src");
    copy_dir(&fixture("tiny_v21_a"), &src);
    // A camera key is a folder name of the written video paths: `../../escape` would climb out.
    edit_json(&src.join("meta/info.json"), |v| {
        let f = v["features"].as_object_mut().expect("features");
        let cam = f.remove("observation.images.top").expect("camera");
        f.insert("../../escape".into(), cam);
    });
    let dst = tmp.path().join("work/dst");
    refused(&mimic(&["dataset", "convert", s(&src), s(&dst)]), "meta/info.json", "path separator");
    assert!(!dst.exists(), "no destination");
    let before = tree(&fixture("tiny_v21_a"));
    assert_eq!(tree(&src), before, "the source untouched");
    let names: Vec<String> = std::fs::read_dir(tmp.path()).expect("ls").flatten().map(|e| e.file_name().to_string_lossy().into_owned()).collect();
    assert!(names.iter().all(|n| n == "src" || n == "work"), "nothing beside: {names:?}");
    assert!(tree(&tmp.path().join("work")).is_empty(), "nothing under the destination's parent");
}

#[test]
fn counts_in_messages_are_singular_for_one() {
    let tmp = tempfile::tempdir().expect("tempdir");
    let data = tmp.path().join("particle");
    let rec = mimic(&["record", "--task", "particle", "--dims", "2", "--episodes", "2", "--out", s(&data)]);
    assert!(rec.status.success(), "{}", String::from_utf8_lossy(&rec.stderr));
    let cfg = tmp.path().join("one.toml");
    std::fs::write(
        &cfg,
        format!(
            "[run]\nname = \"one\"\noutput_dir = \"{}\"\n[dataset]\npath = \"{}\"\nheld_out_episodes = [1]\n[policy]\ntype = \"bc\"\nhidden = [8]\n[train]\nsteps = 1\nbatch_size = 4\n",
            tmp.path().join("runs").display(),
            data.display()
        ),
    )
    .expect("config");
    let out = mimic(&["train", s(&cfg)]);
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(out.status.success(), "{stderr}");
    assert!(stderr.contains(" of 1 episode (1 held out), 1 step of 4"), "singular counts: {stderr}");
    // Word by word, so that a rate such as "149.1 steps/s" is not read as "1 steps".
    let words: Vec<&str> = stderr.split(|c: char| c.is_whitespace() || c == '(' || c == ',').filter(|w| !w.is_empty()).collect();
    let plural_after_one = words.windows(2).any(|w| w[0] == "1" && (w[1].starts_with("episodes") || w[1].starts_with("steps") || w[1].starts_with("rows")));
    assert!(!plural_after_one, "a plural after 1: {stderr}");
}
