//! `mimic train CONFIG` / `mimic train --resume RUN [CONFIG]`: flags to [`mimic::TrainSpec`];
//! Ctrl-C stops the run at its next step with a checkpoint (a second Ctrl-C quits at once).

use std::path::PathBuf;
use std::process::ExitCode;

use clap::Args;

use crate::config_cmd::Overrides;
use crate::console::Console;

#[derive(Debug, Args)]
pub struct TrainArgs {
    /// The experiment config (TOML). With --resume it may be left out: the run's own config.toml
    /// is used; given, it must match that one except for train.steps and the logging/checkpoint
    /// cadence.
    #[arg(required_unless_present = "resume")]
    config: Option<PathBuf>,
    /// Continue an interrupted run: its run folder (or one of its checkpoint folders).
    #[arg(long, value_name = "RUN")]
    resume: Option<PathBuf>,
    /// Loader threads.
    #[arg(long, default_value_t = 1)]
    workers: usize,
    #[command(flatten)]
    overrides: Overrides,
}

/// The first Ctrl-C sets the job's interrupt (the training loop stops at its next step with a
/// checkpoint; `hint` says what then); a second one quits at once.
fn stop_on_ctrl_c(ctx: &mimic::Ctx<'_>, hint: &'static str) {
    let flag = ctx.interrupt.clone();
    let _ = ctrlc::set_handler(move || {
        if flag.swap(true, std::sync::atomic::Ordering::SeqCst) {
            std::process::exit(130);
        }
        eprintln!("\ninterrupt: finishing this step and saving a checkpoint ({hint})");
    });
}

pub fn run(args: &TrainArgs) -> anyhow::Result<ExitCode> {
    let spec = mimic::TrainSpec {
        config: args.config.clone().map(mimic::ConfigSource::Path),
        overrides: args.overrides.set.clone(),
        resume: args.resume.clone(),
        workers: args.workers,
    };
    let console = Console::default();
    let ctx = console.ctx();
    stop_on_ctrl_c(&ctx, "press Ctrl-C again to quit at once");
    let report = mimic::train(&spec, &ctx)?;
    Ok(if report.interrupted { ExitCode::from(130) } else { ExitCode::SUCCESS })
}

#[derive(Debug, Args)]
pub struct DaggerArgs {
    /// The experiment config (TOML): its [dataset] holds the demonstrations, its run folder
    /// becomes the DAgger run's; its [dagger] table may hold the settings below.
    config: PathBuf,
    /// Rounds after the first training on the demonstrations (default 3).
    #[arg(long)]
    rounds: Option<usize>,
    /// Rollout episodes added per round (default 20).
    #[arg(long)]
    episodes: Option<usize>,
    /// The expert's share of round 1's rollout steps; round k uses beta^k (default 0.5).
    #[arg(long)]
    beta: Option<f64>,
    /// Closed-loop evaluation episodes after each round (default: the config's [eval] episodes).
    #[arg(long)]
    eval_episodes: Option<usize>,
    /// The ALOHA task (default: the one the dataset's task text names).
    #[arg(long)]
    task: Option<String>,
    /// The expert labelling the rollouts: `replanning` (default; re-plans from every state) or
    /// `hybrid` (the open-loop plan's action while the state is on the plan, as the scripted
    /// demonstrations were labelled; re-planning once it leaves).
    #[arg(long)]
    expert: Option<String>,
    /// Takeover rollouts, FROM:TO (steps): each rollout's learner drives alone to a step drawn
    /// from FROM..=TO, where the expert takes over; only the expert's part is recorded, and only
    /// if it reaches success, so a chunking policy learns whole recoveries. Excludes --beta.
    #[arg(long, value_parser = parse_takeover)]
    takeover: Option<[usize; 2]>,
    /// Loader threads of each training.
    #[arg(long, default_value_t = 1)]
    workers: usize,
    #[command(flatten)]
    overrides: Overrides,
}

/// `--takeover FROM:TO`.
fn parse_takeover(text: &str) -> Result<[usize; 2], String> {
    let bad = || format!("`{text}`: give the takeover steps as FROM:TO, e.g. 180:320");
    let (from, to) = text.split_once(':').ok_or_else(bad)?;
    Ok([from.trim().parse().map_err(|_| bad())?, to.trim().parse().map_err(|_| bad())?])
}

/// `mimic dagger CONFIG`: flags to [`mimic::DaggerSpec`]; Ctrl-C stops the round's training with a
/// checkpoint, and the same command goes on from there.
pub fn dagger(args: &DaggerArgs) -> anyhow::Result<ExitCode> {
    let spec = mimic::DaggerSpec {
        config: Some(mimic::ConfigSource::Path(args.config.clone())),
        overrides: args.overrides.set.clone(),
        rounds: args.rounds,
        episodes: args.episodes,
        beta: args.beta,
        eval_episodes: args.eval_episodes,
        task: args.task.clone(),
        expert: args.expert.clone(),
        takeover: args.takeover,
        workers: args.workers,
    };
    let console = Console::default();
    let ctx = console.ctx();
    stop_on_ctrl_c(&ctx, "run the same command again to go on");
    let report = mimic::dagger(&spec, &ctx)?;
    if report.interrupted {
        return Ok(ExitCode::from(130));
    }
    if !mimic_core::dist::is_root() {
        return Ok(ExitCode::SUCCESS);
    }
    for r in &report.rounds {
        println!(
            "round {}: beta {:.3}, {} episodes ({} frames), closed-loop success {:.1}% ({:.1}-{:.1}%)",
            r.round,
            r.beta,
            r.episodes,
            r.frames,
            100.0 * r.success_rate,
            100.0 * r.success_ci95[0],
            100.0 * r.success_ci95[1]
        );
    }
    println!("wrote {}", report.run_dir.join("dagger.json").display());
    Ok(ExitCode::SUCCESS)
}
