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

pub fn run(args: &TrainArgs) -> anyhow::Result<ExitCode> {
    let spec = mimic::TrainSpec {
        config: args.config.clone().map(mimic::ConfigSource::Path),
        overrides: args.overrides.set.clone(),
        resume: args.resume.clone(),
        workers: args.workers,
    };
    let console = Console::default();
    let ctx = console.ctx();
    let flag = ctx.interrupt.clone();
    let _ = ctrlc::set_handler(move || {
        if flag.swap(true, std::sync::atomic::Ordering::SeqCst) {
            std::process::exit(130);
        }
        eprintln!("\ninterrupt: finishing this step and saving a checkpoint (press Ctrl-C again to quit at once)");
    });
    let report = mimic::train(&spec, &ctx)?;
    Ok(if report.interrupted { ExitCode::from(130) } else { ExitCode::SUCCESS })
}
