//! mimic's application layer: every job the tool does, as typed specs in and typed reports out,
//! for any caller. The `mimic` command line (`mimic-cli`) and the Python package (`mimic-py`)
//! are shells over it: they turn flags or keyword arguments into specs, call these functions,
//! and render the reports and the progress they receive.
//!
//! - [`record`]: scripted demonstrations in simulation into a LeRobot v3.0 dataset;
//! - [`train`]: a policy from an experiment config into a run folder, and resuming one;
//! - [`eval_offline`]: a trained policy against its run's held-out demonstrations;
//! - [`eval_sim`]: closed-loop evaluation in the ALOHA scenes and the particle task;
//! - [`dagger`]: DAgger rounds with the re-planning expert labelling the policy's own states;
//! - [`policy`]: loading the policy of any checkpoint kind;
//! - [`lerobot`]: LeRobot ACT policies imported and exported; [`lasa`]: primitives on LASA;
//!   [`obstacle`]: one ProMP against a mixture on two-way demonstrations;
//! - [`report`]: a run's HTML page, or several runs laid over each other;
//! - [`bench`]: throughput measurements; [`doctor`]: the native dependencies checked;
//! - [`devices`], [`mpi_job`], [`workers`]: compute devices, the MPI job, worker processes.
//!
//! Nothing here prints: what a job has to say goes to the [`Progress`] of its [`Ctx`].

pub mod bench;
pub mod dagger;
pub mod devices;
pub mod doctor;
pub mod eval_offline;
pub mod eval_sim;
pub mod lasa;
pub mod lerobot;
pub mod mpi_job;
pub mod obstacle;
pub mod policy;
pub mod progress;
pub mod record;
pub mod report;
pub mod task;
pub mod train;
mod wire;
pub mod workers;

use std::path::PathBuf;
use std::sync::Arc;
use std::sync::atomic::AtomicBool;

pub use dagger::{DaggerReport, DaggerSpec, dagger};
pub use eval_offline::{OfflineReport, OfflineSpec, eval_offline};
pub use eval_sim::{CheckpointCurve, EvalSimSpec, eval_all_checkpoints, eval_sim};
pub use policy::load_policy;
pub use progress::{Progress, Silent};
pub use record::{RecordReport, RecordSpec, record};
pub use report::{ReportOut, ReportSpec, report};
pub use task::TaskSpec;
pub use train::{ConfigSource, TrainReport, TrainSpec, train};

/// What a job may use of the program that runs it.
#[derive(Debug)]
pub struct Ctx<'a> {
    /// Where messages and progress go.
    pub progress: &'a dyn Progress,
    /// Set (by a Ctrl-C handler, say) to stop a training run at its next step with a checkpoint.
    pub interrupt: Arc<AtomicBool>,
    /// The program that worker processes run (`PROGRAM --threads T worker KIND`, see
    /// [`workers`]): the `mimic` binary. `None` (a library caller, the Python package): parallel
    /// episodes run on threads of this process.
    pub worker_program: Option<PathBuf>,
    /// Whether the training loop may draw its own progress bar on stderr (a terminal there).
    pub terminal: bool,
}

impl<'a> Ctx<'a> {
    /// A context with `progress`, no interrupt yet, no worker processes and no terminal.
    pub fn new(progress: &'a dyn Progress) -> Self {
        Self { progress, interrupt: Arc::new(AtomicBool::new(false)), worker_program: None, terminal: false }
    }
}

/// A worker process (`mimic worker KIND`): reads its spec (the first line on stdin) and serves
/// the job `kind` names (`record` or `eval-sim`) until its parent closes stdin (see [`workers`]).
pub fn worker_main(kind: &str) -> anyhow::Result<()> {
    use anyhow::Context;
    use std::io::BufRead;
    let mut line = String::new();
    std::io::stdin().lock().read_line(&mut line).context("cannot read the job from the parent process")?;
    match kind {
        "record" => record::serve(&serde_json::from_str(&line).context("the parent process sent an unreadable recording job")?),
        "eval-sim" => eval_sim::serve(&serde_json::from_str(&line).context("the parent process sent an unreadable evaluation job")?),
        other => anyhow::bail!("unknown worker job `{other}` (known: record, eval-sim)"),
    }
}

/// An error and its causes on one line, each separated by ": ", leaving out a cause whose text
/// the message before it already carries (many errors quote their source in their own text).
pub fn error_chain(e: &anyhow::Error) -> String {
    let mut text = String::new();
    for cause in e.chain() {
        let part = cause.to_string();
        if text.contains(&part) {
            continue;
        }
        if !text.is_empty() {
            text.push_str(": ");
        }
        text.push_str(&part);
    }
    text
}
