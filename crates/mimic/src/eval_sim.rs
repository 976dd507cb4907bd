//! Closed-loop evaluation in the ALOHA scenes and the N-D particle task: success rate with its
//! Wilson interval, reward stages, per-episode results; videos; every checkpoint of a run.

use std::path::{Path, PathBuf};

use anyhow::{Context, bail};
use serde::{Deserialize, Serialize};
use serde_json::{Value, json};

use mimic_core::policy::{CameraImage, Policy};
use mimic_core::text::count;
use mimic_data::RgbImage;
use mimic_sim::aloha::FPS;
use mimic_sim::eval::{EpisodeResult, EpisodeRunner, EpisodeWorker, EvalConfig, EvalReport, EvalTask, Perturbation, evaluate, evaluate_on};
use mimic_sim::expert::ScriptedPolicy;
use mimic_sim::hybrid::HybridExpert;
use mimic_sim::replan::ReplanningExpert;
use mimic_sim::particle::ParticleExpert;

use crate::task::ExpertKind;
use crate::wire::{decode_results, encode_results};
use crate::{Ctx, TaskSpec};

/// A closed-loop evaluation. The defaults are `mimic eval sim`'s.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct EvalSimSpec {
    /// The task.
    #[serde(flatten)]
    pub task: TaskSpec,
    /// Compute device: cpu, cuda, cuda:N, wgpu or vulkan.
    pub device: String,
    /// Episodes.
    pub episodes: usize,
    /// Base seed; evaluation episodes use seeds disjoint from any recording seed.
    pub seed: u64,
    /// `scripted`: the task's open-loop scripted expert; `replanning`: the closed-loop expert
    /// that re-plans every step from the state; `hybrid`: the open-loop plan while the objects
    /// are where it has them, re-planning where they are not (ALOHA tasks; instead of a
    /// checkpoint).
    pub policy: Option<String>,
    /// A trained checkpoint folder.
    pub checkpoint: Option<PathBuf>,
    /// `policy.KEY=VALUE` overrides of how the policy acts.
    pub set: Vec<String>,
    /// Parallel episodes; the episodes and results are the same for any number.
    pub workers: usize,
    /// Control steps per episode (default: the task's limit).
    pub max_steps: Option<usize>,
    /// Write an mp4 of the first episodes (top camera) here.
    pub video: Option<PathBuf>,
    /// Episodes in the video.
    pub video_episodes: usize,
    /// Camera image width (for the video).
    pub width: u32,
    /// Camera image height.
    pub height: u32,
    /// Perturbations of every episode (action noise early on, the object moved): robustness.
    pub perturb: Perturbation,
}

impl Default for EvalSimSpec {
    fn default() -> Self {
        Self {
            task: TaskSpec::default(),
            device: "cpu".into(),
            episodes: 50,
            seed: 0,
            policy: None,
            checkpoint: None,
            set: Vec::new(),
            workers: 1,
            max_steps: None,
            video: None,
            video_episodes: 2,
            width: 320,
            height: 240,
            perturb: Perturbation::default(),
        }
    }
}

/// What a worker process of an evaluation is given: the evaluation, the checkpoint it runs
/// (one of a run's, for every-checkpoint evaluations) and its video episodes.
#[derive(Debug, Serialize, Deserialize)]
pub(crate) struct WorkerJob {
    spec: EvalSimSpec,
    checkpoint: Option<PathBuf>,
    video: usize,
}

fn open_device(spec: &EvalSimSpec) -> anyhow::Result<()> {
    let device = mimic_core::config::Device::parse(&spec.device).map_err(|e| anyhow::anyhow!("--device: {e}"))?;
    crate::devices::select(device)
}

/// Evaluates `spec.checkpoint` (or the scripted policy): the report on rank 0 (`None` on the
/// other ranks of an MPI job, each of which runs its share of the episodes), the video written.
pub fn eval_sim(spec: &EvalSimSpec, ctx: &Ctx<'_>) -> anyhow::Result<Option<EvalReport>> {
    open_device(spec)?;
    let video = if spec.video.is_some() { spec.video_episodes } else { 0 };
    let report = eval_one(spec, spec.checkpoint.as_deref(), video, ctx)?;
    if let (Some(r), Some(dir)) = (&report, &spec.checkpoint) {
        record_in_checkpoint(spec, dir, r);
    }
    Ok(report)
}

/// Keeps the evaluation in the checkpoint's folder (`eval_sim.json`, with the settings and the
/// video's path) and refreshes its run's report page; best effort (a checkpoint folder may be
/// read-only, a LeRobot folder no run's): a warning, never a failed evaluation.
fn record_in_checkpoint(spec: &EvalSimSpec, dir: &Path, report: &EvalReport) {
    let Ok(mut v) = serde_json::to_value(report) else { return };
    v["seed"] = json!(spec.seed);
    v["set"] = json!(spec.set);
    v["video"] = json!(spec.video.as_ref().filter(|p| p.is_file()).and_then(|p| p.canonicalize().ok()));
    let path = dir.join("eval_sim.json");
    if let Err(e) = mimic_core::fsutil::write_file(&path, format!("{v:#}\n").as_bytes()) {
        tracing::warn!("the evaluation was not kept in {}: {}", path.display(), mimic_core::text::io_reason(&e));
        return;
    }
    crate::report::refresh(dir);
}

/// The evaluation settings and the policy maker for `checkpoint` (or the scripted policy).
fn prepare(spec: &EvalSimSpec, checkpoint: Option<&Path>, video_episodes: usize) -> anyhow::Result<EvalConfig> {
    let task = spec.task.parse()?;
    let quality = spec.task.quality()?;
    if let Some(dir) = checkpoint {
        crate::policy::load_policy(dir, &spec.set)?;
    } else {
        if !spec.set.is_empty() {
            bail!("--set applies to a trained policy: give --checkpoint DIR");
        }
        match spec.policy.as_deref() {
            Some(name) => {
                ExpertKind::parse(name, task, "--policy")?;
            }
            None => bail!("give --policy scripted, --policy replanning or --checkpoint DIR"),
        }
    }
    if spec.episodes == 0 {
        bail!("--episodes must be at least 1");
    }
    let p = &spec.perturb;
    if !(p.noise.is_finite() && (0.0..=1.0).contains(&p.noise)) {
        bail!("--perturb-noise {}: the standard deviation must be between 0 and 1 (radians)", p.noise);
    }
    if !(p.push.is_finite() && (0.0..=0.2).contains(&p.push)) {
        bail!("--push {}: the distance must be between 0 and 0.2 (m)", p.push);
    }
    if !p.is_none() && matches!(task, EvalTask::Particle(_)) {
        bail!("--perturb-noise and --push apply to the ALOHA tasks");
    }
    let mut cfg = EvalConfig::new(task);
    cfg.perturb = *p;
    cfg.render_quality = quality;
    cfg.episodes = spec.episodes;
    cfg.seed = spec.seed;
    cfg.workers = spec.workers.max(1);
    if let Some(n) = spec.max_steps {
        cfg.max_steps = n.max(1);
    }
    // Image policies see the cameras they were trained on, at the training size.
    if let Some(dir) = checkpoint.filter(|d| d.join("act.json").is_file()) {
        let (c, _, _) = mimic_policies::act::load_checkpoint(dir, &mimic_policies::inference_device())?;
        cfg.cameras = c.cameras.iter().map(|k| k.strip_prefix("observation.images.").unwrap_or(k).to_string()).collect();
        cfg.height = c.image_shape[1] as u32;
        cfg.width = c.image_shape[2] as u32;
        cfg.policy_uses_images = !cfg.cameras.is_empty();
    } else if let Some(dir) = checkpoint {
        if let Ok(ckpt) = mimic_policies::trainer::resolve_checkpoint(dir, true) {
            if let Ok((_, f)) = mimic_policies::checkpoint::read_common(&ckpt) {
                if let (false, Some([h, w])) = (f.cameras.is_empty(), f.image_size) {
                    cfg.cameras = f.cameras.iter().map(|c| c.strip_prefix("observation.images.").unwrap_or(c).to_string()).collect();
                    cfg.height = h as u32;
                    cfg.width = w as u32;
                    cfg.policy_uses_images = true;
                }
            }
        }
    }
    if video_episodes > 0 && cfg.policy_uses_images {
        cfg.record_video = video_episodes;
    } else if video_episodes > 0 {
        if matches!(task, EvalTask::Particle(_)) {
            bail!("--video needs an ALOHA task (the particle task has no camera)");
        }
        cfg.cameras = vec!["top".into()];
        cfg.width = spec.width;
        cfg.height = spec.height;
        cfg.record_video = video_episodes;
    }
    Ok(cfg)
}

/// The policy of `checkpoint` with `set`, or the task's scripted expert.
fn make_policy(task: EvalTask, checkpoint: Option<&Path>, set: &[String], expert: Option<&str>) -> Result<Box<dyn Policy>, String> {
    let kind = expert.and_then(|name| ExpertKind::parse(name, task, "--policy").ok()).unwrap_or(ExpertKind::Scripted);
    match checkpoint {
        Some(dir) => crate::policy::load_policy(dir, set).map_err(|e| format!("{e:#}")),
        None => Ok(match task {
            EvalTask::Aloha(t) if kind == ExpertKind::Replanning => Box::new(ReplanningExpert::new(t)),
            EvalTask::Aloha(t) if kind == ExpertKind::Hybrid => Box::new(HybridExpert::new(t)),
            EvalTask::Aloha(t) => Box::new(ScriptedPolicy::new(t)),
            EvalTask::Particle(p) => Box::new(ParticleExpert::new(p)),
        }),
    }
}

fn eval_one(spec: &EvalSimSpec, checkpoint: Option<&Path>, video_episodes: usize, ctx: &Ctx<'_>) -> anyhow::Result<Option<EvalReport>> {
    let mut cfg = prepare(spec, checkpoint, video_episodes)?;
    let task = cfg.task;
    // An MPI job: each rank runs its share of the episodes (own simulator, renderer, policy);
    // rank 0 gathers them and reports as one process would.
    let world = mimic_core::dist::world();
    if world.size() > 1 {
        cfg.only = Some(mimic_core::dist::shard(cfg.episodes, world.rank(), world.size()));
    }
    let what = if world.size() > 1 { format!("evaluating {} (rank 0's share of {} ranks)", task.name(), world.size()) } else { format!("evaluating {}", task.name()) };
    let start = std::time::Instant::now();
    let mine = cfg.only.clone().map_or(spec.episodes, |r| r.len());
    let root = world.rank() == 0;
    if root {
        ctx.progress.begin(&what, mine as u64);
    }
    let make = || make_policy(task, checkpoint, &spec.set, spec.policy.as_deref());
    let shown = |done: usize, _total: usize| {
        if root {
            ctx.progress.set(done as u64, "");
        }
    };
    // Where cameras render, workers are processes (one renderer each, rendering at once);
    // otherwise threads of this process. Under MPI or without a worker program: threads.
    let program = ctx.worker_program.as_deref().filter(|_| cfg.workers > 1 && (cfg.policy_uses_images || cfg.record_video > 0) && world.size() == 1);
    let report = if let Some(program) = program {
        let threads = crate::workers::threads_each();
        let job = serde_json::to_string(&WorkerJob { spec: spec.clone(), checkpoint: checkpoint.map(Path::to_path_buf), video: cfg.record_video })?;
        let workers = cfg.workers.min(cfg.episodes);
        evaluate_on(&cfg, |k| Ok(Box::new(ProcessEpisodes::spawn(program, k, workers, &job, threads)?) as Box<dyn EpisodeWorker>), shown)
    } else {
        evaluate(&cfg, make, shown)
    }
    .context("the evaluation could not start")?;
    if root {
        ctx.progress.end();
    }
    let report = if world.size() > 1 {
        let parts = world.gather(&encode_results(&report.per_episode, &report.video)?);
        if !root {
            return Ok(None);
        }
        let (mut episodes, mut video) = (Vec::new(), Vec::new());
        for (rank, bytes) in parts.iter().enumerate() {
            let (e, v) = decode_results(bytes).with_context(|| format!("rank {rank} sent an unreadable evaluation result"))?;
            episodes.extend(e);
            video.extend(v);
        }
        let mut merged = EvalReport::from_episodes(report.task.clone(), report.policy.clone(), episodes, Vec::new(), start.elapsed().as_secs_f64());
        merged.video = video;
        ctx.progress.message(&format!("{} on {} ranks ({})", count(merged.episodes, "episode"), world.size(), world.library()));
        merged
    } else {
        report
    };
    if report.errors == report.episodes {
        let first = report.per_episode.iter().find_map(|e| e.error.clone()).unwrap_or_default();
        bail!("every episode failed; the first: {first}");
    }
    if let (Some(path), true) = (&spec.video, video_episodes > 0) {
        write_video(path, &report.video, spec.width, spec.height)?;
        ctx.progress.message(&format!("wrote {} ({})", path.display(), count(report.video.len(), "episode")));
    }
    Ok(Some(report))
}

/// A worker process's episodes, as the evaluator sees them.
struct ProcessEpisodes {
    worker: crate::workers::Worker,
    policy: String,
}

impl ProcessEpisodes {
    fn spawn(program: &Path, k: usize, n: usize, job: &str, threads: usize) -> Result<Self, mimic_sim::SimError> {
        let label = format!("evaluation worker process {} of {n}", k + 1);
        let broken = |e: anyhow::Error| mimic_sim::SimError::Worker(crate::error_chain(&e));
        let (worker, ready) = crate::workers::Worker::spawn(program, label, "eval-sim", job, threads).map_err(broken)?;
        let policy = String::from_utf8(ready).map_err(|e| broken(anyhow::anyhow!("its ready message is not text: {e}")))?;
        Ok(Self { worker, policy })
    }
}

impl EpisodeWorker for ProcessEpisodes {
    fn policy_name(&self) -> String {
        self.policy.clone()
    }

    fn run(&mut self, episode: usize) -> Result<(EpisodeResult, Vec<CameraImage>), mimic_sim::SimError> {
        let broken = |e: anyhow::Error| mimic_sim::SimError::Worker(crate::error_chain(&e));
        let bytes = self.worker.request(episode).map_err(broken)?;
        let (mut results, video) = decode_results(&bytes).context("an unreadable answer").map_err(broken)?;
        let (Some(result), true) = (results.pop(), results.is_empty()) else {
            return Err(broken(anyhow::anyhow!("episode {episode}: the worker answered with other than one episode")));
        };
        if result.episode != episode {
            return Err(broken(anyhow::anyhow!("asked for episode {episode}, the worker ran {}", result.episode)));
        }
        Ok((result, video.into_iter().next().unwrap_or_default()))
    }
}

/// A worker process of an evaluation: one simulation and policy, the episodes its parent asks
/// for.
pub(crate) fn serve(job: &WorkerJob) -> anyhow::Result<()> {
    open_device(&job.spec)?;
    let cfg = prepare(&job.spec, job.checkpoint.as_deref(), job.video)?;
    let policy = make_policy(cfg.task, job.checkpoint.as_deref(), &job.spec.set, job.spec.policy.as_deref()).map_err(|e| anyhow::anyhow!("{e}"))?;
    let mut runner = EpisodeRunner::new(&cfg, policy).context("cannot open the simulation")?;
    crate::workers::serve(runner.policy_name().as_bytes(), cfg.episodes, |i| {
        let (result, frames) = runner.run(i)?;
        let video: Vec<Vec<CameraImage>> = if frames.is_empty() { Vec::new() } else { vec![frames] };
        encode_results(std::slice::from_ref(&result), &video)
    })
}

/// One checkpoint's row of a success curve.
#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct CheckpointCurve {
    /// The curve as `RUN/success_curve.json` holds it.
    pub curve: Value,
    /// Where the JSON and the SVG were written.
    pub files: [PathBuf; 2],
}

/// Every `checkpoints/step_*/` of the run `spec.checkpoint` in step order, then `best/`, each
/// on the same episodes; the success curve beside the held-out loss, written to
/// `RUN/success_curve.json` and `RUN/success_curve.svg` (`None` on ranks other than 0).
/// `each(name, step, report)` sees every checkpoint's report as it is made.
pub fn eval_all_checkpoints(spec: &EvalSimSpec, ctx: &Ctx<'_>, mut each: impl FnMut(&str, u64, &EvalReport)) -> anyhow::Result<Option<CheckpointCurve>> {
    open_device(spec)?;
    let Some(run) = &spec.checkpoint else { bail!("--all-checkpoints needs --checkpoint RUN") };
    let mut ckpts = mimic_policies::trainer::step_checkpoints(run);
    let best = run.join("best");
    if best.join(mimic_policies::trainer::WEIGHTS).is_file() {
        ckpts.push(best.clone());
    }
    if ckpts.is_empty() {
        bail!("{}: no checkpoints/step_*/ or best/ to evaluate (is this a run folder?)", run.display());
    }
    let root = mimic_core::dist::is_root();
    let mut rows = Vec::new();
    // The most successful step checkpoint so far (not `best/`), the latest of equals: its success
    // rate, folder and row.
    let mut most: Option<(f64, &Path, usize)> = None;
    for (i, dir) in ckpts.iter().enumerate() {
        let step = mimic_policies::trainer::checkpoint_step(dir)?;
        let name = dir.file_name().map(|n| n.to_string_lossy().into_owned()).unwrap_or_default();
        if root {
            ctx.progress.message(&format!("checkpoint {}/{}: {name} (step {step})", i + 1, ckpts.len()));
        }
        let Some(report) = eval_one(spec, Some(dir), 0, ctx)? else { continue };
        each(&name, step, &report);
        if *dir != best && most.is_none_or(|(rate, _, _)| report.success_rate >= rate) {
            most = Some((report.success_rate, dir, rows.len()));
        }
        rows.push(json!({
            "checkpoint": name,
            "step": step,
            "best": *dir == best,
            "episodes": report.episodes,
            "success_rate": report.success_rate,
            "success_ci95": report.success_ci95,
            "mean_max_reward": report.mean_max_reward,
            "reached_stage": report.reached_stage,
            "errors": report.errors,
        }));
    }
    if !root {
        return Ok(None);
    }
    let task = spec.task.parse()?.name();
    // The one to choose by success on these episodes, and then to evaluate on other ones.
    let most = most.map_or(Value::Null, |(_, dir, i)| json!({"checkpoint": rows[i]["checkpoint"], "step": rows[i]["step"], "success_rate": rows[i]["success_rate"], "path": dir}));
    let curve = json!({"run": run, "task": task, "episodes": spec.episodes, "seed": spec.seed, "checkpoints": rows, "most_successful": most});
    let json_path = run.join("success_curve.json");
    mimic_core::fsutil::write_file(&json_path, format!("{curve:#}\n").as_bytes()).with_context(|| format!("cannot write {}", json_path.display()))?;
    let svg_path = run.join("success_curve.svg");
    mimic_core::fsutil::write_file(&svg_path, success_svg(run, &task, &rows).as_bytes()).with_context(|| format!("cannot write {}", svg_path.display()))?;
    success_events(run, &rows);
    crate::report::refresh(run);
    Ok(Some(CheckpointCurve { curve, files: [json_path, svg_path] }))
}

/// The success curve as TensorBoard scalars in `RUN/tb/eval/` (its own run there, beside the
/// training's), replaced by each every-checkpoint evaluation so that a second one does not
/// double the points.
fn success_events(run: &Path, rows: &[Value]) {
    if mimic_core::config::load(&run.join("config.toml"), &[]).is_ok_and(|e| !e.train.tensorboard) {
        return;
    }
    let dir = run.join("tb").join("eval");
    for old in std::fs::read_dir(&dir).into_iter().flatten().flatten() {
        if old.file_name().to_string_lossy().starts_with("events.out.tfevents.") {
            let _ = std::fs::remove_file(old.path());
        }
    }
    let mut log = mimic_core::tfevents::EventLog::create(&dir, None);
    for r in rows.iter().filter(|r| r["best"] != true) {
        let stage = |i: usize| r["reached_stage"][i].clone();
        log.row(&json!({
            "step": r["step"],
            "success_rate": r["success_rate"],
            "success_ci95_low": r["success_ci95"][0],
            "success_ci95_high": r["success_ci95"][1],
            "mean_max_reward": r["mean_max_reward"],
            "reached_stage_1": stage(0), "reached_stage_2": stage(1), "reached_stage_3": stage(2), "reached_stage_4": stage(3),
        }));
    }
}

/// Two panels over the step: the success rate of each step checkpoint (with its Wilson
/// interval, `best/` as its own point), and the run's training and held-out loss.
fn success_svg(run: &Path, task: &str, rows: &[Value]) -> String {
    use mimic_policies::plot::{figure, loss_panel};
    let losses = loss_panel(&run.join("metrics.jsonl"));
    figure(&format!("closed-loop success on {task} by checkpoint, beside the loss"), &[success_panel(rows, ""), losses], 1)
}

/// The success rate by checkpoint step of a `success_curve.json`'s rows, with its 95% interval
/// (and `best/` as a point); `prefix` goes before each series name (a run's, in an overlay).
pub(crate) fn success_series(rows: &[Value], prefix: &str, with_ci: bool) -> Vec<mimic_policies::plot::Series> {
    use mimic_policies::plot::Series;
    let point = |r: &Value, k: &str| Some((r["step"].as_f64()?, 100.0 * k.split('.').try_fold(r, |v, part| part.parse::<usize>().map_or(v.get(part), |i| v.get(i)))?.as_f64()?));
    let steps: Vec<&Value> = rows.iter().filter(|r| r["best"] != true).collect();
    let pts = |key: &str| steps.iter().filter_map(|r| point(r, key)).collect::<Vec<_>>();
    let mut out = vec![Series::dotted(format!("{prefix}success rate"), pts("success_rate"))];
    if with_ci {
        out.push(Series::dashed(format!("{prefix}95% CI low"), pts("success_ci95.0")));
        out.push(Series::dashed(format!("{prefix}95% CI high"), pts("success_ci95.1")));
    }
    if let Some(b) = rows.iter().find(|r| r["best"] == true).and_then(|r| point(r, "success_rate")) {
        out.push(Series::dotted(format!("{prefix}best/"), vec![b]));
    }
    out
}

/// The success panel of one run's curve.
pub(crate) fn success_panel(rows: &[Value], title: &str) -> mimic_policies::plot::Panel {
    mimic_policies::plot::Panel {
        title: if title.is_empty() { "closed-loop success by checkpoint".into() } else { title.into() },
        x_label: "training step of the checkpoint".into(),
        y_label: "success rate (%)".into(),
        series: success_series(rows, "", true),
        log_y: false,
        y_range: Some((0.0, 100.0)),
    }
}

fn write_video(path: &Path, episodes: &[Vec<CameraImage>], width: u32, height: u32) -> anyhow::Result<()> {
    let tmp = path.with_extension("partial.mp4");
    let mut enc = mimic_data::encode::VideoEncoder::create(&tmp, width, height, FPS)?;
    for frames in episodes {
        for f in frames {
            enc.push(&RgbImage { width: f.width, height: f.height, pixels: f.pixels.clone() })?;
        }
    }
    enc.finish()?;
    std::fs::rename(&tmp, path).with_context(|| format!("cannot move the video to {}", path.display()))?;
    Ok(())
}
