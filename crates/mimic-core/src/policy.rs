//! What every policy sees and does: the one interface the evaluators drive, whether the policy
//! is a network, a movement primitive or a scripted expert.

use std::collections::BTreeMap;

/// A camera frame, RGB HWC bytes, top row first.
#[derive(Debug, Clone, PartialEq)]
pub struct CameraImage {
    /// Rows.
    pub height: u32,
    /// Columns.
    pub width: u32,
    /// `height * width * 3` bytes.
    pub pixels: Vec<u8>,
}

/// One control step's observation.
#[derive(Debug, Clone, PartialEq, Default)]
pub struct Observation {
    /// Robot state (ALOHA: 14 joint positions, grippers normalized to [0, 1]).
    pub state: Vec<f32>,
    /// Robot velocities, where the source has them.
    pub velocity: Option<Vec<f32>>,
    /// Object poses (ALOHA: the free joints' qpos), where the source has them.
    pub environment_state: Option<Vec<f32>>,
    /// Camera frames by name (e.g. `top`).
    pub images: BTreeMap<String, CameraImage>,
}

/// Joint targets in the dataset's action space (ALOHA: 14).
pub type Action = Vec<f32>;

/// Why a policy could not act.
#[derive(Debug, thiserror::Error)]
#[error("{0}")]
pub struct PolicyError(pub String);

/// A policy acting in closed loop, one control step at a time.
pub trait Policy: Send {
    /// A short name for reports.
    fn name(&self) -> String;

    /// Forget the episode in progress (queues, ensemblers, cached plans).
    fn reset(&mut self);

    /// The action for this step.
    fn act(&mut self, obs: &Observation) -> Result<Action, PolicyError>;

    /// The whole chunk of future actions predicted from this observation, for policies that
    /// predict chunks (offline evaluation measures the error by horizon); `None` otherwise.
    /// It leaves the policy's queue or ensembler untouched.
    fn chunk(&mut self, obs: &Observation) -> Result<Option<Vec<Action>>, PolicyError> {
        let _ = obs;
        Ok(None)
    }

    /// Whether the next [`Policy::act`] reads the observation's camera images. A policy acting
    /// from a queued chunk says `false` until the queue runs dry, and the closed-loop evaluator
    /// then skips rendering that step's frames (rendering is most of a camera episode's time on
    /// a CPU). The default, `true`, is right for every policy that looks at each observation.
    fn reads_images_next(&self) -> bool {
        true
    }

    /// The mode the episode in progress took, for policies that choose one (a mixture of
    /// ProMPs: the component its plan came from); `None` otherwise or before the first action.
    fn episode_mode(&self) -> Option<usize> {
        None
    }
}
