//! The hybrid expert: the open-loop plan while the episode stays on it, the re-planning expert
//! from the step it leaves it.
//!
//! DAgger labels the states a learner visits with an expert's actions. A learner trained on the
//! open-loop expert's demonstrations visits states near that expert's path, and there the
//! re-planning expert ([`crate::replan`]) often says something else than the demonstrations did
//! (another speed, another approach): labels that contradict the data they are added to. This
//! expert gives the plan's own action for a state on the plan, so the labels there agree with the
//! demonstrations, and re-plans only where the plan has nothing to say:
//!
//! - at the first step of an episode it plans from the objects (as [`crate::expert`] does) and
//!   runs the plan once in a physics-only copy of the scene, which gives the state the plan
//!   passes through at every step;
//! - a state is on the plan while every joint (grippers normalized) is within
//!   [`Tolerance::joint`] of the plan's state at that step and every object's position within
//!   [`Tolerance::object`]; the plan's action is then the answer;
//! - from the first step off the plan, for the rest of the episode, the re-planning expert acts.
//!   It sees every observation from the start (its phases follow the episode either way).
//!
//! Unperturbed, the episode never leaves the plan (the physics is deterministic), so the hybrid
//! expert then records exactly the open-loop expert's demonstrations.

use mimic_core::policy::{Action, Observation, Policy, PolicyError};

use crate::aloha::{AlohaPhysics, AlohaTask, EPISODE_STEPS, EndEffectorTwin};
use crate::expert::scripted_actions_with;
use crate::replan::ReplanningExpert;

/// How far a state may be from the plan's and still count as on it.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Tolerance {
    /// Largest difference of any joint (radians; grippers in their normalized [0, 1]).
    pub joint: f64,
    /// Largest distance of any object's position (m).
    pub object: f64,
}

impl Default for Tolerance {
    /// 0.05 rad (about 2 cm at the gripper of an outstretched arm) and 1 cm.
    fn default() -> Self {
        Self { joint: 0.05, object: 0.01 }
    }
}

/// The hybrid expert. See the module documentation.
#[derive(Debug)]
pub struct HybridExpert {
    task: AlohaTask,
    tolerance: Tolerance,
    twin: Option<EndEffectorTwin>,
    physics: Option<AlohaPhysics>,
    replanner: ReplanningExpert,
    plan: Vec<Action>,
    /// The plan's observations before each step: joint state and object positions.
    nominal: Vec<(Vec<f32>, Vec<f32>)>,
    t: usize,
    left_at: Option<usize>,
}

impl HybridExpert {
    /// An expert for `task` with the default [`Tolerance`].
    pub fn new(task: AlohaTask) -> Self {
        Self::with_tolerance(task, Tolerance::default())
    }

    /// An expert for `task` whose states count as on the plan within `tolerance`.
    pub fn with_tolerance(task: AlohaTask, tolerance: Tolerance) -> Self {
        Self {
            task,
            tolerance,
            twin: None,
            physics: None,
            replanner: ReplanningExpert::new(task),
            plan: Vec::new(),
            nominal: Vec::new(),
            t: 0,
            left_at: None,
        }
    }

    /// The step at which the episode in progress left the plan (`None`: still on it).
    pub fn left_plan_at(&self) -> Option<usize> {
        self.left_at
    }

    /// Plans from the objects of the first observation and runs the plan for its states.
    fn plan_from(&mut self, objects: &[f32]) -> Result<(), PolicyError> {
        let perr = |e: crate::SimError| PolicyError(format!("the hybrid expert's plan failed: {e}"));
        let objects: Vec<f64> = objects.iter().map(|&x| f64::from(x)).collect();
        if self.twin.is_none() {
            self.twin = Some(EndEffectorTwin::new(self.task).map_err(perr)?);
        }
        if self.physics.is_none() {
            self.physics = Some(AlohaPhysics::new(self.task).map_err(perr)?);
        }
        let twin = self.twin.as_mut().expect("just made");
        self.plan = scripted_actions_with(twin, self.task, &objects).map_err(perr)?;
        let physics = self.physics.as_mut().expect("just made");
        physics.reset_with_objects(&objects);
        self.nominal.clear();
        for a in &self.plan {
            let (state, env) = physics.observed();
            self.nominal.push((state, positions(&env)));
            physics.step(a).map_err(perr)?;
        }
        Ok(())
    }

    /// Whether `obs` at step `t` is within the tolerance of the plan's state there.
    fn on_plan(&self, t: usize, obs: &Observation) -> bool {
        let Some((state, objects)) = self.nominal.get(t) else { return false };
        let joints_close = state.len() == obs.state.len()
            && state.iter().zip(&obs.state).all(|(a, b)| f64::from((a - b).abs()) <= self.tolerance.joint);
        let here = positions(obs.environment_state.as_deref().unwrap_or_default());
        let objects_close = here.len() == objects.len()
            && here.chunks(3).zip(objects.chunks(3)).all(|(p, q)| {
                let d2: f32 = p.iter().zip(q).map(|(a, b)| (a - b) * (a - b)).sum();
                f64::from(d2.sqrt()) <= self.tolerance.object
            });
        joints_close && objects_close
    }
}

/// The positions (x, y, z) of the free joints' 7-value poses in an environment state.
fn positions(env: &[f32]) -> Vec<f32> {
    env.chunks_exact(7).flat_map(|pose| pose[..3].to_vec()).collect()
}

impl Policy for HybridExpert {
    fn name(&self) -> String {
        format!("hybrid {}", self.task.name())
    }

    fn reset(&mut self) {
        self.replanner.reset();
        self.plan.clear();
        self.nominal.clear();
        self.t = 0;
        self.left_at = None;
    }

    fn act(&mut self, obs: &Observation) -> Result<Action, PolicyError> {
        if self.plan.is_empty() {
            let env = obs
                .environment_state
                .as_deref()
                .ok_or_else(|| PolicyError("the hybrid expert needs the environment state".into()))?;
            if env.len() != self.task.object_dof() {
                return Err(PolicyError(format!(
                    "environment state has {} values, {} has {}",
                    env.len(),
                    self.task.name(),
                    self.task.object_dof()
                )));
            }
            self.plan_from(env)?;
        }
        let t = self.t;
        self.t += 1;
        // The re-planner follows the whole episode, so its phases are current when it takes over.
        let replanned = self.replanner.act(obs)?;
        if self.left_at.is_none() && t < EPISODE_STEPS.min(self.plan.len()) && self.on_plan(t, obs) {
            return Ok(self.plan[t].clone());
        }
        self.left_at.get_or_insert(t);
        Ok(replanned)
    }
}
