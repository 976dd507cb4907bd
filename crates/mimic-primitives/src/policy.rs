//! Movement primitives as closed-loop policies for the ALOHA tasks, evaluated by the same code
//! as the neural policies.
//!
//! [`ProMpPolicy`]: a ProMP over the 14 joint targets of whole demonstrations, learned jointly
//! with the objects' initial positions as context; at the first step of an episode it conditions
//! on the observed object positions and then plays the conditioned mean trajectory. With several
//! components (a mixture of ProMPs, [`crate::mixture`]) it first picks the component the
//! observed objects make most probable, then conditions that one.

use std::path::Path;

use nalgebra::{DMatrix, DVector};
use serde_json::{Value, json};

use mimic_core::policy::{Action, Observation, Policy, PolicyError};

use crate::control::{DiscreteSystem, gains_discrete, identify_servos};
use crate::mixture::{MixtureOptions, ProMpMixture};
use crate::promp::{Bases, ProMp, ProMpError};

/// The context a ProMP policy conditions on: the (x, y) of each object's free joint in the
/// environment state (7 values per object: position then quaternion).
pub fn object_context(environment_state: &[f32]) -> Vec<f64> {
    environment_state
        .chunks(7)
        .filter(|c| c.len() == 7)
        .flat_map(|c| [f64::from(c[0]), f64::from(c[1])])
        .collect()
}

/// Writes `v` to `path` through a temporary file and a rename, so a reader never sees half a model.
fn write_json_atomically(path: &Path, v: &Value) -> std::io::Result<()> {
    let tmp = path.with_extension("json.tmp");
    std::fs::write(&tmp, v.to_string())?;
    std::fs::rename(tmp, path)
}

/// Reads a JSON model file, naming the file in errors.
fn read_json(path: &Path) -> Result<Value, String> {
    let text = std::fs::read_to_string(path).map_err(|e| format!("{}: {e}", path.display()))?;
    serde_json::from_str(&text).map_err(|e| format!("{}: not valid JSON: {e}", path.display()))
}

/// A ProMP playing whole episodes of `steps` control steps.
#[derive(Debug, Clone)]
pub struct ProMpPolicy {
    promp: ProMp,
    /// A mixture of two or more ProMPs (`None`: the one ProMP `promp`).
    mixture: Option<ProMpMixture>,
    steps: usize,
    context_variance: f64,
    plan: Vec<Action>,
    t: usize,
    /// The component this episode's plan came from (a mixture only).
    chosen: Option<usize>,
    /// The ProMP over the arm joints' measured positions and the joints' identified dynamics,
    /// for `control = StochasticFeedback`.
    feedback: Option<Feedback>,
    control: Control,
    /// This episode's feedback law, one `(K, k)` per step.
    law: Vec<(DMatrix<f64>, DVector<f64>)>,
    /// Steps ahead the feedback law aims the ProMP's distribution at, and its covariance loading.
    horizon: usize,
    reg: f64,
}

/// How a ProMP policy acts.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum Control {
    /// Play the (conditioned) mean trajectory of the actions.
    #[default]
    Mean,
    /// The ProMP's feedback controller on the arm joints: at each step the command
    /// `u = K_t q + k_t` from the measured positions (its noise term left out) whose closed
    /// loop on the joints' identified servos keeps the ProMP's distribution over measured
    /// positions ([`crate::control`]); the grippers play the mean.
    StochasticFeedback,
}

impl Control {
    /// Parses `mean` or `stochastic_feedback`.
    pub fn parse(s: &str) -> Result<Self, String> {
        match s {
            "mean" => Ok(Self::Mean),
            "stochastic_feedback" => Ok(Self::StochasticFeedback),
            other => Err(format!("unknown control `{other}` (known: mean, stochastic_feedback)")),
        }
    }
}

/// What the feedback controller needs: which joints it drives, the ProMP over their measured
/// positions (with the same context as the actions'), and their dynamics over one step.
#[derive(Debug, Clone)]
pub struct Feedback {
    /// Indices into the state and the action.
    pub joints: Vec<usize>,
    /// The ProMP over `q` of those joints.
    pub promp: ProMp,
    /// `q_{t+1} = Phi q_t + Gamma u_t + c` of those joints (first-order servos).
    pub system: DiscreteSystem,
    /// Seconds per control step.
    pub dt: f64,
}

/// The feedback law's default diagonal loading of the state covariance (rad^2), as
/// `policy.feedback_reg`.
const FEEDBACK_REG: f64 = 0.1;

impl ProMpPolicy {
    /// Learns from episodes: each `(actions, initial environment state)`, all `steps` long or
    /// aligned by phase. `object_context` learns the objects' positions as context;
    /// `components` > 1 learns a mixture of that many ProMPs (0: as many as BIC prefers).
    pub fn learn(episodes: &[(Vec<Vec<f32>>, Vec<f32>)], n_basis: usize, ridge: f64, object_context_on: bool, components: usize) -> Result<Self, ProMpError> {
        let steps = episodes.iter().map(|e| e.0.len()).max().unwrap_or(0);
        let demos: Vec<(Vec<f64>, Vec<Vec<f64>>)> = episodes
            .iter()
            .map(|(a, _)| {
                let t = (0..a.len()).map(|i| i as f64).collect();
                let y = a.iter().map(|v| v.iter().map(|&x| f64::from(x)).collect()).collect();
                (t, y)
            })
            .collect();
        let contexts: Vec<Vec<f64>> = episodes.iter().map(|(_, env)| object_context(env)).collect();
        let contexts = object_context_on.then_some(contexts.as_slice());
        if components == 1 {
            let promp = ProMp::learn(n_basis, &demos, contexts, ridge, None)?;
            return Ok(Self { promp, mixture: None, steps, context_variance: 1e-6, plan: Vec::new(), t: 0, chosen: None, feedback: None, control: Control::Mean, law: Vec::new(), horizon: 10, reg: FEEDBACK_REG });
        }
        let m = ProMpMixture::learn(n_basis, &demos, contexts, ridge, None, &MixtureOptions { components, ..MixtureOptions::default() })?;
        let promp = m.components[0].clone();
        let mixture = (m.components.len() > 1).then_some(m);
        Ok(Self { promp, mixture, steps, context_variance: 1e-6, plan: Vec::new(), t: 0, chosen: None, feedback: None, control: Control::Mean, law: Vec::new(), horizon: 10, reg: FEEDBACK_REG })
    }

    /// Learns what the feedback controller needs from the same episodes: each
    /// `(measured states, actions, initial environment state)`; `joints` are the state/action
    /// indices it drives (the arms: every joint but the grippers), `dt` the control step.
    pub fn learn_feedback(&mut self, episodes: &[(Vec<Vec<f32>>, Vec<Vec<f32>>, Vec<f32>)], joints: &[usize], dt: f64, ridge: f64) -> Result<(), ProMpError> {
        let pick = |rows: &[Vec<f32>]| -> Result<Vec<Vec<f64>>, ProMpError> {
            rows.iter().map(|r| joints.iter().map(|&j| r.get(j).map(|&x| f64::from(x)).ok_or_else(|| ProMpError::Bad(format!("joint {j} is not in a row of {} values", r.len())))).collect()).collect()
        };
        let mut demos = Vec::new();
        let mut trajectories = Vec::new();
        for (states, actions, _) in episodes {
            let q = pick(states)?;
            demos.push(((0..q.len()).map(|i| i as f64).collect::<Vec<f64>>(), q.clone()));
            trajectories.push((q, pick(actions)?));
        }
        let contexts: Vec<Vec<f64>> = episodes.iter().map(|(_, _, env)| object_context(env)).collect();
        let contexts = (self.promp.contexts > 0).then_some(contexts.as_slice());
        let promp = ProMp::learn(self.promp.bases.len(), &demos, contexts, ridge, None)?;
        let system = identify_servos(&trajectories)?;
        self.feedback = Some(Feedback { joints: joints.to_vec(), promp, system, dt });
        Ok(())
    }

    /// The feedback controller's settings: the steps ahead its law aims the ProMP's
    /// distribution at (at least 1; one step is the deadbeat law), and the diagonal loading of
    /// the state covariance before the law inverts it (rad^2; the ProMP's own covariance
    /// alone is far narrower than the servo's tracking error, see docs/primitives.md).
    pub fn set_feedback(&mut self, horizon: usize, reg: f64) {
        self.horizon = horizon.max(1);
        self.reg = reg;
    }

    /// Chooses how the policy acts; the feedback controller needs a model learned with it and
    /// one component.
    pub fn set_control(&mut self, control: Control) -> Result<(), String> {
        if control == Control::StochasticFeedback {
            if self.mixture.is_some() {
                return Err("control = \"stochastic_feedback\" drives one ProMP (components = 1), not a mixture".into());
            }
            if self.feedback.is_none() {
                return Err("this ProMP was learned without the feedback controller's model (retrain it: `mimic train` learns it)".into());
            }
        }
        self.control = control;
        Ok(())
    }

    /// The feedback law of an episode whose objects start at `environment_state`: one `(K, k)`
    /// per step.
    fn feedback_law(&self, environment_state: Option<&[f32]>) -> Result<Vec<(DMatrix<f64>, DVector<f64>)>, ProMpError> {
        let f = self.feedback.as_ref().ok_or_else(|| ProMpError::Bad("no feedback model".into()))?;
        let p = if f.promp.contexts > 0 {
            let env = environment_state.ok_or_else(|| ProMpError::Bad("the ProMP needs the environment state".into()))?;
            f.promp.condition_on_context(&object_context(env), self.context_variance)?
        } else {
            f.promp.clone()
        };
        let last = (self.steps.max(2) - 1) as f64;
        let duration = last * f.dt;
        // Each step's law is the one that brings the ProMP's distribution `horizon` steps ahead
        // under the command held that long (one step ahead would be a deadbeat law, whose gains
        // a servo with inertia cannot follow); the command is re-computed every step.
        let held: Vec<DiscreteSystem> = (0..=self.horizon).map(|h| f.system.held_for(h)).collect();
        (0..self.steps)
            .map(|t| {
                let h = self.horizon.min(self.steps - 1 - t.min(self.steps - 1)).max(1);
                let g = gains_discrete(&p, &held[h], t as f64 / last, (t + h) as f64 / last, duration, self.reg)?;
                Ok((g.k, g.feedforward))
            })
            .collect()
    }

    /// The number of components (1 for one ProMP).
    pub fn components(&self) -> usize {
        self.mixture.as_ref().map_or(1, |m| m.components.len())
    }

    /// The component the objects at `environment_state` make most probable (by the priors
    /// alone without a context; 0 for one ProMP).
    pub fn component_for(&self, environment_state: Option<&[f32]>) -> Result<usize, ProMpError> {
        let Some(m) = &self.mixture else { return Ok(0) };
        let post = match environment_state.filter(|_| self.promp.contexts > 0) {
            Some(env) => m.posterior_given_context(&object_context(env), self.context_variance)?,
            None => m.priors.clone(),
        };
        Ok((0..post.len()).max_by(|&a, &b| post[a].total_cmp(&post[b])).unwrap_or(0))
    }

    /// The action trajectory for an episode whose objects start at `environment_state`.
    pub fn plan_for(&self, environment_state: Option<&[f32]>) -> Result<Vec<Action>, ProMpError> {
        let promp = match &self.mixture {
            Some(m) => &m.components[self.component_for(environment_state)?],
            None => &self.promp,
        };
        let p = if promp.contexts > 0 {
            let env = environment_state.ok_or_else(|| ProMpError::Bad("the ProMP needs the environment state".into()))?;
            let c = object_context(env);
            promp.condition_on_context(&c, self.context_variance)?
        } else {
            promp.clone()
        };
        let last = (self.steps.max(2) - 1) as f64;
        let phases: Vec<f64> = (0..self.steps).map(|i| i as f64 / last).collect();
        Ok(p.mean_trajectory(&phases).into_iter().map(|v| v.into_iter().map(|x| x as f32).collect()).collect())
    }

    /// Writes the model as JSON (atomically: temp file + rename).
    pub fn save(&self, path: &Path) -> std::io::Result<()> {
        let p = &self.promp;
        let mut v = json!({
            "kind": "promp",
            "dims": p.dims,
            "contexts": p.contexts,
            "n_basis": p.bases.len(),
            "noise": p.noise,
            "steps": self.steps,
            "mean": p.mean.as_slice(),
            "cov_row_major": p.cov.transpose().as_slice(),
        });
        if let Some(m) = &self.mixture {
            v["components"] = m.priors.iter().zip(&m.components).map(|(prior, c)| json!({"prior": prior, "mean": c.mean.as_slice(), "cov_row_major": c.cov.transpose().as_slice()})).collect();
        }
        if let Some(f) = &self.feedback {
            v["feedback"] = json!({
                "joints": f.joints,
                "dt": f.dt,
                "mean": f.promp.mean.as_slice(),
                "cov_row_major": f.promp.cov.transpose().as_slice(),
                "noise": f.promp.noise,
                "phi_row_major": f.system.phi.transpose().as_slice(),
                "gamma_row_major": f.system.gamma.transpose().as_slice(),
                "c": f.system.c.as_slice(),
            });
        }
        write_json_atomically(path, &v)
    }

    /// Reads a model written by [`Self::save`].
    pub fn load(path: &Path) -> Result<Self, String> {
        let v = read_json(path)?;
        let err = |k: &str| format!("{}: missing or bad `{k}`", path.display());
        let num = |k: &str| v.get(k).and_then(Value::as_u64).map(|x| x as usize).ok_or_else(|| err(k));
        let (dims, contexts, n_basis, steps) = (num("dims")?, num("contexts")?, num("n_basis")?, num("steps")?);
        let noise = v.get("noise").and_then(Value::as_f64).unwrap_or(1e-12);
        let k = dims.checked_mul(n_basis).and_then(|w| w.checked_add(contexts)).ok_or_else(|| format!("{}: sizes too large", path.display()))?;
        let gaussian = |at: &Value, what: &str| -> Result<ProMp, String> {
            let floats = |key: &str| -> Result<Vec<f64>, String> {
                let bad = || format!("{}: {what}missing or bad `{key}`", path.display());
                at.get(key).and_then(Value::as_array).ok_or_else(bad)?.iter().map(|x| x.as_f64().ok_or_else(bad)).collect()
            };
            let (mean, cov) = (floats("mean")?, floats("cov_row_major")?);
            if mean.len() != k || Some(cov.len()) != k.checked_mul(k) {
                return Err(format!("{}: {what}sizes disagree ({} mean values, {} covariance values for {k})", path.display(), mean.len(), cov.len()));
            }
            Ok(ProMp { dims, contexts, bases: Bases::new(n_basis), mean: DVector::from_vec(mean), cov: DMatrix::from_row_slice(k, k, &cov), noise })
        };
        let promp = gaussian(&v, "")?;
        let mut mixture = None;
        if let Some(list) = v.get("components") {
            let (mut priors, mut components) = (Vec::new(), Vec::new());
            for (i, c) in list.as_array().ok_or_else(|| err("components"))?.iter().enumerate() {
                priors.push(c.get("prior").and_then(Value::as_f64).filter(|p| *p > 0.0 && *p <= 1.0).ok_or_else(|| err(&format!("components[{i}].prior")))?);
                components.push(gaussian(c, &format!("components[{i}]: "))?);
            }
            // What EM recorded while learning (the likelihood trace, the demos' components) is
            // not kept in the model file.
            mixture = (components.len() > 1).then_some(ProMpMixture { components, priors, log_likelihood: Vec::new(), assignment: Vec::new() });
        }
        let mut feedback = None;
        if let Some(f) = v.get("feedback") {
            let joints: Vec<usize> = f.get("joints").and_then(Value::as_array).ok_or_else(|| err("feedback.joints"))?.iter().map(|j| j.as_u64().map(|j| j as usize).filter(|&j| j < dims).ok_or_else(|| err("feedback.joints"))).collect::<Result<_, _>>()?;
            let n = joints.len();
            let floats = |key: &str, len: usize| -> Result<Vec<f64>, String> {
                let bad = || err(&format!("feedback.{key}"));
                let xs: Vec<f64> = f.get(key).and_then(Value::as_array).ok_or_else(bad)?.iter().map(|x| x.as_f64().ok_or_else(bad)).collect::<Result<_, _>>()?;
                if xs.len() == len { Ok(xs) } else { Err(format!("{}: feedback.{key} holds {} values, not {len}", path.display(), xs.len())) }
            };
            let kf = n * n_basis + contexts;
            let promp = ProMp {
                dims: n,
                contexts,
                bases: Bases::new(n_basis),
                mean: DVector::from_vec(floats("mean", kf)?),
                cov: DMatrix::from_row_slice(kf, kf, &floats("cov_row_major", kf * kf)?),
                noise: f.get("noise").and_then(Value::as_f64).unwrap_or(1e-12),
            };
            let system = DiscreteSystem {
                phi: DMatrix::from_row_slice(n, n, &floats("phi_row_major", n * n)?),
                gamma: DMatrix::from_row_slice(n, n, &floats("gamma_row_major", n * n)?),
                c: DVector::from_vec(floats("c", n)?),
            };
            let dt = f.get("dt").and_then(Value::as_f64).filter(|d| *d > 0.0).ok_or_else(|| err("feedback.dt"))?;
            feedback = Some(Feedback { joints, promp, system, dt });
        }
        Ok(Self { promp, mixture, steps, context_variance: 1e-6, plan: Vec::new(), t: 0, chosen: None, feedback, control: Control::Mean, law: Vec::new(), horizon: 10, reg: FEEDBACK_REG })
    }
}

impl Policy for ProMpPolicy {
    fn name(&self) -> String {
        match self.components() {
            1 if self.control == Control::StochasticFeedback => format!("promp ({} bases, {} context values, stochastic feedback on {} joints)", self.promp.bases.len(), self.promp.contexts, self.feedback.as_ref().map_or(0, |f| f.joints.len())),
            1 => format!("promp ({} bases, {} context values)", self.promp.bases.len(), self.promp.contexts),
            k => format!("promp mixture ({k} components, {} bases, {} context values)", self.promp.bases.len(), self.promp.contexts),
        }
    }

    fn reset(&mut self) {
        self.plan.clear();
        self.t = 0;
        self.chosen = None;
        self.law.clear();
    }

    fn episode_mode(&self) -> Option<usize> {
        self.chosen
    }

    fn act(&mut self, obs: &Observation) -> Result<Action, PolicyError> {
        if self.plan.is_empty() {
            if self.mixture.is_some() {
                self.chosen = Some(self.component_for(obs.environment_state.as_deref()).map_err(|e| PolicyError(e.to_string()))?);
            }
            self.plan = self.plan_for(obs.environment_state.as_deref()).map_err(|e| PolicyError(e.to_string()))?;
            if self.plan.is_empty() {
                return Err(PolicyError("the ProMP plans no steps".into()));
            }
        }
        let t = self.t.min(self.plan.len() - 1);
        let mut a = self.plan[t].clone();
        if self.control == Control::StochasticFeedback {
            if self.law.is_empty() {
                self.law = self.feedback_law(obs.environment_state.as_deref()).map_err(|e| PolicyError(e.to_string()))?;
            }
            let f = self.feedback.as_ref().ok_or_else(|| PolicyError("no feedback model".into()))?;
            let q = DVector::from_iterator(f.joints.len(), f.joints.iter().map(|&j| obs.state.get(j).map_or(f64::NAN, |&x| f64::from(x))));
            if q.iter().any(|x| !x.is_finite()) {
                return Err(PolicyError(format!("the state has {} values; the feedback controller reads joints {:?}", obs.state.len(), f.joints)));
            }
            let (k, ff) = &self.law[t.min(self.law.len() - 1)];
            let u = k * &q + ff;
            for (i, &j) in f.joints.iter().enumerate() {
                a[j] = u[i] as f32;
            }
        }
        self.t += 1;
        Ok(a)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Episodes whose trajectory depends linearly on the object's x: the conditioned plan follows.
    #[test]
    fn conditions_on_the_object_and_round_trips() {
        let episodes: Vec<(Vec<Vec<f32>>, Vec<f32>)> = (0..8)
            .map(|i| {
                let x = 0.02 * i as f32;
                let env = vec![x, 0.5, 0.05, 1.0, 0.0, 0.0, 0.0];
                let acts = (0..50).map(|t| {
                    let s = t as f32 / 49.0;
                    vec![x * s, (s * 3.0).sin(), 1.0 - s]
                }).collect();
                (acts, env)
            })
            .collect();
        let p = ProMpPolicy::learn(&episodes, 12, 1e-8, true, 1).expect("learns");
        let plan = p.plan_for(Some(&[0.11, 0.5, 0.05, 1.0, 0.0, 0.0, 0.0])).expect("plans");
        assert_eq!(plan.len(), 50);
        assert!((plan[49][0] - 0.11).abs() < 5e-3, "{:?}", plan[49]);
        assert!((plan[25][1] - (25.0f32 / 49.0 * 3.0).sin()).abs() < 1e-2);
        let dir = std::env::temp_dir().join(format!("mimic-promp-{}", std::process::id()));
        std::fs::create_dir_all(&dir).expect("dir");
        let f = dir.join("model.json");
        p.save(&f).expect("save");
        let q = ProMpPolicy::load(&f).expect("load");
        assert_eq!(q.plan_for(Some(&[0.11, 0.5, 0.05, 1.0, 0.0, 0.0, 0.0])).expect("plans"), plan);
        std::fs::write(&f, "{}").expect("w");
        assert!(ProMpPolicy::load(&f).expect_err("bad").contains("model.json"));
        std::fs::remove_dir_all(&dir).ok();
        assert_eq!(object_context(&[1.0, 2.0, 3.0, 1.0, 0.0, 0.0, 0.0, 4.0, 5.0, 6.0, 1.0, 0.0, 0.0, 0.0]), vec![1.0, 2.0, 4.0, 5.0]);
    }

    /// Two ways, by where the object is (near the centre: over the top; far out: underneath), a
    /// rule no linear map of the context holds: the mixture picks the way, one ProMP averages.
    #[test]
    fn a_mixture_picks_the_way_the_object_calls_for_and_round_trips() {
        let episodes: Vec<(Vec<Vec<f32>>, Vec<f32>)> = (0..16)
            .map(|i| {
                let x = -0.2 + 0.4 * i as f32 / 15.0;
                let side = if x.abs() < 0.1 { 1.0 } else { -1.0 };
                let env = vec![x, 0.5, 0.05, 1.0, 0.0, 0.0, 0.0];
                let acts = (0..40).map(|t| vec![side * (std::f32::consts::PI * t as f32 / 39.0).sin(), x]).collect();
                (acts, env)
            })
            .collect();
        let at = |x: f32| [x, 0.5, 0.05, 1.0, 0.0, 0.0, 0.0];
        let single = ProMpPolicy::learn(&episodes, 8, 1e-8, true, 1).expect("learns");
        let mixture = ProMpPolicy::learn(&episodes, 8, 1e-8, true, 2).expect("learns");
        assert_eq!(mixture.components(), 2);
        let mid = |p: &ProMpPolicy, x: f32| p.plan_for(Some(&at(x))).expect("plans")[20][0];
        assert!(mid(&mixture, 0.0) > 0.9 && mid(&mixture, 0.19) < -0.9, "{} {}", mid(&mixture, 0.0), mid(&mixture, 0.19));
        assert!(mid(&single, 0.0).abs() < 0.9 || mid(&single, 0.19).abs() < 0.9, "one ProMP cannot hold both ways");
        let dir = std::env::temp_dir().join(format!("mimic-promp-mix-{}", std::process::id()));
        std::fs::create_dir_all(&dir).expect("dir");
        let f = dir.join("model.json");
        mixture.save(&f).expect("save");
        let back = ProMpPolicy::load(&f).expect("load");
        assert_eq!(back.plan_for(Some(&at(0.19))).expect("plans"), mixture.plan_for(Some(&at(0.19))).expect("plans"));
        assert!(back.name().contains("2 components"), "{}", back.name());
        std::fs::remove_dir_all(&dir).ok();
    }
}

/// A DMP policy: at reset, the demonstration whose objects were nearest is chosen and replayed by
/// its DMP from the robot's current state; with `adapt_goal`, the goal moves with the objects
/// through a linear map from object positions to final targets fitted over all demonstrations.
#[derive(Debug, Clone)]
pub struct DmpPolicy {
    demos: Vec<(Vec<Vec<f32>>, Vec<f64>)>,
    /// One fitted DMP per demonstration (its actions at the 50 Hz control rate).
    dmps: Vec<crate::dmp::Dmp>,
    cfg: crate::dmp::DmpConfig,
    /// `(targets x (contexts + 1))`: final targets as an affine function of the context.
    goal_map: Option<DMatrix<f64>>,
    plan: Vec<Action>,
    t: usize,
}

impl DmpPolicy {
    /// Keeps the episodes (actions and initial environment state).
    pub fn learn(episodes: &[(Vec<Vec<f32>>, Vec<f32>)], n_weights: usize, adapt_goal: bool) -> Result<Self, String> {
        if episodes.is_empty() {
            return Err("no episodes".into());
        }
        let demos = episodes.iter().map(|(a, env)| (a.clone(), object_context(env))).collect();
        Self::from_demos(demos, n_weights, adapt_goal)
    }

    /// Fits each demonstration's DMP and, with `adapt_goal`, the goal map.
    fn from_demos(demos: Vec<(Vec<Vec<f32>>, Vec<f64>)>, n_weights: usize, adapt_goal: bool) -> Result<Self, String> {
        let cfg = crate::dmp::DmpConfig { n_weights, ..crate::dmp::DmpConfig::default() };
        let dmps = demos
            .iter()
            .map(|(actions, _)| {
                let y: Vec<Vec<f64>> = actions.iter().map(|v| v.iter().map(|&x| f64::from(x)).collect()).collect();
                crate::dmp::Dmp::imitate(&cfg, &control_times(actions.len()), &y).map_err(|e| e.to_string())
            })
            .collect::<Result<_, _>>()?;
        let goal_map = if adapt_goal { Some(fit_goal_map(&demos)?) } else { None };
        Ok(Self { demos, dmps, cfg, goal_map, plan: Vec::new(), t: 0 })
    }

    /// The plan for an episode whose objects start at `environment_state`, from `state`.
    pub fn plan_for(&self, environment_state: &[f32], state: &[f32]) -> Result<Vec<Action>, String> {
        let c = object_context(environment_state);
        let (nearest, (actions, _)) = self
            .demos
            .iter()
            .enumerate()
            .min_by(|a, b| dist(&a.1.1, &c).total_cmp(&dist(&b.1.1, &c)))
            .ok_or("no demonstrations")?;
        let dmp = &self.dmps[nearest];
        let t = control_times(actions.len());
        let goal = match &self.goal_map {
            Some(m) => {
                let mut x = DVector::from_vec(c.clone());
                x = x.push(1.0);
                (m * x).iter().copied().collect()
            }
            None => dmp.goal.clone(),
        };
        let start: Vec<f64> = if state.len() == dmp.start.len() { state.iter().map(|&x| f64::from(x)).collect() } else { dmp.start.clone() };
        Ok(dmp.rollout(&t, &start, &goal, 1.0).into_iter().map(|v| v.into_iter().map(|x| x as f32).collect()).collect())
    }

    /// Writes the demonstrations and settings as JSON (atomically).
    pub fn save(&self, path: &Path) -> std::io::Result<()> {
        let v = json!({
            "kind": "dmp",
            "n_weights": self.cfg.n_weights,
            "adapt_goal": self.goal_map.is_some(),
            "demos": self.demos.iter().map(|(a, c)| json!({ "actions": a, "context": c })).collect::<Vec<_>>(),
        });
        write_json_atomically(path, &v)
    }

    /// Reads a model written by [`Self::save`].
    pub fn load(path: &Path) -> Result<Self, String> {
        let v = read_json(path)?;
        let bad = |k: &str| format!("{}: missing or bad `{k}`", path.display());
        let n_weights = v.get("n_weights").and_then(Value::as_u64).ok_or_else(|| bad("n_weights"))? as usize;
        let adapt = v.get("adapt_goal").and_then(Value::as_bool).ok_or_else(|| bad("adapt_goal"))?;
        let mut episodes = Vec::new();
        for d in v.get("demos").and_then(Value::as_array).ok_or_else(|| bad("demos"))? {
            let actions: Vec<Vec<f32>> = d
                .get("actions")
                .and_then(Value::as_array)
                .ok_or_else(|| bad("actions"))?
                .iter()
                .map(|row| row.as_array().map(|r| r.iter().filter_map(Value::as_f64).map(|x| x as f32).collect()).ok_or_else(|| bad("actions")))
                .collect::<Result<_, _>>()?;
            let ctx: Vec<f64> = d.get("context").and_then(Value::as_array).ok_or_else(|| bad("context"))?.iter().filter_map(Value::as_f64).collect();
            episodes.push((actions, ctx));
        }
        Self::from_demos(episodes, n_weights, adapt)
    }
}

/// Times of `n` control steps at 50 Hz.
fn control_times(n: usize) -> Vec<f64> {
    (0..n).map(|i| i as f64 * 0.02).collect()
}

fn dist(a: &[f64], b: &[f64]) -> f64 {
    a.iter().zip(b).map(|(x, y)| (x - y).powi(2)).sum()
}

/// Least squares (ridge 1e-6) of final targets on `[context, 1]`.
fn fit_goal_map(demos: &[(Vec<Vec<f32>>, Vec<f64>)]) -> Result<DMatrix<f64>, String> {
    let k = demos[0].1.len() + 1;
    let d = demos[0].0.last().map(Vec::len).ok_or("an empty demonstration")?;
    let x = DMatrix::from_fn(demos.len(), k, |i, j| if j + 1 == k { 1.0 } else { demos[i].1[j] });
    let y = DMatrix::from_fn(demos.len(), d, |i, j| f64::from(demos[i].0.last().map(|v| v[j]).unwrap_or(0.0)));
    let a = x.transpose() * &x + DMatrix::identity(k, k) * 1e-6;
    let sol = a.cholesky().ok_or("singular goal regression")?.solve(&(x.transpose() * y));
    Ok(sol.transpose())
}

impl Policy for DmpPolicy {
    fn name(&self) -> String {
        format!("dmp (nearest of {} demos, {} weights{})", self.demos.len(), self.cfg.n_weights, if self.goal_map.is_some() { ", goal-adapted" } else { "" })
    }

    fn reset(&mut self) {
        self.plan.clear();
        self.t = 0;
    }

    fn act(&mut self, obs: &Observation) -> Result<Action, PolicyError> {
        if self.plan.is_empty() {
            let env = obs.environment_state.as_deref().ok_or_else(|| PolicyError("the DMP policy needs the environment state".into()))?;
            self.plan = self.plan_for(env, &obs.state).map_err(PolicyError)?;
            if self.plan.is_empty() {
                return Err(PolicyError("the DMP plans no steps".into()));
            }
        }
        let a = self.plan[self.t.min(self.plan.len() - 1)].clone();
        self.t += 1;
        Ok(a)
    }
}

