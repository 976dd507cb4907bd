//! `mimic config ...`

use std::path::PathBuf;
use std::process::ExitCode;

use clap::{Args, Subcommand};

/// `--set section.key=value`, shared by every command that takes a config.
#[derive(Debug, Args)]
pub struct Overrides {
    /// Override one config value, e.g. `--set train.steps=500` (repeatable; applied in order).
    #[arg(long = "set", value_name = "KEY=VALUE")]
    pub set: Vec<String>,
}

#[derive(Debug, Subcommand)]
pub enum ConfigCommand {
    /// Validate a config and print it fully resolved (defaults filled, overrides applied).
    Check {
        /// The TOML experiment file.
        file: PathBuf,
        #[command(flatten)]
        overrides: Overrides,
    },
}

pub fn run(cmd: &ConfigCommand) -> anyhow::Result<ExitCode> {
    match cmd {
        ConfigCommand::Check { file, overrides } => {
            let exp = mimic_core::config::load(file, &overrides.set)?;
            eprintln!(
                "{}: valid (policy `{}`, {} steps, run folder {})",
                file.display(),
                exp.policy.type_name(),
                exp.train.steps,
                exp.run_dir().display()
            );
            print!("{}", exp.to_toml());
            Ok(ExitCode::SUCCESS)
        }
    }
}
