//! DAgger with a closed-loop expert (the re-planning expert, or the hybrid one that gives the
//! open-loop plan's action where the plan still fits and re-plans where it does not): train on
//! the demonstrations, then, each round, roll out the current policy in simulation (the expert
//! acting instead at a step with probability beta^round), label every state it visits with the
//! expert's action, add those episodes to the dataset and train again.
//!
//! One run folder holds it all: `round_00/` (the run trained on the demonstrations),
//! `data/round_01/` (the demonstrations plus round 1's rollouts), `round_01/` (the run trained
//! on it), ...; `dagger.json` with each round's data, success and times, and `dagger.svg`, the
//! success by round. A killed job started again with the same command goes on where it stopped:
//! a round's dataset is written whole or not at all, a round's training resumes as `train
//! --resume` does, and an evaluation already kept in a round's folder is not run again.

use std::path::{Path, PathBuf};
use std::time::Instant;

use anyhow::{Context, bail};
use serde::{Deserialize, Serialize};
use serde_json::{Value, json};

use mimic_core::config::{Experiment, PolicyConfig};
use mimic_core::text::count;
use mimic_data::{DatasetWriter, LeRobotDataset};
use mimic_sim::aloha::{AlohaEnv, AlohaTask, EPISODE_STEPS, FPS};
use mimic_sim::eval::EvalTask;

use crate::record::{Expert, Learner, record_episode};
use crate::task::ExpertKind;
use crate::train::{ConfigSource, TrainSpec};
use crate::{Ctx, EvalSimSpec, TaskSpec};

/// Recording seeds of round k's rollouts start at `ROLLOUT_SEEDS + k * 10_000` (away from the
/// demonstrations' usual seeds, below the evaluation seeds).
pub const ROLLOUT_SEEDS: u64 = 5_000_000;

/// A DAgger job. Settings left `None` come from the config's `[dagger]` table, else the defaults.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct DaggerSpec {
    /// The experiment: its `[dataset]` holds the demonstrations; its run folder becomes the DAgger
    /// run's.
    pub config: Option<ConfigSource>,
    /// `KEY=VALUE` overrides of the config, for every round.
    pub overrides: Vec<String>,
    /// Rounds after the first training (default 3).
    pub rounds: Option<usize>,
    /// Rollout episodes per round (default 20).
    pub episodes: Option<usize>,
    /// The expert's share of round 1's steps; round k uses beta^k (default 0.5).
    pub beta: Option<f64>,
    /// Closed-loop evaluation episodes after each training (default: the config's `[eval]`).
    pub eval_episodes: Option<usize>,
    /// The ALOHA task (default: the one the dataset's task text names).
    pub task: Option<String>,
    /// The labelling expert: `replanning` (default) or `hybrid`.
    pub expert: Option<String>,
    /// Takeover rollouts: `[FROM, TO]`, steps of the episode. Each rollout's learner drives alone
    /// to a step drawn from FROM..=TO, where the expert takes over; only the expert's part is
    /// recorded, and only if it reaches success. (Unset: the expert labels every visited state,
    /// acting at a beta share of the steps.)
    pub takeover: Option<[usize; 2]>,
    /// Loader threads of each training.
    pub workers: usize,
}

impl Default for DaggerSpec {
    fn default() -> Self {
        Self { config: None, overrides: Vec::new(), rounds: None, episodes: None, beta: None, eval_episodes: None, task: None, expert: None, takeover: None, workers: 1 }
    }
}

/// One round of a DAgger run.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct DaggerRound {
    /// 0: trained on the demonstrations.
    pub round: usize,
    /// The expert's share of this round's rollout steps (0 for round 0 and for takeover rollouts).
    pub beta: f64,
    /// The dataset this round trained on.
    pub dataset: PathBuf,
    /// Its episodes and frames.
    pub episodes: usize,
    /// Frames.
    pub frames: usize,
    /// Rollout episodes added this round, and how many of them reached success (the learner,
    /// helped by the expert at a beta share of the steps).
    pub rollouts: usize,
    /// Rollouts that succeeded.
    pub rollout_successes: usize,
    /// The trained run.
    pub run: PathBuf,
    /// Closed-loop success of the round's policy, its 95% interval and episodes.
    pub success_rate: f64,
    /// Wilson interval.
    pub success_ci95: [f64; 2],
    /// Evaluation episodes.
    pub eval_episodes: usize,
    /// Wall time of the rollouts and labelling, the training and the evaluation (seconds; 0
    /// where an earlier, killed job did the work).
    pub seconds: [f64; 3],
}

/// What a DAgger job did.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct DaggerReport {
    /// The run folder.
    pub run_dir: PathBuf,
    /// Every round so far.
    pub rounds: Vec<DaggerRound>,
    /// Stopped by the interrupt (resumable).
    pub interrupted: bool,
}

struct Settings {
    task: AlohaTask,
    rounds: usize,
    episodes: usize,
    beta: f64,
    eval_episodes: usize,
    quality: String,
    expert: ExpertKind,
    takeover: Option<[usize; 2]>,
}

fn settings(spec: &DaggerSpec, exp: &Experiment, origin: &str) -> anyhow::Result<Settings> {
    let raw = exp.resolved().dagger.clone().unwrap_or_default();
    let count_of = |key: &str, flag: Option<usize>, table: Option<i64>, default: usize| -> anyhow::Result<usize> {
        match (flag, table) {
            (Some(v), _) => Ok(v),
            (None, Some(v)) if v >= 0 => Ok(v as usize),
            (None, Some(v)) => bail!("{origin}: dagger.{key} must not be negative (got {v})"),
            (None, None) => Ok(default),
        }
    };
    let rounds = count_of("rounds", spec.rounds, raw.rounds, 3)?;
    let episodes = count_of("episodes", spec.episodes, raw.episodes, 20)?;
    let eval_episodes = count_of("eval_episodes", spec.eval_episodes, raw.eval_episodes, exp.eval.episodes)?;
    if episodes == 0 || eval_episodes == 0 {
        bail!("{origin}: DAgger needs at least 1 rollout and 1 evaluation episode a round");
    }
    let beta = spec.beta.or(raw.beta).unwrap_or(0.5);
    if !(beta.is_finite() && (0.0..=1.0).contains(&beta)) {
        bail!("{origin}: dagger beta must be in [0, 1] (got {beta})");
    }
    let takeover = match (spec.takeover, &raw.takeover) {
        (Some(t), _) => Some(t),
        (None, None) => None,
        (None, Some(v)) => match v.as_slice() {
            &[from, to] if from >= 0 && to >= 0 => Some([from as usize, to as usize]),
            _ => bail!("{origin}: dagger.takeover must be two steps [FROM, TO], neither negative (got {v:?})"),
        },
    };
    if let Some([from, to]) = takeover {
        if from > to || to >= EPISODE_STEPS {
            bail!("{origin}: dagger takeover {from}..={to}: the expert takes over at a step FROM <= TO < {EPISODE_STEPS}, the episode's length");
        }
        if spec.beta.or(raw.beta).is_some() {
            bail!("{origin}: dagger beta and takeover are two kinds of rollout; give one of them");
        }
    }
    let task_name = spec.task.clone().or(raw.task);
    // The demonstrations, read only where the task or the cameras' size must come from them.
    let demos = if task_name.is_none() || exp.dataset.image_size.is_some() {
        Some(LeRobotDataset::open(&exp.dataset.path).with_context(|| format!("cannot open the dataset {}", exp.dataset.path.display()))?)
    } else {
        None
    };
    let task = match task_name {
        Some(name) => AlohaTask::parse(&name).with_context(|| format!("{origin}: dagger task `{name}`: DAgger runs in the ALOHA tasks (transfer_cube, insertion)"))?,
        None => {
            let ds = demos.as_ref().context("the demonstrations were not read")?;
            let text = ds.tasks().first().cloned().unwrap_or_default();
            [AlohaTask::TransferCube, AlohaTask::Insertion]
                .into_iter()
                .find(|t| t.instruction() == text)
                .with_context(|| format!("{}: its task text `{text}` names no ALOHA task; give dagger.task (or --task)", exp.dataset.path.display()))?
        }
    };
    // The rollouts are recorded at the demonstrations' camera size, which the policy must take.
    if let (Some(size), Some(ds)) = (&exp.dataset.image_size, &demos) {
        if let Some(cam) = ds.info().cameras().find(|c| c.shape.first() != Some(&(size.height as usize)) || c.shape.get(1) != Some(&(size.width as usize))) {
            bail!(
                "{origin}: dataset.image_size is {}x{}, but DAgger records its rollouts at the demonstrations' camera size ({} is {:?}); train at that size (leave dataset.image_size out)",
                size.height,
                size.width,
                cam.key,
                cam.shape
            );
        }
    }
    let quality = raw.render_quality.unwrap_or_else(|| "reference".into());
    TaskSpec { task: task.name().into(), dims: 2, render_quality: quality.clone() }.quality()?;
    let expert_name = spec.expert.clone().or(raw.expert).unwrap_or_else(|| "replanning".into());
    let expert = match ExpertKind::parse(&expert_name, EvalTask::Aloha(task), "dagger expert").map_err(|e| anyhow::anyhow!("{origin}: {e}"))? {
        ExpertKind::Scripted => bail!("{origin}: dagger expert `scripted`: the open-loop plan cannot label a state off its own path; use replanning or hybrid"),
        kind => kind,
    };
    if takeover.is_some() && expert != ExpertKind::Replanning {
        bail!("{origin}: dagger takeover needs the replanning expert, which decides from the state it is handed; the hybrid one follows its plan by time from the episode's start");
    }
    Ok(Settings { task, rounds, episodes, beta, eval_episodes, quality, expert, takeover })
}

/// Runs (or goes on with) the DAgger job of `spec`.
pub fn dagger(spec: &DaggerSpec, ctx: &Ctx<'_>) -> anyhow::Result<DaggerReport> {
    let config = spec.config.as_ref().context("give an experiment config")?;
    let exp = config.load(&spec.overrides)?;
    let origin = config.origin();
    if !matches!(exp.policy, PolicyConfig::Bc(_) | PolicyConfig::Ibc(_) | PolicyConfig::Act(_)) {
        bail!("{origin}: DAgger retrains a neural policy (bc, ibc or act), not `{}`", exp.policy.type_name());
    }
    let s = settings(spec, &exp, &origin)?;
    let world = mimic_core::dist::world();
    let root = world.rank() == 0;
    let run = exp.run_dir();
    std::fs::create_dir_all(&run).with_context(|| format!("cannot create the run folder {}", run.display()))?;
    if root {
        let how = match s.takeover {
            Some([from, to]) => format!("the expert taking over at a step in {from}..={to}"),
            None => format!("beta {}", s.beta),
        };
        ctx.progress.message(&format!(
            "DAgger on {}: {} after the demonstrations, {} each, {how} -> {}",
            s.task.name(),
            count(s.rounds, "round"),
            count(s.episodes, "rollout"),
            run.display()
        ));
    }
    let mut rounds = Vec::new();
    for k in 0..=s.rounds {
        let name = format!("round_{k:02}");
        let round_dir = run.join(&name);
        let beta = if k == 0 || s.takeover.is_some() { 0.0 } else { s.beta.powi(k as i32) };
        // The round's data: the demonstrations, or the last round's data and new rollouts.
        let mut seconds = [0.0; 3];
        let (data, rollouts, rollout_successes) = if k == 0 {
            (exp.dataset.path.clone(), 0, 0)
        } else {
            let data = run.join("data").join(&name);
            let tally = run.join("data").join(format!("{name}.json"));
            // Rank 0 rolls out and writes the round's data; the other ranks of an MPI job wait
            // for its word, then train on it with it.
            let mut outcome = String::new();
            if root && !(data.join("meta/info.json").is_file() && tally.is_file()) {
                let start = Instant::now();
                let prev = if k == 1 { exp.dataset.path.clone() } else { run.join("data").join(format!("round_{:02}", k - 1)) };
                let policy = run.join(format!("round_{:02}", k - 1));
                let written = aggregate(&prev, &data, &policy, &s, k, beta, ctx).and_then(|ok| {
                    let text = json!({ "rollouts": s.episodes, "successes": ok });
                    mimic_core::fsutil::write_file(&tally, format!("{text:#}\n").as_bytes()).with_context(|| format!("cannot write {}", tally.display()))
                });
                if let Err(e) = &written {
                    outcome = crate::error_chain(e);
                }
                seconds[0] = start.elapsed().as_secs_f64();
            }
            let outcome = String::from_utf8_lossy(&world.broadcast(outcome.into_bytes())).into_owned();
            if !outcome.is_empty() {
                bail!("round {k}: {outcome}");
            }
            let t: Value = serde_json::from_str(&std::fs::read_to_string(&tally).with_context(|| format!("cannot read {}", tally.display()))?)
                .with_context(|| format!("{}: not JSON", tally.display()))?;
            (data, t["rollouts"].as_u64().unwrap_or(0) as usize, t["successes"].as_u64().unwrap_or(0) as usize)
        };
        // The round's training, resumed if a killed job left it unfinished.
        // Every decision from the filesystem is rank 0's, so that ranks never race its writes.
        let trained = agree(world, round_dir.join("train_summary.json").is_file());
        let resume = agree(world, round_dir.join("config.toml").is_file());
        if !trained {
            let start = Instant::now();
            let mut overrides = spec.overrides.clone();
            overrides.push(format!("run.output_dir={}", toml_string(&run)));
            overrides.push(format!("run.name={}", toml_string(Path::new(&name))));
            overrides.push(format!("dataset.path={}", toml_string(&data)));
            // A resumed round trains on the config its run folder keeps.
            let round_config = match (resume, k) {
                (true, _) => None,
                (false, 0) => Some(config.clone()),
                (false, _) => Some(held_out_as_round_0(config, &run.join("round_00"))?),
            };
            let train = TrainSpec {
                config: round_config,
                overrides: if resume { Vec::new() } else { overrides },
                resume: resume.then(|| round_dir.clone()),
                workers: spec.workers,
            };
            if root {
                ctx.progress.message(&format!("round {k}: training on {}", data.display()));
            }
            let report = crate::train(&train, ctx)?;
            if report.interrupted {
                return Ok(DaggerReport { run_dir: run, rounds, interrupted: true });
            }
            seconds[1] = start.elapsed().as_secs_f64();
        }
        // The round's closed-loop success, kept in its run folder.
        let kept = std::fs::read_to_string(round_dir.join("eval_sim.json"))
            .ok()
            .and_then(|t| serde_json::from_str::<Value>(&t).ok())
            .filter(|v| v["episodes"].as_u64() == Some(s.eval_episodes as u64) && v["seed"].as_u64() == Some(exp.eval.seed));
        let eval: Value = match (agree(world, kept.is_some()), kept) {
            (true, Some(v)) => v,
            // Only rank 0 keeps the figures.
            (true, None) => continue,
            (false, _) => {
                let start = Instant::now();
                let eval = EvalSimSpec {
                    task: TaskSpec { task: s.task.name().into(), dims: 2, render_quality: s.quality.clone() },
                    episodes: s.eval_episodes,
                    seed: exp.eval.seed,
                    checkpoint: Some(round_dir.clone()),
                    workers: exp.eval.workers,
                    ..EvalSimSpec::default()
                };
                let report = crate::eval_sim(&eval, ctx)?;
                seconds[2] = start.elapsed().as_secs_f64();
                // The other ranks ran their share of the episodes; rank 0 keeps the figures.
                let Some(report) = report else { continue };
                let mut v = serde_json::to_value(&report)?;
                v["seed"] = json!(exp.eval.seed);
                v
            }
        };
        let ds = LeRobotDataset::open(&data).with_context(|| format!("cannot open the dataset {}", data.display()))?;
        let ci = &eval["success_ci95"];
        let row = DaggerRound {
            round: k,
            beta,
            dataset: data.clone(),
            episodes: ds.episodes().len(),
            frames: ds.len(),
            rollouts,
            rollout_successes,
            run: round_dir.clone(),
            success_rate: eval["success_rate"].as_f64().unwrap_or(0.0),
            success_ci95: [ci[0].as_f64().unwrap_or(0.0), ci[1].as_f64().unwrap_or(0.0)],
            eval_episodes: eval["episodes"].as_u64().unwrap_or(0) as usize,
            seconds,
        };
        ctx.progress.message(&format!(
            "round {k}: {} of {} frames; closed-loop success {:.0}% ({:.0}-{:.0}%)",
            count(row.episodes, "episode"),
            row.frames,
            100.0 * row.success_rate,
            100.0 * row.success_ci95[0],
            100.0 * row.success_ci95[1]
        ));
        rounds.push(row);
        if root {
            write_summary(&run, s.task, &rounds)?;
        }
    }
    Ok(DaggerReport { run_dir: run, rounds, interrupted: false })
}

/// Rank 0's `value`, on every rank of an MPI job (in one process: `value`).
fn agree(world: &dyn mimic_core::dist::Collective, value: bool) -> bool {
    world.broadcast(vec![u8::from(value)]).first() == Some(&1)
}

/// The config of a round after the first: the experiment's, with round 0's held-out episodes (the
/// demonstrations' own, which keep their numbers in every round's data) held out again. A
/// fraction of the aggregated data would hold out the newest rollouts instead, whose labels, on
/// states no demonstration visits, then ruled the held-out loss; `best/`, the checkpoint that
/// loss picks and the round's evaluation loads, became an early, undertrained one (in one run
/// the held-out loss rose from 4.0 at step 2000 to 12.2 at 20000 while the training loss fell to
/// 0.0005, and `best/` was step 2000).
fn held_out_as_round_0(config: &ConfigSource, round_0: &Path) -> anyhow::Result<ConfigSource> {
    let policy = round_0.join(mimic_policies::trainer::POLICY_META);
    let text = std::fs::read_to_string(&policy).with_context(|| format!("cannot read round 0's {}", policy.display()))?;
    let v: Value = serde_json::from_str(&text).with_context(|| format!("{}: not JSON", policy.display()))?;
    let held: Vec<i64> = v["held_out_episodes"]
        .as_array()
        .with_context(|| format!("{}: no held_out_episodes list", policy.display()))?
        .iter()
        .map(|e| e.as_i64().with_context(|| format!("{}: an episode number that is not an integer", policy.display())))
        .collect::<anyhow::Result<_>>()?;
    let mut table = match config {
        ConfigSource::Path(p) => {
            let text = std::fs::read_to_string(p).with_context(|| format!("cannot read {}", p.display()))?;
            text.parse::<toml::Table>().with_context(|| format!("{}: not TOML", p.display()))?
        }
        ConfigSource::Table(t) => t.clone(),
    };
    let dataset = table.entry("dataset").or_insert_with(|| toml::Value::Table(toml::Table::new()));
    let dataset = dataset.as_table_mut().with_context(|| format!("{}: [dataset] is not a table", config.origin()))?;
    dataset.remove("held_out_fraction");
    dataset.remove("train_episodes");
    dataset.remove("held_out_episodes");
    if held.is_empty() {
        dataset.insert("held_out_fraction".into(), toml::Value::Float(0.0));
    } else {
        dataset.insert("held_out_episodes".into(), toml::Value::Array(held.into_iter().map(toml::Value::Integer).collect()));
    }
    Ok(ConfigSource::Table(table))
}

/// A path as a TOML string value for `--set`.
fn toml_string(p: &Path) -> String {
    toml::Value::String(p.display().to_string()).to_string()
}

/// Writes `dst`: every episode of `prev`, then `s.episodes` rollouts of the policy trained in
/// `policy` (the expert acting at a `beta` share of the steps), each state labelled by the
/// closed-loop expert of `s`; or, with `s.takeover`, the successful expert parts of takeover
/// rollouts. Returns how many rollouts succeeded. Nothing is left at `dst` on failure.
fn aggregate(prev: &Path, dst: &Path, policy: &Path, s: &Settings, k: usize, beta: f64, ctx: &Ctx<'_>) -> anyhow::Result<usize> {
    let src = LeRobotDataset::open(prev).with_context(|| format!("cannot open the dataset {}", prev.display()))?;
    // The writer declares the default columns itself, and writes its own video metadata.
    let features: Vec<mimic_data::meta::Feature> = src
        .info()
        .features
        .iter()
        .filter(|f| !mimic_data::meta::DEFAULT_COLUMNS.contains(&f.key.as_str()))
        .map(|f| mimic_data::meta::Feature { info: None, ..f.clone() })
        .collect();
    let mut writer = DatasetWriter::create(dst, FPS, Some("aloha"), features).with_context(|| format!("cannot create the dataset {}", dst.display()))?;
    let cameras: Vec<(String, u32, u32)> = src
        .info()
        .cameras()
        .map(|f| (f.key.clone(), f.shape.get(1).copied().unwrap_or(0) as u32, f.shape.first().copied().unwrap_or(0) as u32))
        .collect();
    // The episodes so far: their rows, and their video as encoded (no second encoding).
    ctx.progress.begin(&format!("round {k}: copying {}", count(src.episodes().len(), "episode")), src.episodes().len() as u64);
    writer.append_dataset(&src, |done, _| ctx.progress.set(done as u64, "")).with_context(|| format!("round {k}: cannot copy the episodes of {}", prev.display()))?;
    ctx.progress.end();
    // The rollouts.
    let mut learner = crate::policy::load_policy(policy, &[]).with_context(|| format!("round {k}: cannot load the policy of {}", policy.display()))?;
    let cams: Vec<String> = cameras.iter().map(|(c, _, _)| c.strip_prefix("observation.images.").unwrap_or(c).to_string()).collect();
    let cam_refs: Vec<&str> = cams.iter().map(String::as_str).collect();
    let (w, h) = cameras.first().map_or((0, 0), |&(_, w, h)| (w, h));
    let quality = TaskSpec { task: s.task.name().into(), dims: 2, render_quality: s.quality.clone() }.quality()?;
    let mut env = AlohaEnv::with_quality(s.task, &cam_refs, w.max(1), h.max(1), quality).context("cannot start the simulation")?;
    let mut expert = Expert::open(s.expert, s.task)?;
    let how = match s.takeover {
        Some([from, to]) => format!("the expert taking over at a step in {from}..={to}"),
        None => format!("beta {beta:.3}"),
    };
    ctx.progress.begin(&format!("round {k}: rolling out the policy ({how})"), s.episodes as u64);
    let mut ok = 0;
    for i in 0..s.episodes {
        let seed = ROLLOUT_SEEDS + k as u64 * 10_000 + i as u64;
        // The takeover step depends on the rollout's seed alone.
        let takeover = s.takeover.map(|[from, to]| from + (mimic_core::rng::SplitMix64::new(seed ^ 0x7A4E_0000_0000_0005).next_u64() % (to - from + 1) as u64) as usize);
        let learner = Learner { policy: learner.as_mut(), beta, takeover };
        let outcome = record_episode(&mut env, &mut expert, s.task, i, seed, (0.0, 1.0), Some(learner), &mut |f| Ok(writer.add_frame(f)?))?;
        let at = takeover.map(|t| format!(", taken over at step {t}")).unwrap_or_default();
        if let Some(why) = &outcome.failed {
            ctx.progress.message(&format!("round {k}, rollout {i} (seed {seed}{at}): {why}; dropped"));
            writer.discard_episode();
        } else if takeover.is_some() && outcome.max_reward < 4 {
            // A takeover the expert did not bring to success (reward 4, in both tasks) teaches no recovery.
            ctx.progress.message(&format!("round {k}, rollout {i} (seed {seed}{at}): the expert did not reach success (reward {}); dropped", outcome.max_reward));
            writer.discard_episode();
        } else {
            writer.save_episode()?;
            ok += usize::from(outcome.max_reward == 4);
        }
        ctx.progress.set(i as u64 + 1, &format!("{ok}/{} successful", i + 1));
    }
    ctx.progress.end();
    writer.finish().with_context(|| format!("cannot write the dataset {}", dst.display()))?;
    Ok(ok)
}

/// `RUN/dagger.json` and `RUN/dagger.svg` (success by round, with its interval).
fn write_summary(run: &Path, task: AlohaTask, rounds: &[DaggerRound]) -> anyhow::Result<()> {
    let path = run.join("dagger.json");
    let v = json!({ "task": task.name(), "rounds": rounds });
    mimic_core::fsutil::write_file(&path, format!("{v:#}\n").as_bytes()).with_context(|| format!("cannot write {}", path.display()))?;
    let rows: Vec<Value> = rounds.iter().map(|r| json!({ "step": r.round, "success_rate": r.success_rate, "success_ci95": r.success_ci95 })).collect();
    let panel = mimic_policies::plot::Panel {
        title: format!("closed-loop success on {} by DAgger round", task.name()),
        x_label: "round (0: the demonstrations alone)".into(),
        y_label: "success rate (%)".into(),
        series: crate::eval_sim::success_series(&rows, "", true),
        log_y: false,
        y_range: Some((0.0, 100.0)),
    };
    let svg = run.join("dagger.svg");
    let text = mimic_policies::plot::figure(&format!("DAgger: {}", run.display()), &[panel], 1);
    mimic_core::fsutil::write_file(&svg, text.as_bytes()).with_context(|| format!("cannot write {}", svg.display()))?;
    Ok(())
}
