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
use crate::weights::{Holds, SizeCheck, TensorHeader};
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
        let kind = if features.cameras.is_empty() { kind } else { format!("{}-{kind}", cfg.trunk) };
        let (k, a) = (features.chunk, features.action_dim);
        let executor = match cfg.temporal_ensemble_coeff {
            Some(m) => Executor::Ensemble(TemporalEnsembler::new(m as f32, k, a)),
            None => Executor::Queue(ActionQueue::new(k, a, cfg.n_action_steps.min(k).max(1))),
        };
        Self { model: burn::module::Module::valid(model), norm, features, executor, name: format!("bc-{kind}") }
    }

    /// Loads a checkpoint folder written by training (`cfg` read from its `config.toml`). The
    /// hidden widths are checked against the shapes the weights file holds before the model is
    /// built.
    pub fn load(dir: &Path, cfg: &BcConfig) -> Result<Self> {
        let (norm, features) = crate::checkpoint::read_common(dir)?;
        let weights = dir.join(crate::trainer::WEIGHTS);
        TensorHeader::open(&weights)?.check(&size_checks(cfg, &dir.join("config.toml")))?;
        let model = BcModel::new(cfg, &features, &crate::inference_device());
        let model = crate::trainer::load_weights(model, &weights)?;
        Ok(Self::new(&model, cfg, norm, features))
    }

    /// The unnormalized action chunk for one observation: `chunk` actions.
    pub fn predict_chunk(&self, obs: &Observation) -> Result<Vec<Vec<f32>>> {
        let x = observation_vector(&self.norm, &self.features, &obs.state, obs.environment_state.as_deref())?;
        let device = crate::inference_device();
        let t = Tensor::<2>::from_data(TensorData::new(x, [1, self.features.obs_dim()]), &device);
        let mut images = Vec::with_capacity(self.features.cameras.len());
        for key in &self.features.cameras {
            let name = key.strip_prefix("observation.images.").unwrap_or(key);
            let img = obs.images.get(name).ok_or_else(|| crate::PoliciesError::Config(format!("the policy reads camera `{name}`, which the observation lacks")))?;
            let (h, w) = (img.height as usize, img.width as usize);
            if let Some([eh, ew]) = self.features.image_size.filter(|s| *s != [h, w]) {
                return Err(crate::PoliciesError::Config(format!("camera `{name}`: {h}x{w} frames, the policy was trained on {eh}x{ew}")));
            }
            let mut chw = vec![0f32; 3 * h * w];
            for (i, px) in img.pixels.chunks_exact(3).enumerate().take(h * w) {
                for c in 0..3 {
                    chw[c * h * w + i] = f32::from(px[c]) / 255.0;
                }
            }
            images.push(Tensor::<4>::from_data(TensorData::new(chw, [1, 3, h, w]), &device));
        }
        let mut out = values(self.model.predict(t, &images));
        self.norm.get(ACTION)?.unnormalize(&mut out);
        Ok(out.chunks(self.features.action_dim).map(<[f32]>::to_vec).collect())
    }
}

/// The sizes of `cfg` (read from `origin`) that a BC weights file shows: each hidden width is
/// the output width of its layer `mlp.layers.{i}` (burn layout `[in, out]`).
pub fn size_checks(cfg: &BcConfig, origin: &Path) -> Vec<SizeCheck> {
    cfg.hidden
        .iter()
        .enumerate()
        .map(|(i, &h)| SizeCheck { origin: origin.to_path_buf(), key: format!("policy.hidden[{i}]"), value: h, holds: Holds::Axis { tensor: format!("mlp.layers.{i}.weight"), axis: 1 } })
        .collect()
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

    fn reads_images_next(&self) -> bool {
        match &self.executor {
            Executor::Queue(q) => q.needs_chunk(),
            Executor::Ensemble(_) => true,
        }
    }
}
