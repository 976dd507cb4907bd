//! The N-dimensional particle task of the implicit-BC paper (Florence et al. 2021, sec. 5):
//! a point mass in [0, 1]^N follows position set-points through PD dynamics and must visit two
//! goals in order. The expert heads for the first goal, and once within tolerance switches to
//! the second: at the switch the demonstrated action jumps while the observation barely
//! changes, which an MSE regressor averages away and an energy model need not.
//!
//! Our constants (the paper gives none): 10 Hz control with 10 Euler substeps, kp = 10,
//! kd = 5 (slightly under-damped), tolerance 0.05 sqrt(N) (scaled so that reaching a goal is
//! equally hard in every dimension), 50 steps per episode, goals in [0.1, 0.9]^N at least
//! 0.3 sqrt(N) apart.

use mimic_core::policy::{Action, Observation, Policy, PolicyError};
use mimic_core::rng::SplitMix64;

use crate::aloha::Step;
use crate::env::ClosedLoopEnv;
use crate::SimError;

/// Control period in seconds.
pub const DT: f64 = 0.1;
const SUBSTEPS: usize = 10;
const KP: f64 = 10.0;
const KD: f64 = 5.0;
/// Steps per episode.
pub const PARTICLE_STEPS: usize = 50;

/// The task: its dimension.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct ParticleTask {
    /// N.
    pub dims: usize,
}

impl ParticleTask {
    /// The name in reports (`particle_2d`).
    pub fn name(&self) -> String {
        format!("particle_{}d", self.dims)
    }

    /// The success radius around each goal.
    pub fn tolerance(&self) -> f64 {
        0.05 * (self.dims as f64).sqrt()
    }

    /// Start position and the two goals for `seed`: `(start, goal1, goal2)`.
    pub fn sample(&self, seed: u64) -> (Vec<f64>, Vec<f64>, Vec<f64>) {
        let n = self.dims;
        let mut rng = SplitMix64::new(seed ^ 0x7061_7274_6963_6c65);
        let mut draw = |lo: f64, hi: f64| (0..n).map(|_| lo + (hi - lo) * rng.next_f64()).collect::<Vec<_>>();
        let start = draw(0.0, 1.0);
        loop {
            let g1 = draw(0.1, 0.9);
            let g2 = draw(0.1, 0.9);
            let far = |a: &[f64], b: &[f64]| dist(a, b) >= 0.3 * (n as f64).sqrt();
            if far(&g1, &g2) && far(&start, &g1) {
                return (start, g1, g2);
            }
        }
    }
}

fn dist(a: &[f64], b: &[f64]) -> f64 {
    a.iter().zip(b).map(|(x, y)| (x - y).powi(2)).sum::<f64>().sqrt()
}

/// One particle environment.
#[derive(Debug, Clone)]
pub struct ParticleEnv {
    task: ParticleTask,
    pos: Vec<f64>,
    vel: Vec<f64>,
    goals: [Vec<f64>; 2],
    reached: u8,
    steps: usize,
    max_steps: usize,
}

impl ParticleEnv {
    /// An environment of `dims` dimensions.
    pub fn new(task: ParticleTask) -> Self {
        let n = task.dims;
        Self { task, pos: vec![0.0; n], vel: vec![0.0; n], goals: [vec![0.0; n], vec![0.0; n]], reached: 0, steps: 0, max_steps: PARTICLE_STEPS }
    }

    /// Goals reached so far (0, 1 or 2).
    pub fn reached(&self) -> u8 {
        self.reached
    }

    fn observe(&self) -> Observation {
        let f = |v: &[f64]| v.iter().map(|&x| x as f32).collect::<Vec<f32>>();
        let mut state = f(&self.pos);
        state.extend(f(&self.vel));
        let mut env = f(&self.goals[0]);
        env.extend(f(&self.goals[1]));
        Observation { state, velocity: Some(f(&self.vel)), environment_state: Some(env), images: Default::default() }
    }
}

impl ClosedLoopEnv for ParticleEnv {
    fn action_dim(&self) -> usize {
        self.task.dims
    }

    fn success_stage(&self) -> u8 {
        2
    }

    fn set_max_steps(&mut self, n: usize) {
        self.max_steps = n.max(1);
    }

    fn set_rendering(&mut self, _on: bool) {}

    fn reset(&mut self, seed: u64) -> Result<Observation, SimError> {
        let (start, g1, g2) = self.task.sample(seed);
        self.pos = start;
        self.vel = vec![0.0; self.task.dims];
        self.goals = [g1, g2];
        self.reached = 0;
        self.steps = 0;
        Ok(self.observe())
    }

    fn step(&mut self, action: &[f32]) -> Result<Step, SimError> {
        if action.len() != self.task.dims {
            return Err(SimError::BadAction(format!("a particle action has {} values, got {}", self.task.dims, action.len())));
        }
        let h = DT / SUBSTEPS as f64;
        for _ in 0..SUBSTEPS {
            for i in 0..self.task.dims {
                let target = f64::from(action[i]).clamp(-0.5, 1.5);
                let acc = KP * (target - self.pos[i]) - KD * self.vel[i];
                self.vel[i] += h * acc;
                self.pos[i] += h * self.vel[i];
            }
        }
        self.steps += 1;
        let tol = self.task.tolerance();
        if self.reached < 2 && dist(&self.pos, &self.goals[self.reached as usize]) < tol {
            self.reached += 1;
        }
        Ok(Step { obs: self.observe(), reward: self.reached, terminated: self.reached == 2, truncated: self.steps >= self.max_steps })
    }
}

/// The expert: the set-point is the first goal until the particle is within tolerance of it,
/// then the second goal.
#[derive(Debug, Clone)]
pub struct ParticleExpert {
    task: ParticleTask,
    first_done: bool,
}

impl ParticleExpert {
    /// An expert for `task`.
    pub fn new(task: ParticleTask) -> Self {
        Self { task, first_done: false }
    }
}

impl Policy for ParticleExpert {
    fn name(&self) -> String {
        format!("scripted {}", self.task.name())
    }

    fn reset(&mut self) {
        self.first_done = false;
    }

    fn act(&mut self, obs: &Observation) -> Result<Action, PolicyError> {
        let n = self.task.dims;
        let env = obs.environment_state.as_deref().filter(|e| e.len() == 2 * n).ok_or_else(|| PolicyError(format!("the particle expert needs both goals ({} values)", 2 * n)))?;
        let pos: Vec<f64> = obs.state.iter().take(n).map(|&x| f64::from(x)).collect();
        let g1: Vec<f64> = env[..n].iter().map(|&x| f64::from(x)).collect();
        if !self.first_done && dist(&pos, &g1) < self.task.tolerance() {
            self.first_done = true;
        }
        Ok(if self.first_done { env[n..].to_vec() } else { env[..n].to_vec() })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_expert_visits_both_goals_in_order() {
        for dims in [2, 8] {
            let task = ParticleTask { dims };
            let mut env = ParticleEnv::new(task);
            let mut expert = ParticleExpert::new(task);
            let mut wins = 0;
            for seed in 0..20 {
                let mut obs = env.reset(seed).expect("reset");
                expert.reset();
                let mut first_at = None;
                loop {
                    let a = expert.act(&obs).expect("act");
                    let s = env.step(&a).expect("step");
                    if s.reward >= 1 && first_at.is_none() {
                        first_at = Some(env.steps);
                    }
                    obs = s.obs;
                    if s.terminated {
                        wins += 1;
                        break;
                    }
                    if s.truncated {
                        break;
                    }
                }
            }
            assert_eq!(wins, 20, "the expert solves every episode at N = {dims}");
        }
    }

    #[test]
    fn holding_still_reaches_nothing() {
        let task = ParticleTask { dims: 2 };
        let mut env = ParticleEnv::new(task);
        let obs = env.reset(3).expect("reset");
        let hold: Vec<f32> = obs.state[..2].to_vec();
        let mut last = None;
        for _ in 0..PARTICLE_STEPS {
            last = Some(env.step(&hold).expect("step"));
        }
        let last = last.expect("stepped");
        assert!(last.truncated && !last.terminated && last.reward == 0);
        assert!(env.step(&[0.5]).is_err(), "a wrong-sized action is an error");
    }
}
