//! Reading what every checkpoint folder holds besides the weights.

use std::path::Path;

use mimic_core::config::limits::{self, MAX_CAMERAS, MAX_CHUNK_SIZE, MAX_CHUNK_VALUES, MAX_IMAGE_SIDE, MAX_WIDTH};
use mimic_core::normalize::Normalizer;
use serde_json::Value;

use crate::data::{ACTION, ENV_STATE, Features, STATE};
use crate::error::{PoliciesError, Result};
use crate::trainer::POLICY_META;
use crate::weights::PolicyLoadError;

/// The policy description of a checkpoint (`policy.json`).
pub fn read_meta(dir: &Path) -> Result<Value> {
    let path = dir.join(POLICY_META);
    let text = std::fs::read_to_string(&path).map_err(|e| PoliciesError::file(&path, e))?;
    serde_json::from_str(&text).map_err(|e| PoliciesError::file(&path, format!("not JSON: {e}")))
}

/// The normalizer and features of a checkpoint, checked before anything is sized by them: every
/// size in `policy.json`'s `features` against its bound in [`limits`], and `stats.json` against
/// those sizes (the state, environment state and action statistics have as many values as the
/// features say).
pub fn read_common(dir: &Path) -> Result<(Normalizer, Features)> {
    let stats_path = dir.join("stats.json");
    let norm = Normalizer::load(&stats_path)?;
    let meta = read_meta(dir)?;
    let meta_path = dir.join(POLICY_META);
    let features: Features = serde_json::from_value(meta["features"].clone())
        .map_err(|e| PoliciesError::file(&meta_path, format!("bad `features`: {e}")))?;
    check_features(&features, &meta_path)?;
    let config = |key: &str, reason: String| PoliciesError::Load(PolicyLoadError::Config { path: stats_path.clone(), key: key.to_string(), reason });
    for (key, dim, field) in [(STATE, features.state_dim, "state_dim"), (ENV_STATE, features.env_dim, "env_dim"), (ACTION, features.action_dim, "action_dim")] {
        if key == ENV_STATE && dim == 0 {
            continue;
        }
        let f = norm.get(key).map_err(|_| config(key, format!("missing; {} gives features.{field} = {dim}", meta_path.display())))?;
        if f.dim() != dim {
            return Err(config(key, format!("statistics of {} values; {} gives features.{field} = {dim}", f.dim(), meta_path.display())));
        }
    }
    Ok((norm, features))
}

/// Checks every size of `f` (read from `path`) against its bound in [`limits`].
pub fn check_features(f: &Features, path: &Path) -> Result<()> {
    let fail = |key: &str, reason: String| PoliciesError::Load(PolicyLoadError::Config { path: path.to_path_buf(), key: format!("features.{key}"), reason });
    let bound = |key: &str, value: usize, max: usize| limits::at_most(value, max).map(|_| ()).map_err(|r| fail(key, r));
    bound("state_dim", f.state_dim, MAX_WIDTH)?;
    bound("env_dim", f.env_dim, MAX_WIDTH)?;
    bound("action_dim", f.action_dim, MAX_WIDTH)?;
    bound("chunk", f.chunk, MAX_CHUNK_SIZE)?;
    bound("cameras", f.cameras.len(), MAX_CAMERAS)?;
    if f.action_dim == 0 || f.chunk == 0 {
        return Err(fail(if f.chunk == 0 { "chunk" } else { "action_dim" }, "must be positive".into()));
    }
    let values = f.chunk.saturating_mul(f.action_dim);
    limits::at_most(values, MAX_CHUNK_VALUES).map_err(|r| fail("chunk", format!("{} actions of {} values: {r} values per chunk", f.chunk, f.action_dim)))?;
    if let Some(size) = f.image_size {
        for side in size {
            if side == 0 {
                return Err(fail("image_size", format!("{size:?}: a side of 0 pixels")));
            }
            bound("image_size", side, MAX_IMAGE_SIDE)?;
        }
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::trainer::{WEIGHTS, save_weights};
    use mimic_core::config::PolicyConfig;
    use mimic_core::normalize::FeatureNorm;
    use serde_json::json;

    /// The `[policy]` of a config holding `text` there, with `sets` (`--set` overrides).
    fn policy_with(text: &str, sets: &[String]) -> PolicyConfig {
        let text = format!("[run]\nname = \"t\"\n[dataset]\npath = \"d\"\n[policy]\n{text}\n");
        mimic_core::config::parse(&text, "config.toml", sets).map(|e| e.policy).unwrap_or_else(|e| panic!("{e}"))
    }

    fn policy(text: &str) -> PolicyConfig {
        policy_with(text, &[])
    }

    fn bc(hidden: &str) -> mimic_core::config::BcPolicy {
        match policy(&format!("type = \"bc\"\nhidden = {hidden}")) {
            PolicyConfig::Bc(c) => c,
            other => panic!("{other:?}"),
        }
    }

    fn ibc(width: usize, blocks: usize) -> mimic_core::config::IbcPolicy {
        match policy(&format!("type = \"ibc\"\nwidth = {width}\nblocks = {blocks}")) {
            PolicyConfig::Ibc(c) => c,
            other => panic!("{other:?}"),
        }
    }

    /// A checkpoint folder as training writes one: stats, policy.json, the weights.
    fn write_checkpoint<M: burn::module::Module>(dir: &Path, f: &Features, model: &M) {
        let mut norm = Normalizer::default();
        let rows = |dim: usize| FeatureNorm::from_rows(dim, &(0..3 * dim).map(|i| i as f32).collect::<Vec<_>>());
        norm.features.insert(STATE.into(), rows(f.state_dim));
        norm.features.insert(ACTION.into(), rows(f.action_dim));
        if f.env_dim > 0 {
            norm.features.insert(ENV_STATE.into(), rows(f.env_dim));
        }
        norm.save(&dir.join("stats.json")).expect("stats");
        std::fs::write(dir.join(POLICY_META), json!({"type": "test", "features": f}).to_string()).expect("policy.json");
        save_weights(model, &dir.join(WEIGHTS)).expect("weights");
    }

    fn edit_features(dir: &Path, key: &str, value: Value) {
        let path = dir.join(POLICY_META);
        let mut meta: Value = serde_json::from_str(&std::fs::read_to_string(&path).expect("read")).expect("json");
        meta["features"][key] = value;
        std::fs::write(&path, meta.to_string()).expect("write");
    }

    /// A BC checkpoint whose config.toml or policy.json was edited is an error naming the key,
    /// before the model is built.
    #[test]
    fn edited_bc_checkpoints_are_errors() {
        let dir = tempfile::tempdir().expect("tempdir");
        let f = features();
        let cfg = bc("[8, 8]");
        write_checkpoint(dir.path(), &f, &crate::bc::BcModel::new(&cfg, &f, &crate::inference_device()));
        crate::bc::BcPolicy::load(dir.path(), &cfg).expect("the checkpoint as written loads");

        let e = crate::bc::BcPolicy::load(dir.path(), &bc("[8, 16]")).unwrap_err().to_string();
        let (config, weights) = (dir.path().join("config.toml"), dir.path().join(WEIGHTS));
        assert_eq!(e, format!("{}: `policy.hidden[1]` is 16, but {} holds tensor `mlp.layers.1.weight` of shape [8, 8] (8 along axis 1)", config.display(), weights.display()));
        let e = crate::bc::BcPolicy::load(dir.path(), &bc("[8, 8, 8, 8]")).unwrap_err().to_string();
        assert_eq!(e, format!("{}: missing tensor `mlp.layers.3.weight`", weights.display()));
        // A hand-edited config.toml asking for a 2^20-wide layer never reaches the model.
        let text = "[run]\nname = \"t\"\n[dataset]\npath = \"d\"\n[policy]\ntype = \"bc\"\nhidden = [1048576]\n";
        let e = mimic_core::config::parse(text, "config.toml", &[]).unwrap_err().to_string();
        assert_eq!(e, "config.toml: policy.hidden: layer 0: 1048576 is above the largest supported 65536");

        let meta = dir.path().join(POLICY_META);
        edit_features(dir.path(), "state_dim", json!(1 << 20));
        let e = crate::bc::BcPolicy::load(dir.path(), &cfg).unwrap_err().to_string();
        assert_eq!(e, format!("{}: `features.state_dim`: 1048576 is above the largest supported 65536", meta.display()));
        edit_features(dir.path(), "state_dim", json!(4));
        let e = crate::bc::BcPolicy::load(dir.path(), &cfg).unwrap_err().to_string();
        let stats = dir.path().join("stats.json");
        assert_eq!(e, format!("{}: `observation.state`: statistics of 3 values; {} gives features.state_dim = 4", stats.display(), meta.display()));
    }

    #[test]
    fn edited_ibc_checkpoints_are_errors() {
        let dir = tempfile::tempdir().expect("tempdir");
        let f = features();
        let cfg = ibc(8, 1);
        let a = f.chunk * f.action_dim;
        write_checkpoint(dir.path(), &f, &crate::ibc::EnergyModel::new(&cfg, &f, vec![-1.0; a], vec![1.0; a], &crate::inference_device()));
        crate::ibc::IbcPolicy::load(dir.path(), &cfg, 0).expect("the checkpoint as written loads");
        let e = crate::ibc::IbcPolicy::load(dir.path(), &ibc(16, 1), 0).unwrap_err().to_string();
        assert!(e.contains("config.toml: `policy.width` is 16, but") && e.contains("`input.weight` of shape [11, 8]"), "{e}");
        let e = crate::ibc::IbcPolicy::load(dir.path(), &ibc(8, 2), 0).unwrap_err().to_string();
        assert!(e.contains("`policy.blocks` is 2, but") && e.contains("holds 1 layer `blocks.N`"), "{e}");
    }

    /// A trained ACT run's checkpoint: the sizes of its config.toml and policy.json against the
    /// burn names of its weights.
    #[test]
    fn edited_act_checkpoints_are_errors() {
        let text = "type = \"act\"\ncameras = []\nuse_environment_state = true\nchunk_size = 4\ndim_model = 16\nn_heads = 2\ndim_feedforward = 24\nn_encoder_layers = 1\nn_vae_encoder_layers = 1\nlatent_dim = 4";
        let act = |set: &str| match policy_with(text, &(!set.is_empty()).then(|| format!("policy.{set}")).into_iter().collect::<Vec<_>>()) {
            PolicyConfig::Act(c) => c,
            other => panic!("{other:?}"),
        };
        let dir = tempfile::tempdir().expect("tempdir");
        let f = Features { env_dim: 2, ..features() };
        let p = act("");
        let config = crate::act::train::act_config(&p, &f).expect("config");
        let model = crate::act::train::ActTrainer { model: config.init(&crate::inference_device()), kl_weight: 10.0 };
        write_checkpoint(dir.path(), &f, &model);
        let toml = dir.path().join("config.toml");
        crate::act::train::load_trained_model(dir.path(), &toml, &p).expect("the checkpoint as written loads");
        let e = crate::act::train::load_trained_model(dir.path(), &toml, &act("dim_feedforward=4000")).unwrap_err().to_string();
        assert!(e.starts_with(&format!("{}: `policy.dim_feedforward` is 4000, but", toml.display())) && e.contains("`model.encoder.layers.0.ff.linear1.weight` of shape [16, 24]"), "{e}");
        let e = crate::act::train::load_trained_model(dir.path(), &toml, &act("n_decoder_layers=3")).unwrap_err().to_string();
        assert!(e.contains("`policy.n_decoder_layers` is 3, but") && e.contains("holds 1 layer `model.decoder.layers.N`"), "{e}");
        edit_features(dir.path(), "env_dim", json!(3));
        let stats = dir.path().join("stats.json");
        let e = crate::act::train::load_trained_model(dir.path(), &toml, &p).unwrap_err().to_string();
        assert!(e.starts_with(&format!("{}: `observation.environment_state`", stats.display())), "{e}");
    }

    /// Resuming builds the model from files too: its size is bounded, and its shapes are the
    /// weights file's before any parameter is drawn.
    #[test]
    fn models_built_for_resuming_are_checked_before_they_are_drawn() {
        let dir = tempfile::tempdir().expect("tempdir");
        let f = features();
        let cfg = bc("[8, 8]");
        write_checkpoint(dir.path(), &f, &crate::bc::BcModel::new(&cfg, &f, &crate::inference_device()));
        let weights = dir.path().join(WEIGHTS);
        crate::try_init_on_cpu(0, Some(&weights), |d| crate::bc::BcModel::new(&cfg, &f, d)).expect("the same shapes");
        let e = crate::try_init_on_cpu(0, Some(&weights), |d| crate::bc::BcModel::new(&bc("[8, 16]"), &f, d)).unwrap_err().to_string();
        assert_eq!(e, format!("{}: tensor `mlp.layers.1.weight` has shape [8, 8], the model expects [8, 16]", weights.display()));
        let wide = mimic_core::config::BcPolicy { hidden: vec![60_000; 3], ..cfg };
        let e = crate::try_init_on_cpu(0, None, |d| crate::bc::BcModel::new(&wide, &f, d)).unwrap_err().to_string();
        assert!(e.contains("the model is too large") && e.contains("above the largest supported 1073741824"), "{e}");
    }

    fn features() -> Features {
        Features { state_dim: 3, env_dim: 0, action_dim: 2, chunk: 4, cameras: Vec::new(), image_size: None }
    }

    #[test]
    fn feature_sizes_have_bounds() {
        let path = Path::new("ckpt/policy.json");
        assert!(check_features(&features(), path).is_ok());
        let e = check_features(&Features { state_dim: 1 << 20, ..features() }, path).unwrap_err().to_string();
        assert_eq!(e, "ckpt/policy.json: `features.state_dim`: 1048576 is above the largest supported 65536");
        let e = check_features(&Features { chunk: 10_000, action_dim: 60_000, ..features() }, path).unwrap_err().to_string();
        assert!(e.contains("`features.chunk`") && e.contains("values per chunk"), "{e}");
        let e = check_features(&Features { image_size: Some([96, 100_000]), ..features() }, path).unwrap_err().to_string();
        assert!(e.contains("`features.image_size`") && e.contains("100000 is above the largest supported 8192"), "{e}");
        assert!(check_features(&Features { chunk: 0, ..features() }, path).unwrap_err().to_string().contains("features.chunk"));
    }
}
