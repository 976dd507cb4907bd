//! ACT hyperparameters. Defaults are LeRobot 0.4.4's `ACTConfig` (which follow the paper's code).

use burn::config::Config;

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

impl ActConfig {
    /// Checks the combinations LeRobot rejects and the shapes the model needs.
    pub fn validate(&self) -> Result<(), String> {
        if self.action_dim == 0 {
            return Err("action_dim must be positive".into());
        }
        if self.cameras.is_empty() && self.env_state_dim == 0 {
            return Err("ACT needs at least one camera or an environment state".into());
        }
        if self.chunk_size == 0 || self.n_action_steps == 0 || self.n_action_steps > self.chunk_size {
            return Err(format!(
                "n_action_steps ({}) must be in 1..=chunk_size ({})",
                self.n_action_steps, self.chunk_size
            ));
        }
        if self.temporal_ensemble_coeff.is_some() && self.n_action_steps != 1 {
            return Err("temporal ensembling requires n_action_steps = 1".into());
        }
        if self.n_heads == 0 || !self.dim_model.is_multiple_of(self.n_heads) {
            return Err(format!("dim_model ({}) must be a multiple of n_heads ({})", self.dim_model, self.n_heads));
        }
        if !self.dim_model.is_multiple_of(4) {
            return Err(format!("dim_model ({}) must be a multiple of 4 (2-D sine embedding)", self.dim_model));
        }
        if self.n_encoder_layers == 0 || self.n_decoder_layers == 0 {
            return Err("the encoder and the decoder need at least one layer".into());
        }
        if self.use_vae && self.n_vae_encoder_layers == 0 {
            return Err("use_vae needs at least one VAE encoder layer".into());
        }
        if !(0.0..1.0).contains(&self.dropout) {
            return Err(format!("dropout ({}) must be in [0, 1)", self.dropout));
        }
        Ok(())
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
