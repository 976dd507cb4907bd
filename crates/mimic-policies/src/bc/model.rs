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

use crate::act::backbone::ResNet;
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
            x = crate::fused::relu(crate::conv::conv2d_module(conv, x, None));
        }
        let [b, c, h, w] = x.dims();
        x.reshape([b, c, h * w]).mean_dim(2).reshape([b, c])
    }
}

/// A ResNet trunk (ACT's backbone, frozen batch norm) on ImageNet-normalized pixels, globally
/// average-pooled.
#[derive(Module, Debug)]
pub struct ResNetTrunk {
    /// The ResNet.
    pub resnet: ResNet,
}

impl ResNetTrunk {
    /// Shapes: `[B, 3, H, W]` in [0, 1] -> `[B, C]`.
    pub fn forward(&self, x: Tensor<4>) -> Tensor<2> {
        let x = self.resnet.forward(crate::act::train::imagenet(x));
        let [b, c, h, w] = x.dims();
        x.reshape([b, c, h * w]).mean_dim(2).reshape([b, c])
    }
}

/// The BC network.
#[derive(Module, Debug)]
pub struct BcModel {
    /// One CNN trunk per camera with `trunk = "cnn"` (none for state-only BC).
    pub trunks: Vec<CnnTrunk>,
    /// One ResNet trunk per camera with a ResNet `trunk`.
    pub resnets: Vec<ResNetTrunk>,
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
        let (trunks, resnets, pooled) = if cfg.trunk == "cnn" {
            (f.cameras.iter().map(|_| CnnTrunk::new(device)).collect(), Vec::new(), CNN_CHANNELS[3])
        } else {
            let config = crate::act::train::backbone(&cfg.trunk);
            let resnets: Vec<ResNetTrunk> = f.cameras.iter().map(|_| ResNetTrunk { resnet: config.init(device) }).collect();
            (Vec::new(), resnets, config.out_channels())
        };
        let input = f.obs_dim() + f.cameras.len() * pooled;
        Self {
            trunks,
            resnets,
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
        for (trunk, img) in self.resnets.iter().zip(images) {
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

#[cfg(test)]
mod tests {
    use super::*;
    use burn::tensor::{Distribution, TensorData};
    use mimic_core::config::Activation;

    fn config(trunk: &str) -> BcPolicy {
        BcPolicy {
            hidden: vec![8],
            activation: Activation::Relu,
            loss: RegressionLoss::Mse,
            use_environment_state: false,
            chunk_size: 1,
            head: BcHead::Deterministic,
            n_action_steps: 1,
            temporal_ensemble_coeff: None,
            dropout: 0.0,
            cameras: vec!["top".into()],
            trunk: trunk.into(),
        }
    }

    #[test]
    fn a_resnet18_trunk_reads_the_camera_and_trains() {
        let device = crate::training_device();
        let f = Features {
            state_dim: 3,
            env_dim: 0,
            action_dim: 2,
            chunk: 1,
            cameras: vec!["observation.images.top".into()],
            image_size: Some([64, 64]),
        };
        let model = BcModel::new(&config("resnet18"), &f, &device);
        assert!(model.trunks.is_empty());
        assert_eq!(model.resnets.len(), 1);
        // 512 pooled ResNet18 channels and the 3 state values feed the MLP.
        let first = model.mlp.layers[0].weight.dims();
        assert_eq!(first[0], 512 + 3, "{first:?}");
        let obs = Tensor::<2>::zeros([2, 3], &device);
        let img = Tensor::<4>::random([2, 3, 64, 64], Distribution::Uniform(0.0, 1.0), &device);
        let black = Tensor::<4>::zeros([2, 3, 64, 64], &device);
        let out = model.predict(obs.clone(), std::slice::from_ref(&img));
        assert_eq!(out.dims(), [2, 1, 2]);
        let other = model.predict(obs.clone(), &[black]);
        assert_ne!(out.into_data().try_to_vec::<f32>().ok(), other.into_data().try_to_vec::<f32>().ok(), "the image changes the action");
        let batch = TensorBatch {
            obs: obs.clone(),
            actions: Tensor::<3>::from_data(TensorData::new(vec![0.5f32, -0.5, 1.0, 0.0], [2, 1, 2]), &device),
            is_pad: Tensor::<2>::zeros([2, 1], &device),
            state: obs,
            env_state: None,
            images: vec![img],
            len: 2,
        };
        let loss = model.loss(&batch, &mut SplitMix64::new(0)).total;
        let grads = loss.backward();
        let resnet = &model.resnets[0].resnet;
        assert!(resnet.conv1.weight.grad(&grads).is_some(), "the trunk trains");
        assert!(resnet.bn1.weight.grad(&grads).is_none(), "frozen batch norm");
    }
}
