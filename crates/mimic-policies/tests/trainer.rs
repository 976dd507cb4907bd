//! The training loop on a tiny synthetic dataset: determinism, resume after an interruption,
//! the NaN guard, and that BC and IBC learn something and act.

use std::collections::BTreeMap;
use std::path::Path;
use std::sync::Arc;
use std::sync::atomic::AtomicBool;

use burn::module::{Module, Param};
use burn::tensor::{Tensor, TensorData};
use mimic_core::config::{Experiment, PolicyConfig};
use mimic_core::policy::{Observation, Policy};
use mimic_core::rng::SplitMix64;
use mimic_data::meta::Feature;
use mimic_data::{DatasetWriter, Dtype, FrameData, LeRobotDataset, Split};
use mimic_policies::PoliciesError;
use mimic_policies::data::{TensorBatch, features, fit_normalizer};
use mimic_policies::trainer::{LossTerms, TrainOptions, TrainableModel, fit, resolve_checkpoint, start_run_dir};

/// burn's device seed is process-wide and parameter initialization draws from it: tests that
/// build models in parallel threads would interleave their draws and change each other's
/// initial weights, so every test here holds this lock.
static DEVICE_RNG: std::sync::Mutex<()> = std::sync::Mutex::new(());

fn device_rng() -> std::sync::MutexGuard<'static, ()> {
    DEVICE_RNG.lock().unwrap_or_else(std::sync::PoisonError::into_inner)
}

/// 12 episodes of 20 frames: the action is a fixed linear map of state and environment state.
fn tiny_dataset(root: &Path) {
    let f = |key: &str, dim: usize| Feature { key: key.into(), dtype: Dtype::Float32, shape: vec![dim], names: serde_json::Value::Null, info: None };
    let features = vec![f("observation.state", 2), f("observation.environment_state", 2), f("action", 2)];
    let mut w = DatasetWriter::create(root, 10, Some("test"), features).expect("create");
    let mut rng = SplitMix64::new(7);
    for _ in 0..12 {
        let goal = [rng.next_f64() as f32, rng.next_f64() as f32];
        let mut x = [rng.next_f64() as f32, rng.next_f64() as f32];
        for _ in 0..20 {
            let a = [0.5 * (x[0] + goal[0]), 0.5 * (x[1] + goal[1])];
            let mut vectors = BTreeMap::new();
            vectors.insert("observation.state".to_string(), x.to_vec());
            vectors.insert("observation.environment_state".to_string(), goal.to_vec());
            vectors.insert("action".to_string(), a.to_vec());
            w.add_frame(FrameData { vectors, images: BTreeMap::new(), task: "reach".into() }).expect("frame");
            x = a;
        }
        w.save_episode().expect("episode");
    }
    w.finish().expect("finish");
}

fn experiment(data: &Path, out: &Path, policy: &str, steps: u64, extra: &str) -> Experiment {
    let text = format!(
        r#"
[run]
name = "t"
seed = 3
output_dir = "{out}"
[dataset]
path = "{data}"
held_out_episodes = [10, 11]
[policy]
{policy}
[train]
steps = {steps}
batch_size = 32
log_every = 1
checkpoint_every = 4
eval_every = 5
keep_last = 2
grad_clip_norm = 1.0
{extra}
[train.optimizer]
type = "adamw"
lr = 3e-3
[train.schedule]
type = "warmup_cosine"
warmup_steps = 3
min_lr = 1e-4
"#,
        out = out.display(),
        data = data.display()
    );
    mimic_core::config::parse(&text, "test.toml", &[]).expect("config")
}

fn options(run_dir: &Path, resume: Option<&Path>, stop_after: Option<u64>) -> TrainOptions {
    TrainOptions { run_dir: run_dir.to_path_buf(), resume: resume.map(Path::to_path_buf), interrupt: Arc::new(AtomicBool::new(false)), progress: false, workers: 1, stop_after, resume_changes: None }
}

struct Setup {
    ds: Arc<LeRobotDataset>,
    train: Vec<usize>,
    held: Vec<usize>,
}

fn setup(exp: &Experiment) -> Setup {
    let ds = Arc::new(LeRobotDataset::open(&exp.dataset.path).expect("open"));
    let split = Split::new(&ds, &exp.dataset.split).expect("split");
    Setup { train: Split::rows(&ds, &split.train), held: Split::rows(&ds, &split.held_out), ds }
}

/// Trains BC for `exp` from scratch (or resumed) and returns the logged training losses.
fn train_bc(exp: &Experiment, opts: &TrainOptions, fresh: bool) -> Result<Vec<(u64, f64)>, PoliciesError> {
    let s = setup(exp);
    let PolicyConfig::Bc(c) = &exp.policy else { panic!("bc") };
    let norm = fit_normalizer(&s.ds, &s.train, true)?;
    let f = features(&norm, true, c.chunk_size)?;
    if fresh {
        start_run_dir(&opts.run_dir, exp, &norm, &serde_json::json!({"features": f, "held_out_episodes": [10, 11]}))?;
    }
    let device = mimic_policies::training_device();
    device.seed(exp.run.seed);
    let model = mimic_policies::bc::BcModel::new(c, &f, &device);
    fit(exp, s.ds, &s.train, &s.held, &norm, &f, model, opts)?;
    Ok(losses(&opts.run_dir))
}

fn losses(run_dir: &Path) -> Vec<(u64, f64)> {
    metric(run_dir, "loss")
}

/// Every `metrics.jsonl` row's `(step, key)` that has the key.
fn metric(run_dir: &Path, key: &str) -> Vec<(u64, f64)> {
    let text = std::fs::read_to_string(run_dir.join("metrics.jsonl")).expect("metrics");
    text.lines()
        .filter_map(|l| serde_json::from_str::<serde_json::Value>(l).ok())
        .filter_map(|v| Some((v["step"].as_u64()?, v[key].as_f64()?)))
        .collect()
}

#[test]
fn same_seed_same_curve_and_resume_continues_it() {
    let _rng = device_rng();
    let tmp = tempfile::tempdir().expect("tmp");
    let data = tmp.path().join("data");
    tiny_dataset(&data);
    // With dropout: its masks are drawn from the device generator the trainer seeds per step.
    let bc = "type = \"bc\"\nhidden = [32, 32]\ndropout = 0.2";
    let exp_a = experiment(&data, &tmp.path().join("a"), bc, 12, "");
    let exp_b = experiment(&data, &tmp.path().join("b"), bc, 12, "");
    let a = train_bc(&exp_a, &options(&exp_a.run_dir(), None, None), true).expect("train a");
    let b = train_bc(&exp_b, &options(&exp_b.run_dir(), None, None), true).expect("train b");
    assert_eq!(a.len(), 12);
    assert_eq!(a, b, "the same config and seed give the same loss curve");
    assert!(a[11].1 < a[0].1, "the loss falls: {a:?}");

    // Interrupted after step 6 (the checkpoint written then), resumed to the end.
    let exp_c = experiment(&data, &tmp.path().join("c"), bc, 12, "");
    let run_c = exp_c.run_dir();
    let first = train_bc(&exp_c, &options(&run_c, None, Some(6)), true).expect("first half");
    assert_eq!(first.len(), 6);
    let ckpt = resolve_checkpoint(&run_c, false).expect("a checkpoint");
    assert!(ckpt.ends_with("step_00000006"), "{}", ckpt.display());
    let resumed = train_bc(&exp_c, &options(&run_c, Some(&run_c), None), false).expect("resume");
    assert_eq!(resumed, a, "resuming continues the very same curve");
    // keep_last = 2: only the two newest step checkpoints remain, plus best/.
    let kept: Vec<_> = std::fs::read_dir(run_c.join("checkpoints")).expect("dir").filter_map(|e| e.ok()).collect();
    assert_eq!(kept.len(), 2);
    assert!(run_c.join("best/model.safetensors").is_file() && run_c.join("loss.svg").is_file());
}

fn held_out_losses(run_dir: &Path) -> Vec<(u64, f64)> {
    metric(run_dir, "held_out_loss")
}

/// A safetensors file's tensors: their header entries (names, shapes, offsets) and their bytes,
/// without the free-form metadata (whose key order may vary).
fn tensors(path: &Path) -> (serde_json::Value, Vec<u8>) {
    let bytes = std::fs::read(path).unwrap_or_else(|e| panic!("{}: {e}", path.display()));
    let n = u64::from_le_bytes(bytes[..8].try_into().expect("8 bytes")) as usize;
    let mut header: serde_json::Value = serde_json::from_slice(&bytes[8..8 + n]).expect("header");
    header.as_object_mut().expect("object").remove("__metadata__");
    (header, bytes[8 + n..].to_vec())
}

/// `train.ema_decay`: the average leaves the training itself alone (the same losses and trained
/// weights as without it), is what the checkpoints hold as the policy and what the held-out loss
/// scores, and a run interrupted and resumed ends with the same average and weights.
#[test]
fn weight_average_is_the_policy_and_resume_continues_it() {
    let _rng = device_rng();
    let tmp = tempfile::tempdir().expect("tmp");
    let data = tmp.path().join("data");
    tiny_dataset(&data);
    let bc = "type = \"bc\"\nhidden = [32, 32]\ndropout = 0.2";
    let plain = experiment(&data, &tmp.path().join("plain"), bc, 12, "");
    let ema = experiment(&data, &tmp.path().join("ema"), bc, 12, "ema_decay = 0.9");
    let a = train_bc(&plain, &options(&plain.run_dir(), None, None), true).expect("train without");
    let b = train_bc(&ema, &options(&ema.run_dir(), None, None), true).expect("train with");
    assert_eq!(a, b, "the average does not change the training losses");
    let (pa, pb) = (plain.run_dir().join("checkpoints/step_00000012"), ema.run_dir().join("checkpoints/step_00000012"));
    assert!(!pa.join("training.safetensors").exists(), "no second weights file without an average");
    assert_eq!(tensors(&pb.join("training.safetensors")), tensors(&pa.join("model.safetensors")), "the trained weights are the same");
    assert_ne!(tensors(&pb.join("model.safetensors")), tensors(&pa.join("model.safetensors")), "the policy's weights are the average");
    let (ha, hb) = (held_out_losses(&plain.run_dir()), held_out_losses(&ema.run_dir()));
    assert_eq!(ha.iter().map(|h| h.0).collect::<Vec<_>>(), vec![5, 10, 12]);
    assert_eq!(hb.iter().map(|h| h.0).collect::<Vec<_>>(), vec![5, 10, 12]);
    assert!(ha.iter().zip(&hb).all(|(x, y)| x.1 != y.1), "the held-out loss scores the average: {ha:?} {hb:?}");
    assert!(ema.run_dir().join("best/training.safetensors").is_file());

    // Interrupted after step 6 and resumed: the same curve, average and trained weights.
    let again = experiment(&data, &tmp.path().join("again"), bc, 12, "ema_decay = 0.9");
    let run = again.run_dir();
    train_bc(&again, &options(&run, None, Some(6)), true).expect("first half");
    let c = train_bc(&again, &options(&run, Some(&run), None), false).expect("resume");
    assert_eq!(c, b, "resuming continues the same curve");
    for file in ["model.safetensors", "training.safetensors"] {
        assert_eq!(tensors(&run.join("checkpoints/step_00000012").join(file)), tensors(&pb.join(file)), "{file} after the resume");
    }
    assert_eq!(held_out_losses(&run), hb, "the same held-out losses after the resume");

    // A checkpoint without the trained weights cannot continue an averaged run.
    std::fs::remove_file(run.join("checkpoints/step_00000012/training.safetensors")).expect("rm");
    std::fs::remove_dir_all(run.join("checkpoints/step_00000008")).expect("rm");
    let longer = experiment(&data, &tmp.path().join("again"), bc, 14, "ema_decay = 0.9");
    let err = train_bc(&longer, &options(&run, Some(&run), None), false).expect_err("refused").to_string();
    assert!(err.contains("training.safetensors") && err.contains("missing"), "{err}");
}

/// A one-parameter model whose loss is sqrt(w): descent drives w below zero, and the loss NaN.
#[derive(Module, Debug)]
struct Sqrt {
    w: Param<Tensor<1>>,
}

impl TrainableModel for Sqrt {
    fn loss(&self, batch: &TensorBatch, _rng: &mut SplitMix64) -> LossTerms {
        let _ = batch;
        LossTerms { total: self.w.val().sqrt(), parts: Vec::new() }
    }
}

#[test]
fn a_nan_loss_stops_training_naming_the_step_and_keeps_the_checkpoint() {
    let _rng = device_rng();
    let tmp = tempfile::tempdir().expect("tmp");
    let data = tmp.path().join("data");
    tiny_dataset(&data);
    let exp = experiment(&data, &tmp.path().join("runs"), "type = \"bc\"", 200, "");
    let s = setup(&exp);
    let norm = fit_normalizer(&s.ds, &s.train, true).expect("norm");
    let f = features(&norm, true, 1).expect("features");
    let run = exp.run_dir();
    start_run_dir(&run, &exp, &norm, &serde_json::json!({"features": f})).expect("start");
    let device = mimic_policies::training_device();
    let model = Sqrt { w: Param::from_tensor(Tensor::from_data(TensorData::new(vec![0.05f32], [1]), &device)) };
    let err = fit(&exp, s.ds, &s.train, &s.held, &norm, &f, model, &options(&run, None, None)).expect_err("diverges");
    let PoliciesError::Diverged { step, .. } = &err else { panic!("not a divergence: {err}") };
    let msg = err.to_string();
    assert!(*step > 4 && msg.contains(&format!("step {step}")), "{msg}");
    let last = resolve_checkpoint(&run, false).expect("the last good checkpoint is kept");
    let kept_step: u64 = last.file_name().and_then(|n| n.to_str()).and_then(|n| n.strip_prefix("step_")).and_then(|n| n.parse().ok()).expect("step name");
    assert!(kept_step < *step && kept_step >= step - 4, "checkpoint {kept_step}, NaN at {step}");
    assert!(msg.contains(&last.display().to_string()), "{msg}");
}

fn obs(x: [f32; 2], goal: [f32; 2]) -> Observation {
    Observation { state: x.to_vec(), velocity: None, environment_state: Some(goal.to_vec()), images: Default::default() }
}

#[test]
fn every_bc_head_and_ibc_learn_the_map_and_act() {
    let _rng = device_rng();
    let tmp = tempfile::tempdir().expect("tmp");
    let data = tmp.path().join("data");
    tiny_dataset(&data);
    let cases = [
        ("type = \"bc\"\nhidden = [64, 64]", 300),
        ("type = \"bc\"\nhidden = []", 300),
        ("type = \"bc\"\nhidden = [64, 64]\nhead = \"gaussian\"", 300),
        ("type = \"bc\"\nhidden = [64, 64]\nhead = \"mixture\"\nn_components = 3", 300),
        ("type = \"bc\"\nhidden = [64, 64]\nchunk_size = 4\nn_action_steps = 2", 300),
        ("type = \"bc\"\nhidden = [64, 64]\nchunk_size = 4\ntemporal_ensemble_coeff = 0.01", 300),
        ("type = \"ibc\"\nwidth = 64\ncounter_examples = 64\ndfo_samples = 512", 300),
        ("type = \"ibc\"\nwidth = 64\ncounter_examples = 64\nlocal_fraction = 0.5\ndfo_samples = 512", 300),
        ("type = \"ibc\"\nwidth = 64\ncounter_examples = 64\ninference = \"langevin\"\nlangevin_samples = 32\nlangevin_steps = 30", 300),
        (
            "type = \"ibc\"\nwidth = 64\ncounter_examples = 32\ntrain_langevin_steps = 5\ngradient_penalty = 1.0\nspectral_norm = true\ninference = \"langevin\"\nlangevin_samples = 32\nlangevin_steps = 30",
            300,
        ),
    ];
    for (i, (policy, steps)) in cases.iter().enumerate() {
        let exp = experiment(&data, &tmp.path().join(format!("run{i}")), policy, *steps, "");
        let s = setup(&exp);
        let norm = fit_normalizer(&s.ds, &s.train, true).expect("norm");
        let run = exp.run_dir();
        let device = mimic_policies::training_device();
        device.seed(1);
        let mut p: Box<dyn Policy> = match &exp.policy {
            PolicyConfig::Bc(c) => {
                let f = features(&norm, true, c.chunk_size).expect("features");
                start_run_dir(&run, &exp, &norm, &serde_json::json!({"features": f})).expect("start");
                let model = mimic_policies::bc::BcModel::new(c, &f, &device);
                fit(&exp, s.ds.clone(), &s.train, &s.held, &norm, &f, model, &options(&run, None, None)).expect("train");
                Box::new(mimic_policies::bc::BcPolicy::load(&resolve_checkpoint(&run, false).expect("ckpt"), c).expect("load"))
            }
            PolicyConfig::Ibc(c) => {
                let f = features(&norm, true, 1).expect("features");
                start_run_dir(&run, &exp, &norm, &serde_json::json!({"features": f})).expect("start");
                let (lo, hi) = mimic_policies::ibc::action_bounds(&norm, 1, c.bounds_margin).expect("bounds");
                let model = mimic_policies::ibc::EnergyModel::new(c, &f, lo, hi, &device);
                fit(&exp, s.ds.clone(), &s.train, &s.held, &norm, &f, model, &options(&run, None, None)).expect("train");
                Box::new(mimic_policies::ibc::IbcPolicy::load(&resolve_checkpoint(&run, false).expect("ckpt"), c, 0).expect("load"))
            }
            _ => unreachable!(),
        };
        // Held-out-like queries: the action should be near 0.5 (x + goal).
        let mut err = 0.0f32;
        let queries = [([0.2f32, 0.8f32], [0.6f32, 0.4f32]), ([0.7, 0.3], [0.2, 0.9]), ([0.5, 0.5], [0.5, 0.1])];
        for (x, g) in queries {
            p.reset();
            let a = p.act(&obs(x, g)).expect("act");
            assert_eq!(a.len(), 2);
            err += (a[0] - 0.5 * (x[0] + g[0])).abs() + (a[1] - 0.5 * (x[1] + g[1])).abs();
        }
        err /= 6.0;
        assert!(err < 0.12, "{} ({policy}): mean abs action error {err}", p.name());
    }
}
