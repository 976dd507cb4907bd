//! Explicit BC: the model ([`model`]) and the policy that acts with it.

pub mod model;

use std::path::Path;

use burn::tensor::{Tensor, TensorData};
use mimic_core::chunking::{ActionQueue, TemporalEnsembler};
use mimic_core::config::BcPolicy as BcConfig;
use mimic_core::normalize::Normalizer;
use mimic_core::policy::{Action, Observation, Policy, PolicyError};

use crate::data::{ACTION, Features, observation_vector, values};
use crate::error::Result;
pub use model::BcModel;

/// An explicit BC policy ready to act.
#[derive(Debug)]
pub struct BcPolicy {
    model: BcModel,
    norm: Normalizer,
    features: Features,
    executor: Executor,
    name: String,
}

/// How a chunk becomes actions: a queue of the first `n_action_steps`, or temporal ensembling.
#[derive(Debug)]
enum Executor {
    Queue(ActionQueue),
    Ensemble(TemporalEnsembler),
}

impl BcPolicy {
    /// Wraps a trained model (moved to the inference device).
    pub fn new(model: &BcModel, cfg: &BcConfig, norm: Normalizer, features: Features) -> Self {
        let head = match cfg.head {
            mimic_core::config::BcHead::Deterministic => "mlp".to_string(),
            mimic_core::config::BcHead::Gaussian => "gaussian".to_string(),
            mimic_core::config::BcHead::Mixture(m) => format!("mdn{m}"),
        };
        let kind = if cfg.hidden.is_empty() { "linear".to_string() } else { head };
        let (k, a) = (features.chunk, features.action_dim);
        let executor = match cfg.temporal_ensemble_coeff {
            Some(m) => Executor::Ensemble(TemporalEnsembler::new(m as f32, k, a)),
            None => Executor::Queue(ActionQueue::new(k, a, cfg.n_action_steps.min(k).max(1))),
        };
        Self { model: burn::module::Module::valid(model), norm, features, executor, name: format!("bc-{kind}") }
    }

    /// Loads a checkpoint folder written by training.
    pub fn load(dir: &Path, cfg: &BcConfig) -> Result<Self> {
        let (norm, features) = crate::checkpoint::read_common(dir)?;
        let model = BcModel::new(cfg, &features, &crate::inference_device());
        let model = crate::trainer::load_weights(model, &dir.join(crate::trainer::WEIGHTS))?;
        Ok(Self::new(&model, cfg, norm, features))
    }

    /// The unnormalized action chunk for one observation: `chunk` actions.
    pub fn predict_chunk(&self, obs: &Observation) -> Result<Vec<Vec<f32>>> {
        let x = observation_vector(&self.norm, &self.features, &obs.state, obs.environment_state.as_deref())?;
        let device = crate::inference_device();
        let t = Tensor::<2>::from_data(TensorData::new(x, [1, self.features.obs_dim()]), &device);
        let mut out = values(self.model.predict(t));
        self.norm.get(ACTION)?.unnormalize(&mut out);
        Ok(out.chunks(self.features.action_dim).map(<[f32]>::to_vec).collect())
    }
}

impl Policy for BcPolicy {
    fn name(&self) -> String {
        self.name.clone()
    }

    fn reset(&mut self) {
        match &mut self.executor {
            Executor::Queue(q) => q.reset(),
            Executor::Ensemble(e) => e.reset(),
        }
    }

    fn act(&mut self, obs: &Observation) -> std::result::Result<Action, PolicyError> {
        let perr = |e: &dyn std::fmt::Display| PolicyError(e.to_string());
        let needs = match &self.executor {
            Executor::Queue(q) => q.needs_chunk(),
            Executor::Ensemble(_) => true,
        };
        let flat = if needs { self.predict_chunk(obs).map_err(|e| perr(&e))?.concat() } else { Vec::new() };
        match &mut self.executor {
            Executor::Ensemble(e) => e.update(&flat).map_err(|e| perr(&e)),
            Executor::Queue(q) => {
                if needs {
                    q.push_chunk(&flat).map_err(|e| perr(&e))?;
                }
                q.pop().ok_or_else(|| PolicyError("the model returned an empty chunk".into()))
            }
        }
    }

    fn chunk(&mut self, obs: &Observation) -> std::result::Result<Option<Vec<Action>>, PolicyError> {
        self.predict_chunk(obs).map(Some).map_err(|e| PolicyError(e.to_string()))
    }
}
