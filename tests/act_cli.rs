//! End-to-end: `mimic import lerobot-act` on the LeRobot fixture, then `mimic predict` on its
//! inputs reproduces what LeRobot computed (`tests/fixtures/act/act_tiny_a`, written by
//! `tests/fixtures/tools/make_act_fixture.py`).

use std::path::PathBuf;
use std::process::{Command, Output};

use mimic_policies::weights::TensorFile;

fn mimic(args: &[&str]) -> Output {
    Command::new(env!("CARGO_BIN_EXE_mimic")).args(args).env_remove("MIMIC_LOG").output().expect("the mimic binary runs")
}

fn fixture_dir() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../../tests/fixtures/act/act_tiny_a")
}

fn max_err(a: &TensorFile, ka: &str, b: &TensorFile, kb: &str) -> f32 {
    let (x, sx) = a.get(ka).expect("tensor");
    let (y, sy) = b.get(kb).expect("tensor");
    assert_eq!(sx, sy, "{ka} vs {kb}");
    x.iter().zip(&y).map(|(p, q)| (p - q).abs()).fold(0.0, f32::max)
}

#[test]
fn import_then_predict_reproduces_lerobot() {
    let fixture = fixture_dir();
    let tmp = tempfile::tempdir().expect("temp dir");
    let ckpt = tmp.path().join("ckpt");
    let out = mimic(&["import", "lerobot-act", fixture.join("policy").to_str().expect("utf-8"), "--out", ckpt.to_str().expect("utf-8")]);
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    for f in ["model.safetensors", "act.json"] {
        assert!(ckpt.join(f).exists(), "{f}");
    }

    let pred = tmp.path().join("pred.safetensors");
    let out = mimic(&[
        "predict",
        "--checkpoint",
        ckpt.to_str().expect("utf-8"),
        "--inputs",
        fixture.join("inputs.safetensors").to_str().expect("utf-8"),
        "--out",
        pred.to_str().expect("utf-8"),
        "--train-noise",
        "latent_noise",
    ]);
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    let got = TensorFile::open(&pred).expect("predictions");
    let want = TensorFile::open(&fixture.join("outputs.safetensors")).expect("fixture outputs");
    for (ours, theirs) in [("actions", "inference_actions"), ("train_actions", "train_actions"), ("mu", "mu"), ("log_sigma_x2", "log_sigma_x2")] {
        let e = max_err(&got, ours, &want, theirs);
        assert!(e < 1e-4, "{ours}: max abs error {e}");
    }
    let report: serde_json::Value = serde_json::from_slice(&out.stdout).expect("one JSON object");
    let expected: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(fixture.join("expected.json")).expect("expected.json")).expect("JSON");
    for k in ["loss", "l1_loss", "kld_loss"] {
        let (a, b) = (report["losses"][k].as_f64().expect(k), expected[k].as_f64().expect(k));
        assert!((a - b).abs() < 1e-4, "{k}: {a} vs {b}");
    }
}

#[test]
fn import_of_a_missing_folder_is_a_clean_error() {
    let tmp = tempfile::tempdir().expect("temp dir");
    let missing = tmp.path().join("no-such-policy");
    let out = mimic(&["import", "lerobot-act", missing.to_str().expect("utf-8"), "--out", tmp.path().join("c").to_str().expect("utf-8")]);
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(!out.status.success());
    assert!(!stderr.contains("panicked"), "{stderr}");
    assert!(stderr.contains("no-such-policy/config.json"), "{stderr}");
}

#[test]
fn an_imported_act_takes_only_its_acting_settings_through_set() {
    let tmp = tempfile::tempdir().expect("temp dir");
    let ckpt = tmp.path().join("ckpt");
    let c = ckpt.to_str().expect("utf-8");
    let out = mimic(&["import", "lerobot-act", fixture_dir().join("policy").to_str().expect("utf-8"), "--out", c]);
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    // `serve` loads the policy before it reads a request: a bad setting fails at once.
    for (set, expect) in [("policy.dim_model=8", "takes only policy.n_action_steps"), ("policy.n_action_steps=0", "n_action_steps"), ("policy.temporal_ensemble_coeff=0.01", "temporal ensembling requires n_action_steps = 1")] {
        let out = mimic(&["serve", "--task", "transfer_cube", "--checkpoint", c, "--set", set]);
        let stderr = String::from_utf8_lossy(&out.stderr);
        assert!(!out.status.success() && !stderr.contains("panicked"), "{set}: {stderr}");
        assert!(stderr.contains(expect), "{set}: {stderr}");
    }
}

#[test]
fn export_writes_a_lerobot_folder_that_imports_back_to_the_same_weights() {
    let fixture = fixture_dir();
    let tmp = tempfile::tempdir().expect("temp dir");
    let s = |p: &std::path::Path| p.to_str().expect("utf-8").to_string();
    let (ckpt, exported, again) = (tmp.path().join("ckpt"), tmp.path().join("lerobot"), tmp.path().join("again"));
    assert!(mimic(&["import", "lerobot-act", &s(&fixture.join("policy")), "--out", &s(&ckpt)]).status.success());
    let out = mimic(&["export", "lerobot-act", &s(&ckpt), "--out", &s(&exported)]);
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    // LeRobot's own keys and config come out: the exported tensors equal the fixture's.
    let theirs = TensorFile::open(&fixture.join("policy/model.safetensors")).expect("fixture weights");
    let ours = TensorFile::open(&exported.join("model.safetensors")).expect("exported weights");
    let mut keys = theirs.keys();
    keys.sort();
    let mut ours_keys = ours.keys();
    ours_keys.sort();
    assert_eq!(ours_keys, keys, "the same tensor names");
    for k in &keys {
        assert_eq!(max_err(&ours, k, &theirs, k), 0.0, "{k}");
    }
    let cfg: serde_json::Value = serde_json::from_str(&std::fs::read_to_string(exported.join("config.json")).expect("config.json")).expect("JSON");
    assert_eq!(cfg["type"], "act");
    // LeRobot 0.4.4's processors: a normalizer over every feature, a resize of the camera to the
    // training size before it, an unnormalizer of the action after the model.
    let read = |name: &str| -> serde_json::Value { serde_json::from_str(&std::fs::read_to_string(exported.join(name)).expect(name)).expect("JSON") };
    let (pre, post) = (read("policy_preprocessor.json"), read("policy_postprocessor.json"));
    let names = |v: &serde_json::Value| -> Vec<String> { v["steps"].as_array().expect("steps").iter().map(|s| s["registry_name"].as_str().expect("name").to_string()).collect() };
    assert_eq!(names(&pre), ["rename_observations_processor", "to_batch_processor", "device_processor", "image_crop_resize_processor", "normalizer_processor"]);
    assert_eq!(names(&post), ["unnormalizer_processor", "device_processor"]);
    assert_eq!(pre["steps"][3]["config"]["resize_size"], serde_json::json!([48, 64]));
    let features = &pre["steps"][4]["config"]["features"];
    assert_eq!(features["observation.images.top"]["type"], "VISUAL");
    assert_eq!(features["action"]["shape"], serde_json::json!([14]));
    let stats = TensorFile::open(&exported.join(pre["steps"][4]["state_file"].as_str().expect("state file"))).expect("normalizer stats");
    let (image_mean, shape) = stats.get("observation.images.top.mean").expect("image mean");
    // The fixture carries no image statistics: mimic normalizes its camera with ImageNet's, and so must LeRobot.
    assert_eq!((shape, image_mean), (vec![3, 1, 1], vec![0.485, 0.456, 0.406]));
    assert!(stats.get("observation.state.std").is_ok() && stats.get("action.mean").is_ok());
    assert!(mimic(&["import", "lerobot-act", &s(&exported), "--out", &s(&again)]).status.success());
    // Exporting over a non-empty folder is refused.
    let out = mimic(&["export", "lerobot-act", &s(&ckpt), "--out", &s(&exported)]);
    assert!(!out.status.success() && String::from_utf8_lossy(&out.stderr).contains("not empty"));
}
