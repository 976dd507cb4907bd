//! LeRobot 0.4.4 ACT checkpoints (`ACTPolicy.save_pretrained` folders: `config.json` +
//! `model.safetensors`): import into [`Act`] and export back, so LeRobot can load what mimic
//! trains.
//!
//! The names are LeRobot's state-dict keys (prefix `model.`). PyTorch stores Linear weights
//! `[out, in]` and burn `[in, out]`, so they are transposed; `nn.MultiheadAttention` fuses the
//! q, k and v projections (`in_proj_weight [3d, d]`, q first), split here into three Linears.
//! Convolution weights are `[out, in, kh, kw]` in both. One function ([`visit_act`]) lists every
//! tensor, so import and export cannot disagree on a name.
//!
//! Normalization statistics are outside the model in LeRobot >= 0.4 (processor files
//! `policy_preprocessor*.safetensors`, keys `observation.state.mean`, ...); older checkpoints keep
//! them in the weights (`normalize_inputs.buffer_observation_state.mean`, ...). Either is read
//! when present; a folder with neither (inputs normalized elsewhere) gives no stats.

use std::collections::BTreeSet;
use std::path::{Path, PathBuf};

use burn::module::Param;
use burn::nn::conv::Conv2d;
use burn::nn::{LayerNorm, Linear};
use burn::tensor::{Device, Tensor, TensorData};
use serde_json::{Map, Value, json};

use super::backbone::{FrozenBatchNorm2d, ResNet};
use super::config::{ActConfig, ActNaming, Activation, ResNetConfig};
use super::model::{Act, Attention, Decoder, Encoder, VaeEncoder};
use super::stats::{FeatureStats, IMAGENET_MEAN, IMAGENET_STD, NormStats};
use crate::weights::{PolicyLoadError, TensorFile, TensorHeader, TensorMap, write_safetensors};

/// An imported LeRobot ACT policy.
#[derive(Debug)]
pub struct LeRobotAct {
    /// The hyperparameters read from `config.json`.
    pub config: ActConfig,
    /// The model with the checkpoint's weights.
    pub model: Act,
    /// Normalization statistics, when the folder has them.
    pub stats: Option<NormStats>,
}

/// One tensor exchange in PyTorch layout: an importer returns the file's values for `key`
/// (checked against `shape`), an exporter records `current()` and returns `None`.
pub trait WeightVisitor {
    /// Visits tensor `key` of PyTorch shape `shape`; `optional` tensors may be absent on import.
    fn visit(
        &mut self,
        key: &str,
        shape: &[usize],
        optional: bool,
        current: &dyn Fn() -> Vec<f32>,
    ) -> Result<Option<Vec<f32>>, PolicyLoadError>;
}

fn values<const D: usize>(t: Tensor<D>) -> Vec<f32> {
    t.into_data().convert::<f32>().try_into_vec::<f32>().expect("f32 tensor data")
}

fn replace<const D: usize>(p: &mut Param<Tensor<D>>, t: Tensor<D>) {
    let id = p.id;
    *p = p.clone().transform_for_load(t, id);
}

fn tensor<const D: usize>(data: Vec<f32>, shape: [usize; D], device: &Device) -> Tensor<D> {
    Tensor::from_data(TensorData::new(data, shape), device)
}

// The shapes and devices below are the parameters' lazy ones: an import replaces every
// parameter without drawing its initial values first (`val()` would), an export reads the values
// only in `current`.

/// A tensor stored with the same layout in both frameworks (optionally with a leading 1).
fn plain<const D: usize>(v: &mut impl WeightVisitor, key: &str, p: &mut Param<Tensor<D>>, lead_one: bool, optional: bool) -> Result<(), PolicyLoadError> {
    let dims: [usize; D] = p.lazy_shape().dims();
    let device = p.lazy_device();
    let mut shape = dims.to_vec();
    if lead_one {
        shape.insert(0, 1);
    }
    let data = v.visit(key, &shape, optional, &|| values(p.val()))?;
    if let Some(data) = data {
        replace(p, tensor(data, dims, &device));
    }
    Ok(())
}

fn linear(v: &mut impl WeightVisitor, prefix: &str, l: &mut Linear) -> Result<(), PolicyLoadError> {
    let [d_in, d_out]: [usize; 2] = l.weight.lazy_shape().dims();
    let device = l.weight.lazy_device();
    let data = v.visit(&format!("{prefix}.weight"), &[d_out, d_in], false, &|| values(l.weight.val().transpose()))?;
    if let Some(data) = data {
        replace(&mut l.weight, tensor(data, [d_out, d_in], &device).transpose());
    }
    if let Some(b) = l.bias.as_mut() {
        plain(v, &format!("{prefix}.bias"), b, false, false)?;
    }
    Ok(())
}

fn layer_norm(v: &mut impl WeightVisitor, prefix: &str, n: &mut LayerNorm) -> Result<(), PolicyLoadError> {
    plain(v, &format!("{prefix}.weight"), &mut n.gamma, false, false)?;
    if let Some(b) = n.beta.as_mut() {
        plain(v, &format!("{prefix}.bias"), b, false, false)?;
    }
    Ok(())
}

fn conv(v: &mut impl WeightVisitor, prefix: &str, c: &mut Conv2d) -> Result<(), PolicyLoadError> {
    plain(v, &format!("{prefix}.weight"), &mut c.weight, false, false)?;
    if let Some(b) = c.bias.as_mut() {
        plain(v, &format!("{prefix}.bias"), b, false, false)?;
    }
    Ok(())
}

fn batch_norm(v: &mut impl WeightVisitor, prefix: &str, bn: &mut FrozenBatchNorm2d) -> Result<(), PolicyLoadError> {
    plain(v, &format!("{prefix}.weight"), &mut bn.weight, false, false)?;
    plain(v, &format!("{prefix}.bias"), &mut bn.bias, false, false)?;
    plain(v, &format!("{prefix}.running_mean"), &mut bn.running_mean, false, false)?;
    plain(v, &format!("{prefix}.running_var"), &mut bn.running_var, false, false)
}

fn attention(v: &mut impl WeightVisitor, prefix: &str, a: &mut Attention) -> Result<(), PolicyLoadError> {
    let [d, _]: [usize; 2] = a.query.weight.lazy_shape().dims();
    let device = a.query.weight.lazy_device();
    let fused = || values(Tensor::cat(vec![a.query.weight.val().transpose(), a.key.weight.val().transpose(), a.value.weight.val().transpose()], 0));
    let data = v.visit(&format!("{prefix}.in_proj_weight"), &[3 * d, d], false, &fused)?;
    if let Some(data) = data {
        let w = tensor(data, [3 * d, d], &device);
        for (i, l) in [&mut a.query, &mut a.key, &mut a.value].into_iter().enumerate() {
            replace(&mut l.weight, w.clone().narrow(0, i * d, d).transpose());
        }
    }
    if a.query.bias.is_some() && a.key.bias.is_some() && a.value.bias.is_some() {
        let fused = || values(Tensor::cat([&a.query, &a.key, &a.value].iter().filter_map(|l| l.bias.as_ref().map(|b| b.val())).collect(), 0));
        let data = v.visit(&format!("{prefix}.in_proj_bias"), &[3 * d], false, &fused)?;
        if let Some(data) = data {
            let b = tensor(data, [3 * d], &device);
            for (i, l) in [&mut a.query, &mut a.key, &mut a.value].into_iter().enumerate() {
                if let Some(p) = l.bias.as_mut() {
                    replace(p, b.clone().narrow(0, i * d, d));
                }
            }
        }
    }
    linear(v, &format!("{prefix}.out_proj"), &mut a.out)
}

fn encoder(v: &mut impl WeightVisitor, prefix: &str, e: &mut Encoder) -> Result<(), PolicyLoadError> {
    for (i, layer) in e.layers.iter_mut().enumerate() {
        let p = format!("{prefix}.layers.{i}");
        attention(v, &format!("{p}.self_attn"), &mut layer.self_attn)?;
        linear(v, &format!("{p}.linear1"), &mut layer.ff.linear1)?;
        linear(v, &format!("{p}.linear2"), &mut layer.ff.linear2)?;
        layer_norm(v, &format!("{p}.norm1"), &mut layer.norm1)?;
        layer_norm(v, &format!("{p}.norm2"), &mut layer.norm2)?;
    }
    if let Some(n) = e.norm.as_mut() {
        layer_norm(v, &format!("{prefix}.norm"), n)?;
    }
    Ok(())
}

fn decoder(v: &mut impl WeightVisitor, prefix: &str, d: &mut Decoder) -> Result<(), PolicyLoadError> {
    for (i, layer) in d.layers.iter_mut().enumerate() {
        let p = format!("{prefix}.layers.{i}");
        attention(v, &format!("{p}.self_attn"), &mut layer.self_attn)?;
        attention(v, &format!("{p}.multihead_attn"), &mut layer.cross_attn)?;
        linear(v, &format!("{p}.linear1"), &mut layer.ff.linear1)?;
        linear(v, &format!("{p}.linear2"), &mut layer.ff.linear2)?;
        layer_norm(v, &format!("{p}.norm1"), &mut layer.norm1)?;
        layer_norm(v, &format!("{p}.norm2"), &mut layer.norm2)?;
        layer_norm(v, &format!("{p}.norm3"), &mut layer.norm3)?;
    }
    layer_norm(v, &format!("{prefix}.norm"), &mut d.norm)
}

fn resnet(v: &mut impl WeightVisitor, prefix: &str, r: &mut ResNet) -> Result<(), PolicyLoadError> {
    conv(v, &format!("{prefix}.conv1"), &mut r.conv1)?;
    batch_norm(v, &format!("{prefix}.bn1"), &mut r.bn1)?;
    for (s, stage) in r.stages.iter_mut().enumerate() {
        for (b, block) in stage.blocks.iter_mut().enumerate() {
            let p = format!("{prefix}.layer{}.{b}", s + 1);
            conv(v, &format!("{p}.conv1"), &mut block.conv1)?;
            batch_norm(v, &format!("{p}.bn1"), &mut block.bn1)?;
            conv(v, &format!("{p}.conv2"), &mut block.conv2)?;
            batch_norm(v, &format!("{p}.bn2"), &mut block.bn2)?;
            if let Some(ds) = block.downsample.as_mut() {
                conv(v, &format!("{p}.downsample.0"), &mut ds.conv)?;
                batch_norm(v, &format!("{p}.downsample.1"), &mut ds.bn)?;
            }
        }
    }
    Ok(())
}

fn vae(v: &mut impl WeightVisitor, m: &mut VaeEncoder) -> Result<(), PolicyLoadError> {
    encoder(v, "model.vae_encoder", &mut m.encoder)?;
    plain(v, "model.vae_encoder_cls_embed.weight", &mut m.cls_embed, false, false)?;
    if let Some(l) = m.state_proj.as_mut() {
        linear(v, "model.vae_encoder_robot_state_input_proj", l)?;
    }
    linear(v, "model.vae_encoder_action_input_proj", &mut m.action_proj)?;
    linear(v, "model.vae_encoder_latent_output_proj", &mut m.latent_out_proj)?;
    // A buffer LeRobot recomputes; ours is the same table, so a file without it is fine.
    plain(v, "model.vae_encoder_pos_enc", &mut m.pos_enc, true, true)
}

/// Visits every tensor of the model under its LeRobot name.
pub fn visit_act(v: &mut impl WeightVisitor, m: &mut Act) -> Result<(), PolicyLoadError> {
    if let Some(vae_encoder) = m.vae.as_mut() {
        vae(v, vae_encoder)?;
    }
    if let Some(r) = m.backbone.as_mut() {
        resnet(v, "model.backbone", r)?;
    }
    if let Some(c) = m.img_input_proj.as_mut() {
        conv(v, "model.encoder_img_feat_input_proj", c)?;
    }
    encoder(v, "model.encoder", &mut m.encoder)?;
    decoder(v, "model.decoder", &mut m.decoder)?;
    if let Some(l) = m.state_proj.as_mut() {
        linear(v, "model.encoder_robot_state_input_proj", l)?;
    }
    if let Some(l) = m.env_state_proj.as_mut() {
        linear(v, "model.encoder_env_state_input_proj", l)?;
    }
    linear(v, "model.encoder_latent_input_proj", &mut m.latent_proj)?;
    plain(v, "model.encoder_1d_feature_pos_embed.weight", &mut m.encoder_1d_pos, false, false)?;
    plain(v, "model.decoder_pos_embed.weight", &mut m.decoder_pos, false, false)?;
    linear(v, "model.action_head", &mut m.action_head)
}

struct Importer<'a> {
    file: &'a TensorFile,
    used: BTreeSet<String>,
}

impl WeightVisitor for Importer<'_> {
    fn visit(&mut self, key: &str, shape: &[usize], optional: bool, _: &dyn Fn() -> Vec<f32>) -> Result<Option<Vec<f32>>, PolicyLoadError> {
        if optional && !self.file.contains(key) {
            return Ok(None);
        }
        self.used.insert(key.to_string());
        self.file.get_shaped(key, shape).map(Some)
    }
}

struct Exporter {
    tensors: TensorMap,
}

impl WeightVisitor for Exporter {
    fn visit(&mut self, key: &str, shape: &[usize], _: bool, current: &dyn Fn() -> Vec<f32>) -> Result<Option<Vec<f32>>, PolicyLoadError> {
        self.tensors.insert(key.to_string(), (shape.to_vec(), current()));
        Ok(None)
    }
}

/// Loads the weights of a LeRobot `model.safetensors` into `model` (built from the matching
/// config). Every `model.*` tensor of the file must be used: a leftover one means the config
/// does not describe the checkpoint.
pub fn load_lerobot_weights(mut model: Act, path: &Path) -> Result<Act, PolicyLoadError> {
    let file = TensorFile::open(path)?;
    let mut importer = Importer { file: &file, used: BTreeSet::new() };
    visit_act(&mut importer, &mut model)?;
    let used = importer.used;
    if let Some(extra) = file.keys().into_iter().find(|k| k.starts_with("model.") && !used.contains(*k)) {
        return Err(PolicyLoadError::Format {
            path: path.to_path_buf(),
            reason: format!("tensor `{extra}` is not part of the model the config describes"),
        });
    }
    Ok(model)
}

/// The model's tensors under their LeRobot names, in PyTorch layout.
pub fn lerobot_tensors(model: &Act) -> TensorMap {
    let mut exporter = Exporter { tensors: TensorMap::new() };
    let mut m = model.clone();
    visit_act(&mut exporter, &mut m).expect("the exporter does not fail");
    exporter.tensors
}

fn config_error(path: &Path, key: &str, reason: impl Into<String>) -> PolicyLoadError {
    PolicyLoadError::Config { path: path.to_path_buf(), key: key.to_string(), reason: reason.into() }
}

fn read_json(path: &Path) -> Result<Value, PolicyLoadError> {
    let text = std::fs::read_to_string(path).map_err(|e| PolicyLoadError::io(path, e))?;
    serde_json::from_str(&text).map_err(|e| PolicyLoadError::Format { path: path.to_path_buf(), reason: format!("invalid JSON: {e}") })
}

fn shape_of(path: &Path, key: &str, feature: &Value) -> Result<Vec<usize>, PolicyLoadError> {
    feature
        .get("shape")
        .and_then(Value::as_array)
        .and_then(|a| a.iter().map(|x| x.as_u64().and_then(|x| usize::try_from(x).ok())).collect::<Option<Vec<_>>>())
        .ok_or_else(|| config_error(path, &format!("{key}.shape"), "expected a list of sizes"))
}

/// The number of values of a feature of shape `feature.shape` (checked: a product past `usize`
/// is an error, not a wrap).
fn size_of(path: &Path, key: &str, feature: &Value) -> Result<usize, PolicyLoadError> {
    let shape = shape_of(path, key, feature)?;
    shape
        .iter()
        .try_fold(1usize, |n, &d| n.checked_mul(d))
        .ok_or_else(|| config_error(path, &format!("{key}.shape"), format!("{shape:?} has more values than can be counted")))
}

/// The file and key of `config.json` an [`ActConfig`] field is read from.
fn lerobot_key(path: &Path, field: &str, camera: Option<&str>) -> (PathBuf, String) {
    let key = match field {
        "state_dim" => "input_features.observation.state.shape".to_string(),
        "env_state_dim" => "input_features.observation.environment_state.shape".to_string(),
        "action_dim" => "output_features.action.shape".to_string(),
        "cameras" => "input_features".to_string(),
        "image_shape" => format!("input_features.{}.shape", camera.unwrap_or("observation.images")),
        f if f.starts_with("backbone.") => "vision_backbone".to_string(),
        f => f.to_string(),
    };
    (path.to_path_buf(), key)
}

/// Reads a LeRobot ACT `config.json` into an [`ActConfig`]; absent keys take LeRobot's defaults.
pub fn read_lerobot_config(path: &Path) -> Result<ActConfig, PolicyLoadError> {
    let json = read_json(path)?;
    let obj = json.as_object().ok_or_else(|| config_error(path, "", "expected a JSON object"))?;
    if let Some(t) = obj.get("type").and_then(Value::as_str)
        && t != "act"
    {
        return Err(config_error(path, "type", format!("policy type `{t}`, expected `act`")));
    }
    let empty = Map::new();
    let features = |key: &str| obj.get(key).and_then(Value::as_object).unwrap_or(&empty);
    let (inputs, outputs) = (features("input_features"), features("output_features"));
    let (mut state_dim, mut env_state_dim, mut cameras, mut image_shape) = (0, 0, Vec::new(), None);
    for (name, f) in inputs {
        let key = format!("input_features.{name}");
        match f.get("type").and_then(Value::as_str) {
            Some("STATE") => state_dim = size_of(path, &key, f)?,
            Some("ENV") => env_state_dim = size_of(path, &key, f)?,
            Some("VISUAL") => {
                let s = shape_of(path, &key, f)?;
                let s: [usize; 3] = s.try_into().map_err(|_| config_error(path, &format!("{key}.shape"), "expected [C, H, W]"))?;
                image_shape = Some(s);
                cameras.push(name.clone());
            }
            other => return Err(config_error(path, &format!("{key}.type"), format!("unsupported feature type {other:?}"))),
        }
    }
    let action_dim: usize = match outputs.get("action") {
        Some(f) => size_of(path, "output_features.action", f)?,
        None => return Err(config_error(path, "output_features.action", "missing")),
    };
    let mut c = ActConfig::new(state_dim, action_dim).with_env_state_dim(env_state_dim).with_cameras(cameras);
    if let Some(s) = image_shape {
        c.image_shape = s;
    }
    let usize_key = |key: &str, default: usize| -> Result<usize, PolicyLoadError> {
        match obj.get(key) {
            None | Some(Value::Null) => Ok(default),
            Some(v) => v.as_u64().and_then(|x| usize::try_from(x).ok()).ok_or_else(|| config_error(path, key, "expected a non-negative integer")),
        }
    };
    let f64_key = |key: &str, default: f64| -> Result<f64, PolicyLoadError> {
        match obj.get(key) {
            None | Some(Value::Null) => Ok(default),
            Some(v) => v.as_f64().ok_or_else(|| config_error(path, key, "expected a number")),
        }
    };
    let bool_key = |key: &str, default: bool| -> Result<bool, PolicyLoadError> {
        match obj.get(key) {
            None | Some(Value::Null) => Ok(default),
            Some(v) => v.as_bool().ok_or_else(|| config_error(path, key, "expected true or false")),
        }
    };
    c.chunk_size = usize_key("chunk_size", c.chunk_size)?;
    c.n_action_steps = usize_key("n_action_steps", c.n_action_steps)?;
    c.dim_model = usize_key("dim_model", c.dim_model)?;
    c.n_heads = usize_key("n_heads", c.n_heads)?;
    c.dim_feedforward = usize_key("dim_feedforward", c.dim_feedforward)?;
    c.n_encoder_layers = usize_key("n_encoder_layers", c.n_encoder_layers)?;
    c.n_decoder_layers = usize_key("n_decoder_layers", c.n_decoder_layers)?;
    c.n_vae_encoder_layers = usize_key("n_vae_encoder_layers", c.n_vae_encoder_layers)?;
    c.latent_dim = usize_key("latent_dim", c.latent_dim)?;
    c.use_vae = bool_key("use_vae", c.use_vae)?;
    c.pre_norm = bool_key("pre_norm", c.pre_norm)?;
    c.dropout = f64_key("dropout", c.dropout)?;
    c.kl_weight = f64_key("kl_weight", c.kl_weight)?;
    c.temporal_ensemble_coeff = match obj.get("temporal_ensemble_coeff") {
        None | Some(Value::Null) => None,
        Some(v) => Some(v.as_f64().ok_or_else(|| config_error(path, "temporal_ensemble_coeff", "expected a number or null"))?),
    };
    c.activation = match obj.get("feedforward_activation").and_then(Value::as_str).unwrap_or("relu") {
        "relu" => Activation::Relu,
        "gelu" => Activation::Gelu,
        other => return Err(config_error(path, "feedforward_activation", format!("`{other}` is not supported (relu, gelu)"))),
    };
    c.backbone = match obj.get("vision_backbone").and_then(Value::as_str).unwrap_or("resnet18") {
        "resnet18" => ResNetConfig::resnet18(),
        "resnet34" => ResNetConfig::resnet34(),
        other => return Err(config_error(path, "vision_backbone", format!("`{other}` is not supported (resnet18, resnet34)"))),
    };
    if bool_key("replace_final_stride_with_dilation", false)? {
        return Err(config_error(path, "replace_final_stride_with_dilation", "dilation is not supported"));
    }
    // Every size against its bound before anything is built from it.
    c.check().map_err(|p| {
        let (path, key) = lerobot_key(path, p.key, c.cameras.first().map(String::as_str));
        config_error(&path, &key, p.reason)
    })?;
    Ok(c)
}

/// Checks `config` (read from `config_path`) against the header of the weights file at
/// `weights`: each size the config gives that the file shows (the width in `action_head`, the
/// feed-forward width in the first encoder layer, the chunk in `decoder_pos_embed`, the layer
/// counts, ...) must be the file's. Reads the header alone, before any model is built.
pub fn check_lerobot_weights(config: &ActConfig, config_path: &Path, weights: &Path) -> Result<(), PolicyLoadError> {
    let header = TensorHeader::open(weights)?;
    let camera = config.cameras.first().map(String::as_str);
    header.check(&config.size_checks(ActNaming::LeRobot, &|field| lerobot_key(config_path, field, camera)))
}

/// torchvision's name of the trunk, if it is one LeRobot can build.
fn lerobot_backbone_name(r: &ResNetConfig) -> Option<&'static str> {
    if *r == ResNetConfig::resnet18() {
        Some("resnet18")
    } else if *r == ResNetConfig::resnet34() {
        Some("resnet34")
    } else {
        None
    }
}

/// The LeRobot `config.json` describing `c` (what `ACTPolicy.save_pretrained` writes).
pub fn lerobot_config_json(c: &ActConfig) -> Value {
    let mut inputs = Map::new();
    if c.state_dim > 0 {
        inputs.insert("observation.state".into(), json!({"type": "STATE", "shape": [c.state_dim]}));
    }
    if c.env_state_dim > 0 {
        inputs.insert("observation.environment_state".into(), json!({"type": "ENV", "shape": [c.env_state_dim]}));
    }
    for cam in &c.cameras {
        inputs.insert(cam.clone(), json!({"type": "VISUAL", "shape": c.image_shape}));
    }
    let backbone = lerobot_backbone_name(&c.backbone).unwrap_or("resnet18");
    json!({
        "type": "act",
        "n_obs_steps": 1,
        "input_features": inputs,
        "output_features": {"action": {"type": "ACTION", "shape": [c.action_dim]}},
        "device": "cpu",
        "use_amp": false,
        "chunk_size": c.chunk_size,
        "n_action_steps": c.n_action_steps,
        "normalization_mapping": {"VISUAL": "MEAN_STD", "STATE": "MEAN_STD", "ACTION": "MEAN_STD"},
        "vision_backbone": backbone,
        "pretrained_backbone_weights": null,
        "replace_final_stride_with_dilation": false,
        "pre_norm": c.pre_norm,
        "dim_model": c.dim_model,
        "n_heads": c.n_heads,
        "dim_feedforward": c.dim_feedforward,
        "feedforward_activation": match c.activation { Activation::Relu => "relu", Activation::Gelu => "gelu" },
        "n_encoder_layers": c.n_encoder_layers,
        "n_decoder_layers": c.n_decoder_layers,
        "use_vae": c.use_vae,
        "latent_dim": c.latent_dim,
        "n_vae_encoder_layers": c.n_vae_encoder_layers,
        "temporal_ensemble_coeff": c.temporal_ensemble_coeff,
        "dropout": c.dropout,
        "kl_weight": c.kl_weight,
        "optimizer_lr": 1e-5,
        "optimizer_weight_decay": 1e-4,
        "optimizer_lr_backbone": 1e-5,
    })
}

/// Reads normalization statistics from a LeRobot policy folder: processor files
/// (`policy_preprocessor*.safetensors` / `policy_postprocessor*.safetensors`, keys
/// `<feature>.mean` / `<feature>.std`) or, for older checkpoints, the `normalize_inputs`,
/// `normalize_targets` and `unnormalize_outputs` buffers in `model.safetensors`. `None` when
/// the folder has neither.
pub fn read_lerobot_stats(dir: &Path, config: &ActConfig) -> Result<Option<NormStats>, PolicyLoadError> {
    let mut features: Vec<String> = config.cameras.clone();
    if config.state_dim > 0 {
        features.push("observation.state".into());
    }
    if config.env_state_dim > 0 {
        features.push("observation.environment_state".into());
    }
    features.push("action".into());

    let mut files: Vec<PathBuf> = std::fs::read_dir(dir)
        .map_err(|e| PolicyLoadError::io(dir, e))?
        .filter_map(|e| e.ok().map(|e| e.path()))
        .filter(|p| {
            let name = p.file_name().and_then(|n| n.to_str()).unwrap_or("");
            (name.starts_with("policy_preprocessor") || name.starts_with("policy_postprocessor")) && name.ends_with(".safetensors")
        })
        .collect();
    files.sort();
    // The values each feature's statistics have: one per dimension, 3 per camera (channels).
    let width = |feature: &str| match feature {
        "observation.state" => config.state_dim,
        "observation.environment_state" => config.env_state_dim,
        "action" => config.action_dim,
        _ => 3,
    };
    let mut stats = NormStats::new();
    let mut take = |file: &TensorFile, feature: &str, mean_key: &str, std_key: &str| -> Result<(), PolicyLoadError> {
        if stats.contains_key(feature) || !file.contains(mean_key) || !file.contains(std_key) {
            return Ok(());
        }
        let (mean, _) = file.get(mean_key)?;
        let (std, _) = file.get(std_key)?;
        let want = width(feature);
        for (key, v) in [(mean_key, &mean), (std_key, &std)] {
            if v.len() != want {
                return Err(PolicyLoadError::Shape { path: file.path().to_path_buf(), key: key.into(), got: vec![v.len()], expected: vec![want] });
            }
        }
        stats.insert(feature.to_string(), FeatureStats { mean, std });
        Ok(())
    };
    for path in &files {
        let file = TensorFile::open(path)?;
        for f in &features {
            take(&file, f, &format!("{f}.mean"), &format!("{f}.std"))?;
        }
    }
    let weights = dir.join("model.safetensors");
    if weights.exists() {
        let file = TensorFile::open(&weights)?;
        for f in &features {
            let flat = f.replace('.', "_");
            for module in ["normalize_inputs", "normalize_targets", "unnormalize_outputs"] {
                take(&file, f, &format!("{module}.buffer_{flat}.mean"), &format!("{module}.buffer_{flat}.std"))?;
            }
        }
    }
    Ok((!stats.is_empty()).then_some(stats))
}

/// Imports a LeRobot ACT `save_pretrained` folder: `config.json`, `model.safetensors` and the
/// normalization statistics where present.
///
/// The config's sizes are checked against their bounds and against the weights file's header
/// ([`check_lerobot_weights`]) before the model is built.
pub fn load_lerobot(dir: &Path, device: &Device) -> Result<LeRobotAct, PolicyLoadError> {
    let config_path = dir.join("config.json");
    let config = read_lerobot_config(&config_path)?;
    let weights = dir.join("model.safetensors");
    check_lerobot_weights(&config, &config_path, &weights)?;
    let model = load_lerobot_weights(config.init(device), &weights)?;
    let stats = read_lerobot_stats(dir, &config)?;
    Ok(LeRobotAct { config, model, stats })
}

/// Why LeRobot's ACT cannot hold this model's image trunk, if it cannot: LeRobot builds only
/// torchvision ResNets (18 and 34) with frozen batch norm.
pub fn lerobot_export_refusal(config: &ActConfig) -> Option<&'static str> {
    if config.cameras.is_empty() {
        None
    } else if config.backbone.group_norm_channels > 0 {
        Some("a trunk with group norm (policy.backbone_norm = \"group_norm\"): LeRobot's ResNets have frozen batch norm")
    } else {
        lerobot_backbone_name(&config.backbone).is_none().then_some("LeRobot builds only torchvision ResNets (resnet18, resnet34)")
    }
}

/// Writes `config.json` and `model.safetensors` as LeRobot's `save_pretrained` does (the same
/// keys and layouts), into `dir` (created if needed). Statistics are not written here: LeRobot
/// keeps them in processor files, mimic in its checkpoint's `stats.json`.
///
/// A trunk other than ResNet18/34 has no LeRobot name: an error.
pub fn save_lerobot(dir: &Path, config: &ActConfig, model: &Act) -> Result<(), PolicyLoadError> {
    if let Some(reason) = lerobot_export_refusal(config) {
        return Err(config_error(&dir.join("config.json"), "vision_backbone", reason));
    }
    std::fs::create_dir_all(dir).map_err(|e| PolicyLoadError::io(dir, e))?;
    let json = serde_json::to_string_pretty(&lerobot_config_json(config)).expect("JSON values serialize");
    crate::weights::write_atomic(&dir.join("config.json"), json.as_bytes())?;
    let metadata = [("format".to_string(), "pt".to_string())].into_iter().collect();
    write_safetensors(&dir.join("model.safetensors"), &lerobot_tensors(model), Some(metadata))
}

/// Epsilon LeRobot's normalizer adds to the standard deviation: the one mimic's ACT adds.
const PROCESSOR_EPS: f64 = 1e-8;

/// The statistics mimic's ACT normalizes with, per LeRobot feature key: the state, environment
/// state and action from `stats` (mean 0, std 1 where absent: what mimic does without them),
/// and per camera its 3-channel statistics from `stats`, else ImageNet's (mimic's default).
fn processor_stats(c: &ActConfig, stats: Option<&NormStats>) -> TensorMap {
    let mut out = TensorMap::new();
    let mut vector = |key: &str, dim: usize| {
        let (mean, std) = match stats.and_then(|s| s.get(key)).filter(|f| f.mean.len() == dim && f.std.len() == dim) {
            Some(f) => (f.mean.clone(), f.std.clone()),
            None => (vec![0.0; dim], vec![1.0; dim]),
        };
        out.insert(format!("{key}.mean"), (vec![dim], mean));
        out.insert(format!("{key}.std"), (vec![dim], std));
    };
    if c.state_dim > 0 {
        vector("observation.state", c.state_dim);
    }
    if c.env_state_dim > 0 {
        vector("observation.environment_state", c.env_state_dim);
    }
    vector("action", c.action_dim);
    for cam in &c.cameras {
        let (mean, std) = match stats.and_then(|s| s.get(cam)).filter(|f| f.mean.len() == 3 && f.std.len() == 3) {
            Some(f) => (f.mean.clone(), f.std.clone()),
            None => (IMAGENET_MEAN.to_vec(), IMAGENET_STD.to_vec()),
        };
        out.insert(format!("{cam}.mean"), (vec![3, 1, 1], mean));
        out.insert(format!("{cam}.std"), (vec![3, 1, 1], std));
    }
    out
}

/// LeRobot's name for the normalizer's view of `c`'s features.
fn processor_features(c: &ActConfig, with_action: bool) -> Map<String, Value> {
    let mut f = Map::new();
    if c.state_dim > 0 {
        f.insert("observation.state".into(), json!({"type": "STATE", "shape": [c.state_dim]}));
    }
    if c.env_state_dim > 0 {
        f.insert("observation.environment_state".into(), json!({"type": "ENV", "shape": [c.env_state_dim]}));
    }
    for cam in &c.cameras {
        f.insert(cam.clone(), json!({"type": "VISUAL", "shape": c.image_shape}));
    }
    if with_action {
        f.insert("action".into(), json!({"type": "ACTION", "shape": [c.action_dim]}));
    }
    f
}

/// File names of the processor pipelines [`save_lerobot_processors`] writes.
pub const PREPROCESSOR_JSON: &str = "policy_preprocessor.json";
/// The post-processor (unnormalizing the actions).
pub const POSTPROCESSOR_JSON: &str = "policy_postprocessor.json";

/// Writes LeRobot 0.4.4's processor pipelines for `c` into `dir`, as `make_pre_post_processors`
/// loads them from a pretrained folder: `policy_preprocessor.json` (rename, batch, device,
/// normalizer) and `policy_postprocessor.json` (unnormalizer, device) with their normalizer
/// statistics as safetensors, the statistics mimic's ACT normalizes with ([`processor_stats`]).
/// With `resize` and cameras, the pre-processor first resizes every camera image to the size
/// the policy was trained at (LeRobot's `image_crop_resize_processor`, torchvision's resize):
/// gym-aloha renders 480x640, a policy trained on 96x128 frames must see 96x128 frames.
pub fn save_lerobot_processors(dir: &Path, c: &ActConfig, stats: Option<&NormStats>, resize: bool) -> Result<(), PolicyLoadError> {
    let mut norm_map = json!({"VISUAL": "MEAN_STD", "STATE": "MEAN_STD", "ACTION": "MEAN_STD"});
    if c.env_state_dim > 0 {
        norm_map["ENV"] = json!("MEAN_STD");
    }
    let pre_state = "policy_preprocessor_step_normalizer_processor.safetensors";
    let post_state = "policy_postprocessor_step_unnormalizer_processor.safetensors";
    let mut pre_steps = vec![
        json!({"registry_name": "rename_observations_processor", "config": {"rename_map": {}}}),
        json!({"registry_name": "to_batch_processor", "config": {}}),
        json!({"registry_name": "device_processor", "config": {"device": "cpu", "float_dtype": null}}),
    ];
    if resize && !c.cameras.is_empty() {
        pre_steps.push(json!({
            "registry_name": "image_crop_resize_processor",
            "config": {"crop_params_dict": null, "resize_size": [c.image_shape[1], c.image_shape[2]]}
        }));
    }
    pre_steps.push(json!({
        "registry_name": "normalizer_processor",
        "config": {"eps": PROCESSOR_EPS, "features": processor_features(c, true), "norm_map": norm_map},
        "state_file": pre_state,
    }));
    let pre = json!({"name": "policy_preprocessor", "steps": pre_steps});
    let mut action = Map::new();
    action.insert("action".into(), json!({"type": "ACTION", "shape": [c.action_dim]}));
    let post = json!({
        "name": "policy_postprocessor",
        "steps": [
            {"registry_name": "unnormalizer_processor", "config": {"eps": PROCESSOR_EPS, "features": action, "norm_map": norm_map}, "state_file": post_state},
            {"registry_name": "device_processor", "config": {"device": "cpu", "float_dtype": null}},
        ],
    });
    let tensors = processor_stats(c, stats);
    write_safetensors(&dir.join(pre_state), &tensors, None)?;
    write_safetensors(&dir.join(post_state), &tensors, None)?;
    for (name, v) in [(PREPROCESSOR_JSON, pre), (POSTPROCESSOR_JSON, post)] {
        let text = serde_json::to_string_pretty(&v).expect("JSON values serialize");
        crate::weights::write_atomic(&dir.join(name), text.as_bytes())?;
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::act::model::ActInput;
    use crate::inference_device;
    use burn::tensor::Distribution;

    fn tiny_variant() -> ActConfig {
        ActConfig::new(3, 2)
            .with_env_state_dim(5)
            .with_cameras(vec!["observation.images.left".into(), "observation.images.right".into()])
            .with_image_shape([3, 32, 32])
            .with_chunk_size(4)
            .with_n_action_steps(4)
            .with_dim_model(16)
            .with_n_heads(2)
            .with_dim_feedforward(24)
            .with_n_encoder_layers(2)
            .with_n_vae_encoder_layers(1)
            .with_latent_dim(3)
            .with_pre_norm(true)
            .with_activation(Activation::Gelu)
    }

    fn temp(name: &str) -> PathBuf {
        std::env::temp_dir().join(format!("mimic-act-{name}-{}", std::process::id()))
    }

    /// Pre-norm, GELU, environment state and two cameras: the export names every tensor once
    /// and imports back to the same model.
    #[test]
    fn variant_round_trips_through_lerobot_format() {
        let device = inference_device();
        let c = tiny_variant();
        let model = c.init(&device);
        let tensors = lerobot_tensors(&model);
        for key in ["model.encoder.norm.weight", "model.vae_encoder.norm.bias", "model.encoder_env_state_input_proj.weight"] {
            assert!(tensors.contains_key(key), "{key}");
        }
        assert_eq!(tensors["model.encoder_1d_feature_pos_embed.weight"].0, vec![3, 16]);
        assert_eq!(tensors["model.vae_encoder_pos_enc"].0, vec![1, 6, 16]);
        let dir = temp("variant");
        let small = c.clone().with_backbone(ResNetConfig::new().with_stage_channels([8, 8, 16, 16]));
        let e = save_lerobot(&dir, &small, &small.init(&device)).unwrap_err().to_string();
        assert!(e.contains("vision_backbone"), "a trunk LeRobot cannot build: {e}");
        let grouped = c.clone().with_backbone(ResNetConfig::resnet18().with_group_norm_channels(16));
        let e = save_lerobot(&dir, &grouped, &grouped.init(&device)).unwrap_err().to_string();
        assert!(e.contains("group norm") && e.contains("frozen batch norm"), "a ResNet18 with group norm: {e}");
        save_lerobot(&dir, &c, &model).expect("save");
        let back = load_lerobot(&dir, &device).expect("load");
        assert_eq!(back.config, c);
        let input = ActInput {
            state: Some(Tensor::random([2, 3], Distribution::Default, &device)),
            images: (0..2).map(|_| Tensor::random([2, 3, 32, 32], Distribution::Default, &device)).collect(),
            env_state: Some(Tensor::random([2, 5], Distribution::Default, &device)),
        };
        // The same values; imported Linear weights are transposed views, so matmul may sum in
        // another order (last-bit differences).
        let (a, b) = (values(model.forward(&input)), values(back.model.forward(&input)));
        let err = a.iter().zip(&b).map(|(x, y)| (x - y).abs()).fold(0.0f32, f32::max);
        assert!(err < 1e-5, "max abs error {err}");
        // A config that does not describe the weights (no env state here) is an error naming
        // the weights file and the first tensor that disagrees (the 1-D positions: one fewer).
        let mut json: Value = serde_json::from_str(&std::fs::read_to_string(dir.join("config.json")).expect("config")).expect("json");
        json["input_features"].as_object_mut().expect("features").remove("observation.environment_state");
        std::fs::write(dir.join("config.json"), json.to_string()).expect("write");
        let e = load_lerobot(&dir, &device).unwrap_err().to_string();
        assert!(e.contains("model.safetensors") && e.contains("model.encoder_1d_feature_pos_embed.weight"), "{e}");
        // With the positions cut to match, the env-state projection is left over: also an error.
        let mut t = TensorFile::open(&dir.join("model.safetensors")).expect("weights");
        let mut map = TensorMap::new();
        for key in t.keys() {
            let (v, shape) = t.get(key).expect("tensor");
            map.insert(key.to_string(), (shape, v));
        }
        let pos = map.get_mut("model.encoder_1d_feature_pos_embed.weight").expect("positions");
        *pos = (vec![2, 16], pos.1[..32].to_vec());
        write_safetensors(&dir.join("model.safetensors"), &map, None).expect("write");
        t = TensorFile::open(&dir.join("model.safetensors")).expect("weights");
        assert!(t.contains("model.encoder_env_state_input_proj.weight"));
        let e = load_lerobot(&dir, &device).unwrap_err().to_string();
        assert!(e.contains("model.encoder_env_state_input_proj"), "{e}");
        std::fs::remove_dir_all(&dir).expect("cleanup");
    }

    /// `dir`'s `config.json` with `edit` applied.
    fn edit_config(dir: &Path, edit: impl FnOnce(&mut Value)) {
        let path = dir.join("config.json");
        let mut json: Value = serde_json::from_str(&std::fs::read_to_string(&path).expect("config")).expect("json");
        edit(&mut json);
        std::fs::write(&path, json.to_string()).expect("write");
    }

    /// The reproduced abort: a real export whose config.json asks for a 1048576-wide model
    /// (a 4 TiB allocation) is an error naming the file and the key, before anything is built.
    #[test]
    fn huge_config_sizes_are_errors_before_any_allocation() {
        let device = inference_device();
        let c = tiny_variant();
        let dir = temp("huge");
        save_lerobot(&dir, &c, &c.init(&device)).expect("save");
        edit_config(&dir, |j| {
            j["dim_model"] = json!(1_048_576);
            j["dim_feedforward"] = json!(4_194_304);
        });
        let e = load_lerobot(&dir, &device).unwrap_err().to_string();
        let config = dir.join("config.json");
        assert_eq!(e, format!("{}: `dim_model`: 1048576 is above the largest supported 65536", config.display()));
        // Within the bounds, a width the weights do not have is named against the weights file.
        for (key, value, needle) in [
            ("dim_model", 32, "`model.action_head.weight` of shape [2, 16] (16 along axis 1)"),
            ("dim_feedforward", 48, "`model.encoder.layers.0.linear1.weight` of shape [24, 16] (24 along axis 0)"),
            ("n_encoder_layers", 3, "2 layers `model.encoder.layers.N`"),
            ("chunk_size", 8, "`model.decoder_pos_embed.weight` of shape [4, 16]"),
            ("latent_dim", 30, "`model.encoder_latent_input_proj.weight`"),
        ] {
            save_lerobot(&dir, &c, &c.init(&device)).expect("save");
            edit_config(&dir, |j| j[key] = json!(value));
            let e = load_lerobot(&dir, &device).unwrap_err().to_string();
            let weights = dir.join("model.safetensors");
            let want = format!("{}: `{key}` is {value}, but {} holds ", config.display(), weights.display());
            assert!(e.starts_with(&want) && e.contains(needle), "{key} = {value}: {e}");
        }
        // The state size comes from input_features, and is named so.
        save_lerobot(&dir, &c, &c.init(&device)).expect("save");
        edit_config(&dir, |j| j["input_features"]["observation.state"]["shape"] = json!([70_000]));
        let e = load_lerobot(&dir, &device).unwrap_err().to_string();
        assert!(e.contains("`input_features.observation.state.shape`: 70000 is above the largest supported 65536"), "{e}");
        edit_config(&dir, |j| j["input_features"]["observation.state"]["shape"] = json!([1u64 << 40, 1u64 << 40]));
        let e = load_lerobot(&dir, &device).unwrap_err().to_string();
        assert!(e.contains("`input_features.observation.state.shape`") && e.contains("more values than can be counted"), "{e}");
        edit_config(&dir, |j| j["input_features"]["observation.state"]["shape"] = json!([4]));
        let e = load_lerobot(&dir, &device).unwrap_err().to_string();
        assert!(e.contains("`input_features.observation.state.shape` is 4") && e.contains("encoder_robot_state_input_proj"), "{e}");
        std::fs::remove_dir_all(&dir).expect("cleanup");
    }

    /// The import replaces every parameter without drawing initial values first.
    #[test]
    fn import_leaves_no_parameter_initialized_twice() {
        let device = inference_device();
        let c = tiny_variant();
        let dir = temp("lazy");
        save_lerobot(&dir, &c, &c.init(&device)).expect("save");
        let fresh = c.init(&device);
        assert!(!fresh.action_head.weight.is_initialized(), "a fresh model is lazy");
        let loaded = load_lerobot_weights(fresh, &dir.join("model.safetensors")).expect("load");
        assert!(loaded.action_head.weight.is_initialized(), "loaded from the file");
        std::fs::remove_dir_all(&dir).expect("cleanup");
    }

    #[test]
    fn stats_of_the_wrong_size_are_errors() {
        let c = ActConfig::new(2, 1);
        let dir = temp("stats-size");
        std::fs::create_dir_all(&dir).expect("dir");
        let mut t = TensorMap::new();
        t.insert("observation.state.mean".into(), (vec![3], vec![1.0, 2.0, 3.0]));
        t.insert("observation.state.std".into(), (vec![3], vec![3.0, 4.0, 5.0]));
        let file = dir.join("policy_preprocessor_step_3_normalizer_processor.safetensors");
        write_safetensors(&file, &t, None).expect("write");
        let e = read_lerobot_stats(&dir, &c).unwrap_err().to_string();
        assert_eq!(e, format!("{}: tensor `observation.state.mean` has shape [3], the model expects [2]", file.display()));
        std::fs::remove_dir_all(&dir).expect("cleanup");
    }

    #[test]
    fn stats_from_processor_files_or_old_buffers() {
        let c = ActConfig::new(2, 1);
        let dir = temp("stats");
        std::fs::create_dir_all(&dir).expect("dir");
        assert_eq!(read_lerobot_stats(&dir, &c).expect("read"), None, "no stats anywhere");

        let mut t = TensorMap::new();
        t.insert("observation.state.mean".into(), (vec![2], vec![1.0, 2.0]));
        t.insert("observation.state.std".into(), (vec![2], vec![3.0, 4.0]));
        write_safetensors(&dir.join("policy_preprocessor_step_3_normalizer_processor.safetensors"), &t, None).expect("write");
        let mut old = TensorMap::new();
        old.insert("normalize_inputs.buffer_observation_state.mean".into(), (vec![2], vec![9.0, 9.0]));
        old.insert("normalize_inputs.buffer_observation_state.std".into(), (vec![2], vec![9.0, 9.0]));
        old.insert("unnormalize_outputs.buffer_action.mean".into(), (vec![1], vec![5.0]));
        old.insert("unnormalize_outputs.buffer_action.std".into(), (vec![1], vec![6.0]));
        write_safetensors(&dir.join("model.safetensors"), &old, None).expect("write");

        let stats = read_lerobot_stats(&dir, &c).expect("read").expect("some stats");
        assert_eq!(stats["observation.state"], FeatureStats { mean: vec![1.0, 2.0], std: vec![3.0, 4.0] }, "processor files first");
        assert_eq!(stats["action"], FeatureStats { mean: vec![5.0], std: vec![6.0] }, "old buffers fill the rest");
        std::fs::remove_dir_all(&dir).expect("cleanup");
    }
}
