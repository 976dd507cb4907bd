//! ACT hyperparameters. Defaults are LeRobot 0.4.4's `ACTConfig` (which follow the paper's code).

use std::path::PathBuf;

use burn::config::Config;
use mimic_core::config::limits::{self, MAX_CAMERAS, MAX_CHUNK_SIZE, MAX_CHUNK_VALUES, MAX_IMAGE_SIDE, MAX_LAYERS, MAX_WIDTH};

use crate::weights::{Holds, SizeCheck};

/// How a weights file names ACT's tensors.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum ActNaming {
    /// LeRobot's state-dict keys (`model.action_head.weight`, PyTorch layouts).
    LeRobot,
    /// burn's module paths under `prefix` (`""` for mimic's ACT checkpoint, `"model."` for a
    /// trained run's `ActTrainer`), burn layouts.
    Burn {
        /// Put before every path.
        prefix: &'static str,
    },
}

/// The feed-forward activation of the transformer layers.
#[derive(Config, Debug, Copy, PartialEq, Eq)]
pub enum Activation {
    /// `max(0, x)` (the default).
    Relu,
    /// The exact (erf) GELU.
    Gelu,
}

/// The ResNet trunk of the image backbone: torchvision's BasicBlock ResNet with frozen batch
/// norm, returning the last stage's feature map (stride 32).
#[derive(Config, Debug, PartialEq)]
pub struct ResNetConfig {
    /// Channels of the 7x7 stem convolution.
    #[config(default = 64)]
    pub stem_channels: usize,
    /// Channels of each of the four stages.
    #[config(default = "[64, 128, 256, 512]")]
    pub stage_channels: [usize; 4],
    /// BasicBlocks per stage: `[2, 2, 2, 2]` is ResNet18, `[3, 4, 6, 3]` ResNet34.
    #[config(default = "[2, 2, 2, 2]")]
    pub blocks: [usize; 4],
    /// Frozen batch norm epsilon (torchvision: 1e-5).
    #[config(default = 1e-5)]
    pub bn_eps: f64,
    /// 0: frozen batch norm after each convolution (ACT's trunk); N: a trained GroupNorm
    /// instead, over groups of N channels (one group where a layer's channels are not a
    /// multiple of N).
    #[config(default = 0)]
    pub group_norm_channels: usize,
}

impl ResNetConfig {
    /// torchvision's ResNet18.
    pub fn resnet18() -> Self {
        Self::new()
    }

    /// torchvision's ResNet34.
    pub fn resnet34() -> Self {
        Self::new().with_blocks([3, 4, 6, 3])
    }

    /// Channels of the feature map the trunk returns.
    pub fn out_channels(&self) -> usize {
        self.stage_channels[3]
    }
}

/// ACT (Action Chunking with Transformers): the CVAE transformer policy.
#[derive(Config, Debug, PartialEq)]
pub struct ActConfig {
    /// Robot state size (ALOHA: 14); 0 when the policy sees no robot state.
    pub state_dim: usize,
    /// Action size (ALOHA: 14).
    pub action_dim: usize,
    /// Environment state size (object poses); 0 when absent.
    #[config(default = 0)]
    pub env_state_dim: usize,
    /// Camera feature keys, in the order their images are given (e.g. `observation.images.top`).
    /// Every camera goes through the same backbone.
    #[config(default = "vec![String::from(\"observation.images.top\")]")]
    pub cameras: Vec<String>,
    /// Image shape `[C, H, W]` the cameras give (recorded for exports and input checks; the
    /// network itself takes any size).
    #[config(default = "[3, 480, 640]")]
    pub image_shape: [usize; 3],
    /// Actions predicted per chunk (`k`).
    #[config(default = 100)]
    pub chunk_size: usize,
    /// Actions executed from each chunk before predicting again (1 with temporal ensembling).
    #[config(default = 100)]
    pub n_action_steps: usize,
    /// Transformer width.
    #[config(default = 512)]
    pub dim_model: usize,
    /// Attention heads.
    #[config(default = 8)]
    pub n_heads: usize,
    /// Feed-forward width.
    #[config(default = 3200)]
    pub dim_feedforward: usize,
    /// Feed-forward activation.
    #[config(default = "Activation::Relu")]
    pub activation: Activation,
    /// Layers of the transformer encoder.
    #[config(default = 4)]
    pub n_encoder_layers: usize,
    /// Layers of the decoder (the original code effectively used 1).
    #[config(default = 1)]
    pub n_decoder_layers: usize,
    /// Whether to train with the CVAE encoder (otherwise the latent is always zero).
    #[config(default = true)]
    pub use_vae: bool,
    /// Size of the latent `z`.
    #[config(default = 32)]
    pub latent_dim: usize,
    /// Layers of the CVAE encoder.
    #[config(default = 4)]
    pub n_vae_encoder_layers: usize,
    /// Dropout in the transformer layers.
    #[config(default = 0.1)]
    pub dropout: f64,
    /// Weight of the KL term in the loss.
    #[config(default = 10.0)]
    pub kl_weight: f64,
    /// Normalize before each sublayer (pre-norm) instead of after (post-norm, the default).
    #[config(default = false)]
    pub pre_norm: bool,
    /// Temporal ensembling coefficient `m` (the paper: 0.01); `None` executes chunks open loop.
    #[config(default = "None")]
    pub temporal_ensemble_coeff: Option<f64>,
    /// The image backbone's trunk.
    #[config(default = "ResNetConfig::resnet18()")]
    pub backbone: ResNetConfig,
}

/// What is wrong with an [`ActConfig`]: the field (as named in [`ActConfig`]; a loader names
/// it as its own file does) and the reason.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct ConfigProblem {
    /// The field, e.g. `dim_model` or `backbone.stage_channels`.
    pub key: &'static str,
    /// What is wrong.
    pub reason: String,
}

impl std::fmt::Display for ConfigProblem {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(f, "`{}`: {}", self.key, self.reason)
    }
}

fn problem(key: &'static str, reason: impl Into<String>) -> ConfigProblem {
    ConfigProblem { key, reason: reason.into() }
}

/// `value` within `1..=max` (`0..=max` when `zero_ok`), a bound of [`limits`].
fn size(key: &'static str, value: usize, max: usize, zero_ok: bool) -> Result<(), ConfigProblem> {
    if value == 0 && !zero_ok {
        return Err(problem(key, "must be positive"));
    }
    limits::at_most(value, max).map(|_| ()).map_err(|reason| problem(key, reason))
}

/// `a * b + ...` over `terms`, `None` on overflow.
fn sum_of_products(terms: &[&[usize]]) -> Option<u64> {
    terms.iter().try_fold(0u64, |acc, factors| acc.checked_add(factors.iter().try_fold(1u64, |p, &f| p.checked_mul(f as u64))?))
}

impl ResNetConfig {
    /// Weights of the trunk's convolutions (downsampling ones not counted), `None` on overflow.
    pub fn conv_weights(&self) -> Option<u64> {
        let mut total = sum_of_products(&[&[3, 49, self.stem_channels]])?;
        let mut c_in = self.stem_channels;
        for (&c, &blocks) in self.stage_channels.iter().zip(&self.blocks) {
            for _ in 0..blocks {
                total = total.checked_add(sum_of_products(&[&[9, c_in, c], &[9, c, c]])?)?;
                c_in = c;
            }
        }
        Some(total)
    }
}

impl ActConfig {
    /// Checks the combinations LeRobot rejects and the shapes the model needs (see
    /// [`ActConfig::check`]); the reason as text.
    pub fn validate(&self) -> Result<(), String> {
        self.check().map_err(|p| p.to_string())
    }

    /// Checks the combinations LeRobot rejects, the shapes the model needs, every size against
    /// its bound in [`limits`] and the weights these sizes make against
    /// [`limits::MAX_PARAMETERS`], before anything is allocated: a config read from a file is
    /// checked here before [`ActConfig::init`].
    pub fn check(&self) -> Result<(), ConfigProblem> {
        size("action_dim", self.action_dim, MAX_WIDTH, false).map_err(|p| if self.action_dim == 0 { problem(p.key, "action_dim must be positive") } else { p })?;
        size("state_dim", self.state_dim, MAX_WIDTH, true)?;
        size("env_state_dim", self.env_state_dim, MAX_WIDTH, true)?;
        limits::at_most(self.cameras.len(), MAX_CAMERAS).map_err(|r| problem("cameras", format!("{r} cameras")))?;
        if self.cameras.is_empty() && self.env_state_dim == 0 {
            return Err(problem("cameras", "ACT needs at least one camera or an environment state"));
        }
        for side in self.image_shape {
            limits::at_most(side, MAX_IMAGE_SIDE).map_err(|r| problem("image_shape", format!("{:?}: {r}", self.image_shape)))?;
        }
        size("chunk_size", self.chunk_size, MAX_CHUNK_SIZE, true)?;
        if self.chunk_size == 0 || self.n_action_steps == 0 || self.n_action_steps > self.chunk_size {
            return Err(problem(
                "n_action_steps",
                format!("n_action_steps ({}) must be in 1..=chunk_size ({})", self.n_action_steps, self.chunk_size),
            ));
        }
        let chunk_values = self.chunk_size.saturating_mul(self.action_dim);
        limits::at_most(chunk_values, MAX_CHUNK_VALUES)
            .map_err(|r| problem("chunk_size", format!("{} actions of {} values: {r} values per chunk", self.chunk_size, self.action_dim)))?;
        if self.temporal_ensemble_coeff.is_some() && self.n_action_steps != 1 {
            return Err(problem("temporal_ensemble_coeff", "temporal ensembling requires n_action_steps = 1"));
        }
        size("dim_model", self.dim_model, MAX_WIDTH, true)?;
        if self.n_heads == 0 || !self.dim_model.is_multiple_of(self.n_heads) {
            return Err(problem("n_heads", format!("dim_model ({}) must be a multiple of n_heads ({})", self.dim_model, self.n_heads)));
        }
        if !self.dim_model.is_multiple_of(4) || self.dim_model == 0 {
            return Err(problem("dim_model", format!("dim_model ({}) must be a positive multiple of 4 (2-D sine embedding)", self.dim_model)));
        }
        size("dim_feedforward", self.dim_feedforward, MAX_WIDTH, false)?;
        size("latent_dim", self.latent_dim, MAX_WIDTH, false)?;
        size("n_encoder_layers", self.n_encoder_layers, MAX_LAYERS, true)?;
        size("n_decoder_layers", self.n_decoder_layers, MAX_LAYERS, true)?;
        size("n_vae_encoder_layers", self.n_vae_encoder_layers, MAX_LAYERS, true)?;
        if self.n_encoder_layers == 0 || self.n_decoder_layers == 0 {
            return Err(problem("n_encoder_layers", "the encoder and the decoder need at least one layer"));
        }
        if self.use_vae && self.n_vae_encoder_layers == 0 {
            return Err(problem("n_vae_encoder_layers", "use_vae needs at least one VAE encoder layer"));
        }
        if !(0.0..1.0).contains(&self.dropout) {
            return Err(problem("dropout", format!("dropout ({}) must be in [0, 1)", self.dropout)));
        }
        let b = &self.backbone;
        size("backbone.stem_channels", b.stem_channels, MAX_WIDTH, false)?;
        for c in b.stage_channels {
            size("backbone.stage_channels", c, MAX_WIDTH, false)?;
        }
        for n in b.blocks {
            size("backbone.blocks", n, MAX_LAYERS, true)?;
        }
        limits::parameters_at_most(self.weights_lower_bound())
            .map_err(|r| problem("dim_model", format!("{} with dim_feedforward {}, chunk_size {}: {r}", self.dim_model, self.dim_feedforward, self.chunk_size)))?;
        Ok(())
    }

    /// The weights the model's sizes fix (every weight matrix and embedding of the transformer,
    /// the projections and, with cameras, the backbone's convolutions; biases and norms not
    /// counted), `None` on overflow: a lower bound of the model's parameter count and of what its
    /// weights file holds.
    pub fn weights_lower_bound(&self) -> Option<u64> {
        let d = self.dim_model;
        let vae_layers = if self.use_vae { self.n_vae_encoder_layers } else { 0 };
        let transformer = limits::transformer_weights(d, self.dim_feedforward, self.n_encoder_layers, self.n_decoder_layers, vae_layers)?;
        let cameras = !self.cameras.is_empty();
        let backbone = if cameras { self.backbone.conv_weights()? } else { 0 };
        let image_proj = if cameras { self.backbone.out_channels() } else { 0 };
        let projections = sum_of_products(&[
            &[image_proj, d],
            &[self.state_dim, d],
            &[self.env_state_dim, d],
            &[self.latent_dim, d],
            &[self.n_1d_tokens(), d],
            &[self.chunk_size, d],
            &[d, self.action_dim],
        ])?;
        let vae = if self.use_vae {
            sum_of_products(&[&[1, d], &[self.state_dim, d], &[self.action_dim, d], &[d, 2, self.latent_dim]])?
        } else {
            0
        };
        transformer.checked_add(backbone)?.checked_add(projections)?.checked_add(vae)
    }

    /// The sizes this config gives that a weights file shows (`naming` says how it names ACT's
    /// tensors), as [`SizeCheck`]s: compare them with the file's header
    /// ([`crate::weights::TensorHeader::check`]) before [`ActConfig::init`], so a config that
    /// does not describe the weights (or asks for far more) is an error before any allocation.
    /// `origin` gives, for an [`ActConfig`] field, the file and the key it was read from.
    pub fn size_checks(&self, naming: ActNaming, origin: &dyn Fn(&'static str) -> (PathBuf, String)) -> Vec<SizeCheck> {
        let at = |field: &'static str, value: usize, tensor: String, axis: usize| {
            let (origin, key) = origin(field);
            SizeCheck { origin, key, value, holds: Holds::Axis { tensor, axis } }
        };
        let layers = |field: &'static str, value: usize, prefix: String| {
            let (origin, key) = origin(field);
            SizeCheck { origin, key, value, holds: Holds::Layers { prefix } }
        };
        let mut checks = Vec::new();
        match naming {
            // PyTorch layouts: Linear weights are [out, in].
            ActNaming::LeRobot => {
                let p = "model.";
                checks.push(at("dim_model", self.dim_model, format!("{p}action_head.weight"), 1));
                checks.push(at("action_dim", self.action_dim, format!("{p}action_head.weight"), 0));
                checks.push(at("dim_feedforward", self.dim_feedforward, format!("{p}encoder.layers.0.linear1.weight"), 0));
                checks.push(at("chunk_size", self.chunk_size, format!("{p}decoder_pos_embed.weight"), 0));
                checks.push(at("latent_dim", self.latent_dim, format!("{p}encoder_latent_input_proj.weight"), 1));
                if self.state_dim > 0 {
                    checks.push(at("state_dim", self.state_dim, format!("{p}encoder_robot_state_input_proj.weight"), 1));
                }
                if self.env_state_dim > 0 {
                    checks.push(at("env_state_dim", self.env_state_dim, format!("{p}encoder_env_state_input_proj.weight"), 1));
                }
                checks.push(layers("n_encoder_layers", self.n_encoder_layers, format!("{p}encoder.layers")));
                checks.push(layers("n_decoder_layers", self.n_decoder_layers, format!("{p}decoder.layers")));
                if self.use_vae {
                    checks.push(layers("n_vae_encoder_layers", self.n_vae_encoder_layers, format!("{p}vae_encoder.layers")));
                }
            }
            // burn's module paths and layouts: Linear weights are [in, out].
            ActNaming::Burn { prefix: p } => {
                checks.push(at("dim_model", self.dim_model, format!("{p}action_head.weight"), 0));
                checks.push(at("action_dim", self.action_dim, format!("{p}action_head.weight"), 1));
                checks.push(at("dim_feedforward", self.dim_feedforward, format!("{p}encoder.layers.0.ff.linear1.weight"), 1));
                checks.push(at("chunk_size", self.chunk_size, format!("{p}decoder_pos"), 0));
                checks.push(at("latent_dim", self.latent_dim, format!("{p}latent_proj.weight"), 0));
                if self.state_dim > 0 {
                    checks.push(at("state_dim", self.state_dim, format!("{p}state_proj.weight"), 0));
                }
                if self.env_state_dim > 0 {
                    checks.push(at("env_state_dim", self.env_state_dim, format!("{p}env_state_proj.weight"), 0));
                }
                checks.push(layers("n_encoder_layers", self.n_encoder_layers, format!("{p}encoder.layers")));
                checks.push(layers("n_decoder_layers", self.n_decoder_layers, format!("{p}decoder.layers")));
                if self.use_vae {
                    checks.push(layers("n_vae_encoder_layers", self.n_vae_encoder_layers, format!("{p}vae.encoder.layers")));
                }
            }
        }
        checks
    }

    /// Tokens of the encoder that are not image features: latent, state (if any), env state (if
    /// any).
    pub fn n_1d_tokens(&self) -> usize {
        1 + usize::from(self.state_dim > 0) + usize::from(self.env_state_dim > 0)
    }

    /// Tokens the VAE encoder reads: `[cls, state (if any), a_1..a_k]`.
    pub fn n_vae_tokens(&self) -> usize {
        1 + usize::from(self.state_dim > 0) + self.chunk_size
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn defaults_are_lerobots_and_validate() {
        let c = ActConfig::new(14, 14);
        assert_eq!((c.chunk_size, c.dim_model, c.n_heads, c.dim_feedforward), (100, 512, 8, 3200));
        assert_eq!((c.n_encoder_layers, c.n_decoder_layers, c.n_vae_encoder_layers), (4, 1, 4));
        assert_eq!((c.latent_dim, c.kl_weight, c.pre_norm), (32, 10.0, false));
        c.validate().unwrap();
        assert_eq!(c.n_1d_tokens(), 2);
        assert_eq!(c.n_vae_tokens(), 102);
    }

    /// Every size has a bound, checked with the key it concerns before anything is allocated.
    #[test]
    fn sizes_are_bounded() {
        let c = ActConfig::new(14, 14);
        assert!(c.weights_lower_bound().expect("counted") > 20_000_000, "ResNet18 and the transformer");
        for (config, key, needle) in [
            (c.clone().with_dim_model(1 << 20), "dim_model", "1048576 is above the largest supported 65536"),
            (c.clone().with_dim_feedforward(1 << 22), "dim_feedforward", "4194304 is above the largest supported 65536"),
            (c.clone().with_n_encoder_layers(1000), "n_encoder_layers", "1000 is above the largest supported 256"),
            (c.clone().with_chunk_size(20_000).with_n_action_steps(1), "chunk_size", "20000 is above the largest supported 16384"),
            (c.clone().with_image_shape([3, 480, 100_000]), "image_shape", "100000 is above the largest supported 8192"),
            (c.clone().with_dim_model(65_536).with_dim_feedforward(65_536), "dim_model", "weights, above the largest supported 1073741824"),
            (c.clone().with_backbone(ResNetConfig::new().with_stage_channels([64, 128, 256, 1 << 20])), "backbone.stage_channels", "1048576 is above"),
            (ActConfig::new(14, 0), "action_dim", "action_dim must be positive"),
        ] {
            let p = config.check().unwrap_err();
            assert_eq!(p.key, key, "{p}");
            assert!(p.reason.contains(needle), "{p}");
        }
    }

    #[test]
    fn validation_rejects_bad_combinations() {
        assert!(ActConfig::new(14, 14).with_n_action_steps(101).validate().is_err());
        assert!(ActConfig::new(14, 14).with_temporal_ensemble_coeff(Some(0.01)).validate().is_err());
        assert!(
            ActConfig::new(14, 14).with_temporal_ensemble_coeff(Some(0.01)).with_n_action_steps(1).validate().is_ok()
        );
        assert!(ActConfig::new(14, 14).with_n_heads(7).validate().is_err());
        assert!(ActConfig::new(14, 14).with_cameras(vec![]).validate().is_err());
    }
}
