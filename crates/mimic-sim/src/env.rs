//! The environment interface the closed-loop evaluator drives ([`ClosedLoopEnv`]), in a module
//! of its own so that each task (`aloha`, `particle`) implements it without importing the
//! evaluator, and the evaluator imports the tasks.

use crate::aloha::{AlohaEnv, Step};

/// An environment the evaluator can drive.
pub trait ClosedLoopEnv {
    /// Values per action.
    fn action_dim(&self) -> usize;
    /// The reward stage that means success.
    fn success_stage(&self) -> u8;
    /// The step limit.
    fn set_max_steps(&mut self, n: usize);
    /// Rendering on or off.
    fn set_rendering(&mut self, on: bool);
    /// Starts an episode from `seed`.
    fn reset(&mut self, seed: u64) -> Result<mimic_core::policy::Observation, crate::SimError>;
    /// One control step.
    fn step(&mut self, action: &[f32]) -> Result<Step, crate::SimError>;
    /// Moves the task's first object (the cube, the peg) by `dxy` on the table if it still rests
    /// there: the observation after the move, or `None` where nothing moved (the object is held
    /// or lifted, or the task has no object).
    fn move_object(&mut self, _dxy: [f64; 2]) -> Result<Option<mimic_core::policy::Observation>, crate::SimError> {
        Ok(None)
    }
}

impl ClosedLoopEnv for AlohaEnv {
    fn action_dim(&self) -> usize {
        14
    }
    fn success_stage(&self) -> u8 {
        4
    }
    fn set_max_steps(&mut self, n: usize) {
        AlohaEnv::set_max_steps(self, n);
    }
    fn set_rendering(&mut self, on: bool) {
        AlohaEnv::set_rendering(self, on);
    }
    fn reset(&mut self, seed: u64) -> Result<mimic_core::policy::Observation, crate::SimError> {
        AlohaEnv::reset(self, seed)
    }
    fn step(&mut self, action: &[f32]) -> Result<Step, crate::SimError> {
        if action.len() != 14 {
            return Err(crate::SimError::BadAction(format!("ALOHA actions have 14 values, got {}", action.len())));
        }
        AlohaEnv::step(self, action)
    }
    fn move_object(&mut self, dxy: [f64; 2]) -> Result<Option<mimic_core::policy::Observation>, crate::SimError> {
        AlohaEnv::move_object(self, dxy)
    }
}

