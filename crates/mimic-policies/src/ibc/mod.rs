//! Implicit BC: the energy model ([`model`]) and the policy that minimizes it at every step,
//! by derivative-free optimization or Langevin MCMC.

pub mod model;

use std::path::Path;

use burn::module::Module;
use burn::tensor::{Tensor, TensorData, activation};
use mimic_core::config::{IbcInference, IbcPolicy as IbcConfig};
use mimic_core::normalize::Normalizer;
use mimic_core::policy::{Action, Observation, Policy, PolicyError};
use mimic_core::rng::SplitMix64;

use crate::data::{ACTION, Features, observation_vector, values};
use crate::error::Result;
use crate::weights::{Holds, SizeCheck, TensorHeader};
pub use model::EnergyModel;

/// The widened action bounds, in normalized units, of a normalizer's action range.
pub fn action_bounds(norm: &Normalizer, chunk: usize, margin: f64) -> Result<(Vec<f32>, Vec<f32>)> {
    let (lo, hi) = norm.get(ACTION)?.normalized_range();
    let (mut low, mut high) = (Vec::new(), Vec::new());
    for _ in 0..chunk {
        for (l, h) in lo.iter().zip(&hi) {
            let w = (h - l).max(1e-3) * margin as f32;
            low.push(l - w);
            high.push(h + w);
        }
    }
    Ok((low, high))
}

use crate::nn::standard_normal as gaussian;

/// An implicit BC policy ready to act.
#[derive(Debug)]
pub struct IbcPolicy {
    model: EnergyModel,
    inference: IbcInference,
    norm: Normalizer,
    features: Features,
    rng: SplitMix64,
    seed: u64,
}

impl IbcPolicy {
    /// Wraps a trained model. Langevin needs gradients, so it keeps the model on the autodiff
    /// device (parameters frozen); DFO runs on the plain device.
    pub fn new(model: &EnergyModel, cfg: &IbcConfig, norm: Normalizer, features: Features, seed: u64) -> Self {
        let model = match cfg.inference {
            IbcInference::Dfo { .. } => model.valid(),
            IbcInference::Langevin { .. } => model.valid().fork(&crate::training_device()).no_grad(),
        };
        Self { model, inference: cfg.inference, norm, features, rng: SplitMix64::new(seed), seed }
    }

    /// Loads a checkpoint folder written by training (`cfg` read from its `config.toml`). The
    /// width and block count are checked against the shapes the weights file holds before the
    /// model is built.
    pub fn load(dir: &Path, cfg: &IbcConfig, seed: u64) -> Result<Self> {
        let (norm, features) = crate::checkpoint::read_common(dir)?;
        let weights = dir.join(crate::trainer::WEIGHTS);
        TensorHeader::open(&weights)?.check(&size_checks(cfg, &dir.join("config.toml")))?;
        let (low, high) = action_bounds(&norm, features.chunk, cfg.bounds_margin)?;
        let model = EnergyModel::new(cfg, &features, low, high, &crate::inference_device());
        let model = crate::trainer::load_weights(model, &weights)?;
        Ok(Self::new(&model, cfg, norm, features, seed))
    }

    /// The normalized action minimizing the energy for a normalized observation vector.
    pub fn argmin(&mut self, x: Vec<f32>) -> Vec<f32> {
        let a = self.model.action_dim;
        let (low, high) = (self.model.low.clone(), self.model.high.clone());
        let clamp = |v: &mut [f32]| {
            for (i, x) in v.iter_mut().enumerate() {
                *x = x.clamp(low[i % a], high[i % a]);
            }
        };
        match self.inference {
            IbcInference::Dfo { samples, iterations, noise, shrink } => {
                let device = crate::inference_device();
                let obs = Tensor::<2>::from_data(TensorData::new(x, [1, self.features.obs_dim()]), &device);
                let mut cand = self.model.uniform(1, samples, &mut self.rng);
                let mut std = noise as f32;
                for _ in 0..iterations {
                    let e = self.model.energy(obs.clone(), Tensor::from_data(TensorData::new(cand.clone(), [1, samples, a]), &device));
                    let p = values(activation::softmax(e.neg().div_scalar(self.model.temperature), 1));
                    let mut cdf = Vec::with_capacity(samples);
                    let mut acc = 0f64;
                    for q in &p {
                        acc += f64::from(*q);
                        cdf.push(acc);
                    }
                    let mut next = Vec::with_capacity(cand.len());
                    for _ in 0..samples {
                        let u = self.rng.next_f64() * acc;
                        let i = cdf.partition_point(|&c| c < u).min(samples - 1);
                        for j in 0..a {
                            next.push(cand[i * a + j] + std * (high[j] - low[j]) * gaussian(&mut self.rng));
                        }
                    }
                    clamp(&mut next);
                    cand = next;
                    std *= shrink as f32;
                }
                let e = values(self.model.energy(obs, Tensor::from_data(TensorData::new(cand.clone(), [1, samples, a]), &device)));
                let best = e.iter().enumerate().min_by(|x, y| x.1.total_cmp(y.1)).map(|(i, _)| i).unwrap_or(0);
                cand[best * a..(best + 1) * a].to_vec()
            }
            IbcInference::Langevin { steps, samples, step_start, step_end, noise, delta_clip } => {
                let device = crate::training_device();
                let plain = crate::inference_device();
                let obs_plain = Tensor::<2>::from_data(TensorData::new(x.clone(), [1, self.features.obs_dim()]), &plain);
                let obs = Tensor::<2>::from_data(TensorData::new(x, [1, self.features.obs_dim()]), &device);
                let mut cand = self.model.uniform(1, samples, &mut self.rng);
                for i in 0..steps {
                    let lr = model::langevin_lr(i, steps, step_start, step_end);
                    let g = self.model.action_gradient(&obs, &cand, [1, samples, a]);
                    model::langevin_update(&mut cand, &g, lr, noise as f32, delta_clip as f32, &low, &high, &mut self.rng);
                }
                let valid = self.model.valid();
                let e = values(valid.energy(obs_plain, Tensor::from_data(TensorData::new(cand.clone(), [1, samples, a]), &plain)));
                let best = e.iter().enumerate().min_by(|x, y| x.1.total_cmp(y.1)).map(|(i, _)| i).unwrap_or(0);
                cand[best * a..(best + 1) * a].to_vec()
            }
        }
    }
}

/// The sizes of `cfg` (read from `origin`) that an IBC weights file shows: the width is the
/// output width of `input` (burn layout `[in, out]`), the blocks are `blocks.{i}`.
pub fn size_checks(cfg: &IbcConfig, origin: &Path) -> Vec<SizeCheck> {
    vec![
        SizeCheck { origin: origin.to_path_buf(), key: "policy.width".into(), value: cfg.width, holds: Holds::Axis { tensor: "input.weight".into(), axis: 1 } },
        SizeCheck { origin: origin.to_path_buf(), key: "policy.blocks".into(), value: cfg.blocks, holds: Holds::Layers { prefix: "blocks".into() } },
    ]
}

impl Policy for IbcPolicy {
    fn name(&self) -> String {
        match self.inference {
            IbcInference::Dfo { .. } => "ibc-dfo".into(),
            IbcInference::Langevin { .. } => "ibc-langevin".into(),
        }
    }

    fn reset(&mut self) {
        self.rng = SplitMix64::new(self.seed);
    }

    fn act(&mut self, obs: &Observation) -> std::result::Result<Action, PolicyError> {
        let x = observation_vector(&self.norm, &self.features, &obs.state, obs.environment_state.as_deref()).map_err(|e| PolicyError(e.to_string()))?;
        let mut a = self.argmin(x);
        a.truncate(self.features.action_dim);
        self.norm.get(ACTION).map_err(|e| PolicyError(e.to_string()))?.unnormalize(&mut a);
        Ok(a)
    }
}
