//! ACT as a closed-loop [`Policy`], and mimic's ACT checkpoint directory.
//!
//! Normalization lives outside the model: state (and environment state) are standardized with
//! the saved stats, images go from HWC bytes to CHW floats in `[0, 1]` and are standardized with
//! the camera's stats (ImageNet's mean/std when there are none, as LeRobot's ACT recipe uses),
//! and the predicted chunk is mapped back to the action space. Chunks are executed through an
//! [`ActionQueue`] or, with `temporal_ensemble_coeff`, a [`TemporalEnsembler`] predicting at
//! every step. Features without stats pass through unchanged (inputs normalized upstream).

use std::path::Path;

use burn::config::Config;
use burn::module::Module;
use burn::store::{ModuleSnapshot, SafetensorsStore};
use burn::tensor::{Device, Tensor, TensorData};
use mimic_core::chunking::{ActionQueue, TemporalEnsembler};
use mimic_core::policy::{Observation, Policy, PolicyError};

use super::config::{ActConfig, ActNaming};
use super::stats::{FeatureStats, IMAGENET_MEAN, IMAGENET_STD, NormStats};
use super::model::{Act, ActInput};
use crate::weights::{PolicyLoadError, TensorHeader, write_atomic};

/// Added to standard deviations before dividing (LeRobot's normalizer).
const STD_EPS: f32 = 1e-8;

/// File names inside a mimic ACT checkpoint directory.
pub mod files {
    /// Weights, burn-store SafeTensors (burn's module paths, burn layouts).
    pub const MODEL: &str = "model.safetensors";
    /// The [`ActConfig`](crate::act::ActConfig), burn Config JSON.
    pub const CONFIG: &str = "act.json";
    /// Normalization statistics by feature (`{"observation.state": {"mean": [..], "std": [..]}}`).
    pub const STATS: &str = "stats.json";
}

/// Writes a mimic ACT checkpoint: `model.safetensors` (burn-store), `act.json` and, when given,
/// `stats.json`, into `dir` (created if needed).
pub fn save_checkpoint(dir: &Path, config: &ActConfig, model: &Act, stats: Option<&NormStats>) -> Result<(), PolicyLoadError> {
    std::fs::create_dir_all(dir).map_err(|e| PolicyLoadError::io(dir, e))?;
    let path = dir.join(files::MODEL);
    let tmp = dir.join(format!("{}.tmp", files::MODEL));
    model
        .save_into(&mut SafetensorsStore::from_file(&tmp))
        .map_err(|e| PolicyLoadError::Format { path: tmp.clone(), reason: e.to_string() })?;
    std::fs::rename(&tmp, &path).map_err(|e| PolicyLoadError::io(&path, e))?;
    let json = serde_json::to_string_pretty(config).expect("configs serialize");
    write_atomic(&dir.join(files::CONFIG), json.as_bytes())?;
    if let Some(stats) = stats {
        let json = serde_json::to_string_pretty(stats).expect("stats serialize");
        write_atomic(&dir.join(files::STATS), json.as_bytes())?;
    }
    Ok(())
}

/// Reads a checkpoint written by [`save_checkpoint`]: the config, the model on `device` and the
/// stats (`None` without `stats.json`).
///
/// Before the model is built, `act.json`'s sizes are checked against their bounds and against the
/// shapes `model.safetensors`'s header holds; the stats must have the config's sizes.
pub fn load_checkpoint(dir: &Path, device: &Device) -> Result<(ActConfig, Act, Option<NormStats>), PolicyLoadError> {
    let config_path = dir.join(files::CONFIG);
    let config = ActConfig::load(&config_path)
        .map_err(|e| PolicyLoadError::Format { path: config_path.clone(), reason: e.to_string() })?;
    config
        .check()
        .map_err(|p| PolicyLoadError::Config { path: config_path.clone(), key: p.key.to_string(), reason: p.reason })?;
    let path = dir.join(files::MODEL);
    if !path.exists() {
        return Err(PolicyLoadError::io(&path, std::io::Error::from(std::io::ErrorKind::NotFound)));
    }
    let origin = |field: &'static str| (config_path.clone(), field.to_string());
    TensorHeader::open(&path)?.check(&config.size_checks(ActNaming::Burn { prefix: "" }, &origin))?;
    let stats_path = dir.join(files::STATS);
    let stats: Option<NormStats> = if stats_path.exists() {
        let text = std::fs::read_to_string(&stats_path).map_err(|e| PolicyLoadError::io(&stats_path, e))?;
        Some(serde_json::from_str(&text).map_err(|e| PolicyLoadError::Format { path: stats_path.clone(), reason: e.to_string() })?)
    } else {
        None
    };
    if let Some(stats) = &stats {
        check_stats(&config, stats, &stats_path)?;
    }
    let mut model = config.init(device);
    let result = model
        .load_from(&mut SafetensorsStore::from_file(&path))
        .map_err(|e| PolicyLoadError::Format { path: path.clone(), reason: e.to_string() })?;
    if let Some((key, _)) = result.missing.first() {
        return Err(PolicyLoadError::MissingKey { path, key: key.clone() });
    }
    if let Some(e) = result.errors.first() {
        return Err(PolicyLoadError::Format { path, reason: e.to_string() });
    }
    Ok((config, model, stats))
}

/// Checks that every feature of `stats` (read from `path`) has the values `config` reads: as
/// many as the state, environment state or action has, 3 (channels) for a camera.
pub fn check_stats(config: &ActConfig, stats: &NormStats, path: &Path) -> Result<(), PolicyLoadError> {
    for (key, s) in stats {
        let want = match key.as_str() {
            "observation.state" => config.state_dim,
            "observation.environment_state" => config.env_state_dim,
            "action" => config.action_dim,
            k if config.cameras.iter().any(|c| c == k) => 3,
            _ => continue,
        };
        if s.mean.len() != want || s.std.len() != want {
            return Err(PolicyLoadError::Config {
                path: path.to_path_buf(),
                key: key.clone(),
                reason: format!("{} means and {} standard deviations; the policy's config gives {want} values", s.mean.len(), s.std.len()),
            });
        }
    }
    Ok(())
}

enum Executor {
    Queue(ActionQueue),
    Ensemble(TemporalEnsembler),
}

/// ACT acting one control step at a time.
pub struct ActPolicy {
    config: ActConfig,
    model: Act,
    stats: NormStats,
    device: Device,
    executor: Executor,
}

impl std::fmt::Debug for ActPolicy {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("ActPolicy").field("config", &self.config).field("stats", &self.stats.keys()).finish()
    }
}

fn err(msg: impl Into<String>) -> PolicyError {
    PolicyError(msg.into())
}

fn standardize(x: &[f32], stats: Option<&FeatureStats>, name: &str) -> Result<Vec<f32>, PolicyError> {
    match stats {
        None => Ok(x.to_vec()),
        Some(s) if s.mean.len() == x.len() && s.std.len() == x.len() => {
            Ok(x.iter().zip(&s.mean).zip(&s.std).map(|((x, m), s)| (x - m) / (s + STD_EPS)).collect())
        }
        Some(s) => Err(err(format!("{name}: {} values but stats for {}", x.len(), s.mean.len()))),
    }
}

impl ActPolicy {
    /// A policy running `model` (moved to the inference device), with `stats` (`None`: the
    /// observations are already normalized and actions are returned as predicted).
    pub fn new(config: ActConfig, model: Act, stats: Option<NormStats>) -> Self {
        let device = crate::inference_device();
        let model = model.valid().to_device(&device);
        let executor = match config.temporal_ensemble_coeff {
            Some(m) => Executor::Ensemble(TemporalEnsembler::new(m as f32, config.chunk_size, config.action_dim)),
            None => Executor::Queue(ActionQueue::new(config.chunk_size, config.action_dim, config.n_action_steps)),
        };
        Self { config, model, stats: stats.unwrap_or_default(), device, executor }
    }

    /// Loads a mimic checkpoint directory (see [`save_checkpoint`]).
    pub fn load(dir: &Path) -> Result<Self, PolicyLoadError> {
        let (config, model, stats) = load_checkpoint(dir, &crate::inference_device())?;
        Ok(Self::new(config, model, stats))
    }

    /// The hyperparameters.
    pub fn config(&self) -> &ActConfig {
        &self.config
    }

    /// The model's inputs for one observation (batch of 1), normalized.
    pub fn input(&self, obs: &Observation) -> Result<ActInput, PolicyError> {
        let c = &self.config;
        let vector = |x: &[f32], name: &str, dim: usize| -> Result<Tensor<2>, PolicyError> {
            if x.len() != dim {
                return Err(err(format!("{name}: {} values, the policy expects {dim}", x.len())));
            }
            let v = standardize(x, self.stats.get(name), name)?;
            Ok(Tensor::from_data(TensorData::new(v, [1, dim]), &self.device))
        };
        let state = (c.state_dim > 0).then(|| vector(&obs.state, "observation.state", c.state_dim)).transpose()?;
        let env_state = if c.env_state_dim > 0 {
            let env = obs.environment_state.as_deref().ok_or_else(|| err("the policy needs the environment state"))?;
            Some(vector(env, "observation.environment_state", c.env_state_dim)?)
        } else {
            None
        };
        let mut images = Vec::with_capacity(c.cameras.len());
        for key in &c.cameras {
            let name = key.strip_prefix("observation.images.").unwrap_or(key);
            let image = obs.images.get(name).ok_or_else(|| err(format!("no image from camera `{name}`")))?;
            let (h, w) = (image.height as usize, image.width as usize);
            if image.pixels.len() != h * w * 3 {
                return Err(err(format!("camera `{name}`: {} bytes for {h}x{w} RGB", image.pixels.len())));
            }
            let (mean, std) = match self.stats.get(key) {
                Some(s) if s.mean.len() == 3 && s.std.len() == 3 => ([s.mean[0], s.mean[1], s.mean[2]], [s.std[0], s.std[1], s.std[2]]),
                Some(_) => return Err(err(format!("camera `{name}`: stats must have 3 channels"))),
                None => (IMAGENET_MEAN, IMAGENET_STD),
            };
            let mut chw = vec![0.0f32; 3 * h * w];
            for (i, px) in image.pixels.chunks_exact(3).enumerate() {
                for ch in 0..3 {
                    chw[ch * h * w + i] = (f32::from(px[ch]) / 255.0 - mean[ch]) / (std[ch] + STD_EPS);
                }
            }
            images.push(Tensor::from_data(TensorData::new(chw, [1, 3, h, w]), &self.device));
        }
        Ok(ActInput { state, images, env_state })
    }

    /// The chunk predicted for `obs`, in the action space: `chunk_size * action_dim` values,
    /// row-major.
    pub fn predict_chunk(&self, obs: &Observation) -> Result<Vec<f32>, PolicyError> {
        let input = self.input(obs)?;
        let data = crate::on_pool(|| self.model.forward(&input).into_data());
        let mut v = data.try_into_vec::<f32>().map_err(|e| err(format!("model output: {e:?}")))?;
        if let Some(s) = self.stats.get("action") {
            let a = self.config.action_dim;
            if s.mean.len() != a || s.std.len() != a {
                return Err(err(format!("action stats for {} values, the policy acts in {a}", s.mean.len())));
            }
            for step in v.chunks_exact_mut(a) {
                for ((x, m), sd) in step.iter_mut().zip(&s.mean).zip(&s.std) {
                    *x = *x * (sd + STD_EPS) + m;
                }
            }
        }
        Ok(v)
    }
}

impl Policy for ActPolicy {
    fn name(&self) -> String {
        "act".into()
    }

    fn reset(&mut self) {
        match &mut self.executor {
            Executor::Queue(q) => q.reset(),
            Executor::Ensemble(e) => e.reset(),
        }
    }

    fn act(&mut self, obs: &Observation) -> Result<Vec<f32>, PolicyError> {
        let needs_chunk = match &self.executor {
            Executor::Queue(q) => q.needs_chunk(),
            Executor::Ensemble(_) => true,
        };
        if !needs_chunk && let Executor::Queue(q) = &mut self.executor {
            return q.pop().ok_or_else(|| err("empty action queue"));
        }
        let chunk = self.predict_chunk(obs)?;
        match &mut self.executor {
            Executor::Queue(q) => {
                q.push_chunk(&chunk).map_err(|e| err(e.to_string()))?;
                q.pop().ok_or_else(|| err("empty action queue"))
            }
            Executor::Ensemble(e) => e.update(&chunk).map_err(|e| err(e.to_string())),
        }
    }

    fn chunk(&mut self, obs: &Observation) -> Result<Option<Vec<Vec<f32>>>, PolicyError> {
        let a = self.config.action_dim;
        Ok(Some(self.predict_chunk(obs)?.chunks(a).map(<[f32]>::to_vec).collect()))
    }

    fn reads_images_next(&self) -> bool {
        match &self.executor {
            Executor::Queue(q) => q.needs_chunk(),
            Executor::Ensemble(_) => true,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::act::ResNetConfig;
    use mimic_core::policy::CameraImage;

    fn tiny() -> ActConfig {
        ActConfig::new(3, 2)
            .with_chunk_size(4)
            .with_n_action_steps(3)
            .with_dim_model(16)
            .with_n_heads(2)
            .with_dim_feedforward(32)
            .with_n_encoder_layers(1)
            .with_n_vae_encoder_layers(1)
            .with_latent_dim(4)
            .with_image_shape([3, 32, 32])
            .with_backbone(ResNetConfig::new().with_stem_channels(8).with_stage_channels([8, 8, 16, 16]).with_blocks([1, 1, 1, 1]))
    }

    fn obs(seed: u8) -> Observation {
        let mut o = Observation { state: vec![0.5, -1.0, 2.0 + f32::from(seed)], ..Default::default() };
        let pixels = (0..32 * 32 * 3).map(|i| (i as u8).wrapping_mul(7).wrapping_add(seed)).collect();
        o.images.insert("top".into(), CameraImage { height: 32, width: 32, pixels });
        o
    }

    fn stats() -> NormStats {
        let mut s = NormStats::new();
        s.insert("observation.state".into(), FeatureStats { mean: vec![1.0, 0.0, -1.0], std: vec![2.0, 0.5, 1.0] });
        s.insert("action".into(), FeatureStats { mean: vec![10.0, -10.0], std: vec![3.0, 0.1] });
        s
    }

    #[test]
    fn images_become_imagenet_normalized_chw() {
        let c = tiny();
        let policy = ActPolicy::new(c.clone(), c.init(&crate::inference_device()), None);
        let o = obs(3);
        let input = policy.input(&o).expect("valid observation");
        let img = input.images[0].clone().into_data().try_into_vec::<f32>().expect("f32");
        // Pixel (row 1, column 2), green channel.
        let i = 32 + 2;
        let want = (f32::from(o.images["top"].pixels[i * 3 + 1]) / 255.0 - IMAGENET_MEAN[1]) / IMAGENET_STD[1];
        assert!((img[32 * 32 + i] - want).abs() < 1e-5);
        let mut bad = o.clone();
        bad.state.push(0.0);
        assert!(policy.input(&bad).is_err());
        bad = o.clone();
        bad.images.clear();
        assert!(policy.input(&bad).unwrap_err().0.contains("top"));
    }

    /// Stats on the way in and out equal normalizing by hand around a policy without stats.
    #[test]
    fn stats_are_applied_in_and_undone_out() {
        let c = tiny();
        let model = c.init(&crate::inference_device());
        let with = ActPolicy::new(c.clone(), model.clone(), Some(stats()));
        let without = ActPolicy::new(c, model, None);
        let o = obs(1);
        let s = stats();
        let mut pre = o.clone();
        pre.state = standardize(&o.state, s.get("observation.state"), "s").expect("3 values");
        let raw = without.predict_chunk(&pre).expect("chunk");
        let a = &s["action"];
        let want: Vec<f32> = raw.iter().enumerate().map(|(i, x)| x * (a.std[i % 2] + STD_EPS) + a.mean[i % 2]).collect();
        let got = with.predict_chunk(&o).expect("chunk");
        for (g, w) in got.iter().zip(&want) {
            assert!((g - w).abs() < 1e-4, "{g} vs {w}");
        }
    }

    #[test]
    fn queue_executes_n_action_steps_then_predicts_again() {
        let c = tiny();
        let mut policy = ActPolicy::new(c.clone(), c.init(&crate::inference_device()), None);
        let chunk_a = policy.predict_chunk(&obs(0)).expect("chunk");
        let chunk_b = policy.predict_chunk(&obs(9)).expect("chunk");
        assert_ne!(chunk_a, chunk_b);
        for step in 0..3 {
            // Only the first call of a chunk sees its observation, and says so beforehand.
            assert_eq!(policy.reads_images_next(), step == 0, "step {step}");
            let o = if step == 0 { obs(0) } else { obs(9) };
            assert_eq!(policy.act(&o).expect("act"), chunk_a[step * 2..step * 2 + 2].to_vec());
        }
        assert!(policy.reads_images_next());
        assert_eq!(policy.act(&obs(9)).expect("act"), chunk_b[0..2].to_vec(), "a new chunk after 3 steps");
        // A queued step needs no frame at all.
        let mut blind = obs(9);
        blind.images.clear();
        assert_eq!(policy.act(&blind).expect("act"), chunk_b[2..4].to_vec());
        policy.reset();
        assert_eq!(policy.act(&obs(0)).expect("act"), chunk_a[0..2].to_vec(), "reset drops the queue");
    }

    #[test]
    fn temporal_ensembling_predicts_every_step() {
        let c = tiny().with_n_action_steps(1).with_temporal_ensemble_coeff(Some(0.01));
        let model = c.init(&crate::inference_device());
        let mut policy = ActPolicy::new(c.clone(), model, None);
        let mut reference = TemporalEnsembler::new(0.01, 4, 2);
        for t in 0..6u8 {
            let o = obs(t);
            let want = reference.update(&policy.predict_chunk(&o).expect("chunk")).expect("shape");
            assert!(policy.reads_images_next(), "an ensembler reads every frame");
            assert_eq!(policy.act(&o).expect("act"), want);
        }
    }

    #[test]
    fn checkpoint_round_trips() {
        let c = tiny();
        let model = c.init(&crate::inference_device());
        let dir = std::env::temp_dir().join(format!("mimic-act-ckpt-{}", std::process::id()));
        save_checkpoint(&dir, &c, &model, Some(&stats())).expect("save");
        let (c2, model2, stats2) = load_checkpoint(&dir, &crate::inference_device()).expect("load");
        assert_eq!(c, c2);
        assert_eq!(stats2, Some(stats()));
        let (a, b) = (ActPolicy::new(c, model, None), ActPolicy::new(c2, model2, None));
        assert_eq!(a.predict_chunk(&obs(2)).expect("chunk"), b.predict_chunk(&obs(2)).expect("chunk"));
        // An edited act.json: a width past its bound, then one the weights do not have.
        let config_path = dir.join(files::CONFIG);
        let text = std::fs::read_to_string(&config_path).expect("act.json");
        let mut json: serde_json::Value = serde_json::from_str(&text).expect("json");
        json["dim_feedforward"] = serde_json::json!(4_194_304);
        std::fs::write(&config_path, json.to_string()).expect("write");
        let e = load_checkpoint(&dir, &crate::inference_device()).unwrap_err().to_string();
        assert_eq!(e, format!("{}: `dim_feedforward`: 4194304 is above the largest supported 65536", config_path.display()));
        json["dim_feedforward"] = serde_json::json!(64);
        std::fs::write(&config_path, json.to_string()).expect("write");
        let e = load_checkpoint(&dir, &crate::inference_device()).unwrap_err().to_string();
        assert!(e.starts_with(&format!("{}: `dim_feedforward` is 64, but", config_path.display())) && e.contains("`encoder.layers.0.ff.linear1.weight` of shape [16, 32]"), "{e}");
        std::fs::write(&config_path, &text).expect("write");
        // Stats of another size than the config's.
        let mut bad = stats();
        bad.get_mut("action").expect("action").mean.push(0.0);
        std::fs::write(dir.join(files::STATS), serde_json::to_string(&bad).expect("json")).expect("write");
        let e = load_checkpoint(&dir, &crate::inference_device()).unwrap_err().to_string();
        assert!(e.contains("stats.json: `action`: 3 means and 2 standard deviations; the policy's config gives 2 values"), "{e}");
        std::fs::remove_file(dir.join(files::MODEL)).expect("remove");
        let e = load_checkpoint(&dir, &crate::inference_device()).unwrap_err().to_string();
        assert!(e.contains("model.safetensors"), "{e}");
        std::fs::remove_dir_all(&dir).expect("cleanup");
    }
}
