//! Training ACT through the shared loop: the config from the experiment, the loss on loader
//! batches (images scaled to [0, 1] by the loader, ImageNet-normalized here), and loading the
//! trained run as an [`ActPolicy`].

use std::path::Path;

use burn::module::Module;
use burn::tensor::{Bool, Tensor, TensorData};
use mimic_core::config::ActPolicy as ActSettings;
use mimic_core::normalize::Normalizer;
use mimic_core::rng::SplitMix64;

use super::config::ActNaming;
use super::stats::{IMAGENET_MEAN, IMAGENET_STD};
use super::{Act, ActConfig, ActInput, ActPolicy, FeatureStats, NormStats, ResNetConfig, act_loss};
use crate::data::{ACTION, ENV_STATE, Features, STATE, TensorBatch};
use crate::error::{PoliciesError, Result};
use crate::trainer::{LossTerms, TrainableModel};

/// The backbone a config name stands for.
pub fn backbone(name: &str) -> ResNetConfig {
    match name {
        "resnet34" => ResNetConfig::resnet34(),
        "resnet10" => ResNetConfig::new().with_blocks([1, 1, 1, 1]),
        "small" => ResNetConfig::new().with_stem_channels(16).with_stage_channels([16, 32, 64, 128]).with_blocks([1, 1, 1, 1]),
        _ => ResNetConfig::resnet18(),
    }
}

/// Channels per group of `backbone_norm = "group_norm"`.
pub const GROUP_NORM_CHANNELS: usize = 16;

/// The model config for the experiment's settings over the dataset's features.
pub fn act_config(p: &ActSettings, f: &Features) -> Result<ActConfig> {
    let [h, w] = match (p.cameras.is_empty(), f.image_size) {
        (false, Some(size)) => size,
        (false, None) => return Err(PoliciesError::Config("ACT needs camera images; the dataset has none".into())),
        // No camera: the image shape is unused.
        (true, _) => [1, 1],
    };
    let c = ActConfig::new(f.state_dim, f.action_dim)
        .with_env_state_dim(f.env_dim)
        .with_cameras(p.cameras.iter().map(|c| format!("observation.images.{c}")).collect())
        .with_image_shape([3, h, w])
        .with_chunk_size(p.chunk_size)
        .with_n_action_steps(p.n_action_steps)
        .with_temporal_ensemble_coeff(p.temporal_ensemble_coeff)
        .with_dim_model(p.dim_model)
        .with_n_heads(p.n_heads)
        .with_dim_feedforward(p.dim_feedforward)
        .with_n_encoder_layers(p.n_encoder_layers)
        .with_n_decoder_layers(p.n_decoder_layers)
        .with_n_vae_encoder_layers(p.n_vae_encoder_layers)
        .with_latent_dim(p.latent_dim)
        .with_use_vae(p.use_vae)
        .with_dropout(p.dropout)
        .with_kl_weight(p.kl_weight)
        .with_pre_norm(p.pre_norm)
        .with_backbone(backbone(&p.backbone).with_group_norm_channels(if p.backbone_norm == "group_norm" { GROUP_NORM_CHANNELS } else { 0 }));
    c.validate().map_err(PoliciesError::Config)?;
    Ok(c)
}

/// ACT with its loss weight, as the loop trains it.
#[derive(Module, Debug)]
pub struct ActTrainer {
    /// The model.
    pub model: Act,
    /// Weight of the KL term.
    pub kl_weight: f64,
}

/// `[B, 3, H, W]` in [0, 1] to ImageNet-normalized.
pub(crate) fn imagenet(x: Tensor<4>) -> Tensor<4> {
    let device = x.device();
    let mean = Tensor::<4>::from_data(TensorData::new(IMAGENET_MEAN.to_vec(), [1, 3, 1, 1]), &device);
    let std = Tensor::<4>::from_data(TensorData::new(IMAGENET_STD.to_vec(), [1, 3, 1, 1]), &device);
    (x - mean) / std
}

impl TrainableModel for ActTrainer {
    /// Shapes: state `[B, S]`, images `[B, 3, H, W]` per camera, actions `[B, K, A]`, pad
    /// `[B, K]` -> l1 + kl_weight * kld.
    fn loss(&self, batch: &TensorBatch, rng: &mut SplitMix64) -> LossTerms {
        let device = batch.obs.device();
        let b = batch.len;
        let latent = self.model.latent_dim;
        // Drawn per batch row (crate::shard), so a data-parallel rank draws its rows' noise.
        let eps: Vec<f32> = crate::shard::draw_rows(rng, b, |r| (0..latent).map(|_| crate::nn::standard_normal(r)).collect::<Vec<f32>>()).concat();
        let input = ActInput { state: Some(batch.state.clone()), images: batch.images.iter().cloned().map(imagenet).collect(), env_state: batch.env_state.clone() };
        let pad: Tensor<2, Bool> = batch.is_pad.clone().greater_elem(0.5);
        let out = self.model.forward_train(&input, batch.actions.clone(), pad.clone(), Tensor::from_data(TensorData::new(eps, [b, latent]), &device));
        let l = act_loss(&out, batch.actions.clone(), pad, self.kl_weight);
        let mut parts = vec![("l1", l.l1)];
        if let Some(k) = l.kld {
            parts.push(("kld", k));
        }
        LossTerms { total: l.loss, parts }
    }
}

/// The normalizer's mean/std in the ACT policy's form.
pub fn norm_stats(norm: &Normalizer) -> NormStats {
    norm.features
        .iter()
        .filter(|(k, _)| [STATE, ENV_STATE, ACTION].contains(&k.as_str()))
        .map(|(k, f)| (k.clone(), FeatureStats { mean: f.mean.clone(), std: f.std.clone() }))
        .collect()
}

/// Loads a checkpoint folder written by training as a policy (its settings `p` read from the
/// checkpoint's `config.toml`).
pub fn load_trained(dir: &Path, p: &ActSettings) -> Result<ActPolicy> {
    let (config, model, stats) = load_trained_model(dir, &dir.join("config.toml"), p)?;
    Ok(ActPolicy::new(config, model, Some(stats)))
}

/// The model config, the model (on the inference device) and the statistics of a checkpoint
/// folder written by training, its settings `p` read from `config_file` (named in errors).
///
/// Before the model is built, the sizes `p` and `policy.json` give are checked against the
/// shapes the checkpoint's `model.safetensors` holds (its header alone is read): a config that
/// does not describe the weights is an error naming the key, never an allocation it sizes.
pub fn load_trained_model(dir: &Path, config_file: &Path, p: &ActSettings) -> Result<(ActConfig, Act, NormStats)> {
    let (norm, features) = crate::checkpoint::read_common(dir)?;
    let config = act_config(p, &features)?;
    let weights = dir.join(crate::trainer::WEIGHTS);
    let meta = dir.join(crate::trainer::POLICY_META);
    let origin = |field: &'static str| match field {
        "state_dim" => (meta.clone(), "features.state_dim".to_string()),
        "env_state_dim" => (meta.clone(), "features.env_dim".to_string()),
        "action_dim" => (meta.clone(), "features.action_dim".to_string()),
        f => (config_file.to_path_buf(), format!("policy.{f}")),
    };
    crate::weights::TensorHeader::open(&weights)?.check(&config.size_checks(ActNaming::Burn { prefix: "model." }, &origin))?;
    let trainer = ActTrainer { model: config.init(&crate::inference_device()), kl_weight: p.kl_weight };
    let trainer = crate::trainer::load_weights(trainer, &weights)?;
    Ok((config, trainer.model, norm_stats(&norm)))
}
