//! `mimic record` and `mimic eval sim`: flags to [`mimic::RecordSpec`] and
//! [`mimic::EvalSimSpec`], reports to text or JSON.

use std::path::PathBuf;
use std::process::ExitCode;

use clap::Args;

use mimic::{EvalSimSpec, RecordSpec, TaskSpec};
use mimic_core::text::count;
use mimic_sim::eval::EvalReport;

use crate::console::Console;

/// `--task` and `--dims`, shared by `record` and `eval sim`.
#[derive(Debug, Args)]
pub struct TaskArgs {
    /// transfer_cube, insertion or particle.
    #[arg(long)]
    task: String,
    /// Dimensions of the particle task.
    #[arg(long, default_value_t = 2)]
    dims: usize,
    /// Camera rendering: `reference` (gym-aloha's 4096 shadow map and 4x multisampling) or
    /// `fast` (1024 shadow map, no multisampling; several times faster on a CPU). Evaluate an
    /// image policy with the quality its demonstrations were recorded at.
    #[arg(long, default_value = "reference")]
    render_quality: String,
}

impl TaskArgs {
    fn spec(&self) -> TaskSpec {
        TaskSpec { task: self.task.clone(), dims: self.dims, render_quality: self.render_quality.clone() }
    }
}

#[derive(Debug, Args)]
pub struct RecordArgs {
    #[command(flatten)]
    task: TaskArgs,
    /// Episodes to run.
    #[arg(long, default_value_t = 50)]
    episodes: usize,
    /// First seed (episode i uses seed + i; evaluation seeds never overlap these).
    #[arg(long, default_value_t = 0)]
    seed: u64,
    /// Dataset folder to create (must not exist, or be empty).
    #[arg(long)]
    out: PathBuf,
    /// Camera to record (repeatable); the scene has top, angle, front_close, left_pillar, right_pillar.
    #[arg(long = "camera", default_values_t = vec!["top".to_string()])]
    cameras: Vec<String>,
    /// Image width.
    #[arg(long, default_value_t = 640)]
    width: u32,
    /// Image height.
    #[arg(long, default_value_t = 480)]
    height: u32,
    /// Record no camera at all (state-only datasets, much faster).
    #[arg(long)]
    no_images: bool,
    /// Keep unsuccessful episodes too.
    #[arg(long)]
    keep_failed: bool,
    /// Episodes simulated and rendered at once, each worker a process of its own; the dataset
    /// is written in episode order, the same bytes as with one worker.
    #[arg(long, default_value_t = 1)]
    workers: usize,
    /// DART: Gaussian noise of this standard deviation (radians) on each arm joint of the
    /// executed action; the dataset keeps the expert's clean action as `action`.
    #[arg(long, default_value_t = 0.0)]
    noise: f64,
    /// The share of steps the noise perturbs (each step drawn on its own).
    #[arg(long, default_value_t = 1.0)]
    noise_fraction: f64,
    /// The expert: `scripted` (the open-loop plan from the objects at reset, replayed by time
    /// step), `replanning` (closed loop: it decides from every state, so under --noise its
    /// labels are recoveries from where the arm really is) or `hybrid` (the plan's action from
    /// the closest state of the plan while the objects are where the plan has them; re-planning
    /// where they are not).
    #[arg(long, default_value = "scripted")]
    expert: String,
    /// How camera frames are stored: `video` (mp4 through FFmpeg, as LeRobot's datasets) or
    /// `png` (lossless PNG images in the parquet files, LeRobot's `image` dtype; larger files,
    /// and what a build without FFmpeg records).
    #[arg(long, default_value = "video")]
    frames: mimic::record::FrameFormat,
}

pub fn record(args: &RecordArgs) -> anyhow::Result<ExitCode> {
    let spec = RecordSpec {
        task: args.task.spec(),
        episodes: args.episodes,
        seed: args.seed,
        out: args.out.clone(),
        cameras: args.cameras.clone(),
        width: args.width,
        height: args.height,
        no_images: args.no_images,
        keep_failed: args.keep_failed,
        workers: args.workers,
        noise: args.noise,
        noise_fraction: args.noise_fraction,
        expert: args.expert.clone(),
        frames: args.frames,
    };
    let console = Console::default();
    mimic::record(&spec, &console.ctx())?;
    Ok(ExitCode::SUCCESS)
}

#[derive(Debug, Args)]
pub struct EvalSimArgs {
    #[command(flatten)]
    task: TaskArgs,
    /// Compute device: cpu, cuda, cuda:N, wgpu or vulkan (the GPU ones in builds with their
    /// cargo feature).
    #[arg(long, default_value = "cpu", value_parser = crate::devices::parse_arg)]
    device: mimic_core::config::Device,
    /// Episodes.
    #[arg(long, default_value_t = 50)]
    episodes: usize,
    /// Base seed; evaluation episodes use seeds disjoint from any recording seed.
    #[arg(long, default_value_t = 0)]
    seed: u64,
    /// `scripted`: the task's open-loop scripted expert; `replanning`: the closed-loop expert
    /// that re-plans from the state every step; `hybrid`: the plan while the objects are where it
    /// has them, re-planning where they are not (ALOHA tasks).
    #[arg(long, conflicts_with = "checkpoint")]
    policy: Option<String>,
    /// A trained checkpoint folder.
    #[arg(long)]
    checkpoint: Option<PathBuf>,
    /// Override how the policy acts, e.g. `--set policy.n_action_steps=10` (repeatable).
    #[arg(long = "set", value_name = "policy.KEY=VALUE")]
    set: Vec<String>,
    /// Parallel episodes, each worker with its own simulation and renderer. Where cameras render
    /// (an image policy, --video), each worker is a process of its own, so renderers run at once;
    /// the episodes and results are the same for any number of workers.
    #[arg(long, default_value_t = 1)]
    workers: usize,
    /// Control steps per episode (default: the task's limit, 400 for ALOHA, 50 for particle).
    #[arg(long)]
    max_steps: Option<usize>,
    /// Write an mp4 of the first episodes (top camera).
    #[arg(long)]
    video: Option<PathBuf>,
    /// Episodes in the video.
    #[arg(long, default_value_t = 2)]
    video_episodes: usize,
    /// Camera image width (for the video and image policies).
    #[arg(long, default_value_t = 320)]
    width: u32,
    /// Camera image height.
    #[arg(long, default_value_t = 240)]
    height: u32,
    /// Robustness: Gaussian noise of this standard deviation (radians) on every arm joint of the
    /// executed action, for the first --perturb-steps steps (drawn from each episode's seed).
    #[arg(long, default_value_t = 0.0)]
    perturb_noise: f64,
    /// Steps perturbed by --perturb-noise.
    #[arg(long, default_value_t = 100)]
    perturb_steps: usize,
    /// Robustness: move the cube (or the peg) this far (m) on the table at step --push-step, in
    /// a direction drawn from each episode's seed, if it still rests there.
    #[arg(long, default_value_t = 0.0)]
    push: f64,
    /// When --push moves the object.
    #[arg(long, default_value_t = 60)]
    push_step: usize,
    /// Print the report as JSON.
    #[arg(long)]
    json: bool,
    /// Evaluate every kept checkpoint of the run given to --checkpoint (`checkpoints/step_*/`
    /// and `best/`) on the same episodes, and write the success curve beside the held-out loss
    /// (`RUN/success_curve.json`, `RUN/success_curve.svg`).
    #[arg(long, requires = "checkpoint", conflicts_with = "video")]
    all_checkpoints: bool,
}

impl EvalSimArgs {
    fn spec(&self) -> EvalSimSpec {
        EvalSimSpec {
            task: self.task.spec(),
            device: self.device.name(),
            episodes: self.episodes,
            seed: self.seed,
            policy: self.policy.clone(),
            checkpoint: self.checkpoint.clone(),
            set: self.set.clone(),
            workers: self.workers,
            max_steps: self.max_steps,
            video: self.video.clone(),
            video_episodes: self.video_episodes,
            width: self.width,
            height: self.height,
            perturb: mimic_sim::eval::Perturbation {
                noise: self.perturb_noise,
                noise_steps: self.perturb_steps,
                push: self.push,
                push_step: self.push_step,
            },
        }
    }
}

pub fn eval_sim(args: &EvalSimArgs) -> anyhow::Result<ExitCode> {
    let console = Console::default();
    let spec = args.spec();
    if args.all_checkpoints {
        let shown = |name: &str, step: u64, report: &EvalReport| {
            if !args.json {
                println!("{name:<16} step {step:>8}: {}", success_line(report));
            }
        };
        if let Some(c) = mimic::eval_all_checkpoints(&spec, &console.ctx(), shown)? {
            if args.json {
                println!("{}", c.curve);
            } else {
                let m = &c.curve["most_successful"];
                if let (Some(name), Some(rate), Some(path)) = (m["checkpoint"].as_str(), m["success_rate"].as_f64(), m["path"].as_str()) {
                    println!("most successful: {name} ({:.0}%); evaluate it on other episodes (another --seed) with --checkpoint {path}", 100.0 * rate);
                }
                println!("wrote {} and {}", c.files[0].display(), c.files[1].display());
            }
        }
        return Ok(ExitCode::SUCCESS);
    }
    let Some(report) = mimic::eval_sim(&spec, &console.ctx())? else { return Ok(ExitCode::SUCCESS) };
    if args.json {
        println!("{}", serde_json::to_string(&report)?);
        return Ok(ExitCode::SUCCESS);
    }
    println!("{} on {}: {} in {:.1} s", report.policy, report.task, count(report.episodes, "episode"), report.seconds);
    println!("  {}", success_line(&report));
    let [s1, s2, s3, s4] = report.reached_stage.map(|s| 100.0 * s);
    println!("  reached reward >=1 {s1:.0}%, >=2 {s2:.0}%, >=3 {s3:.0}%, 4 {s4:.0}%");
    for e in &report.per_episode {
        let err = e.error.as_deref().map(|m| format!(" ({m})")).unwrap_or_default();
        let mode = e.mode.map(|m| format!(" component {m}")).unwrap_or_default();
        println!("  episode {:>3} seed {} max reward {} steps {}{mode}{}", e.episode, e.seed, e.max_reward, e.steps, err);
    }
    Ok(ExitCode::SUCCESS)
}

/// `success S% (95% CI L-H%), mean max reward R`.
fn success_line(report: &EvalReport) -> String {
    format!(
        "success {:.1}% (95% CI {:.1}-{:.1}%), mean max reward {:.2}",
        100.0 * report.success_rate,
        100.0 * report.success_ci95[0],
        100.0 * report.success_ci95[1],
        report.mean_max_reward
    )
}
