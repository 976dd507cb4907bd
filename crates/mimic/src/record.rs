//! Recording: the scripted experts' demonstrations in simulation into a LeRobot v3.0 dataset.

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

use anyhow::{Context, bail};
use serde::{Deserialize, Serialize};
use serde_json::{Value, json};

use mimic_core::text::count;
use mimic_data::meta::Feature;
use mimic_data::{DatasetWriter, Dtype, FrameData, RgbImage};
use mimic_sim::aloha::{AlohaEnv, AlohaTask, EPISODE_STEPS, EndEffectorTwin, FPS};
use mimic_core::policy::Policy as _;
use mimic_sim::eval::{ClosedLoopEnv as _, EVAL_SEED_OFFSET, EvalTask};
use mimic_sim::expert::scripted_actions_with;
use mimic_sim::hybrid::HybridExpert;
use mimic_sim::replan::ReplanningExpert;
use mimic_sim::particle::{ParticleEnv, ParticleExpert, ParticleTask};

use crate::wire::{EpisodeOutcome, decode_episode, encode_episode};
use crate::task::ExpertKind;
use crate::{Ctx, TaskSpec};

const MOTORS: [&str; 14] = [
    "left_waist", "left_shoulder", "left_elbow", "left_forearm_roll", "left_wrist_angle", "left_wrist_rotate",
    "left_gripper", "right_waist", "right_shoulder", "right_elbow", "right_forearm_roll", "right_wrist_angle",
    "right_wrist_rotate", "right_gripper",
];

/// A recording. The defaults are `mimic record`'s.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct RecordSpec {
    /// The task.
    #[serde(flatten)]
    pub task: TaskSpec,
    /// Episodes to run.
    pub episodes: usize,
    /// First seed (episode i uses seed + i; evaluation seeds never overlap these).
    pub seed: u64,
    /// Dataset folder to create (must not exist, or be empty).
    pub out: PathBuf,
    /// Cameras to record.
    pub cameras: Vec<String>,
    /// Image width.
    pub width: u32,
    /// Image height.
    pub height: u32,
    /// Record no camera at all (state-only datasets, much faster).
    pub no_images: bool,
    /// Keep unsuccessful episodes too.
    pub keep_failed: bool,
    /// Episodes simulated and rendered at once (worker processes where the context has a worker
    /// program, else one at a time); the dataset has the same bytes for any number.
    pub workers: usize,
    /// DART: the standard deviation of Gaussian noise added to each arm joint of the executed
    /// action (radians; the grippers are left clean); the dataset keeps the expert's clean
    /// action as `action`, so its states show the expert's recoveries. 0: none.
    pub noise: f64,
    /// The fraction of steps that are perturbed (each step drawn on its own).
    pub noise_fraction: f64,
    /// The expert: `scripted` (the open-loop plan from the objects at reset) or `replanning`
    /// (closed loop: it decides from every state, so under `noise` its labels are recoveries
    /// from where the arm really is).
    pub expert: String,
    /// How camera frames are stored: `video` (AV1 or H.264 mp4 files through FFmpeg, as
    /// LeRobot's datasets have them) or `png` (lossless PNG images in the parquet files, LeRobot's
    /// `image` dtype: larger, no FFmpeg needed to read or write them).
    pub frames: FrameFormat,
}

/// How a recording stores camera frames.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum FrameFormat {
    /// mp4 video per camera (AV1 where FFmpeg has an encoder).
    #[default]
    Video,
    /// PNG images in the data parquet.
    Png,
}

impl std::str::FromStr for FrameFormat {
    type Err = String;
    fn from_str(s: &str) -> Result<Self, String> {
        match s {
            "video" => Ok(Self::Video),
            "png" => Ok(Self::Png),
            other => Err(format!("unknown frame format `{other}` (video or png)")),
        }
    }
}

pub use mimic_sim::eval::perturb;

impl Default for RecordSpec {
    fn default() -> Self {
        Self {
            task: TaskSpec::default(),
            episodes: 50,
            seed: 0,
            out: PathBuf::new(),
            cameras: vec!["top".into()],
            width: 640,
            height: 480,
            no_images: false,
            keep_failed: false,
            workers: 1,
            noise: 0.0,
            noise_fraction: 1.0,
            expert: "scripted".into(),
            frames: FrameFormat::Video,
        }
    }
}

/// What a recording did.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct RecordReport {
    /// The dataset written (`None` on the ranks of an MPI job other than 0).
    pub dataset: Option<PathBuf>,
    /// Episodes run.
    pub episodes: usize,
    /// Episodes the expert finished successfully.
    pub successes: usize,
    /// Episodes written.
    pub kept: usize,
    /// Frames written.
    pub frames: usize,
    /// Wall time.
    pub seconds: f64,
}

/// The expert that labels a recording: the open-loop scripted plan (replayed by time step) or
/// the re-planning expert (closed loop, deciding from each state).
#[derive(Debug)]
pub(crate) enum Expert {
    /// The open-loop plan, run in its end-effector twin.
    Scripted(EndEffectorTwin),
    /// The closed-loop expert.
    Replanning(ReplanningExpert),
    /// The plan while on it, the closed-loop expert off it.
    Hybrid(HybridExpert),
}

impl Expert {
    /// The expert `kind` for `task`.
    pub(crate) fn open(kind: ExpertKind, task: AlohaTask) -> anyhow::Result<Self> {
        Ok(match kind {
            ExpertKind::Scripted => Self::Scripted(EndEffectorTwin::new(task).context("cannot load the end-effector twin")?),
            ExpertKind::Replanning => Self::Replanning(ReplanningExpert::new(task)),
            ExpertKind::Hybrid => Self::Hybrid(HybridExpert::new(task)),
        })
    }

    /// The closed-loop experts as the policy they are (`None`: the open-loop plan).
    fn closed_loop(&mut self) -> Option<&mut dyn mimic_core::policy::Policy> {
        match self {
            Self::Scripted(_) => None,
            Self::Replanning(e) => Some(e),
            Self::Hybrid(e) => Some(e),
        }
    }
}

/// Who executes the actions of a recorded episode other than the expert: a learner, which acts
/// on each step with probability `1 - beta` (the expert the rest), as a DAgger rollout does; or,
/// with `takeover`, a learner that drives alone until that step, where the expert takes over.
pub(crate) struct Learner<'a> {
    pub(crate) policy: &'a mut dyn mimic_core::policy::Policy,
    pub(crate) beta: f64,
    /// The step at which the expert takes over (a closed-loop expert, reset there so that it
    /// takes its phases from the state). Only the steps from it on are recorded: the episode is
    /// the expert's own trajectory from a state the learner reached, so every chunk of its
    /// actions is one the expert executed (a chunking policy learns whole recoveries).
    pub(crate) takeover: Option<usize>,
}

/// Runs episode `i` from `seed`, handing each frame to `sink`: the expert labels every state
/// (the frame's `action`); the executed action is the expert's, or the learner's where one is
/// given, with DART's noise where `noise.0 > 0`.
#[allow(clippy::too_many_arguments)]
pub(crate) fn record_episode(
    env: &mut AlohaEnv,
    expert: &mut Expert,
    task: AlohaTask,
    i: usize,
    seed: u64,
    noise: (f64, f64),
    mut learner: Option<Learner<'_>>,
    sink: &mut dyn FnMut(FrameData) -> anyhow::Result<()>,
) -> anyhow::Result<EpisodeOutcome> {
    // The noise of an episode depends on its seed alone (any number of workers, the same data).
    let mut rng = mimic_core::rng::SplitMix64::new(seed ^ 0xDA27_0000_0000_0001);
    // The learner's coin has its own stream, so that DART's noise is the same with or without it.
    let mut coin = mimic_core::rng::SplitMix64::new(seed ^ 0xDA66_0000_0000_0003);
    let objects = task.sample_objects(seed);
    let plan = match expert {
        Expert::Scripted(twin) => scripted_actions_with(twin, task, &objects).with_context(|| format!("episode {i}: the expert's plan failed"))?,
        _ => {
            if let Some(e) = expert.closed_loop() {
                e.reset();
            }
            Vec::new()
        }
    };
    if let Some(l) = learner.as_mut() {
        l.policy.reset();
    }
    let mut obs = env.reset_with_objects(&objects).with_context(|| format!("episode {i}: reset failed"))?;
    let mut outcome = EpisodeOutcome { max_reward: 0, failed: None };
    for t in 0..EPISODE_STEPS {
        let takeover = learner.as_ref().and_then(|l| l.takeover);
        if takeover == Some(t) {
            // The expert starts here, its phases taken from the state the learner left.
            if let Some(e) = expert.closed_loop() {
                e.reset();
            }
        }
        let chosen = if takeover.is_some_and(|from| t < from) {
            // Before the takeover the learner drives alone: the expert is not asked and nothing
            // is recorded.
            let l = learner.as_mut().context("a takeover without a learner")?;
            l.policy.act(&obs).map_err(|e| anyhow::anyhow!("episode {i}, step {t}: the learner failed: {e}"))?
        } else {
            let action = match expert.closed_loop() {
                None => plan[t].clone(),
                Some(e) => match e.act(&obs) {
                    Ok(a) => a,
                    Err(err) => {
                        outcome.failed = Some(format!("the {} expert failed at step {t}: {err}", e.name()));
                        break;
                    }
                },
            };
            let mut vectors = BTreeMap::new();
            vectors.insert("observation.state".to_string(), obs.state.clone());
            vectors.insert("observation.environment_state".to_string(), obs.environment_state.clone().unwrap_or_default());
            vectors.insert("action".to_string(), action.clone());
            vectors.insert("next.done".to_string(), vec![if t + 1 == EPISODE_STEPS { 1.0 } else { 0.0 }]);
            let images = obs
                .images
                .iter()
                .map(|(k, im)| (format!("observation.images.{k}"), RgbImage { width: im.width, height: im.height, pixels: im.pixels.clone() }))
                .collect();
            sink(FrameData { vectors, images, task: task.instruction().into() })?;
            match learner.as_mut() {
                Some(l) if l.takeover.is_some() => action,
                Some(l) => {
                    // The learner is asked every step (its queues and ensembles stay in step with
                    // the episode) and acts unless the coin picks the expert.
                    let own = l.policy.act(&obs).map_err(|e| anyhow::anyhow!("episode {i}, step {t}: the learner failed: {e}"))?;
                    if coin.next_f64() < l.beta { action } else { own }
                }
                None => action,
            }
        };
        if chosen.len() != 14 || chosen.iter().any(|x| !x.is_finite()) {
            outcome.failed = Some(format!("step {t}: an invalid action ({} values)", chosen.len()));
            break;
        }
        let executed = perturb(&chosen, noise.0, noise.1, &mut rng);
        match env.step(&executed) {
            Ok(step) => {
                outcome.max_reward = outcome.max_reward.max(step.reward);
                obs = step.obs;
            }
            Err(e) => {
                outcome.failed = Some(e.to_string());
                break;
            }
        }
    }
    Ok(outcome)
}

/// The task and checks shared by [`record`] and a worker's [`serve`].
fn checked(spec: &RecordSpec) -> anyhow::Result<EvalTask> {
    let task = spec.task.parse()?;
    spec.task.quality()?;
    if spec.episodes == 0 {
        bail!("--episodes must be at least 1");
    }
    if spec.seed.checked_add(spec.episodes as u64).is_none_or(|end| end > EVAL_SEED_OFFSET) {
        bail!("--seed {} + --episodes {} reaches the evaluation seeds (from {EVAL_SEED_OFFSET})", spec.seed, spec.episodes);
    }
    if !(spec.noise.is_finite() && (0.0..=1.0).contains(&spec.noise)) {
        bail!("--noise {}: the standard deviation of the executed action's noise must be between 0 and 1 (radians)", spec.noise);
    }
    if !(spec.noise_fraction.is_finite() && spec.noise_fraction > 0.0 && spec.noise_fraction <= 1.0) {
        bail!("--noise-fraction {}: the share of perturbed steps must be in (0, 1]", spec.noise_fraction);
    }
    if spec.noise > 0.0 && matches!(task, EvalTask::Particle(_)) {
        bail!("--noise applies to the ALOHA tasks' scripted experts");
    }
    ExpertKind::parse(&spec.expert, task, "--expert")?;
    Ok(task)
}

fn cameras(spec: &RecordSpec) -> Vec<String> {
    if spec.no_images { Vec::new() } else { spec.cameras.clone() }
}

fn open_sim(spec: &RecordSpec, task: AlohaTask) -> anyhow::Result<(AlohaEnv, Expert)> {
    let cams = cameras(spec);
    let cam_refs: Vec<&str> = cams.iter().map(String::as_str).collect();
    let env = AlohaEnv::with_quality(task, &cam_refs, spec.width, spec.height, spec.task.quality()?).context("cannot start the simulation")?;
    Ok((env, Expert::open(ExpertKind::parse(&spec.expert, EvalTask::Aloha(task), "--expert")?, task)?))
}

/// A worker process of a recording: one simulation, the episodes its parent asks for.
pub(crate) fn serve(spec: &RecordSpec) -> anyhow::Result<()> {
    let EvalTask::Aloha(task) = checked(spec)? else { bail!("the particle task records in one process") };
    let (mut env, mut twin) = open_sim(spec, task)?;
    crate::workers::serve(&[], spec.episodes, |i| {
        let mut frames = Vec::new();
        let outcome = record_episode(&mut env, &mut twin, task, i, spec.seed + i as u64, (spec.noise, spec.noise_fraction), None, &mut |f| {
            frames.push(f);
            Ok(())
        })?;
        encode_episode(&outcome, &frames)
    })
}

/// Records `spec.episodes` scripted demonstrations into `spec.out`. In an MPI job rank r
/// simulates and renders episodes r, r + N, r + 2N, ... and sends each to rank 0, which writes
/// every episode in order into the one dataset (the same bytes as one process recording the
/// same seeds). A failed write leaves nothing at `spec.out`.
pub fn record(spec: &RecordSpec, ctx: &Ctx<'_>) -> anyhow::Result<RecordReport> {
    let task = match checked(spec)? {
        EvalTask::Particle(p) => return record_particle(spec, p, ctx),
        EvalTask::Aloha(t) => t,
    };
    let motors = json!({ "motors": MOTORS });
    let mut features = vec![
        Feature { key: "observation.state".into(), dtype: Dtype::Float32, shape: vec![14], names: motors.clone(), info: None },
        Feature {
            key: "observation.environment_state".into(),
            dtype: Dtype::Float32,
            shape: vec![task.object_dof()],
            names: Value::Null,
            info: None,
        },
        Feature { key: "action".into(), dtype: Dtype::Float32, shape: vec![14], names: motors, info: None },
        Feature { key: "next.done".into(), dtype: Dtype::Bool, shape: vec![1], names: Value::Null, info: None },
    ];
    for cam in &cameras(spec) {
        features.push(Feature {
            key: format!("observation.images.{cam}"),
            dtype: match spec.frames {
                FrameFormat::Video => Dtype::Video,
                FrameFormat::Png => Dtype::Image,
            },
            shape: vec![spec.height as usize, spec.width as usize, 3],
            names: json!(["height", "width", "channel"]),
            info: None,
        });
    }
    let world = mimic_core::dist::world();
    let (rank, ranks) = (world.rank(), world.size());
    let program = ctx.worker_program.as_deref().filter(|_| spec.workers > 1 && spec.episodes > 1 && ranks == 1);
    let mut sim = if program.is_some() { None } else { Some(open_sim(spec, task)?) };
    let mut writer = if rank == 0 {
        Some(DatasetWriter::create(&spec.out, FPS, Some("aloha"), features).with_context(|| format!("cannot create the dataset {}", spec.out.display()))?)
    } else {
        None
    };
    let what = format!("recording {}", task.name());
    if rank == 0 {
        ctx.progress.begin(&what, spec.episodes as u64);
    }
    let start = std::time::Instant::now();
    let (mut successes, mut kept) = (0usize, 0usize);
    // Rank 0's bookkeeping once episode i's frames are in the writer.
    let mut tally = |writer: &mut DatasetWriter, i: usize, outcome: EpisodeOutcome| -> anyhow::Result<()> {
        let seed = spec.seed + i as u64;
        let success = outcome.failed.is_none() && outcome.max_reward == 4;
        successes += usize::from(success);
        if let Some(why) = &outcome.failed {
            ctx.progress.message(&format!("episode {i} (seed {seed}): {why}; dropped"));
            writer.discard_episode();
        } else if success || spec.keep_failed {
            writer.save_episode().map_err(unwritten(&spec.out))?;
            kept += 1;
        } else {
            writer.discard_episode();
        }
        ctx.progress.set(i as u64 + 1, &format!("{successes}/{} successful", i + 1));
        Ok(())
    };
    if let Some((env, twin)) = sim.as_mut() {
        for i in 0..spec.episodes {
            let seed = spec.seed + i as u64;
            let owner = i % ranks;
            let outcome = match (&mut writer, owner == rank) {
                (Some(w), true) => record_episode(env, twin, task, i, seed, (spec.noise, spec.noise_fraction), None, &mut |f| Ok(w.add_frame(f)?))?,
                (None, true) => {
                    let mut frames = Vec::new();
                    let outcome = record_episode(env, twin, task, i, seed, (spec.noise, spec.noise_fraction), None, &mut |f| {
                        frames.push(f);
                        Ok(())
                    })?;
                    world.send_to_root(&encode_episode(&outcome, &frames)?);
                    continue;
                }
                (Some(w), false) => {
                    let (outcome, frames) = decode_episode(&world.receive_from(owner)).with_context(|| format!("episode {i}: rank {owner} sent an unreadable episode"))?;
                    for f in frames {
                        w.add_frame(f)?;
                    }
                    outcome
                }
                (None, false) => continue,
            };
            if let Some(w) = writer.as_mut() {
                tally(w, i, outcome)?;
            }
        }
    } else {
        let w = writer.as_mut().context("no dataset writer")?;
        let program = program.context("no worker program")?;
        record_in_processes(spec, program, |i, outcome, frames| {
            for f in frames {
                w.add_frame(f)?;
            }
            tally(w, i, outcome)
        })?;
    }
    let seconds = start.elapsed().as_secs_f64();
    let Some(writer) = writer else {
        return Ok(RecordReport { dataset: None, episodes: spec.episodes, successes, kept, frames: 0, seconds });
    };
    ctx.progress.end();
    let rate = successes as f64 / spec.episodes as f64;
    ctx.progress.message(&format!("expert success: {successes}/{} = {:.1}% ({} in {seconds:.1} s)", spec.episodes, 100.0 * rate, task.name()));
    if kept == 0 {
        bail!("no episode to write: the expert failed every episode (pass --keep-failed to keep them)");
    }
    let root = writer.finish().map_err(unwritten(&spec.out))?;
    ctx.progress.message(&format!("wrote {} ({} of {EPISODE_STEPS} frames, LeRobot v3.0)", root.display(), count(kept, "episode")));
    Ok(RecordReport { dataset: Some(root), episodes: spec.episodes, successes, kept, frames: kept * EPISODE_STEPS, seconds })
}

/// Recording with worker processes: N workers simulate and render the episodes, each taking the
/// next one as it finishes; `each(i, outcome, frames)` gets them in episode order. At most `2N`
/// episodes are in flight or waiting, so memory stays bounded whatever the episode count.
fn record_in_processes(spec: &RecordSpec, program: &Path, mut each: impl FnMut(usize, EpisodeOutcome, Vec<FrameData>) -> anyhow::Result<()>) -> anyhow::Result<()> {
    use std::sync::{Condvar, Mutex, mpsc};
    let n = spec.workers.min(spec.episodes);
    let window = 2 * n;
    let job = serde_json::to_string(spec)?;
    let threads = crate::workers::threads_each();
    // (next episode to hand out, episodes written, stop)
    let state = Mutex::new((0usize, 0usize, false));
    let moved = Condvar::new();
    let stop = || {
        state.lock().expect("lock").2 = true;
        moved.notify_all();
    };
    let (tx, rx) = mpsc::channel::<anyhow::Result<(usize, Vec<u8>)>>();
    std::thread::scope(|s| {
        for k in 0..n {
            let (tx, state, moved, job) = (tx.clone(), &state, &moved, &job);
            s.spawn(move || {
                let label = format!("recording worker process {} of {n}", k + 1);
                let mut worker = match crate::workers::Worker::spawn(program, label, "record", job, threads) {
                    Ok((w, _)) => w,
                    Err(e) => return drop(tx.send(Err(e))),
                };
                loop {
                    let i = {
                        let mut st = state.lock().expect("lock");
                        while !st.2 && st.0 < spec.episodes && st.0 >= st.1 + window {
                            st = moved.wait(st).expect("lock");
                        }
                        if st.2 || st.0 >= spec.episodes {
                            return;
                        }
                        st.0 += 1;
                        st.0 - 1
                    };
                    let answer = worker.request(i).map(|bytes| (i, bytes));
                    let failed = answer.is_err();
                    if tx.send(answer).is_err() || failed {
                        return;
                    }
                }
            });
        }
        drop(tx);
        let mut waiting = BTreeMap::new();
        let mut written = 0usize;
        let result = (|| -> anyhow::Result<()> {
            for answer in &rx {
                let (i, bytes) = answer?;
                waiting.insert(i, bytes);
                while let Some(bytes) = waiting.remove(&written) {
                    let (outcome, frames) = decode_episode(&bytes).with_context(|| format!("episode {written}: a worker sent an unreadable episode"))?;
                    each(written, outcome, frames)?;
                    written += 1;
                    state.lock().expect("lock").1 = written;
                    moved.notify_all();
                }
            }
            if written < spec.episodes {
                bail!("the worker processes stopped after {written} of {} episodes", spec.episodes);
            }
            Ok(())
        })();
        if result.is_err() {
            stop();
        }
        result
    })
}

/// Records the particle expert: state = position and velocity, environment state = both goals.
/// Milliseconds of work: rank 0 of a job records it alone.
fn record_particle(spec: &RecordSpec, task: ParticleTask, ctx: &Ctx<'_>) -> anyhow::Result<RecordReport> {
    let start = std::time::Instant::now();
    if !mimic_core::dist::is_root() {
        return Ok(RecordReport { dataset: None, episodes: spec.episodes, successes: 0, kept: 0, frames: 0, seconds: 0.0 });
    }
    let n = task.dims;
    let f = |key: &str, dim: usize| Feature { key: key.into(), dtype: Dtype::Float32, shape: vec![dim], names: Value::Null, info: None };
    let features = vec![
        f("observation.state", 2 * n),
        f("observation.environment_state", 2 * n),
        f("action", n),
        Feature { key: "next.done".into(), dtype: Dtype::Bool, shape: vec![1], names: Value::Null, info: None },
    ];
    let fps = (1.0 / mimic_sim::particle::DT).round() as u32;
    let mut writer = DatasetWriter::create(&spec.out, fps, Some("particle"), features).with_context(|| format!("cannot create the dataset {}", spec.out.display()))?;
    let mut env = ParticleEnv::new(task);
    let mut expert = ParticleExpert::new(task);
    let instruction = format!("visit the two goals of the {n}-D particle task in order");
    let (mut successes, mut kept, mut frames) = (0usize, 0usize, 0usize);
    for i in 0..spec.episodes {
        let mut obs = env.reset(spec.seed + i as u64)?;
        expert.reset();
        let mut t = 0usize;
        loop {
            t += 1;
            let action = expert.act(&obs).map_err(|e| anyhow::anyhow!("episode {i}: {e}"))?;
            let step = env.step(&action)?;
            let mut vectors = BTreeMap::new();
            vectors.insert("observation.state".to_string(), obs.state.clone());
            vectors.insert("observation.environment_state".to_string(), obs.environment_state.clone().unwrap_or_default());
            vectors.insert("action".to_string(), action);
            let end = step.terminated || step.truncated;
            vectors.insert("next.done".to_string(), vec![if end { 1.0 } else { 0.0 }]);
            writer.add_frame(FrameData { vectors, images: BTreeMap::new(), task: instruction.clone() })?;
            obs = step.obs;
            if end {
                successes += usize::from(step.terminated);
                if step.terminated || spec.keep_failed {
                    frames += t;
                    writer.save_episode().map_err(unwritten(&spec.out))?;
                    kept += 1;
                } else {
                    writer.discard_episode();
                }
                break;
            }
        }
    }
    ctx.progress.message(&format!("expert success: {successes}/{} on {}", spec.episodes, task.name()));
    if kept == 0 {
        bail!("no episode to write: the expert failed every episode (pass --keep-failed to keep them)");
    }
    let root = writer.finish().map_err(unwritten(&spec.out))?;
    ctx.progress.message(&format!("wrote {} ({}, {}, LeRobot v3.0)", root.display(), count(kept, "episode"), count(frames, "frame")));
    Ok(RecordReport { dataset: Some(root), episodes: spec.episodes, successes, kept, frames, seconds: start.elapsed().as_secs_f64() })
}

/// A dataset write that failed, as the user reads it: the destination, the reason, and that the
/// destination was left absent (the writer removes its partial folder).
fn unwritten(out: &Path) -> impl Fn(mimic_data::DataError) -> anyhow::Error + '_ {
    move |e| anyhow::anyhow!("cannot write the dataset {}: {e}; nothing was written there", out.display())
}
