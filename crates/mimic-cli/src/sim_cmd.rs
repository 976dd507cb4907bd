//! `mimic record` and `mimic eval sim`: scripted demonstrations into LeRobot datasets, and
//! closed-loop evaluation in the ALOHA scenes and the N-D particle task.

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::process::ExitCode;

use anyhow::{Context, bail};
use clap::Args;
use serde_json::{Value, json};

use mimic_core::policy::Policy;
use mimic_data::meta::Feature;
use mimic_data::{DatasetWriter, Dtype, FrameData, RgbImage};
use mimic_sim::aloha::{AlohaEnv, AlohaTask, EPISODE_STEPS, FPS};
use mimic_sim::eval::{ClosedLoopEnv, EVAL_SEED_OFFSET, EpisodeRunner, EpisodeWorker, EvalConfig, EvalTask, evaluate, evaluate_on};
use mimic_sim::expert::{ScriptedPolicy, scripted_actions_with};
use mimic_sim::particle::{ParticleEnv, ParticleExpert, ParticleTask};
use mimic_sim::RenderQuality;

const MOTORS: [&str; 14] = [
    "left_waist", "left_shoulder", "left_elbow", "left_forearm_roll", "left_wrist_angle", "left_wrist_rotate",
    "left_gripper", "right_waist", "right_shoulder", "right_elbow", "right_forearm_roll", "right_wrist_angle",
    "right_wrist_rotate", "right_gripper",
];

/// `--task` and `--dims`, shared by `record` and `eval sim`.
#[derive(Debug, Args)]
pub struct TaskArgs {
    /// transfer_cube, insertion or particle.
    #[arg(long)]
    task: String,
    /// Dimensions of the particle task.
    #[arg(long, default_value_t = 2)]
    dims: usize,
    /// Camera rendering: `reference` (gym-aloha's 4096 shadow map and 4x multisampling) or
    /// `fast` (1024 shadow map, no multisampling; several times faster on a CPU). Evaluate an
    /// image policy with the quality its demonstrations were recorded at.
    #[arg(long, default_value = "reference")]
    render_quality: String,
}

impl TaskArgs {
    fn parse(&self) -> anyhow::Result<EvalTask> {
        parse_task(&self.task, self.dims)
    }

    fn quality(&self) -> anyhow::Result<RenderQuality> {
        RenderQuality::parse(&self.render_quality)
            .with_context(|| format!("unknown --render-quality `{}` (known: reference, fast)", self.render_quality))
    }
}

fn parse_task(name: &str, dims: usize) -> anyhow::Result<EvalTask> {
    if name == "particle" {
        if !(1..=64).contains(&dims) {
            bail!("--dims must be in 1..=64 (got {dims})");
        }
        return Ok(EvalTask::Particle(ParticleTask { dims }));
    }
    AlohaTask::parse(name).map(EvalTask::Aloha).with_context(|| format!("unknown task `{name}` (tasks: transfer_cube, insertion, particle)"))
}

/// Where stderr is not a terminal (a log file, CI), indicatif hides its bar: a line at every tenth
/// of the episodes instead, so a long run shows how far it got. `done` counts finished episodes
/// one at a time.
fn log_progress(what: &str, done: usize, len: usize, start: std::time::Instant) {
    if done == 0 || len == 0 || std::io::IsTerminal::is_terminal(&std::io::stderr()) {
        return;
    }
    if done * 10 / len != (done - 1) * 10 / len {
        eprintln!("{what}: {done}/{len} episodes, {:.0} s", start.elapsed().as_secs_f64());
    }
}

fn progress_bar(len: u64, what: &str) -> indicatif::ProgressBar {
    let bar = indicatif::ProgressBar::new(len);
    bar.set_style(
        indicatif::ProgressStyle::with_template(&format!("{what} [{{bar:30}}] {{pos}}/{{len}} episodes, {{msg}} eta {{eta}}"))
            .unwrap_or_else(|_| indicatif::ProgressStyle::default_bar()),
    );
    bar
}

#[derive(Debug, Args)]
pub struct RecordArgs {
    #[command(flatten)]
    task: TaskArgs,
    /// Episodes to run.
    #[arg(long, default_value_t = 50)]
    episodes: usize,
    /// First seed (episode i uses seed + i; evaluation seeds never overlap these).
    #[arg(long, default_value_t = 0)]
    seed: u64,
    /// Dataset folder to create (must not exist, or be empty).
    #[arg(long)]
    out: PathBuf,
    /// Camera to record (repeatable); the scene has top, angle, front_close, left_pillar, right_pillar.
    #[arg(long = "camera", default_values_t = vec!["top".to_string()])]
    cameras: Vec<String>,
    /// Image width.
    #[arg(long, default_value_t = 640)]
    width: u32,
    /// Image height.
    #[arg(long, default_value_t = 480)]
    height: u32,
    /// Record no camera at all (state-only datasets, much faster).
    #[arg(long)]
    no_images: bool,
    /// Keep unsuccessful episodes too.
    #[arg(long)]
    keep_failed: bool,
    /// Episodes simulated and rendered at once, each worker a process of its own; the dataset
    /// is written in episode order, the same bytes as with one worker.
    #[arg(long, default_value_t = 1)]
    workers: usize,
    /// Run as a worker process of a parent `record --workers N` (episodes named on stdin, their
    /// frames on stdout; see `workers.rs`).
    #[arg(long, hide = true)]
    serve: bool,
}

/// How a recorded episode ended.
#[derive(Debug, serde::Serialize, serde::Deserialize)]
struct EpisodeOutcome {
    max_reward: u8,
    failed: Option<String>,
}

/// Runs the scripted expert for episode `i` from `seed`, handing each frame to `sink`.
fn record_episode(
    env: &mut AlohaEnv,
    twin: &mut mimic_sim::aloha::EndEffectorTwin,
    task: AlohaTask,
    i: usize,
    seed: u64,
    sink: &mut dyn FnMut(FrameData) -> anyhow::Result<()>,
) -> anyhow::Result<EpisodeOutcome> {
    let objects = task.sample_objects(seed);
    let actions = scripted_actions_with(twin, task, &objects).with_context(|| format!("episode {i}: the expert's plan failed"))?;
    let mut obs = env.reset_with_objects(&objects).with_context(|| format!("episode {i}: reset failed"))?;
    let mut outcome = EpisodeOutcome { max_reward: 0, failed: None };
    for (t, action) in actions.iter().enumerate() {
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
        match env.step(action) {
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

#[derive(serde::Serialize, serde::Deserialize)]
struct FrameHeader {
    vectors: BTreeMap<String, Vec<f32>>,
    task: String,
    /// (key, width, height) of each image, whose bytes follow the header in this order.
    images: Vec<(String, u32, u32)>,
}

/// A message between the ranks of a job: a length-prefixed JSON header, then the raw bytes of
/// `blobs` in order (the header says how to cut them). f32 values print in JSON as the shortest
/// text that reads back to the same value, so they arrive exactly.
fn message<'a>(header: &impl serde::Serialize, blobs: impl IntoIterator<Item = &'a [u8]>) -> anyhow::Result<Vec<u8>> {
    let json = serde_json::to_vec(header)?;
    let mut out = Vec::with_capacity(8 + json.len());
    out.extend((json.len() as u64).to_le_bytes());
    out.extend(json);
    for b in blobs {
        out.extend(b);
    }
    Ok(out)
}

/// Reads a [`message`]: its header, then its blobs with [`MessageReader::take`].
struct MessageReader<'a> {
    bytes: &'a [u8],
    at: usize,
}

impl<'a> MessageReader<'a> {
    fn open<T: serde::de::DeserializeOwned>(bytes: &'a [u8]) -> anyhow::Result<(T, Self)> {
        let mut r = Self { bytes, at: 0 };
        let n = u64::from_le_bytes(r.take(8)?.try_into()?) as usize;
        let header = serde_json::from_slice(r.take(n)?)?;
        Ok((header, r))
    }

    /// The next `n` bytes.
    fn take(&mut self, n: usize) -> anyhow::Result<&'a [u8]> {
        let piece = self.bytes.get(self.at..self.at.checked_add(n).context("cut short")?).context("cut short")?;
        self.at += n;
        Ok(piece)
    }

    /// The next RGB image of `width` x `height`.
    fn pixels(&mut self, width: u32, height: u32) -> anyhow::Result<Vec<u8>> {
        Ok(self.take(width as usize * height as usize * 3)?.to_vec())
    }
}

/// An episode for rank 0: the outcome and each frame's vectors, task and image sizes, then every
/// image's bytes.
fn encode_episode(outcome: &EpisodeOutcome, frames: &[FrameData]) -> anyhow::Result<Vec<u8>> {
    let headers: Vec<FrameHeader> = frames
        .iter()
        .map(|f| FrameHeader {
            vectors: f.vectors.clone(),
            task: f.task.clone(),
            images: f.images.iter().map(|(k, im)| (k.clone(), im.width, im.height)).collect(),
        })
        .collect();
    message(&(outcome, headers), frames.iter().flat_map(|f| f.images.values().map(|im| im.pixels.as_slice())))
}

fn decode_episode(bytes: &[u8]) -> anyhow::Result<(EpisodeOutcome, Vec<FrameData>)> {
    let ((outcome, headers), mut r): ((EpisodeOutcome, Vec<FrameHeader>), _) = MessageReader::open(bytes)?;
    let mut frames = Vec::with_capacity(headers.len());
    for h in headers {
        let mut images = BTreeMap::new();
        for (key, width, height) in h.images {
            images.insert(key, RgbImage { width, height, pixels: r.pixels(width, height)? });
        }
        frames.push(FrameData { vectors: h.vectors, images, task: h.task });
    }
    Ok((outcome, frames))
}

pub fn record(args: &RecordArgs) -> anyhow::Result<ExitCode> {
    let task = args.task.parse()?;
    let quality = args.task.quality()?;
    if args.episodes == 0 {
        bail!("--episodes must be at least 1");
    }
    if args.seed.checked_add(args.episodes as u64).is_none_or(|end| end > EVAL_SEED_OFFSET) {
        bail!("--seed {} + --episodes {} reaches the evaluation seeds (from {EVAL_SEED_OFFSET})", args.seed, args.episodes);
    }
    let task = match task {
        EvalTask::Particle(p) => return record_particle(args, p),
        EvalTask::Aloha(t) => t,
    };
    let cameras: Vec<String> = if args.no_images { Vec::new() } else { args.cameras.clone() };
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
    for cam in &cameras {
        features.push(Feature {
            key: format!("observation.images.{cam}"),
            dtype: Dtype::Video,
            shape: vec![args.height as usize, args.width as usize, 3],
            names: json!(["height", "width", "channel"]),
            info: None,
        });
    }
    let cam_refs: Vec<&str> = cameras.iter().map(String::as_str).collect();
    let open = || -> anyhow::Result<(AlohaEnv, mimic_sim::aloha::EndEffectorTwin)> {
        let env = AlohaEnv::with_quality(task, &cam_refs, args.width, args.height, quality).context("cannot start the simulation")?;
        let twin = mimic_sim::aloha::EndEffectorTwin::new(task).context("cannot load the end-effector twin")?;
        Ok((env, twin))
    };
    if args.serve {
        let (mut env, mut twin) = open()?;
        return crate::workers::serve(&[], args.episodes, |i| {
            let mut frames = Vec::new();
            let outcome = record_episode(&mut env, &mut twin, task, i, args.seed + i as u64, &mut |f| {
                frames.push(f);
                Ok(())
            })?;
            encode_episode(&outcome, &frames)
        })
        .map(|()| ExitCode::SUCCESS);
    }
    // An MPI job: rank r simulates and renders episodes r, r + N, r + 2N, ... and sends each to
    // rank 0, which writes every episode in order into the one dataset (the same bytes as one
    // process recording the same seeds).
    let world = mimic_core::dist::world();
    let (rank, ranks) = (world.rank(), world.size());
    let processes = args.workers > 1 && args.episodes > 1 && ranks == 1 && !crate::embedded();
    let mut sim = if processes { None } else { Some(open()?) };
    let mut writer = if rank == 0 {
        Some(DatasetWriter::create(&args.out, FPS, Some("aloha"), features).with_context(|| format!("cannot create the dataset {}", args.out.display()))?)
    } else {
        None
    };
    let what = format!("recording {}", task.name());
    let bar = if rank == 0 { progress_bar(args.episodes as u64, &what) } else { indicatif::ProgressBar::hidden() };
    let start = std::time::Instant::now();
    let (mut successes, mut kept) = (0usize, 0usize);
    // Rank 0's bookkeeping once episode i's frames are in the writer.
    let mut tally = |writer: &mut DatasetWriter, i: usize, outcome: EpisodeOutcome| -> anyhow::Result<()> {
        let seed = args.seed + i as u64;
        let success = outcome.failed.is_none() && outcome.max_reward == 4;
        successes += usize::from(success);
        if let Some(why) = &outcome.failed {
            bar.println(format!("episode {i} (seed {seed}): {why}; dropped"));
            writer.discard_episode();
        } else if success || args.keep_failed {
            writer.save_episode()?;
            kept += 1;
        } else {
            writer.discard_episode();
        }
        bar.set_message(format!("{successes}/{} successful", i + 1));
        bar.inc(1);
        log_progress(&what, i + 1, args.episodes, start);
        Ok(())
    };
    // `sim` is this process's simulation unless worker processes run the episodes.
    if let Some((env, twin)) = sim.as_mut() {
        for i in 0..args.episodes {
            let seed = args.seed + i as u64;
            let owner = i % ranks;
            let outcome = match (&mut writer, owner == rank) {
                (Some(w), true) => record_episode(env, twin, task, i, seed, &mut |f| Ok(w.add_frame(f)?))?,
                (None, true) => {
                    let mut frames = Vec::new();
                    let outcome = record_episode(env, twin, task, i, seed, &mut |f| {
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
        record_in_processes(args, |i, outcome, frames| {
            for f in frames {
                w.add_frame(f)?;
            }
            tally(w, i, outcome)
        })?;
    }
    let Some(writer) = writer else { return Ok(ExitCode::SUCCESS) };
    bar.finish_and_clear();
    let rate = successes as f64 / args.episodes as f64;
    eprintln!(
        "expert success: {successes}/{} = {:.1}% ({} in {:.1} s)",
        args.episodes,
        100.0 * rate,
        task.name(),
        start.elapsed().as_secs_f64()
    );
    if kept == 0 {
        bail!("no episode to write: the expert failed every episode (pass --keep-failed to keep them)");
    }
    let root = writer.finish()?;
    eprintln!("wrote {} ({kept} episodes of {EPISODE_STEPS} frames, LeRobot v3.0)", root.display());
    Ok(ExitCode::SUCCESS)
}

/// `record --workers N`: N worker processes simulate and render the episodes, each taking the
/// next one as it finishes; `each(i, outcome, frames)` gets them in episode order. At most
/// `2N` episodes are in flight or waiting, so memory stays bounded whatever `--episodes` is.
fn record_in_processes(args: &RecordArgs, mut each: impl FnMut(usize, EpisodeOutcome, Vec<FrameData>) -> anyhow::Result<()>) -> anyhow::Result<()> {
    use std::sync::{Condvar, Mutex, mpsc};
    let n = args.workers.min(args.episodes);
    let window = 2 * n;
    let worker_args = record_worker_args(args);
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
            let (tx, state, moved, worker_args) = (tx.clone(), &state, &moved, &worker_args);
            s.spawn(move || {
                let label = format!("recording worker process {} of {n}", k + 1);
                let mut worker = match crate::workers::Worker::spawn(label, worker_args, threads) {
                    Ok((w, _)) => w,
                    Err(e) => return drop(tx.send(Err(e))),
                };
                loop {
                    let i = {
                        let mut st = state.lock().expect("lock");
                        while !st.2 && st.0 < args.episodes && st.0 >= st.1 + window {
                            st = moved.wait(st).expect("lock");
                        }
                        if st.2 || st.0 >= args.episodes {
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
            if written < args.episodes {
                bail!("the worker processes stopped after {written} of {} episodes", args.episodes);
            }
            Ok(())
        })();
        if result.is_err() {
            stop();
        }
        result
    })
}

/// The arguments of a worker process (`record --serve`, `eval sim --serve`), flag by flag: the
/// command, its task and the episodes, seeds and image size every worker shares.
struct WorkerArgs(Vec<std::ffi::OsString>);

impl WorkerArgs {
    fn new(command: &[&str], task: &TaskArgs, episodes: usize, seed: u64, width: u32, height: u32) -> Self {
        let mut a = Self(command.iter().map(|w| (*w).into()).collect());
        a.flag("--task", &task.task).flag("--dims", task.dims.to_string()).flag("--render-quality", &task.render_quality);
        a.flag("--episodes", episodes.to_string()).flag("--seed", seed.to_string());
        a.flag("--width", width.to_string()).flag("--height", height.to_string());
        a
    }

    fn flag(&mut self, name: &str, value: impl Into<std::ffi::OsString>) -> &mut Self {
        self.0.push(name.into());
        self.0.push(value.into());
        self
    }

    /// The arguments, ending with `--serve`.
    fn serve(mut self) -> Vec<std::ffi::OsString> {
        self.0.push("--serve".into());
        self.0
    }
}

/// The arguments of a `record` worker process: the same task, cameras and seeds.
fn record_worker_args(args: &RecordArgs) -> Vec<std::ffi::OsString> {
    let mut a = WorkerArgs::new(&["record"], &args.task, args.episodes, args.seed, args.width, args.height);
    for c in &args.cameras {
        a.flag("--camera", c);
    }
    a.flag("--out", &args.out);
    if args.no_images {
        a.0.push("--no-images".into());
    }
    a.serve()
}

/// Records the particle expert: state = position and velocity, environment state = both goals.
fn record_particle(args: &RecordArgs, task: ParticleTask) -> anyhow::Result<ExitCode> {
    if !mimic_core::dist::is_root() {
        // Milliseconds of work: rank 0 records it alone.
        return Ok(ExitCode::SUCCESS);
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
    let mut writer = DatasetWriter::create(&args.out, fps, Some("particle"), features)
        .with_context(|| format!("cannot create the dataset {}", args.out.display()))?;
    let mut env = ParticleEnv::new(task);
    let mut expert = ParticleExpert::new(task);
    let instruction = format!("visit the two goals of the {n}-D particle task in order");
    let (mut successes, mut kept, mut frames) = (0usize, 0usize, 0usize);
    for i in 0..args.episodes {
        let mut obs = env.reset(args.seed + i as u64)?;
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
                if step.terminated || args.keep_failed {
                    frames += t;
                    writer.save_episode()?;
                    kept += 1;
                } else {
                    writer.discard_episode();
                }
                break;
            }
        }
    }
    eprintln!("expert success: {successes}/{} on {}", args.episodes, task.name());
    if kept == 0 {
        bail!("no episode to write: the expert failed every episode (pass --keep-failed to keep them)");
    }
    let root = writer.finish()?;
    eprintln!("wrote {} ({kept} episodes, {frames} frames, LeRobot v3.0)", root.display());
    Ok(ExitCode::SUCCESS)
}

#[derive(Debug, Args)]
pub struct EvalSimArgs {
    #[command(flatten)]
    task: TaskArgs,
    /// Compute device: cpu, cuda, cuda:N, wgpu or vulkan (the GPU ones in builds with their
    /// cargo feature).
    #[arg(long, default_value = "cpu", value_parser = crate::devices::parse_arg)]
    device: mimic_core::config::Device,
    /// Episodes.
    #[arg(long, default_value_t = 50)]
    episodes: usize,
    /// Base seed; evaluation episodes use seeds disjoint from any recording seed.
    #[arg(long, default_value_t = 0)]
    seed: u64,
    /// `scripted`: the task's scripted expert.
    #[arg(long, conflicts_with = "checkpoint")]
    policy: Option<String>,
    /// A trained checkpoint folder.
    #[arg(long)]
    checkpoint: Option<PathBuf>,
    /// Override how the policy acts, e.g. `--set policy.n_action_steps=10` (repeatable).
    #[arg(long = "set", value_name = "policy.KEY=VALUE")]
    set: Vec<String>,
    /// Parallel episodes, each worker with its own simulation and renderer. Where cameras render
    /// (an image policy, --video), each worker is a process of its own, so renderers run at once;
    /// the episodes and results are the same for any number of workers.
    #[arg(long, default_value_t = 1)]
    workers: usize,
    /// Control steps per episode (default: the task's limit, 400 for ALOHA, 50 for particle).
    #[arg(long)]
    max_steps: Option<usize>,
    /// Write an mp4 of the first episodes (top camera).
    #[arg(long)]
    video: Option<PathBuf>,
    /// Episodes in the video.
    #[arg(long, default_value_t = 2)]
    video_episodes: usize,
    /// Camera image width (for the video and image policies).
    #[arg(long, default_value_t = 320)]
    width: u32,
    /// Camera image height.
    #[arg(long, default_value_t = 240)]
    height: u32,
    /// Print the report as JSON.
    #[arg(long)]
    json: bool,
    /// Evaluate every kept checkpoint of the run given to --checkpoint (`checkpoints/step_*/`
    /// and `best/`) on the same episodes, and write the success curve beside the held-out loss
    /// (`RUN/success_curve.json`, `RUN/success_curve.svg`).
    #[arg(long, requires = "checkpoint", conflicts_with = "video")]
    all_checkpoints: bool,
    /// Run as a worker process of a parent `eval sim --workers N` (episodes named on stdin,
    /// results on stdout; see `workers.rs`).
    #[arg(long, hide = true, conflicts_with_all = ["video", "json", "all_checkpoints"])]
    serve: bool,
    /// A worker's video episodes (the parent's `--video-episodes` when it writes a video).
    #[arg(long, hide = true, default_value_t = 0, requires = "serve")]
    serve_video: usize,
}

pub fn eval_sim(args: &EvalSimArgs) -> anyhow::Result<ExitCode> {
    crate::devices::select(args.device)?;
    if args.all_checkpoints {
        return eval_all_checkpoints(args);
    }
    if let Some(report) = eval_one(args, args.checkpoint.as_ref())? {
        print_report(args, &report)?;
    }
    Ok(ExitCode::SUCCESS)
}

/// Evaluates `checkpoint` (or the scripted policy) as `args` say: the report on rank 0 (`None`
/// on the other ranks of a job), video written.
fn eval_one(args: &EvalSimArgs, checkpoint: Option<&PathBuf>) -> anyhow::Result<Option<mimic_sim::eval::EvalReport>> {
    let task = args.task.parse()?;
    let quality = args.task.quality()?;
    if let Some(dir) = checkpoint {
        crate::train_cmd::load_policy(dir, &args.set)?;
    } else {
        if !args.set.is_empty() {
            bail!("--set applies to a trained policy: give --checkpoint DIR");
        }
        match args.policy.as_deref() {
            Some("scripted") => {}
            Some(other) => bail!("unknown --policy `{other}` (known: scripted)"),
            None => bail!("give --policy scripted or --checkpoint DIR"),
        }
    }
    if args.episodes == 0 {
        bail!("--episodes must be at least 1");
    }
    let mut cfg = EvalConfig::new(task);
    cfg.render_quality = quality;
    cfg.episodes = args.episodes;
    cfg.seed = args.seed;
    cfg.workers = args.workers.max(1);
    if let Some(n) = args.max_steps {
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
    let video_episodes = match (args.serve, &args.video) {
        (true, _) => args.serve_video,
        (false, Some(_)) => args.video_episodes,
        (false, None) => 0,
    };
    if video_episodes > 0 && cfg.policy_uses_images {
        cfg.record_video = video_episodes;
    } else if video_episodes > 0 {
        if matches!(task, EvalTask::Particle(_)) {
            bail!("--video needs an ALOHA task (the particle task has no camera)");
        }
        cfg.cameras = vec!["top".into()];
        cfg.width = args.width;
        cfg.height = args.height;
        cfg.record_video = video_episodes;
    }
    // An MPI job: each rank runs its share of the episodes (own simulator, renderer, policy);
    // rank 0 gathers them and reports as one process would.
    let world = mimic_core::dist::world();
    if world.size() > 1 {
        cfg.only = Some(mimic_core::dist::shard(cfg.episodes, world.rank(), world.size()));
    }
    let what = if world.size() > 1 { format!("evaluating {} (rank 0's share of {} ranks)", task.name(), world.size()) } else { format!("evaluating {}", task.name()) };
    let start = std::time::Instant::now();
    let mine = cfg.only.clone().map_or(args.episodes, |r| r.len());
    let bar = if world.rank() == 0 { progress_bar(mine as u64, &what) } else { indicatif::ProgressBar::hidden() };
    let checkpoint = checkpoint.cloned();
    let set = args.set.clone();
    let make = || -> Result<Box<dyn Policy>, String> {
        match &checkpoint {
            Some(dir) => crate::train_cmd::load_policy(dir, &set).map_err(|e| format!("{e:#}")),
            None => Ok(match task {
                EvalTask::Aloha(t) => Box::new(ScriptedPolicy::new(t)),
                EvalTask::Particle(p) => Box::new(ParticleExpert::new(p)),
            }),
        }
    };
    if args.serve {
        serve_episodes(&cfg, &make)?;
        return Ok(None);
    }
    let root = world.rank() == 0;
    let shown = |done: usize, total: usize| {
        bar.set_position(done as u64);
        if root {
            log_progress(&what, done, total, start);
        }
    };
    // Where cameras render, workers are processes (one renderer each, rendering at once);
    // otherwise threads of this process. Under MPI or inside another program: threads.
    let processes = cfg.workers > 1 && (cfg.policy_uses_images || cfg.record_video > 0) && world.size() == 1 && !crate::embedded();
    let report = if processes {
        let threads = crate::workers::threads_each();
        let worker_args = eval_worker_args(args, checkpoint.as_ref(), cfg.record_video);
        let workers = cfg.workers.min(cfg.episodes);
        evaluate_on(&cfg, |k| Ok(Box::new(ProcessEpisodes::spawn(k, workers, &worker_args, threads)?) as Box<dyn EpisodeWorker>), shown)
    } else {
        evaluate(&cfg, make, shown)
    }
    .context("the evaluation could not start")?;
    bar.finish_and_clear();
    let report = if world.size() > 1 {
        let parts = world.gather(&encode_shard(&report)?);
        if !root {
            return Ok(None);
        }
        let (mut episodes, mut video) = (Vec::new(), Vec::new());
        for (rank, bytes) in parts.iter().enumerate() {
            let (e, v) = decode_shard(bytes).with_context(|| format!("rank {rank} sent an unreadable evaluation result"))?;
            episodes.extend(e);
            video.extend(v);
        }
        let mut merged = mimic_sim::eval::EvalReport::from_episodes(report.task.clone(), report.policy.clone(), episodes, Vec::new(), start.elapsed().as_secs_f64());
        merged.video = video;
        eprintln!("{} episodes on {} ranks ({})", merged.episodes, world.size(), world.library());
        merged
    } else {
        report
    };
    if report.errors == report.episodes {
        let first = report.per_episode.iter().find_map(|e| e.error.clone()).unwrap_or_default();
        bail!("every episode failed; the first: {first}");
    }
    if let Some(path) = &args.video {
        write_video(path, &report.video, args.width, args.height)?;
        eprintln!("wrote {} ({} episodes)", path.display(), report.video.len());
    }
    Ok(Some(report))
}

/// The arguments of a worker process for `args` (evaluating `checkpoint`, or the scripted
/// policy): the same task, policy, overrides and episodes, and `--serve`.
fn eval_worker_args(args: &EvalSimArgs, checkpoint: Option<&PathBuf>, video: usize) -> Vec<std::ffi::OsString> {
    let mut a = WorkerArgs::new(&["eval", "sim"], &args.task, args.episodes, args.seed, args.width, args.height);
    a.flag("--device", args.device.name()).flag("--serve-video", video.to_string());
    match (checkpoint, &args.policy) {
        (Some(dir), _) => a.flag("--checkpoint", dir),
        (None, Some(p)) => a.flag("--policy", p),
        (None, None) => &mut a,
    };
    for s in &args.set {
        a.flag("--set", s);
    }
    if let Some(n) = args.max_steps {
        a.flag("--max-steps", n.to_string());
    }
    a.serve()
}

/// A worker process's episodes, as the evaluator sees them.
struct ProcessEpisodes {
    worker: crate::workers::Worker,
    policy: String,
}

impl ProcessEpisodes {
    fn spawn(k: usize, n: usize, args: &[std::ffi::OsString], threads: usize) -> Result<Self, mimic_sim::SimError> {
        let label = format!("evaluation worker process {} of {n}", k + 1);
        let broken = |e: anyhow::Error| mimic_sim::SimError::Worker(crate::error_chain(&e));
        let (worker, ready) = crate::workers::Worker::spawn(label, args, threads).map_err(broken)?;
        let policy = String::from_utf8(ready).map_err(|e| broken(anyhow::anyhow!("its ready message is not text: {e}")))?;
        Ok(Self { worker, policy })
    }
}

impl EpisodeWorker for ProcessEpisodes {
    fn policy_name(&self) -> String {
        self.policy.clone()
    }

    fn run(&mut self, episode: usize) -> Result<(mimic_sim::eval::EpisodeResult, Vec<mimic_core::policy::CameraImage>), mimic_sim::SimError> {
        let broken = |e: anyhow::Error| mimic_sim::SimError::Worker(crate::error_chain(&e));
        let bytes = self.worker.request(episode).map_err(broken)?;
        let (mut results, video) = decode_shard(&bytes).context("an unreadable answer").map_err(broken)?;
        let (Some(result), true) = (results.pop(), results.is_empty()) else {
            return Err(broken(anyhow::anyhow!("episode {episode}: the worker answered with other than one episode")));
        };
        if result.episode != episode {
            return Err(broken(anyhow::anyhow!("asked for episode {episode}, the worker ran {}", result.episode)));
        }
        Ok((result, video.into_iter().next().unwrap_or_default()))
    }
}

/// `eval sim --serve`: one simulation and policy for `cfg`, running the episodes the parent asks
/// for.
fn serve_episodes(cfg: &EvalConfig, make: &dyn Fn() -> Result<Box<dyn Policy>, String>) -> anyhow::Result<()> {
    let policy = make().map_err(|e| anyhow::anyhow!("{e}"))?;
    let mut runner = EpisodeRunner::new(cfg, policy).context("cannot open the simulation")?;
    crate::workers::serve(runner.policy_name().as_bytes(), cfg.episodes, |i| {
        let (result, frames) = runner.run(i)?;
        let video: Vec<Vec<mimic_core::policy::CameraImage>> = if frames.is_empty() { Vec::new() } else { vec![frames] };
        encode_results(std::slice::from_ref(&result), &video)
    })
}

/// `success S% (95% CI L-H%), mean max reward R`.
fn success_line(report: &mimic_sim::eval::EvalReport) -> String {
    format!(
        "success {:.1}% (95% CI {:.1}-{:.1}%), mean max reward {:.2}",
        100.0 * report.success_rate,
        100.0 * report.success_ci95[0],
        100.0 * report.success_ci95[1],
        report.mean_max_reward
    )
}

/// `mimic eval sim ARGS` (without the program and subcommand names) in this process: the report
/// as the JSON `--json` prints. For callers inside another program (the Python package).
pub fn eval_sim_json(args: &[String]) -> anyhow::Result<String> {
    #[derive(Debug, clap::Parser)]
    #[command(name = "mimic eval sim")]
    struct One {
        #[command(flatten)]
        args: EvalSimArgs,
    }
    let one = <One as clap::Parser>::try_parse_from(std::iter::once("mimic eval sim".to_string()).chain(args.iter().cloned()))
        .map_err(|e| anyhow::anyhow!("{}", e.to_string().trim_end()))?;
    if one.args.all_checkpoints {
        bail!("--all-checkpoints writes files: run it as `mimic eval sim`");
    }
    crate::devices::select(one.args.device)?;
    let report = eval_one(&one.args, one.args.checkpoint.as_ref())?.context("this process holds no report (not rank 0 of a job)")?;
    Ok(serde_json::to_string(&report)?)
}

fn print_report(args: &EvalSimArgs, report: &mimic_sim::eval::EvalReport) -> anyhow::Result<()> {
    if args.json {
        println!("{}", serde_json::to_string(&report)?);
    } else {
        println!("{} on {}: {} episodes in {:.1} s", report.policy, report.task, report.episodes, report.seconds);
        println!("  {}", success_line(report));
        println!(
            "  reached reward >=1 {:.0}%, >=2 {:.0}%, >=3 {:.0}%, 4 {:.0}%",
            100.0 * report.reached_stage[0],
            100.0 * report.reached_stage[1],
            100.0 * report.reached_stage[2],
            100.0 * report.reached_stage[3]
        );
        for e in &report.per_episode {
            let err = e.error.as_deref().map(|m| format!(" ({m})")).unwrap_or_default();
            println!("  episode {:>3} seed {} max reward {} steps {}{}", e.episode, e.seed, e.max_reward, e.steps, err);
        }
    }
    Ok(())
}

/// `eval sim --all-checkpoints`: every `checkpoints/step_*/` of the run in step order, then
/// `best/`, each on the same episodes; the success curve beside the held-out loss.
fn eval_all_checkpoints(args: &EvalSimArgs) -> anyhow::Result<ExitCode> {
    let Some(run) = &args.checkpoint else { bail!("--all-checkpoints needs --checkpoint RUN") };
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
    for (i, dir) in ckpts.iter().enumerate() {
        let step = mimic_policies::trainer::checkpoint_step(dir)?;
        let name = dir.file_name().map(|n| n.to_string_lossy().into_owned()).unwrap_or_default();
        if root {
            eprintln!("checkpoint {}/{}: {name} (step {step})", i + 1, ckpts.len());
        }
        let Some(report) = eval_one(args, Some(dir))? else { continue };
        if !args.json {
            println!("{name:<16} step {step:>8}: {}", success_line(&report));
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
        return Ok(ExitCode::SUCCESS);
    }
    let task = args.task.parse()?.name();
    let curve = json!({"run": run, "task": task, "episodes": args.episodes, "seed": args.seed, "checkpoints": rows});
    let json_path = run.join("success_curve.json");
    mimic_core::fsutil::write_file(&json_path, format!("{curve:#}\n").as_bytes()).with_context(|| format!("cannot write {}", json_path.display()))?;
    let svg_path = run.join("success_curve.svg");
    mimic_core::fsutil::write_file(&svg_path, success_svg(run, &task, &rows).as_bytes()).with_context(|| format!("cannot write {}", svg_path.display()))?;
    if args.json {
        println!("{curve}");
    } else {
        println!("wrote {} and {}", json_path.display(), svg_path.display());
    }
    Ok(ExitCode::SUCCESS)
}

/// Two panels over the step: the success rate of each step checkpoint (with its Wilson
/// interval, `best/` as its own point), and the run's training and held-out loss.
fn success_svg(run: &Path, task: &str, rows: &[Value]) -> String {
    use mimic_policies::plot::{Series, svg};
    let point = |r: &Value, k: &str| Some((r["step"].as_f64()?, k.split('.').try_fold(r, |v, part| part.parse::<usize>().map_or(v.get(part), |i| v.get(i)))?.as_f64()?));
    let steps: Vec<&Value> = rows.iter().filter(|r| r["best"] != true).collect();
    let series = |name: &str, key: &str, dashed: bool| Series { name: name.into(), points: steps.iter().filter_map(|r| point(r, key)).collect(), dashed };
    let mut success = vec![series("success rate", "success_rate", false), series("95% CI low", "success_ci95.0", true), series("95% CI high", "success_ci95.1", true)];
    if let Some(b) = rows.iter().find(|r| r["best"] == true).and_then(|r| point(r, "success_rate")) {
        success.push(Series { name: "best/".into(), points: vec![b], dashed: false });
    }
    let losses = mimic_policies::plot::loss_series(&run.join("metrics.jsonl"));
    svg(&format!("closed-loop success on {task} by checkpoint, beside the loss"), &[("step: success rate".into(), success), ("step: loss".into(), losses)], false)
}

/// A rank's evaluation for rank 0: its episode results and the sizes of its kept video frames,
/// then the frames' bytes.
fn encode_shard(report: &mimic_sim::eval::EvalReport) -> anyhow::Result<Vec<u8>> {
    encode_results(&report.per_episode, &report.video)
}

/// Episode results and the frames kept of some of them (one list per video episode).
fn encode_results(per_episode: &[mimic_sim::eval::EpisodeResult], video: &[Vec<mimic_core::policy::CameraImage>]) -> anyhow::Result<Vec<u8>> {
    let sizes: Vec<Vec<(u32, u32)>> = video.iter().map(|ep| ep.iter().map(|f| (f.width, f.height)).collect()).collect();
    message(&(per_episode, sizes), video.iter().flatten().map(|f| f.pixels.as_slice()))
}

type Shard = (Vec<mimic_sim::eval::EpisodeResult>, Vec<Vec<mimic_core::policy::CameraImage>>);

fn decode_shard(bytes: &[u8]) -> anyhow::Result<Shard> {
    let ((episodes, sizes), mut r): ((Vec<mimic_sim::eval::EpisodeResult>, Vec<Vec<(u32, u32)>>), _) = MessageReader::open(bytes)?;
    let video = sizes
        .into_iter()
        .map(|ep| ep.into_iter().map(|(width, height)| Ok(mimic_core::policy::CameraImage { width, height, pixels: r.pixels(width, height)? })).collect::<anyhow::Result<Vec<_>>>())
        .collect::<anyhow::Result<Vec<_>>>()?;
    Ok((episodes, video))
}

fn write_video(path: &PathBuf, episodes: &[Vec<mimic_core::policy::CameraImage>], width: u32, height: u32) -> anyhow::Result<()> {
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
