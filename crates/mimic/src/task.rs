//! The task of a recording or an evaluation: an ALOHA scene or the N-D particle task.

use anyhow::{Context, bail};
use serde::{Deserialize, Serialize};

use mimic_sim::RenderQuality;
use mimic_sim::aloha::AlohaTask;
use mimic_sim::eval::EvalTask;
use mimic_sim::particle::ParticleTask;

/// `task`, `dims` and `render_quality`, shared by recording and evaluation.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct TaskSpec {
    /// `transfer_cube`, `insertion` or `particle`.
    pub task: String,
    /// Dimensions of the particle task.
    pub dims: usize,
    /// Camera rendering: `reference` (gym-aloha's) or `fast`.
    pub render_quality: String,
}

impl Default for TaskSpec {
    fn default() -> Self {
        Self { task: "transfer_cube".into(), dims: 2, render_quality: "reference".into() }
    }
}

impl TaskSpec {
    /// The task, or why the spec names none.
    pub fn parse(&self) -> anyhow::Result<EvalTask> {
        if self.task == "particle" {
            if !(1..=64).contains(&self.dims) {
                bail!("--dims must be in 1..=64 (got {})", self.dims);
            }
            return Ok(EvalTask::Particle(ParticleTask { dims: self.dims }));
        }
        AlohaTask::parse(&self.task)
            .map(EvalTask::Aloha)
            .with_context(|| format!("unknown task `{}` (tasks: transfer_cube, insertion, particle)", self.task))
    }

    /// The rendering quality.
    pub fn quality(&self) -> anyhow::Result<RenderQuality> {
        RenderQuality::parse(&self.render_quality)
            .with_context(|| format!("unknown --render-quality `{}` (known: reference, fast, draft)", self.render_quality))
    }
}

/// Which scripted expert acts: the open-loop plan, or the re-planning expert (ALOHA tasks).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub(crate) enum ExpertKind {
    /// `scripted`: planned once from the objects at reset, replayed by time step.
    Scripted,
    /// `replanning`: decides from every state.
    Replanning,
    /// `hybrid`: the open-loop plan while the objects are where it has them, re-planning where
    /// they are not.
    Hybrid,
}

impl ExpertKind {
    /// `name` as given to `flag` (`--expert`, `--policy`) for `task`.
    pub(crate) fn parse(name: &str, task: EvalTask, flag: &str) -> anyhow::Result<Self> {
        match name {
            "scripted" => Ok(Self::Scripted),
            "replanning" if matches!(task, EvalTask::Aloha(_)) => Ok(Self::Replanning),
            "hybrid" if matches!(task, EvalTask::Aloha(_)) => Ok(Self::Hybrid),
            "replanning" | "hybrid" => bail!("{flag} {name}: the closed-loop experts are for the ALOHA tasks"),
            other => bail!("unknown {flag} `{other}` (known: scripted, replanning, hybrid)"),
        }
    }
}
