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
    /// Langevin steps refining the training counter-examples (0: none).
    pub langevin_steps: usize,
    /// Their schedule: first and last step size, noise, update clip.
    pub langevin: [f64; 4],
    /// Weight of the gradient penalty (0: off).
    pub gradient_penalty: f64,
    /// Its margin.
    pub gradient_margin: f64,
    /// 1: spectrally normalized linear layers.
    pub spectral_norm: usize,
}

/// Central-difference step of the gradient penalty, as a fraction of the range.
const GP_STEP: f32 = 1e-2;

/// Power iterations per forward for the spectral norm (from a fixed start, so forwards stay
/// deterministic).
const POWER_ITERATIONS: usize = 8;

/// `x W / sigma(W) + b`, `sigma` the largest singular value of `W` by power iteration on the
/// detached weight, then `u^T W v` with gradients through `W` (as spectral normalization does).
fn spectral_linear(layer: &Linear, x: Tensor<2>) -> Tensor<2> {
    let w = layer.weight.val(); // [in, out]
    let [n_in, _] = w.dims();
    let wd = w.clone().detach();
    let unit = |x: Tensor<2>| x.clone().div(x.powf_scalar(2.0).sum().sqrt().add_scalar(1e-12).reshape([1, 1]));
    let v0 = Tensor::<2>::ones([n_in, 1], &w.device()).div_scalar((n_in as f64).sqrt());
    let mut u = unit(wd.clone().transpose().matmul(v0));
    let mut v = unit(wd.clone().matmul(u.clone()));
    for _ in 1..POWER_ITERATIONS {
        u = unit(wd.clone().transpose().matmul(v));
        v = unit(wd.clone().matmul(u.clone()));
    }
    let sigma = v.transpose().matmul(w.clone()).matmul(u).reshape([1, 1]).clamp_min(1e-6);
    let mut y = x.matmul(w.div(sigma));
    if let Some(b) = &layer.bias {
        y = y + b.val().unsqueeze();
    }
    y
}

/// One Langevin update of flat candidates `[.., A]` from their energy gradient, clipped to the
/// bounds (shared by training and inference).
#[allow(clippy::too_many_arguments)]
pub fn langevin_update(cand: &mut [f32], grad: &[f32], lr: f32, noise: f32, delta_clip: f32, low: &[f32], high: &[f32], rng: &mut SplitMix64) {
    let normals: Vec<f32> = (0..cand.len()).map(|_| crate::nn::standard_normal(rng)).collect();
    langevin_update_with(cand, grad, lr, noise, delta_clip, low, high, &normals);
}

/// [`langevin_update`] with its standard normal draws given (one per value of `cand`).
#[allow(clippy::too_many_arguments)]
pub fn langevin_update_with(cand: &mut [f32], grad: &[f32], lr: f32, noise: f32, delta_clip: f32, low: &[f32], high: &[f32], normals: &[f32]) {
    let a = low.len();
    for (k, c) in cand.iter_mut().enumerate() {
        let j = k % a;
        let range = high[j] - low[j];
        let delta = lr * (0.5 * grad[k] + noise * normals[k]);
        let lim = delta_clip * range;
        *c = (*c - delta.clamp(-lim, lim)).clamp(low[j], high[j]);
    }
}

/// Step size of Langevin step `i` of `steps`: polynomial decay (power 2) from `start` to `end`.
pub fn langevin_lr(i: usize, steps: usize, start: f64, end: f64) -> f32 {
    let frac = 1.0 - i as f64 / steps.max(1) as f64;
    ((start - end) * frac * frac + end) as f32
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
            langevin_steps: cfg.train_langevin.map_or(0, |l| l.steps),
            langevin: cfg.train_langevin.map_or([0.0; 4], |l| [l.step_start, l.step_end, l.noise, l.delta_clip]),
            gradient_penalty: cfg.gradient_penalty,
            gradient_margin: cfg.gradient_margin,
            spectral_norm: usize::from(cfg.spectral_norm),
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
        // The products through the fused linear op (product and bias in one pass, its backward
        // products threaded by rows: every candidate of every observation is a row here).
        let lin = |l: &Linear, x: Tensor<2>| if self.spectral_norm == 1 { spectral_linear(l, x) } else { crate::fused::linear(l, x) };
        let relu = crate::fused::relu::<2>;
        let mut h = lin(&self.input, x);
        for blk in &self.blocks {
            let y = lin(&blk.fc1, relu(h.clone()));
            let y = lin(&blk.fc2, crate::nn::dropout(&self.dropout, relu(y)));
            h = h + y;
        }
        lin(&self.output, relu(h)).reshape([b, n])
    }

    /// Gradients `dE/da` of flat candidates `[B, N, A]` (observations on an autodiff device);
    /// the parameters' gradients of this backward pass are dropped.
    pub(crate) fn action_gradient(&self, obs: &Tensor<2>, cand: &[f32], shape: [usize; 3]) -> Vec<f32> {
        let t = Tensor::<3>::from_data(TensorData::new(cand.to_vec(), shape), &obs.device()).require_grad();
        let grads = self.energy(obs.clone(), t.clone()).sum().backward();
        t.grad(&grads).map(crate::data::values).unwrap_or_else(|| vec![0.0; cand.len()])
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
        // Every draw is made per batch row (crate::shard): a rank of a data-parallel job draws
        // for its rows what one process draws for them.
        let mut neg: Vec<f32> = crate::shard::draw_rows(rng, b, |r| self.uniform(1, n - local, r)).concat();
        if local > 0 {
            // Local counter-examples: the demonstrated action plus Gaussian noise, in bounds.
            let demo = crate::data::values(batch.actions.clone().reshape([b, a]));
            let normals = crate::shard::draw_rows(rng, b, |r| (0..local * a).map(|_| crate::nn::standard_normal(r)).collect::<Vec<f32>>());
            let mut all = Vec::with_capacity(b * n * a);
            for (i, row_normals) in normals.iter().enumerate() {
                all.extend_from_slice(&neg[i * (n - local) * a..(i + 1) * (n - local) * a]);
                for (k, z) in row_normals.iter().enumerate() {
                    let j = k % a;
                    let range = self.high[j] - self.low[j];
                    let x = demo[i * a + j] + self.local_noise as f32 * range * z;
                    all.push(x.clamp(self.low[j], self.high[j]));
                }
            }
            neg = all;
        }
        let obs_fixed = batch.obs.clone().detach();
        // The held-out loss runs without autodiff: it scores the uniform counter-examples.
        let training = device.is_autodiff();
        if training && self.langevin_steps > 0 {
            // Counter-examples refined towards the current model's low-energy actions (the
            // model is only read here: the InfoNCE gradient below does not flow through them).
            let [start, end, noise, clip] = self.langevin;
            for i in 0..self.langevin_steps {
                let g = self.action_gradient(&obs_fixed, &neg, [b, n, a]);
                let lr = langevin_lr(i, self.langevin_steps, start, end);
                let normals = crate::shard::draw_rows(rng, b, |r| (0..n * a).map(|_| crate::nn::standard_normal(r)).collect::<Vec<f32>>()).concat();
                langevin_update_with(&mut neg, &g, lr, noise as f32, clip as f32, &self.low, &self.high, &normals);
            }
        }
        let penalty = (training && self.gradient_penalty > 0.0).then(|| {
            // |dE/da|_inf at each counter-example: the steepest coordinate found from the exact
            // gradient, its slope by a central difference that carries the parameters' gradient
            // (burn has no double backward).
            let g = self.action_gradient(&obs_fixed, &neg, [b, n, a]);
            let (mut plus, mut minus) = (neg.clone(), neg.clone());
            let mut inv_2h = Vec::with_capacity(b * n);
            for c in 0..b * n {
                let row = &g[c * a..(c + 1) * a];
                let j = (0..a).max_by(|&x, &y| row[x].abs().total_cmp(&row[y].abs())).unwrap_or(0);
                let h = GP_STEP * (self.high[j] - self.low[j]);
                plus[c * a + j] += h;
                minus[c * a + j] -= h;
                inv_2h.push(1.0 / (2.0 * h));
            }
            let shape = [b, n, a];
            let e_plus = self.energy(batch.obs.clone(), Tensor::from_data(TensorData::new(plus, shape), &device));
            let e_minus = self.energy(batch.obs.clone(), Tensor::from_data(TensorData::new(minus, shape), &device));
            let slope = (e_plus - e_minus) * Tensor::<2>::from_data(TensorData::new(inv_2h, [b, n]), &device);
            activation::relu(slope.abs().sub_scalar(self.gradient_margin)).powf_scalar(2.0).mean()
        });
        let negatives = Tensor::<3>::from_data(TensorData::new(neg, [b, n, a]), &device);
        let candidates = Tensor::cat(vec![positives, negatives], 1);
        let logits = self.energy(batch.obs.clone(), candidates).neg().div_scalar(self.temperature);
        let logp = activation::log_softmax(logits, 1);
        let info_nce = logp.narrow(1, 0, 1).neg().mean();
        match penalty {
            None => LossTerms { total: info_nce.reshape([1]), parts: Vec::new() },
            Some(p) => {
                let total = info_nce.clone() + p.clone().mul_scalar(self.gradient_penalty);
                LossTerms { total: total.reshape([1]), parts: vec![("info_nce", info_nce.reshape([1])), ("gradient_penalty", p.reshape([1]))] }
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use burn::module::Param;

    #[test]
    fn spectral_linear_divides_by_the_largest_singular_value() {
        let device = crate::inference_device();
        let mut layer = LinearConfig::new(2, 2).with_bias(false).init(&device);
        // [in, out] = diag(3, 1): singular values 3 and 1.
        layer.weight = Param::from_tensor(Tensor::<2>::from_data(TensorData::new(vec![3.0f32, 0.0, 0.0, 1.0], [2, 2]), &device));
        let x = Tensor::<2>::from_data(TensorData::new(vec![1.0f32, 0.0, 0.0, 1.0], [2, 2]), &device);
        let y = crate::data::values(spectral_linear(&layer, x));
        for (got, want) in y.iter().zip([1.0f32, 0.0, 0.0, 1.0 / 3.0]) {
            assert!((got - want).abs() < 1e-4, "{y:?}");
        }
    }

    #[test]
    fn langevin_updates_descend_and_stay_in_bounds() {
        let (low, high) = (vec![-1.0f32, -1.0], vec![1.0f32, 1.0]);
        // E = |a|^2 / 2: the gradient is a itself.
        let mut cand = vec![0.9f32, -0.8, 0.5, 0.99];
        let mut rng = SplitMix64::new(0);
        for i in 0..50 {
            let g = cand.clone();
            langevin_update(&mut cand, &g, langevin_lr(i, 50, 0.5, 1e-3), 0.0, 0.1, &low, &high, &mut rng);
        }
        assert!(cand.iter().all(|x| x.abs() < 0.2), "{cand:?}");
        // A huge gradient is clipped to 0.1 of the range per step and to the bounds.
        let mut c = vec![0.95f32, 0.0];
        langevin_update(&mut c, &[-100.0, 100.0], 0.1, 0.0, 0.1, &low, &high, &mut rng);
        assert_eq!(c, vec![1.0, -0.2]);
    }
}
