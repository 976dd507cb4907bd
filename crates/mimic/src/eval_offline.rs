//! Offline evaluation: a trained policy against the held-out demonstrations its checkpoint
//! recorded: per-joint MSE and L1, error by chunk horizon, gripper error, and a plot of
//! predicted against demonstrated actions.

use std::path::PathBuf;

use anyhow::{Context, bail};
use serde::{Deserialize, Serialize};

use mimic_core::policy::Observation;
use mimic_data::LeRobotDataset;
use mimic_policies::plot::{Panel, Series, figure};

/// An offline evaluation. The defaults are `mimic eval offline`'s.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct OfflineSpec {
    /// Compute device: cpu, cuda, cuda:N, wgpu or vulkan.
    pub device: String,
    /// A run folder or checkpoint folder.
    pub checkpoint: PathBuf,
    /// The dataset (default: the one the run trained on).
    pub dataset: Option<PathBuf>,
    /// Where to draw the plot (default: offline_eval.svg in the checkpoint folder).
    pub plot: Option<PathBuf>,
    /// `policy.KEY=VALUE` overrides of how the policy acts.
    pub set: Vec<String>,
}

impl Default for OfflineSpec {
    fn default() -> Self {
        Self { device: "cpu".into(), checkpoint: PathBuf::new(), dataset: None, plot: None, set: Vec::new() }
    }
}

/// The errors of a policy on its held-out episodes.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct OfflineReport {
    /// The checkpoint evaluated.
    pub checkpoint: PathBuf,
    /// The dataset read.
    pub dataset: PathBuf,
    /// The policy's name.
    pub policy: String,
    /// The held-out episodes (the run's).
    pub held_out_episodes: Vec<usize>,
    /// Frames compared.
    pub frames: usize,
    /// Action MSE over joints and frames (the first action of each prediction).
    pub mse: f64,
    /// Action L1.
    pub l1: f64,
    /// MSE by joint.
    pub per_joint_mse: Vec<f64>,
    /// L1 by joint.
    pub per_joint_l1: Vec<f64>,
    /// L1 of the two ALOHA grippers (14-D actions).
    pub gripper_l1: Option<f64>,
    /// MSE by step of a predicted chunk.
    pub mse_by_horizon: Vec<f64>,
    /// The plot written.
    #[serde(skip)]
    pub plot: PathBuf,
}

/// Runs the policy of `spec.checkpoint` on every frame of its run's held-out episodes and
/// compares its actions with the demonstrated ones; draws the plot.
pub fn eval_offline(spec: &OfflineSpec) -> anyhow::Result<OfflineReport> {
    let device = mimic_core::config::Device::parse(&spec.device).map_err(|e| anyhow::anyhow!("--device: {e}"))?;
    crate::devices::select(device)?;
    let exp = mimic_core::config::load(&spec.checkpoint.join("config.toml"), &[])
        .with_context(|| format!("{} is not a mimic checkpoint", spec.checkpoint.display()))?;
    let meta = mimic_policies::checkpoint::read_meta(&spec.checkpoint)
        .or_else(|_| mimic_policies::trainer::resolve_checkpoint(&spec.checkpoint, true).and_then(|c| mimic_policies::checkpoint::read_meta(&c)))
        .with_context(|| format!("{}: no policy.json (offline evaluation needs a neural policy's run)", spec.checkpoint.display()))?;
    let held: Vec<usize> = meta["held_out_episodes"].as_array().map(|a| a.iter().filter_map(|v| v.as_u64()).map(|v| v as usize).collect()).unwrap_or_default();
    if held.is_empty() {
        bail!("{}: the run held out no episodes (dataset.held_out_fraction = 0?)", spec.checkpoint.display());
    }
    let root = spec.dataset.clone().unwrap_or_else(|| exp.dataset.path.clone());
    let ds = LeRobotDataset::open(&root).with_context(|| format!("cannot open the dataset {}", root.display()))?;
    let mut policy = crate::policy::load_policy(&spec.checkpoint, &spec.set)?;
    let frames = ds.frames();
    let (a_dim, actions) = frames.vectors.get("action").map(|(w, v)| (*w, v)).context("the dataset has no `action`")?;
    let mut sq = vec![0f64; a_dim];
    let mut ab = vec![0f64; a_dim];
    let mut n = 0usize;
    let mut horizon: Vec<(f64, usize)> = Vec::new();
    let mut plotted = Vec::new();
    let features: Option<mimic_policies::data::Features> = serde_json::from_value(meta["features"].clone()).ok();
    let (cameras, size) = features.map(|f| (f.cameras, f.image_size)).unwrap_or_default();
    let mut cache = mimic_data::VideoCache::default();
    for (pi, ep) in ds.episodes().iter().filter(|e| held.contains(&e.index)).enumerate() {
        policy.reset();
        let rows: Vec<usize> = (ep.from..ep.to).collect();
        let mut frames_by_cam = Vec::new();
        for cam in &cameras {
            let decoded = ds.decode_frames_with(cam, &rows, size.map(|[h, w]| (w as u32, h as u32)), &mut cache)?;
            frames_by_cam.push((cam.strip_prefix("observation.images.").unwrap_or(cam).to_string(), decoded));
        }
        let mut pred_series = vec![Vec::new(); a_dim.min(4)];
        let mut demo_series = vec![Vec::new(); a_dim.min(4)];
        for r in ep.from..ep.to {
            let obs = Observation {
                state: frames.vector("observation.state", r).map(<[f32]>::to_vec).context("the dataset has no `observation.state`")?,
                velocity: None,
                environment_state: frames.vector("observation.environment_state", r).map(<[f32]>::to_vec),
                images: frames_by_cam
                    .iter()
                    .map(|(name, imgs)| {
                        let im = &imgs[r - ep.from];
                        (name.clone(), mimic_core::policy::CameraImage { height: im.height, width: im.width, pixels: im.pixels.clone() })
                    })
                    .collect(),
            };
            let chunk = match policy.chunk(&obs).map_err(|e| anyhow::anyhow!("{e}"))? {
                Some(c) => c,
                None => vec![policy.act(&obs).map_err(|e| anyhow::anyhow!("{e}"))?],
            };
            for (h, a) in chunk.iter().enumerate() {
                let t = r + h;
                if t >= ep.to {
                    break;
                }
                let demo = &actions[t * a_dim..(t + 1) * a_dim];
                if horizon.len() <= h {
                    horizon.resize(h + 1, (0.0, 0));
                }
                let e: f64 = a.iter().zip(demo).map(|(x, y)| f64::from(x - y).powi(2)).sum::<f64>() / a_dim as f64;
                horizon[h].0 += e;
                horizon[h].1 += 1;
                if h == 0 {
                    for j in 0..a_dim {
                        let d = f64::from(a[j] - demo[j]);
                        sq[j] += d * d;
                        ab[j] += d.abs();
                    }
                    n += 1;
                    for j in 0..pred_series.len() {
                        pred_series[j].push(((r - ep.from) as f64, f64::from(a[j])));
                        demo_series[j].push(((r - ep.from) as f64, f64::from(demo[j])));
                    }
                }
            }
        }
        if pi < exp.eval.plot_episodes {
            plotted.push((ep.index, std::mem::take(&mut demo_series), std::mem::take(&mut pred_series)));
        }
    }
    // A grid: one column per episode, one row per joint.
    let mut panels = Vec::new();
    for j in 0..a_dim.min(4) {
        for (index, demo, pred) in &mut plotted {
            panels.push(Panel {
                title: format!("episode {index}, action[{j}]"),
                x_label: "step in the episode (50 Hz)".into(),
                y_label: format!("action[{j}]"),
                series: vec![Series::line("demonstrated", std::mem::take(&mut demo[j])), Series::dashed("predicted", std::mem::take(&mut pred[j]))],
                ..Panel::default()
            });
        }
    }
    let columns = plotted.len().max(1);
    let nf = n.max(1) as f64;
    let mse: Vec<f64> = sq.iter().map(|s| s / nf).collect();
    let l1: Vec<f64> = ab.iter().map(|s| s / nf).collect();
    let grippers: Vec<usize> = if a_dim == 14 { vec![6, 13] } else { Vec::new() };
    let gripper_l1 = (!grippers.is_empty()).then(|| grippers.iter().map(|&j| l1[j]).sum::<f64>() / grippers.len() as f64);
    let by_h: Vec<f64> = horizon.iter().map(|(s, c)| s / (*c).max(1) as f64).collect();
    let plot = spec.plot.clone().unwrap_or_else(|| spec.checkpoint.join("offline_eval.svg"));
    mimic_core::fsutil::write_file(&plot, figure(&format!("{}: predicted against demonstrated actions on held-out episodes", policy.name()), &panels, columns).as_bytes()).with_context(|| format!("cannot write {}", plot.display()))?;
    let report = OfflineReport {
        checkpoint: spec.checkpoint.clone(),
        dataset: root,
        policy: policy.name(),
        held_out_episodes: held,
        frames: n,
        mse: mse.iter().sum::<f64>() / a_dim.max(1) as f64,
        l1: l1.iter().sum::<f64>() / a_dim.max(1) as f64,
        per_joint_mse: mse,
        per_joint_l1: l1,
        gripper_l1,
        mse_by_horizon: by_h,
        plot,
    };
    // Beside the plot, for `mimic report`.
    let json_path = report.plot.with_extension("json");
    let _ = mimic_core::fsutil::write_file(&json_path, format!("{:#}\n", serde_json::to_value(&report)?).as_bytes());
    if report.plot.parent() == Some(spec.checkpoint.as_path()) {
        crate::report::refresh(&spec.checkpoint);
    }
    Ok(report)
}
