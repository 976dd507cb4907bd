//! Training: a policy from an experiment config into a run folder. The neural policies (bc, ibc,
//! act) go through the shared training loop; ProMP and DMP are fitted in closed form.
//!
//! A resumed run continues from the `config.toml` saved in its folder. A config or override
//! given beside `resume` may change only `train.steps` and the logging/evaluation/checkpoint
//! cadence ([`mimic_core::config::RESUMABLE_KEYS`]); any other difference is refused, naming the
//! keys, so the run's `config.toml` always says what the run did. A run folder is locked while a
//! process trains in it.

use std::path::{Path, PathBuf};

use anyhow::{Context, bail};
use serde::{Deserialize, Serialize};
use serde_json::json;

use mimic_core::config::{Experiment, PolicyConfig};
use mimic_core::policy::Policy as _;
use mimic_core::text::count;
use mimic_data::{LeRobotDataset, Split};
use mimic_primitives::policy::{DmpPolicy, ProMpPolicy};

use crate::Ctx;

/// Where an experiment config comes from: a TOML file, or its table (a Python dict with the
/// TOML's keys, say).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(untagged)]
pub enum ConfigSource {
    /// A TOML file.
    Path(PathBuf),
    /// The config's keys and values.
    Table(toml::Table),
}

impl ConfigSource {
    /// The name errors give the config: the file, or "the config table".
    pub fn origin(&self) -> String {
        match self {
            Self::Path(p) => p.display().to_string(),
            Self::Table(_) => "the config table".into(),
        }
    }

    /// Reads, overrides and validates the config.
    pub fn load(&self, overrides: &[String]) -> Result<Experiment, mimic_core::config::ConfigError> {
        match self {
            Self::Path(p) => mimic_core::config::load(p, overrides),
            Self::Table(t) => {
                let text = toml::to_string(t).map_err(|e| mimic_core::config::ConfigError::Syntax { file: self.origin(), message: e.to_string() })?;
                mimic_core::config::parse(&text, &self.origin(), overrides)
            }
        }
    }
}

impl From<PathBuf> for ConfigSource {
    fn from(p: PathBuf) -> Self {
        Self::Path(p)
    }
}

/// A training run. The defaults are `mimic train`'s.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct TrainSpec {
    /// The experiment config. With `resume` it may be left out: the run's own config.toml is
    /// used; given, it must match that one except for the resumable keys.
    pub config: Option<ConfigSource>,
    /// `KEY=VALUE` overrides of the config (`--set`).
    pub overrides: Vec<String>,
    /// Continue an interrupted run: its run folder (or one of its checkpoint folders).
    pub resume: Option<PathBuf>,
    /// Loader threads.
    pub workers: usize,
}

impl Default for TrainSpec {
    fn default() -> Self {
        Self { config: None, overrides: Vec::new(), resume: None, workers: 1 }
    }
}

/// What a training run did.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct TrainReport {
    /// The run folder.
    pub run_dir: PathBuf,
    /// Stopped by the interrupt before its last step (resumable).
    pub interrupted: bool,
    /// The neural loop's `train_summary.json`, or a primitive's `metrics.json`.
    pub summary: serde_json::Value,
}

/// The run folder `spec` trains into, without training (the config's `run.output_dir/run.name`,
/// or the run of `resume`).
pub fn run_dir(spec: &TrainSpec) -> anyhow::Result<PathBuf> {
    if let Some(r) = &spec.resume {
        return Ok(run_dir_of(r));
    }
    let Some(config) = &spec.config else { bail!("give an experiment config, or --resume RUN") };
    Ok(config.load(&spec.overrides)?.run_dir())
}

/// The run folder a `--resume` path belongs to: the path itself, or the run of a checkpoint
/// folder (`RUN/checkpoints/step_N`, `RUN/best`).
fn run_dir_of(path: &Path) -> PathBuf {
    let is_checkpoint = path.join(mimic_policies::trainer::WEIGHTS).is_file() && !path.join("checkpoints").is_dir();
    if !is_checkpoint {
        return path.to_path_buf();
    }
    let parent = path.parent().unwrap_or(Path::new("."));
    if parent.file_name().is_some_and(|n| n == "checkpoints") {
        parent.parent().unwrap_or(Path::new(".")).to_path_buf()
    } else {
        parent.to_path_buf()
    }
}

fn train_neural(spec: &TrainSpec, exp: &Experiment, resume_changes: Option<serde_json::Value>, ctx: &Ctx<'_>) -> anyhow::Result<TrainReport> {
    use mimic_policies::data::{features, fit_normalizer};
    use mimic_policies::trainer::{TrainOptions, fit, start_run_dir};
    let (use_env, chunk) = match &exp.policy {
        PolicyConfig::Bc(c) => (c.use_environment_state, c.chunk_size),
        PolicyConfig::Ibc(c) => (c.use_environment_state, 1),
        PolicyConfig::Act(c) => (c.use_environment_state, c.chunk_size),
        other => bail!("`{}` is not a neural policy", other.type_name()),
    };
    // The device first: a build or machine without it stops here, before any work.
    crate::devices::select(exp.run.device)?;
    let ds = std::sync::Arc::new(
        LeRobotDataset::open(&exp.dataset.path).with_context(|| format!("cannot open the dataset {}", exp.dataset.path.display()))?,
    );
    // The cheap part of `mimic dataset verify` before step 1: a cut video stops the run now,
    // not when training reaches the cut.
    let check = mimic_data::verify::verify_dataset(&ds, false);
    if !check.ok() {
        let list: Vec<String> = check.problems.iter().map(ToString::to_string).collect();
        bail!("the dataset {} failed its check ({}); `mimic dataset verify` reports the same", exp.dataset.path.display(), list.join("; "));
    }
    let split = Split::new(&ds, &exp.dataset.split)?;
    let (train_rows, held_rows) = (Split::rows(&ds, &split.train), Split::rows(&ds, &split.held_out));
    let run_dir = match &spec.resume {
        Some(r) => run_dir_of(r),
        None => exp.run_dir(),
    };
    // In an MPI job every rank trains and rank 0 alone writes the run folder (every rank reads
    // the same dataset, config and checkpoint paths: a shared file system or the same copies).
    let root = mimic_core::dist::is_root();
    // Held until training ends; a second `mimic train` on this folder is refused meanwhile.
    let _lock = if root { Some(mimic_policies::trainer::lock_run_dir(&run_dir)?) } else { None };
    let (norm, feats) = if spec.resume.is_some() {
        mimic_policies::checkpoint::read_common(&run_dir)?
    } else {
        let norm = fit_normalizer(&ds, &train_rows, use_env)?;
        let mut feats = features(&norm, use_env, chunk)?;
        let cameras = match &exp.policy {
            PolicyConfig::Act(c) => c.cameras.clone(),
            PolicyConfig::Bc(c) => c.cameras.clone(),
            _ => Vec::new(),
        };
        if !cameras.is_empty() {
            feats.cameras = cameras.iter().map(|c| format!("observation.images.{c}")).collect();
            let mut size = None;
            for key in &feats.cameras {
                let f = ds.info().features.iter().find(|f| &f.key == key).with_context(|| {
                    let have: Vec<String> = ds.info().cameras().map(|c| c.key.clone()).collect();
                    format!("{}: no camera `{key}` (cameras: {})", ds.root().display(), have.join(", "))
                })?;
                let hw = match exp.dataset.image_size {
                    Some(s) => [s.height as usize, s.width as usize],
                    None => [f.shape.first().copied().unwrap_or(0), f.shape.get(1).copied().unwrap_or(0)],
                };
                size = Some(hw);
            }
            feats.image_size = size;
        }
        let meta = json!({
            "type": exp.policy.type_name(),
            "features": feats,
            "dataset": exp.dataset.path,
            "train_episodes": split.train,
            "held_out_episodes": split.held_out,
        });
        if root {
            start_run_dir(&run_dir, exp, &norm, &meta)?;
        }
        (norm, feats)
    };
    let opts = TrainOptions {
        run_dir: run_dir.clone(),
        resume: spec.resume.clone(),
        interrupt: ctx.interrupt.clone(),
        progress: ctx.terminal,
        workers: spec.workers,
        stop_after: None,
        resume_changes,
    };
    let world = mimic_core::dist::world();
    if root {
        let ranks = if world.size() > 1 { format!(" on {} ranks ({})", world.size(), world.library()) } else { String::new() };
        ctx.progress.message(&format!(
            "training {} on {} of {} ({} held out), {} of {}{ranks} -> {}",
            exp.policy.type_name(),
            count(train_rows.len(), "row"),
            count(split.train.len(), "episode"),
            split.held_out.len(),
            count(exp.train.steps as usize, "step"),
            exp.train.batch_size,
            run_dir.display()
        ));
    }
    // Initial weights are drawn on the CPU whatever the device, so a run starts from the same
    // model on every device.
    let seed = exp.run.seed;
    // A resumed run's weights must fit the model its config builds: checked against the
    // checkpoint's header before any parameter is drawn (a hand-edited config or policy.json
    // would otherwise size the allocation).
    // (A run stopped before its first checkpoint starts over; the training loop decides that.)
    let resumed_weights = spec
        .resume
        .as_ref()
        .and_then(|run| mimic_policies::trainer::resolve_checkpoint(run, false).ok())
        .map(|ckpt| ckpt.join(mimic_policies::trainer::WEIGHTS));
    let weights = resumed_weights.as_deref();
    let outcome = match &exp.policy {
        PolicyConfig::Bc(c) => {
            let model = mimic_policies::try_init_on_cpu(seed, weights, |device| mimic_policies::bc::BcModel::new(c, &feats, device))?;
            fit(exp, ds, &train_rows, &held_rows, &norm, &feats, model, &opts)?.1
        }
        PolicyConfig::Act(c) => {
            let config = mimic_policies::act::train::act_config(c, &feats)?;
            let model = mimic_policies::try_init_on_cpu(seed, weights, |device| mimic_policies::act::train::ActTrainer { model: config.init(device), kl_weight: c.kl_weight })?;
            fit(exp, ds, &train_rows, &held_rows, &norm, &feats, model, &opts)?.1
        }
        PolicyConfig::Ibc(c) => {
            let (low, high) = mimic_policies::ibc::action_bounds(&norm, 1, c.bounds_margin)?;
            let model = mimic_policies::try_init_on_cpu(seed, weights, |device| mimic_policies::ibc::EnergyModel::new(c, &feats, low, high, device))?;
            fit(exp, ds, &train_rows, &held_rows, &norm, &feats, model, &opts)?.1
        }
        _ => unreachable!("checked above"),
    };
    let summary = serde_json::to_value(&outcome)?;
    if !root {
        return Ok(TrainReport { run_dir, interrupted: outcome.interrupted, summary });
    }
    let text = serde_json::to_string_pretty(&outcome)? + "\n";
    mimic_policies::weights::write_atomic(&run_dir.join("train_summary.json"), text.as_bytes())?;
    ctx.progress.message(&format!(
        "{} at step {} in {:.1} s ({}): last loss {:.5}, best held-out loss {}; checkpoint {}",
        if outcome.interrupted { "stopped" } else { "done" },
        outcome.steps,
        outcome.seconds,
        rate(outcome.steps_per_second),
        outcome.last_loss,
        outcome.best_held_out_loss.map(|l| format!("{l:.5}")).unwrap_or_else(|| "-".into()),
        outcome.last_checkpoint.display()
    ));
    if let Some(page) = crate::report::refresh(&run_dir) {
        ctx.progress.message(&format!("report: {}", page.display()));
    }
    Ok(TrainReport { run_dir, interrupted: outcome.interrupted, summary })
}

/// A training speed for people: steps per second, or seconds per step below one step a second
/// (a camera ACT at 480x640 takes several seconds a step, which "0.2 steps/s" hides).
fn rate(steps_per_second: f64) -> String {
    if steps_per_second >= 1.0 || steps_per_second <= 0.0 || !steps_per_second.is_finite() {
        format!("{steps_per_second:.1} steps/s")
    } else {
        format!("{:.1} s a step", 1.0 / steps_per_second)
    }
}

type Episode = (Vec<Vec<f32>>, Vec<f32>);

fn episodes(ds: &LeRobotDataset, which: &[usize], need_env: bool) -> anyhow::Result<Vec<Episode>> {
    let frames = ds.frames();
    let mut out = Vec::new();
    for e in ds.episodes().iter().filter(|e| which.contains(&e.index)) {
        let actions = (e.from..e.to)
            .map(|r| frames.vector("action", r).map(<[f32]>::to_vec).context("the dataset has no `action`"))
            .collect::<anyhow::Result<Vec<_>>>()?;
        let env = match frames.vector("observation.environment_state", e.from) {
            Some(v) => v.to_vec(),
            None if need_env => bail!(
                "{}: no `observation.environment_state`, which policy.object_context needs (record with `mimic record`, or set policy.object_context=false)",
                ds.root().display()
            ),
            None => Vec::new(),
        };
        out.push((actions, env));
    }
    Ok(out)
}

/// The episodes with their measured states (`observation.state`, as wide as the actions), for
/// the ProMP's feedback controller; `None` when the dataset has no such states.
fn with_states(ds: &LeRobotDataset, which: &[usize], eps: &[Episode]) -> anyhow::Result<Option<Vec<(Vec<Vec<f32>>, Vec<Vec<f32>>, Vec<f32>)>>> {
    let frames = ds.frames();
    let mut out = Vec::new();
    for (e, (actions, env)) in ds.episodes().iter().filter(|e| which.contains(&e.index)).zip(eps) {
        let mut states = Vec::with_capacity(actions.len());
        for r in e.from..e.to {
            match frames.vector("observation.state", r) {
                Some(s) if s.len() == actions[0].len() => states.push(s.to_vec()),
                _ => return Ok(None),
            }
        }
        out.push((states, actions.clone(), env.clone()));
    }
    Ok((!out.is_empty()).then_some(out))
}

/// RMSE between each episode's planned and demonstrated actions (`None` without episodes).
fn action_rmse(eps: &[Episode], plan: impl Fn(&Episode) -> Result<Vec<Vec<f32>>, String>) -> anyhow::Result<Option<f64>> {
    if eps.is_empty() {
        return Ok(None);
    }
    let (mut s, mut n) = (0.0f64, 0usize);
    for ep in eps {
        let planned = plan(ep).map_err(|e| anyhow::anyhow!("{e}"))?;
        for (a, b) in planned.iter().zip(&ep.0) {
            for (x, y) in a.iter().zip(b) {
                s += f64::from(x - y).powi(2);
                n += 1;
            }
        }
    }
    Ok(Some((s / n.max(1) as f64).sqrt()))
}

fn check_free(run_dir: &Path) -> anyhow::Result<()> {
    if mimic_core::occupied(run_dir) {
        bail!("{}: the run folder exists and is not empty; choose another name (--set run.name=...)", run_dir.display());
    }
    Ok(())
}

/// Creates the run folder's contents in a temporary sibling and renames it into place.
/// (`run` checked the folder is free before fitting; `write_dir` checks again at the rename.)
fn write_run(run_dir: &Path, write: impl FnOnce(&Path) -> anyhow::Result<()>) -> anyhow::Result<()> {
    mimic_core::fsutil::write_dir(run_dir, write).map_err(|e| match e {
        mimic_core::fsutil::WriteDirError::Write(e) => e,
        other => anyhow::anyhow!("{other}"),
    })
}

/// `--resume RUN [CONFIG] [--set ...]`: the run's saved config, changed only where a resumed run
/// may change it; the changed keys as `{key: [before, after]}`.
fn resume_config(spec: &TrainSpec, resume: &Path) -> anyhow::Result<(Experiment, serde_json::Value)> {
    use mimic_core::config::{RESUMABLE_KEYS, differences, load};
    let run_dir = run_dir_of(resume);
    let saved_path = run_dir.join("config.toml");
    if !saved_path.is_file() {
        bail!("{}: not a run folder of `mimic train` (it has no config.toml)", run_dir.display());
    }
    let saved = load(&saved_path, &[]).with_context(|| format!("{}: the run's saved config cannot be used", run_dir.display()))?;
    let requested = match &spec.config {
        Some(c) => c.load(&spec.overrides)?,
        None => load(&saved_path, &spec.overrides)?,
    };
    if !matches!(saved.policy, PolicyConfig::Bc(_) | PolicyConfig::Ibc(_) | PolicyConfig::Act(_)) {
        bail!("--resume applies to the neural policies (bc, ibc, act); `{}` fits in one go", saved.policy.type_name());
    }
    let diffs = differences(&saved, &requested);
    let refused: Vec<String> = diffs.iter().filter(|d| !RESUMABLE_KEYS.contains(&d.key.as_str())).map(ToString::to_string).collect();
    if !refused.is_empty() {
        bail!(
            "{}: --resume: the given config differs from the run's own ({}) in {}; a resumed run may change only {} (start a new run for other settings: --set run.name=...)",
            run_dir.display(),
            saved_path.display(),
            refused.join(", "),
            RESUMABLE_KEYS.join(", ")
        );
    }
    let mut changed = serde_json::Map::new();
    for d in &diffs {
        let as_json = |v: &Option<toml::Value>| v.as_ref().and_then(|v| serde_json::to_value(v).ok()).unwrap_or(serde_json::Value::Null);
        changed.insert(d.key.clone(), json!([as_json(&d.before), as_json(&d.after)]));
    }
    Ok((requested, serde_json::Value::Object(changed)))
}

/// Trains `spec`: a new run from its config, or the run `spec.resume` continued. Stopped by
/// `ctx.interrupt`, a neural run saves a checkpoint at its next step and reports `interrupted`.
pub fn train(spec: &TrainSpec, ctx: &Ctx<'_>) -> anyhow::Result<TrainReport> {
    if let Some(resume) = &spec.resume {
        let (exp, changed) = resume_config(spec, resume)?;
        return train_neural(spec, &exp, Some(changed), ctx);
    }
    let Some(config) = &spec.config else { bail!("give an experiment config, or --resume RUN") };
    let exp: Experiment = config.load(&spec.overrides)?;
    if matches!(exp.policy, PolicyConfig::Bc(_) | PolicyConfig::Ibc(_) | PolicyConfig::Act(_)) {
        return train_neural(spec, &exp, None, ctx);
    }
    let (n_basis, ridge, object_context, dmp, components, control) = match &exp.policy {
        PolicyConfig::Promp(c) => (c.n_basis, c.ridge, c.object_context, None, c.components, c.control.clone()),
        PolicyConfig::Dmp(c) => (c.n_weights, 0.0, true, Some(c.adapt_goal), 1, String::new()),
        other => bail!(
            "{}: training `{}` policies needs the training loop, which mimic does not have yet (today: type = \"promp\" or \"dmp\")",
            config.origin(),
            other.type_name()
        ),
    };
    if !mimic_core::dist::is_root() {
        // A primitive fits in seconds in one process: rank 0 does it, the other ranks stop.
        return Ok(TrainReport { run_dir: exp.run_dir(), interrupted: false, summary: serde_json::Value::Null });
    }
    if mimic_core::dist::world().size() > 1 {
        ctx.progress.message(&format!("note: {} fits run in one process; rank 0 fits it, the other ranks have nothing to do", exp.policy.type_name()));
    }
    check_free(&exp.run_dir())?;
    let ds = LeRobotDataset::open(&exp.dataset.path).with_context(|| format!("cannot open the dataset {}", exp.dataset.path.display()))?;
    let split = Split::new(&ds, &exp.dataset.split)?;
    let start = std::time::Instant::now();
    let train = episodes(&ds, &split.train, object_context)?;
    let held = episodes(&ds, &split.held_out, object_context)?;
    let run_dir = exp.run_dir();
    // Either primitive: the policy, its JSON writer, and its action RMSE on episodes.
    let (name, save, fit_s, train_rmse, held_rmse): (String, Box<dyn Fn(&Path) -> std::io::Result<()>>, f64, _, _) = match dmp {
        Some(adapt_goal) => {
            ctx.progress.message(&format!("keeping {} for the DMP policy ({} held out)", count(train.len(), "episode"), held.len()));
            let p = DmpPolicy::learn(&train, n_basis, adapt_goal).map_err(|e| anyhow::anyhow!("{e}"))?;
            let fit_s = start.elapsed().as_secs_f64();
            let plan = |(a, env): &Episode| p.plan_for(env, &a[0]);
            let held_rmse = action_rmse(&held, plan)?;
            (p.name(), Box::new(move |f: &Path| p.save(f)), fit_s, None, held_rmse)
        }
        None => {
            let what = match components {
                1 => "a ProMP".to_string(),
                0 => "a mixture of ProMPs (components by BIC)".to_string(),
                k => format!("a mixture of {k} ProMPs"),
            };
            ctx.progress.message(&format!("fitting {what} ({n_basis} bases) on {} ({} held out)", count(train.len(), "episode"), held.len()));
            let mut p = ProMpPolicy::learn(&train, n_basis, ridge, object_context, components).map_err(|e| anyhow::anyhow!("{e}"))?;
            // The feedback controller's model (a ProMP over the measured arm joints and their
            // identified dynamics), learned beside the actions' so that `--set
            // policy.control=stochastic_feedback` can act with it at evaluation.
            if p.components() == 1 {
                if let Some(with_states) = with_states(&ds, &split.train, &train)? {
                    let width = with_states[0].1[0].len();
                    let joints: Vec<usize> = (0..width).filter(|j| width != 14 || (*j != 6 && *j != 13)).collect();
                    let dt = 1.0 / f64::from(ds.info().fps.max(1));
                    if let Err(e) = p.learn_feedback(&with_states, &joints, dt, ridge) {
                        ctx.progress.message(&format!("note: no feedback controller for this ProMP: {e}"));
                    }
                }
            }
            if control != "mean" {
                p.set_control(mimic_primitives::policy::Control::parse(&control).map_err(|e| anyhow::anyhow!("policy.control: {e}"))?).map_err(|e| anyhow::anyhow!("policy.control: {e}"))?;
            }
            let fit_s = start.elapsed().as_secs_f64();
            let plan = |(_, env): &Episode| p.plan_for(Some(env)).map_err(|e| e.to_string());
            let (train_rmse, held_rmse) = (action_rmse(&train, plan)?, action_rmse(&held, plan)?);
            (p.name(), Box::new(move |f: &Path| p.save(f)), fit_s, train_rmse, held_rmse)
        }
    };
    let metrics = json!({
        "policy": name,
        "train_episodes": split.train,
        "held_out_episodes": split.held_out,
        "train_action_rmse": train_rmse,
        "held_out_action_rmse": held_rmse,
        "fit_seconds": fit_s,
    });
    write_run(&run_dir, |dir| {
        std::fs::write(dir.join("config.toml"), exp.to_toml()).context("cannot write config.toml")?;
        save(&dir.join("model.json")).context("cannot write model.json")?;
        std::fs::write(dir.join("metrics.json"), format!("{metrics}\n")).context("cannot write metrics.json")?;
        Ok(())
    })?;
    ctx.progress.message(&format!(
        "wrote {} (fitted in {fit_s:.2} s): action RMSE train {}, held-out {}",
        run_dir.display(),
        metrics["train_action_rmse"],
        metrics["held_out_action_rmse"]
    ));
    crate::report::refresh(&run_dir);
    Ok(TrainReport { run_dir, interrupted: false, summary: metrics })
}

#[cfg(test)]
mod tests {
    #[test]
    fn rates_below_one_step_a_second_read_as_seconds_a_step() {
        assert_eq!(super::rate(19.24), "19.2 steps/s");
        assert_eq!(super::rate(1.0), "1.0 steps/s");
        assert_eq!(super::rate(0.156), "6.4 s a step");
        assert_eq!(super::rate(0.0), "0.0 steps/s");
    }
}
