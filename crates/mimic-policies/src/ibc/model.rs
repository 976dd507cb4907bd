//! Implicit behavioral cloning (Florence et al. 2021, "Implicit Behavioral Cloning"): an energy
//! E(o, a) trained with InfoNCE against counter-examples drawn uniformly inside the action
//! bounds; the policy is argmin_a E(o, a).
//!
//! The energy network is the paper's dense ResNet MLP (pre-activation residual blocks of two
//! linear layers). Defaults that differ from the paper, both for a 2-core CPU: width 256 (paper
//! 512) and 4096 DFO samples (paper 16384); both are config keys.

use burn::module::Module;
use burn::nn::{Dropout, DropoutConfig, Linear, LinearConfig};
use burn::tensor::{Device, Tensor, TensorData, activation};
use mimic_core::config::IbcPolicy;
use mimic_core::rng::SplitMix64;

use crate::data::{Features, TensorBatch};
use crate::trainer::{LossTerms, TrainableModel};

/// One pre-activation residual block: `x + W2 relu(W1 relu(x))`.
#[derive(Module, Debug)]
pub struct ResBlock {
    /// First layer.
    pub fc1: Linear,
    /// Second layer.
    pub fc2: Linear,
}

/// The energy network.
#[derive(Module, Debug)]
pub struct EnergyModel {
    /// `[obs, action]` to width.
    pub input: Linear,
    /// Residual blocks.
    pub blocks: Vec<ResBlock>,
    /// Width to the scalar energy.
    pub output: Linear,
    /// Dropout inside the blocks.
    pub dropout: Dropout,
    /// Action width.
    pub action_dim: usize,
    /// Counter-examples per sample.
    pub counter_examples: usize,
    /// InfoNCE temperature.
    pub temperature: f64,
    /// Counter-examples drawn near the demonstrated action (the rest are uniform).
    pub local_count: usize,
    /// Their std, as a fraction of the range.
    pub local_noise: f64,
    /// Lower action bound (normalized units), one per dimension.
    pub low: Vec<f32>,
    /// Upper action bound.
    pub high: Vec<f32>,
}

impl EnergyModel {
    /// A fresh model; `low`/`high` are the (widened) action bounds in normalized units.
    pub fn new(cfg: &IbcPolicy, f: &Features, low: Vec<f32>, high: Vec<f32>, device: &Device) -> Self {
        let a = f.action_dim * f.chunk;
        Self {
            input: LinearConfig::new(f.obs_dim() + a, cfg.width).init(device),
            blocks: (0..cfg.blocks)
                .map(|_| ResBlock { fc1: LinearConfig::new(cfg.width, cfg.width).init(device), fc2: LinearConfig::new(cfg.width, cfg.width).init(device) })
                .collect(),
            output: LinearConfig::new(cfg.width, 1).init(device),
            dropout: DropoutConfig::new(cfg.dropout).init(),
            action_dim: a,
            counter_examples: cfg.counter_examples,
            temperature: cfg.temperature,
            local_count: ((cfg.counter_examples as f64) * cfg.local_fraction).round() as usize,
            local_noise: cfg.local_noise,
            low,
            high,
        }
    }

    /// Energies of `n` candidate actions per observation.
    ///
    /// Shapes: obs `[B, O]`, actions `[B, N, A]` -> energies `[B, N]`.
    pub fn energy(&self, obs: Tensor<2>, actions: Tensor<3>) -> Tensor<2> {
        let [b, n, a] = actions.dims();
        let [_, o] = obs.dims();
        let obs = obs.reshape([b, 1, o]).expand([b, n, o]);
        let x = Tensor::cat(vec![obs, actions], 2).reshape([b * n, o + a]);
        let mut h = self.input.forward(x);
        for blk in &self.blocks {
            let y = blk.fc1.forward(activation::relu(h.clone()));
            let y = blk.fc2.forward(self.dropout.forward(activation::relu(y)));
            h = h + y;
        }
        self.output.forward(activation::relu(h)).reshape([b, n])
    }

    /// `n` uniform samples in the bounds per observation, `[B, N, A]` values.
    pub fn uniform(&self, b: usize, n: usize, rng: &mut SplitMix64) -> Vec<f32> {
        let a = self.action_dim;
        let mut v = Vec::with_capacity(b * n * a);
        for _ in 0..b * n {
            for j in 0..a {
                v.push(self.low[j] + (self.high[j] - self.low[j]) * rng.next_f64() as f32);
            }
        }
        v
    }
}

impl TrainableModel for EnergyModel {
    /// InfoNCE: the demonstrated action (index 0) against `counter_examples` uniform ones;
    /// logits are -E / temperature. Shapes: obs `[B, O]`, actions `[B, 1, A]` -> scalar.
    fn loss(&self, batch: &TensorBatch, rng: &mut SplitMix64) -> LossTerms {
        let b = batch.len;
        let (n, a) = (self.counter_examples, self.action_dim);
        let device = batch.obs.device();
        let positives = batch.actions.clone().reshape([b, 1, a]);
        let local = self.local_count.min(n);
        let mut neg = self.uniform(b, n - local, rng);
        if local > 0 {
            // Local counter-examples: the demonstrated action plus Gaussian noise, in bounds.
            let demo = crate::data::values(batch.actions.clone().reshape([b, a]));
            let mut all = Vec::with_capacity(b * n * a);
            for i in 0..b {
                all.extend_from_slice(&neg[i * (n - local) * a..(i + 1) * (n - local) * a]);
                for _ in 0..local {
                    for j in 0..a {
                        let range = self.high[j] - self.low[j];
                        let x = demo[i * a + j] + self.local_noise as f32 * range * crate::nn::standard_normal(rng);
                        all.push(x.clamp(self.low[j], self.high[j]));
                    }
                }
            }
            neg = all;
        }
        let negatives = Tensor::<3>::from_data(TensorData::new(neg, [b, n, a]), &device);
        let candidates = Tensor::cat(vec![positives, negatives], 1);
        let logits = self.energy(batch.obs.clone(), candidates).neg().div_scalar(self.temperature);
        let logp = activation::log_softmax(logits, 1);
        let total = logp.narrow(1, 0, 1).neg().mean();
        LossTerms { total: total.reshape([1]), parts: Vec::new() }
    }
}
