//! `mimic train CONFIG`: fit a policy from a dataset into a checkpoint folder. Today: the ProMP
//! policy (closed form, no gradient steps); the neural policies join with the training loop.

use std::path::{Path, PathBuf};
use std::process::ExitCode;

use anyhow::{Context, bail};
use clap::Args;
use serde_json::json;

use mimic_core::config::{Experiment, PolicyConfig};
use mimic_core::policy::Policy;
use mimic_data::{LeRobotDataset, Split};
use mimic_primitives::policy::{DmpPolicy, ProMpPolicy};

use crate::config_cmd::Overrides;

#[derive(Debug, Args)]
pub struct TrainArgs {
    /// The experiment config (TOML).
    config: PathBuf,
    #[command(flatten)]
    overrides: Overrides,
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

/// Creates the run folder's contents in a temporary sibling and renames it into place.
fn check_free(run_dir: &Path) -> anyhow::Result<()> {
    if run_dir.exists() && std::fs::read_dir(run_dir).map(|mut d| d.next().is_some()).unwrap_or(true) {
        bail!("{}: the run folder exists and is not empty; choose another name (--set run.name=...)", run_dir.display());
    }
    Ok(())
}

fn write_run(run_dir: &Path, write: impl FnOnce(&Path) -> anyhow::Result<()>) -> anyhow::Result<()> {
    check_free(run_dir)?;
    let parent = run_dir.parent().filter(|p| !p.as_os_str().is_empty()).unwrap_or(Path::new("."));
    std::fs::create_dir_all(parent).with_context(|| format!("cannot create {}", parent.display()))?;
    let name = run_dir.file_name().map(|n| n.to_string_lossy().into_owned()).unwrap_or_default();
    let tmp = parent.join(format!(".{name}.partial-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&tmp);
    std::fs::create_dir_all(&tmp).with_context(|| format!("cannot create {}", tmp.display()))?;
    if let Err(e) = write(&tmp) {
        let _ = std::fs::remove_dir_all(&tmp);
        return Err(e);
    }
    if run_dir.exists() {
        std::fs::remove_dir(run_dir).with_context(|| format!("cannot replace {}", run_dir.display()))?;
    }
    std::fs::rename(&tmp, run_dir).with_context(|| format!("cannot move the run to {}", run_dir.display()))
}

pub fn run(args: &TrainArgs) -> anyhow::Result<ExitCode> {
    let exp: Experiment = mimic_core::config::load(&args.config, &args.overrides.set)?;
    let (n_basis, ridge, object_context, dmp) = match &exp.policy {
        PolicyConfig::Promp(c) => (c.n_basis, c.ridge, c.object_context, None),
        PolicyConfig::Dmp(c) => (c.n_weights, 0.0, true, Some(c.adapt_goal)),
        other => bail!(
            "{}: training `{}` policies needs the training loop, which mimic does not have yet (today: type = \"promp\" or \"dmp\")",
            args.config.display(),
            other.type_name()
        ),
    };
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
            eprintln!("keeping {} episodes for the DMP policy ({} held out)", train.len(), held.len());
            let p = DmpPolicy::learn(&train, n_basis, adapt_goal).map_err(|e| anyhow::anyhow!("{e}"))?;
            let fit_s = start.elapsed().as_secs_f64();
            let plan = |(a, env): &Episode| p.plan_for(env, &a[0]);
            let held_rmse = action_rmse(&held, plan)?;
            (p.name(), Box::new(move |f: &Path| p.save(f)), fit_s, None, held_rmse)
        }
        None => {
            eprintln!("fitting a ProMP ({n_basis} bases) on {} episodes ({} held out)", train.len(), held.len());
            let p = ProMpPolicy::learn(&train, n_basis, ridge, object_context).map_err(|e| anyhow::anyhow!("{e}"))?;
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
    eprintln!(
        "wrote {} (fitted in {fit_s:.2} s): action RMSE train {}, held-out {}",
        run_dir.display(),
        metrics["train_action_rmse"],
        metrics["held_out_action_rmse"]
    );
    Ok(ExitCode::SUCCESS)
}

/// Loads the policy of a checkpoint folder.
pub fn load_policy(dir: &Path) -> anyhow::Result<Box<dyn Policy>> {
    let exp = mimic_core::config::load(&dir.join("config.toml"), &[]).with_context(|| format!("{} is not a mimic checkpoint", dir.display()))?;
    match &exp.policy {
        PolicyConfig::Promp(_) => {
            let p = ProMpPolicy::load(&dir.join("model.json")).map_err(|e| anyhow::anyhow!("{e}"))?;
            Ok(Box::new(p))
        }
        PolicyConfig::Dmp(_) => {
            let p = DmpPolicy::load(&dir.join("model.json")).map_err(|e| anyhow::anyhow!("{e}"))?;
            Ok(Box::new(p))
        }
        other => bail!("{}: `{}` checkpoints need the training loop, which mimic does not have yet", dir.display(), other.type_name()),
    }
}
