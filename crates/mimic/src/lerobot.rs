//! LeRobot ACT policies in and out: a `save_pretrained` folder into a mimic checkpoint, and a
//! mimic ACT (imported or trained) back into a folder that LeRobot's `ACTPolicy.from_pretrained`
//! and `lerobot-eval` load, with its normalization processors.

use std::path::{Path, PathBuf};

use anyhow::{Context, bail};
use serde::{Deserialize, Serialize};

use mimic_policies::act::{Act, ActConfig, NormStats, load_checkpoint, load_lerobot, save_checkpoint};
use mimic_policies::inference_device;

/// What an import wrote.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ImportReport {
    /// The checkpoint folder written.
    pub checkpoint: PathBuf,
    /// The model's parameter count.
    pub params: usize,
    /// The features with normalization statistics, when the folder had them.
    pub stats: Option<Vec<String>>,
}

/// What an export wrote.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ExportReport {
    /// The LeRobot folder written.
    pub out: PathBuf,
    /// The model's parameter count.
    pub params: usize,
    /// Whether the processors were written (always).
    pub processors: bool,
    /// The size the pre-processor resizes camera images to, `[height, width]`.
    pub resize_images_to: Option<[usize; 2]>,
}

/// Imports the LeRobot ACT folder `dir` (config.json, model.safetensors, processor statistics)
/// into the new checkpoint folder `out` (written whole, or not at all).
pub fn import_lerobot_act(dir: &Path, out: &Path) -> anyhow::Result<ImportReport> {
    let policy = load_lerobot(dir, &inference_device())?;
    mimic_core::fsutil::write_dir(out, |tmp| save_checkpoint(tmp, &policy.config, &policy.model, policy.stats.as_ref())).map_err(|e| anyhow::anyhow!("{e}"))?;
    Ok(ImportReport {
        checkpoint: out.to_path_buf(),
        params: burn::module::Module::num_params(&policy.model),
        stats: policy.stats.as_ref().map(|s| s.keys().cloned().collect()),
    })
}

/// The ACT config, model and normalization statistics of an imported checkpoint (`act.json`)
/// or a trained run.
pub fn load_any_act(dir: &Path) -> anyhow::Result<(ActConfig, Act, Option<NormStats>)> {
    if dir.join("act.json").is_file() {
        return Ok(load_checkpoint(dir, &inference_device())?);
    }
    let exp = mimic_core::config::load(&dir.join("config.toml"), &[]).with_context(|| format!("{} is not a mimic checkpoint", dir.display()))?;
    let mimic_core::config::PolicyConfig::Act(p) = &exp.policy else { bail!("{}: not an ACT checkpoint (policy `{}`)", dir.display(), exp.policy.type_name()) };
    let ckpt = mimic_policies::trainer::resolve_checkpoint(dir, true)?;
    let (config, model, stats) = mimic_policies::act::train::load_trained_model(&ckpt, &dir.join("config.toml"), p)?;
    Ok((config, model, Some(stats)))
}

/// Exports the ACT of `checkpoint` into the new folder `out`; `resize`: the pre-processor
/// resizes camera images of any size (gym-aloha's 480x640) to the training size.
pub fn export_lerobot_act(checkpoint: &Path, out: &Path, resize: bool) -> anyhow::Result<ExportReport> {
    if mimic_core::occupied(out) {
        bail!("{}: exists and is not empty", out.display());
    }
    let (config, model, stats) = load_any_act(checkpoint)?;
    if let Some(reason) = mimic_policies::act::lerobot::lerobot_export_refusal(&config) {
        bail!("{}: cannot export to LeRobot: {reason}; nothing was written", checkpoint.display());
    }
    // Written whole into a partial sibling, then renamed: a killed export leaves no half folder.
    mimic_core::fsutil::write_dir(out, |tmp| {
        mimic_policies::act::save_lerobot(tmp, &config, &model)?;
        mimic_policies::act::lerobot::save_lerobot_processors(tmp, &config, stats.as_ref(), resize)
    })
    .map_err(|e| anyhow::anyhow!("{e}"))?;
    Ok(ExportReport {
        out: out.to_path_buf(),
        params: burn::module::Module::num_params(&model),
        processors: true,
        resize_images_to: (resize && !config.cameras.is_empty()).then(|| [config.image_shape[1], config.image_shape[2]]),
    })
}
