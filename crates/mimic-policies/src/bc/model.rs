//! Explicit behavioral cloning (Pomerleau 1989; the BC baselines of Florence et al. 2021 and
//! Mandlekar et al. 2021): an MLP from the observation to an action chunk, with a point, a
//! diagonal Gaussian or a mixture-density (Bishop 1994) head. No hidden layer makes the linear
//! policy, the cheapest baseline.

use burn::module::Module;
use burn::nn::PaddingConfig2d;
use burn::nn::conv::{Conv2d, Conv2dConfig};
use burn::tensor::{Device, Tensor, activation};
use mimic_core::config::{BcHead, BcPolicy, RegressionLoss};
use mimic_core::rng::SplitMix64;

use crate::data::{Features, TensorBatch};
use crate::nn::{Mlp, activation_code};
use crate::trainer::{LossTerms, TrainableModel};

const LOG_STD_MIN: f32 = -5.0;
const LOG_STD_MAX: f32 = 2.0;
const HALF_LOG_2PI: f32 = 0.918_938_5;

/// Widths of the CNN trunk's four stride-2 convolutions.
pub const CNN_CHANNELS: [usize; 4] = [32, 64, 128, 256];

/// The pixel trunk: four 3x3 stride-2 convolutions with ReLU, then global average pooling.
#[derive(Module, Debug)]
pub struct CnnTrunk {
    /// The convolutions.
    pub convs: Vec<Conv2d>,
}

impl CnnTrunk {
    fn new(device: &Device) -> Self {
        let mut c_in = 3;
        let convs = CNN_CHANNELS
            .iter()
            .map(|&c| {
                let conv = Conv2dConfig::new([c_in, c], [3, 3]).with_stride([2, 2]).with_padding(PaddingConfig2d::Explicit(1, 1, 1, 1)).init(device);
                c_in = c;
                conv
            })
            .collect();
        Self { convs }
    }

    /// Shapes: `[B, 3, H, W]` in [0, 1] -> `[B, 256]`.
    pub fn forward(&self, mut x: Tensor<4>) -> Tensor<2> {
        x = x.sub_scalar(0.5);
        for conv in &self.convs {
            x = activation::relu(conv.forward(x));
        }
        let [b, c, h, w] = x.dims();
        x.reshape([b, c, h * w]).mean_dim(2).reshape([b, c])
    }
}

/// The BC network.
#[derive(Module, Debug)]
pub struct BcModel {
    /// One CNN trunk per camera (none for state-only BC).
    pub trunks: Vec<CnnTrunk>,
    /// Observation (and pooled image features) to head parameters.
    pub mlp: Mlp,
    /// 0 deterministic, 1 Gaussian, 2 mixture.
    pub head: usize,
    /// Mixture components (1 otherwise).
    pub components: usize,
    /// Actions per chunk.
    pub chunk: usize,
    /// Action width.
    pub action_dim: usize,
    /// 0 MSE, 1 L1 (deterministic head).
    pub regression: usize,
}

impl BcModel {
    /// A fresh model for `cfg` over features `f`.
    pub fn new(cfg: &BcPolicy, f: &Features, device: &Device) -> Self {
        let d = f.chunk * f.action_dim;
        let (head, components, out) = match cfg.head {
            BcHead::Deterministic => (0, 1, d),
            BcHead::Gaussian => (1, 1, 2 * d),
            BcHead::Mixture(m) => (2, m, m + 2 * m * d),
        };
        let trunks: Vec<CnnTrunk> = f.cameras.iter().map(|_| CnnTrunk::new(device)).collect();
        let input = f.obs_dim() + trunks.len() * CNN_CHANNELS[3];
        Self {
            trunks,
            mlp: Mlp::new(input, &cfg.hidden, out, activation_code(cfg.activation), cfg.dropout, device),
            head,
            components,
            chunk: f.chunk,
            action_dim: f.action_dim,
            regression: match cfg.loss {
                RegressionLoss::Mse => 0,
                RegressionLoss::L1 => 1,
            },
        }
    }

    fn d(&self) -> usize {
        self.chunk * self.action_dim
    }

    /// Splits the network output: `(logits [B, M], means [B, M, D], log_stds [B, M, D])`.
    /// Images `[B, 3, H, W]` per camera, in the trunks' order.
    fn heads(&self, obs: Tensor<2>, images: &[Tensor<4>]) -> (Tensor<2>, Tensor<3>, Tensor<3>) {
        let mut parts = vec![obs];
        for (trunk, img) in self.trunks.iter().zip(images) {
            parts.push(trunk.forward(img.clone()));
        }
        let x = if parts.len() == 1 { parts.remove(0) } else { Tensor::cat(parts, 1) };
        let out = self.mlp.forward(x);
        let [b, _] = out.dims();
        let (m, d) = (self.components, self.d());
        match self.head {
            0 => (Tensor::zeros([b, 1], &out.device()), out.clone().reshape([b, 1, d]), Tensor::zeros([b, 1, d], &out.device())),
            1 => {
                let mean = out.clone().narrow(1, 0, d).reshape([b, 1, d]);
                let log_std = out.narrow(1, d, d).clamp(LOG_STD_MIN, LOG_STD_MAX).reshape([b, 1, d]);
                (Tensor::zeros([b, 1], &mean.device()), mean, log_std)
            }
            _ => {
                let logits = out.clone().narrow(1, 0, m);
                let mean = out.clone().narrow(1, m, m * d).reshape([b, m, d]);
                let log_std = out.narrow(1, m + m * d, m * d).clamp(LOG_STD_MIN, LOG_STD_MAX).reshape([b, m, d]);
                (logits, mean, log_std)
            }
        }
    }

    /// The action chunk the policy executes: the point prediction, the Gaussian's mean, or the
    /// mean of the most probable mixture component.
    ///
    /// Shapes: obs `[B, O]`, images `[B, 3, H, W]` per camera -> actions `[B, K, A]`
    /// (normalized).
    pub fn predict(&self, obs: Tensor<2>, images: &[Tensor<4>]) -> Tensor<3> {
        let (logits, mean, _) = self.heads(obs, images);
        let [b, m, d] = mean.dims();
        let best = if m == 1 {
            mean.reshape([b, d])
        } else {
            let idx = logits.argmax(1).reshape([b, 1, 1]).expand([b, 1, d]);
            mean.gather(1, idx).reshape([b, d])
        };
        best.reshape([b, self.chunk, self.action_dim])
    }
}

impl TrainableModel for BcModel {
    /// Shapes: obs `[B, O]`, actions `[B, K, A]`, pad `[B, K]` -> scalar. Padded steps count
    /// for nothing; the loss is a mean over the valid elements.
    fn loss(&self, batch: &TensorBatch, _rng: &mut SplitMix64) -> LossTerms {
        let b = batch.len;
        let (k, a) = (self.chunk, self.action_dim);
        let d = k * a;
        let target = batch.actions.clone().reshape([b, d]);
        let valid = batch.is_pad.clone().neg().add_scalar(1.0).reshape([b, k, 1]).expand([b, k, a]).reshape([b, d]);
        let n_valid = valid.clone().sum().clamp_min(1.0);
        let (logits, mean, log_std) = self.heads(batch.obs.clone(), &batch.images);
        let total = match self.head {
            0 => {
                let err = mean.reshape([b, d]) - target;
                let e = if self.regression == 1 { err.abs() } else { err.square() };
                (e * valid).sum() / n_valid
            }
            _ => {
                let m = self.components;
                let t = target.reshape([b, 1, d]).expand([b, m, d]);
                let z = (t - mean) / log_std.clone().exp();
                let v = valid.reshape([b, 1, d]).expand([b, m, d]);
                // log N(t | mean, std) summed over the valid elements: [B, M]
                let logp = ((z.square().mul_scalar(-0.5) - log_std).sub_scalar(HALF_LOG_2PI) * v).sum_dim(2).reshape([b, m]);
                let joint = activation::log_softmax(logits, 1) + logp;
                let mx = joint.clone().max_dim(1).detach();
                let lse = (joint - mx.clone()).exp().sum_dim(1).log() + mx;
                lse.neg().sum() / n_valid
            }
        };
        LossTerms { total: total.reshape([1]), parts: Vec::new() }
    }
}
