//! `mimic eval offline`: a trained policy against the held-out demonstrations its checkpoint
//! recorded: per-joint MSE and L1, error by chunk horizon, gripper error, and a plot of
//! predicted against demonstrated actions.

use std::path::PathBuf;
use std::process::ExitCode;

use anyhow::{Context, bail};
use clap::Args;
use serde_json::json;

use mimic_core::policy::Observation;
use mimic_data::LeRobotDataset;
use mimic_policies::plot::{Series, svg};

#[derive(Debug, Args)]
pub struct EvalOfflineArgs {
    /// Compute device: cpu, cuda, cuda:N, wgpu or vulkan (the GPU ones in builds with their
    /// cargo feature).
    #[arg(long, default_value = "cpu", value_parser = crate::devices::parse_arg)]
    device: mimic_core::config::Device,
    /// A run folder or checkpoint folder.
    #[arg(long)]
    checkpoint: PathBuf,
    /// The dataset (default: the one the run trained on).
    #[arg(long)]
    dataset: Option<PathBuf>,
    /// Where to draw the predicted-against-demonstrated plot (default: offline_eval.svg in the
    /// checkpoint folder).
    #[arg(long)]
    plot: Option<PathBuf>,
    /// Print the report as JSON.
    #[arg(long)]
    json: bool,
    /// Override how the policy acts, e.g. `--set policy.n_action_steps=10` (repeatable).
    #[arg(long = "set", value_name = "policy.KEY=VALUE")]
    set: Vec<String>,
}

pub fn run(args: &EvalOfflineArgs) -> anyhow::Result<ExitCode> {
    crate::devices::select(args.device)?;
    let exp = mimic_core::config::load(&args.checkpoint.join("config.toml"), &[])
        .with_context(|| format!("{} is not a mimic checkpoint", args.checkpoint.display()))?;
    let meta = mimic_policies::checkpoint::read_meta(&args.checkpoint)
        .or_else(|_| mimic_policies::trainer::resolve_checkpoint(&args.checkpoint, true).and_then(|c| mimic_policies::checkpoint::read_meta(&c)))
        .with_context(|| format!("{}: no policy.json (offline evaluation needs a neural policy's run)", args.checkpoint.display()))?;
    let held: Vec<usize> = meta["held_out_episodes"].as_array().map(|a| a.iter().filter_map(|v| v.as_u64()).map(|v| v as usize).collect()).unwrap_or_default();
    if held.is_empty() {
        bail!("{}: the run held out no episodes (dataset.held_out_fraction = 0?)", args.checkpoint.display());
    }
    let root = args.dataset.clone().unwrap_or_else(|| exp.dataset.path.clone());
    let ds = LeRobotDataset::open(&root).with_context(|| format!("cannot open the dataset {}", root.display()))?;
    let mut policy = crate::train_cmd::load_policy(&args.checkpoint, &args.set)?;
    let frames = ds.frames();
    let (a_dim, actions) = frames.vectors.get("action").map(|(w, v)| (*w, v)).context("the dataset has no `action`")?;
    let mut sq = vec![0f64; a_dim];
    let mut ab = vec![0f64; a_dim];
    let mut n = 0usize;
    let mut horizon: Vec<(f64, usize)> = Vec::new();
    let mut panels = Vec::new();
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
            for j in 0..pred_series.len() {
                panels.push((
                    format!("episode {} action[{j}] over steps", ep.index),
                    vec![
                        Series { name: "demonstrated".into(), points: std::mem::take(&mut demo_series[j]), dashed: false },
                        Series { name: "predicted".into(), points: std::mem::take(&mut pred_series[j]), dashed: true },
                    ],
                ));
            }
        }
    }
    let nf = n.max(1) as f64;
    let mse: Vec<f64> = sq.iter().map(|s| s / nf).collect();
    let l1: Vec<f64> = ab.iter().map(|s| s / nf).collect();
    let grippers: Vec<usize> = if a_dim == 14 { vec![6, 13] } else { Vec::new() };
    let gripper_l1 = (!grippers.is_empty()).then(|| grippers.iter().map(|&j| l1[j]).sum::<f64>() / grippers.len() as f64);
    let by_h: Vec<f64> = horizon.iter().map(|(s, c)| s / (*c).max(1) as f64).collect();
    let report = json!({
        "checkpoint": args.checkpoint,
        "dataset": root,
        "policy": policy.name(),
        "held_out_episodes": held,
        "frames": n,
        "mse": mse.iter().sum::<f64>() / a_dim.max(1) as f64,
        "l1": l1.iter().sum::<f64>() / a_dim.max(1) as f64,
        "per_joint_mse": mse,
        "per_joint_l1": l1,
        "gripper_l1": gripper_l1,
        "mse_by_horizon": by_h,
    });
    let plot = args.plot.clone().unwrap_or_else(|| args.checkpoint.join("offline_eval.svg"));
    mimic_core::fsutil::write_file(&plot, svg(&format!("{}: held-out episodes", policy.name()), &panels, false).as_bytes()).with_context(|| format!("cannot write {}", plot.display()))?;
    if args.json {
        println!("{report}");
    } else {
        println!("{} on {} held-out episodes ({n} frames) of {}", policy.name(), held.len(), root.display());
        println!("  action MSE {:.6}, L1 {:.6}{}", report["mse"].as_f64().unwrap_or(0.0), report["l1"].as_f64().unwrap_or(0.0), gripper_l1.map(|g| format!(", gripper L1 {g:.4}")).unwrap_or_default());
        let joints: Vec<String> = report["per_joint_mse"].as_array().into_iter().flatten().filter_map(|v| v.as_f64()).map(|v| format!("{v:.2e}")).collect();
        println!("  per-joint MSE: {}", joints.join(" "));
        if by_h.len() > 1 {
            let hs: Vec<String> = by_h.iter().enumerate().map(|(h, e)| format!("{h}:{e:.2e}")).collect();
            println!("  MSE by horizon: {}", hs.join(" "));
        }
        println!("  plot: {}", plot.display());
    }
    Ok(ExitCode::SUCCESS)
}
