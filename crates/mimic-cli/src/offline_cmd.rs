//! `mimic eval offline`: flags to [`mimic::OfflineSpec`], the report to text or JSON.

use mimic_core::text::count;
use std::path::PathBuf;
use std::process::ExitCode;

use clap::Args;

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
    let spec = mimic::OfflineSpec { device: args.device.name(), checkpoint: args.checkpoint.clone(), dataset: args.dataset.clone(), plot: args.plot.clone(), set: args.set.clone() };
    let r = mimic::eval_offline(&spec)?;
    if args.json {
        println!("{}", serde_json::to_string(&r)?);
    } else {
        println!("{} on {} ({}) of {}", r.policy, count(r.held_out_episodes.len(), "held-out episode"), count(r.frames, "frame"), r.dataset.display());
        println!("  action MSE {:.6}, L1 {:.6}{}", r.mse, r.l1, r.gripper_l1.map(|g| format!(", gripper L1 {g:.4}")).unwrap_or_default());
        let joints: Vec<String> = r.per_joint_mse.iter().map(|v| format!("{v:.2e}")).collect();
        println!("  per-joint MSE: {}", joints.join(" "));
        if r.mse_by_horizon.len() > 1 {
            let hs: Vec<String> = r.mse_by_horizon.iter().enumerate().map(|(h, e)| format!("{h}:{e:.2e}")).collect();
            println!("  MSE by horizon: {}", hs.join(" "));
        }
        println!("  plot: {}", r.plot.display());
    }
    Ok(ExitCode::SUCCESS)
}
