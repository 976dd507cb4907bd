//! The policy of any checkpoint kind: a run or checkpoint folder of `mimic train` (BC, IBC, ACT,
//! ProMP, DMP) or an imported LeRobot ACT.

use std::path::Path;

use anyhow::{Context, bail};

use mimic_core::config::PolicyConfig;
use mimic_core::policy::Policy;
use mimic_primitives::policy::{DmpPolicy, ProMpPolicy};

/// Loads the policy of a checkpoint folder (for a run folder of a neural policy: its best
/// checkpoint, else its latest). `set` holds `policy.KEY=VALUE` overrides of how the policy
/// acts (`policy.n_action_steps`, `policy.temporal_ensemble_coeff`, IBC's inference settings...);
/// a key that changes the model's shape fails to load.
pub fn load_policy(dir: &Path, set: &[String]) -> anyhow::Result<Box<dyn Policy>> {
    if let Some(bad) = set.iter().find(|s| !s.trim_start().starts_with("policy.")) {
        bail!("--set {bad}: a trained policy takes only `policy.*` settings here (e.g. --set policy.n_action_steps=10)");
    }
    if dir.join("act.json").is_file() {
        // An imported (LeRobot) ACT checkpoint: its settings live in act.json.
        let (mut config, model, stats) = mimic_policies::act::load_checkpoint(dir, &mimic_policies::inference_device())?;
        for arg in set {
            let (key, value) = arg.split_once('=').with_context(|| format!("--set {arg}: expected policy.key=value"))?;
            let value = value.trim();
            match key.trim() {
                "policy.n_action_steps" => {
                    config.n_action_steps = value.parse().with_context(|| format!("--set {arg}: not a whole number"))?;
                }
                "policy.temporal_ensemble_coeff" => {
                    config.temporal_ensemble_coeff = match value {
                        "" | "none" => None,
                        v => Some(v.parse().with_context(|| format!("--set {arg}: not a number"))?),
                    };
                }
                other => bail!("--set {arg}: an imported ACT takes only policy.n_action_steps and policy.temporal_ensemble_coeff, not `{other}`"),
            }
        }
        config.validate().map_err(|e| anyhow::anyhow!("{}: {e} (after --set)", dir.display()))?;
        return Ok(Box::new(mimic_policies::act::ActPolicy::new(config, model, stats)));
    }
    let config = dir.join("config.toml");
    if !config.is_file() {
        bail!("{} is not a mimic checkpoint (no config.toml or act.json)", dir.display());
    }
    let exp = mimic_core::config::load(&config, set).with_context(|| format!("cannot load the policy of {}", dir.display()))?;
    match &exp.policy {
        PolicyConfig::Bc(c) => {
            let ckpt = mimic_policies::trainer::resolve_checkpoint(dir, true)?;
            Ok(Box::new(mimic_policies::bc::BcPolicy::load(&ckpt, c)?))
        }
        PolicyConfig::Act(c) => {
            let ckpt = mimic_policies::trainer::resolve_checkpoint(dir, true)?;
            Ok(Box::new(mimic_policies::act::train::load_trained(&ckpt, c)?))
        }
        PolicyConfig::Ibc(c) => {
            let ckpt = mimic_policies::trainer::resolve_checkpoint(dir, true)?;
            Ok(Box::new(mimic_policies::ibc::IbcPolicy::load(&ckpt, c, exp.run.seed)?))
        }
        PolicyConfig::Promp(c) => {
            let model = dir.join("model.json");
            let mut p = ProMpPolicy::load(&model).map_err(|e| anyhow::anyhow!("{e}"))?;
            let control = mimic_primitives::policy::Control::parse(&c.control).map_err(|e| anyhow::anyhow!("policy.control: {e}"))?;
            p.set_feedback(c.feedback_horizon, c.feedback_reg);
            p.set_control(control).map_err(|e| anyhow::anyhow!("{}: policy.control = \"{}\": {e}", model.display(), c.control))?;
            Ok(Box::new(p))
        }
        PolicyConfig::Dmp(_) => {
            let p = DmpPolicy::load(&dir.join("model.json")).map_err(|e| anyhow::anyhow!("{e}"))?;
            Ok(Box::new(p))
        }
    }
}
