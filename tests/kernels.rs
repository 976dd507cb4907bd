//! The whole binary through burn's own ops (`MIMIC_KERNELS=burn`) against mimic's kernels on
//! flex: a BC training run (MLP with dropout, and a CNN image trunk) and a camera ACT run follow
//! the same loss curve within 1e-4; `doctor --json` reports the kernels and the devices; any
//! other value of the variable is an error naming it, and so is a device this build lacks.

use std::path::Path;
use std::process::{Command, Output};

fn mimic(kernels: Option<&str>, args: &[&str]) -> Output {
    let mut c = Command::new(env!("CARGO_BIN_EXE_mimic"));
    c.args(args).env_remove("MIMIC_THIRD_PARTY").env_remove("MIMIC_LOG").env_remove("MIMIC_KERNELS");
    if let Some(k) = kernels {
        c.env("MIMIC_KERNELS", k);
    }
    c.output().expect("the mimic binary runs")
}

fn text(bytes: &[u8]) -> String {
    String::from_utf8_lossy(bytes).into_owned()
}

fn ok(out: &Output, what: &str) {
    assert!(out.status.success(), "{what}: {}", text(&out.stderr));
}

fn losses(run: &Path) -> Vec<f64> {
    std::fs::read_to_string(run.join("metrics.jsonl"))
        .expect("metrics.jsonl")
        .lines()
        .filter_map(|l| serde_json::from_str::<serde_json::Value>(l).ok()?["loss"].as_f64())
        .collect()
}

/// Trains `config` with mimic's kernels and with burn's ops; the two loss curves.
fn both(config: &Path, runs: &Path, name: &str) -> (Vec<f64>, Vec<f64>) {
    let c = config.to_str().expect("utf-8");
    ok(&mimic(None, &["train", c, "--set", &format!("run.name={name}_fast")]), "fast kernels");
    ok(&mimic(Some("burn"), &["train", c, "--set", &format!("run.name={name}_burn")]), "burn's ops");
    (losses(&runs.join(format!("{name}_fast"))), losses(&runs.join(format!("{name}_burn"))))
}

fn assert_same_curve(a: &[f64], b: &[f64], what: &str) {
    assert_eq!(a.len(), b.len(), "{what}: the same steps");
    assert!(!a.is_empty());
    let gap = a.iter().zip(b).map(|(x, y)| (x - y).abs() / x.abs().max(1e-12)).fold(0.0, f64::max);
    assert!(gap < 1e-4, "{what}: burn's ops follow the kernels' loss curve, largest relative gap {gap:e}");
}

#[test]
fn training_through_burns_ops_follows_the_kernels_curve() {
    let tmp = tempfile::tempdir().expect("tempdir");
    let data = tmp.path().join("tc");
    let d = data.to_str().expect("utf-8");
    ok(&mimic(None, &["record", "--task", "transfer_cube", "--episodes", "2", "--width", "64", "--height", "48", "--render-quality", "fast", "--out", d]), "record");
    let runs = tmp.path().join("runs");
    let write = |name: &str, policy: &str, steps: u32| {
        let p = tmp.path().join(format!("{name}.toml"));
        let body = format!(
            "[run]\nname = \"{name}\"\noutput_dir = \"{}\"\n[dataset]\npath = \"{d}\"\nheld_out_episodes = [1]\n[policy]\n{policy}\n[train]\nsteps = {steps}\nbatch_size = 4\nlog_every = 1\ncheckpoint_every = {steps}\neval_every = {steps}\n",
            runs.display()
        );
        std::fs::write(&p, body).expect("write config");
        p
    };
    let bc = write("bc", "type = \"bc\"\nhidden = [32, 32]\ndropout = 0.1", 5);
    let (a, b) = both(&bc, &runs, "bc");
    assert_same_curve(&a, &b, "BC (MLP, dropout)");
    let cnn = write("cnn", "type = \"bc\"\nhidden = [16]\ncameras = [\"top\"]\ntrunk = \"cnn\"", 3);
    let (a, b) = both(&cnn, &runs, "cnn");
    assert_same_curve(&a, &b, "BC (CNN image trunk)");
    let act = write(
        "act",
        "type = \"act\"\nchunk_size = 8\nn_action_steps = 4\nbackbone = \"small\"\ndim_model = 32\nn_heads = 4\ndim_feedforward = 64\nn_encoder_layers = 1\nn_vae_encoder_layers = 1\nlatent_dim = 4\ndropout = 0.1",
        3,
    );
    let (a, b) = both(&act, &runs, "act");
    assert_same_curve(&a, &b, "camera ACT (ResNet trunk, transformer, CVAE, dropout)");
}

#[test]
fn doctor_reports_the_kernels_and_a_bad_value_is_an_error_naming_the_variable() {
    let out = mimic(Some("burn"), &["doctor", "--json"]);
    let report: serde_json::Value = serde_json::from_str(text(&out.stdout).trim()).expect("JSON");
    assert_eq!(report["kernels"], "burn");
    let out = mimic(Some("turbo"), &["dataset", "info", "nowhere"]);
    let stderr = text(&out.stderr);
    assert_eq!(out.status.code(), Some(2), "{stderr}");
    assert!(stderr.starts_with("error: MIMIC_KERNELS=\"turbo\": expected `fast` (the default) or `burn`"), "{stderr}");
}

#[test]
fn a_device_this_build_lacks_is_a_clear_error() {
    let out = mimic(None, &["eval", "sim", "--task", "particle", "--episodes", "1", "--policy", "scripted", "--device", "cuda:1"]);
    let stderr = text(&out.stderr);
    assert!(!out.status.success());
    assert!(stderr.contains("device `cuda:1`: this mimic was built without the `cuda` backend (rebuild with `cargo build -p mimic-cli --features cuda`)"), "{stderr}");
    let out = mimic(None, &["bench", "act", "--device", "tpu"]);
    assert!(!out.status.success());
    assert!(text(&out.stderr).contains("unknown device `tpu`, expected `cpu`, `cuda`, `cuda:N`, `wgpu` or `vulkan`"), "{}", text(&out.stderr));
    // `run.device` is checked before the dataset is opened.
    let tmp = tempfile::tempdir().expect("tempdir");
    let cfg = tmp.path().join("c.toml");
    std::fs::write(&cfg, "[run]\nname = \"x\"\ndevice = \"wgpu\"\n[dataset]\npath = \"nowhere\"\n[policy]\ntype = \"bc\"\n").expect("write");
    let out = mimic(None, &["train", cfg.to_str().expect("utf-8")]);
    let stderr = text(&out.stderr);
    assert!(!out.status.success() && stderr.contains("device `wgpu`: this mimic was built without the `wgpu` backend"), "{stderr}");
}
