//! The hybrid expert: the open-loop plan while the objects are where the plan expects them, the
//! re-planning expert where they are not.
//!
//! DAgger labels the states a learner visits with an expert's actions. A learner trained on the
//! open-loop expert's demonstrations visits states near that expert's path, and there the
//! re-planning expert ([`crate::replan`]) often says something else than the demonstrations did
//! (another speed, another approach): labels that contradict the data they are added to. This
//! expert gives the plan's own action wherever the plan still fits, so the labels agree with the
//! demonstrations, and re-plans only where the plan has nothing to say:
//!
//! - at the first step of an episode it plans from the objects (as [`crate::expert`] does) and
//!   runs the plan once in a physics-only copy of the scene, which gives the state the plan
//!   passes through at every step;
//! - a state is on the plan where it is close to one of the plan's states near the step the
//!   episode has reached on the plan (from [`BEHIND`] steps back to [`AHEAD`] ahead): every joint
//!   (grippers normalized) within [`Tolerance::joint`] and every object's position within
//!   [`Tolerance::object`]. The answer is then the plan's action from the closest such state, so
//!   an arm behind or ahead of the plan's clock, or drifted off its path, is labelled as the plan
//!   goes on from where it is (the plan's joint target pulls it back);
//! - a state off the plan gets the re-planning expert's action (it sees every observation from
//!   the start, so its phases follow the episode either way), and a later state back within the
//!   tolerance gets the plan's again.
//!
//! Unperturbed, the episode never leaves the plan (the physics is deterministic), so the hybrid
//! expert then acts as the open-loop expert, action for action.

use mimic_core::policy::{Action, Observation, Policy, PolicyError};

use crate::aloha::{AlohaPhysics, AlohaTask, EndEffectorTwin};
use crate::expert::plan_from_observation;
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
    /// Any joint distance, and 2 cm: the plan stays the answer while the objects are where it
    /// expects them, however far the arms have drifted (its joint targets pull them back, as
    /// the open-loop expert's DART labels do), and the re-planner answers only for objects the
    /// plan no longer fits. (With 0.1 rad, five of a DAgger round's 20 rollouts were labelled
    /// by the re-planner for 122-398 steps, and those five alone took the retrained state BC
    /// from 96% to 2%: trained on the same round's demonstrations and its 15 other rollouts it
    /// scored 96%.)
    fn default() -> Self {
        Self { joint: f64::INFINITY, object: 0.02 }
    }
}

/// How far back from the step reached on the plan a state is matched (steps).
pub const BEHIND: usize = 10;
/// How far ahead (steps).
pub const AHEAD: usize = 25;
/// The cost of each step between a match and the step expected next, in radians of joint
/// distance: of two plan states equally close, the one the clock expects wins (a plan that holds
/// still for a while has equal states, and matching the earliest of them would hold forever).
const CLOCK_WEIGHT: f64 = 0.002;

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
    /// The plan step expected next (the one after the last match, or the clock's off the plan).
    next: usize,
    t: usize,
    left_at: Option<usize>,
    off_steps: usize,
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
            next: 0,
            t: 0,
            left_at: None,
            off_steps: 0,
        }
    }

    /// The first step of the episode in progress that was off the plan (`None`: none yet).
    pub fn left_plan_at(&self) -> Option<usize> {
        self.left_at
    }

    /// How many steps of the episode in progress were off the plan (re-planned).
    pub fn off_plan_steps(&self) -> usize {
        self.off_steps
    }

    /// Plans from the objects of the episode's first observation and runs the plan for its states.
    fn plan_from(&mut self, obs: &Observation) -> Result<(), PolicyError> {
        let perr = |e: crate::SimError| PolicyError(format!("the hybrid expert's plan failed: {e}"));
        let (objects, plan) = plan_from_observation(&mut self.twin, self.task, obs, "hybrid expert")?;
        if self.physics.is_none() {
            self.physics = Some(AlohaPhysics::new(self.task).map_err(perr)?);
        }
        let physics = self.physics.as_mut().expect("just made");
        physics.reset_with_objects(&objects);
        self.nominal.clear();
        for a in &plan {
            let (state, env) = physics.observed();
            self.nominal.push((state, positions(&env)));
            physics.step(a).map_err(perr)?;
        }
        self.plan = plan;
        Ok(())
    }

    /// The plan step whose state `obs` is closest to, among those within the tolerance near the
    /// step expected next (`None`: off the plan).
    fn match_plan(&self, obs: &Observation) -> Option<usize> {
        let here = positions(obs.environment_state.as_deref().unwrap_or_default());
        let from = self.next.saturating_sub(BEHIND);
        let to = (self.next + AHEAD).min(self.nominal.len().saturating_sub(1));
        let mut best: Option<(f64, usize)> = None;
        for tau in from..=to {
            let Some((state, objects)) = self.nominal.get(tau) else { break };
            if state.len() != obs.state.len() || here.len() != objects.len() {
                return None;
            }
            let joint = state.iter().zip(&obs.state).map(|(a, b)| f64::from((a - b).abs())).fold(0.0, f64::max);
            let objects_close = here.chunks(3).zip(objects.chunks(3)).all(|(p, q)| {
                let d2: f32 = p.iter().zip(q).map(|(a, b)| (a - b) * (a - b)).sum();
                f64::from(d2.sqrt()) <= self.tolerance.object
            });
            if joint <= self.tolerance.joint && objects_close {
                let score = joint + CLOCK_WEIGHT * tau.abs_diff(self.next) as f64;
                if best.is_none_or(|(b, _)| score < b) {
                    best = Some((score, tau));
                }
            }
        }
        best.map(|(_, tau)| tau)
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
        self.next = 0;
        self.t = 0;
        self.left_at = None;
        self.off_steps = 0;
    }

    fn act(&mut self, obs: &Observation) -> Result<Action, PolicyError> {
        if self.plan.is_empty() {
            self.plan_from(obs)?;
        }
        let t = self.t;
        self.t += 1;
        // The re-planner follows the whole episode, so its phases are current when it takes over.
        let replanned = self.replanner.act(obs)?;
        let last = self.plan.len() - 1;
        if let Some(tau) = self.match_plan(obs) {
            self.next = (tau + 1).min(last);
            return Ok(self.plan[tau].clone());
        }
        self.left_at.get_or_insert(t);
        self.off_steps += 1;
        self.next = (self.next + 1).min(last);
        Ok(replanned)
    }
}
