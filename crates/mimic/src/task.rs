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
