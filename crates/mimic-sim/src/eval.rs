//! Closed-loop evaluation of any [`Policy`] on an ALOHA or particle task: episodes in parallel
//! (each worker with its own simulation and renderer), success rate with a Wilson interval,
//! reward stages.

use std::sync::Mutex;
use std::sync::atomic::{AtomicUsize, Ordering};

use mimic_core::policy::{CameraImage, Policy};
use serde::{Deserialize, Serialize};

use crate::aloha::{AlohaEnv, AlohaTask, EPISODE_STEPS};
pub use crate::env::ClosedLoopEnv;
use crate::particle::{PARTICLE_STEPS, ParticleEnv, ParticleTask};
use crate::scene::RenderQuality;

/// Which task to evaluate on.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum EvalTask {
    /// An ALOHA bimanual task.
    Aloha(AlohaTask),
    /// The N-D particle task.
    Particle(ParticleTask),
}

impl From<AlohaTask> for EvalTask {
    fn from(t: AlohaTask) -> Self {
        Self::Aloha(t)
    }
}

impl EvalTask {
    /// The name in reports.
    pub fn name(&self) -> String {
        match self {
            Self::Aloha(t) => t.name().to_string(),
            Self::Particle(p) => p.name(),
        }
    }

    /// The task's own step limit.
    pub fn default_steps(&self) -> usize {
        match self {
            Self::Aloha(_) => EPISODE_STEPS,
            Self::Particle(_) => PARTICLE_STEPS,
        }
    }

    /// A fresh environment.
    pub fn make_env(
        &self,
        cameras: &[&str],
        width: u32,
        height: u32,
        quality: RenderQuality,
    ) -> Result<Box<dyn ClosedLoopEnv>, crate::SimError> {
        Ok(match self {
            Self::Aloha(t) => Box::new(AlohaEnv::with_quality(*t, cameras, width, height, quality)?),
            Self::Particle(p) => Box::new(ParticleEnv::new(*p)),
        })
    }
}

/// Evaluation seeds start here; recording seeds must stay below it, so the two never meet.
pub const EVAL_SEED_OFFSET: u64 = 1 << 40;

/// The simulator seed of evaluation episode `i` for base seed `seed`.
pub fn eval_seed(seed: u64, i: usize) -> u64 {
    EVAL_SEED_OFFSET + seed + i as u64
}

/// How to evaluate.
#[derive(Debug, Clone)]
pub struct EvalConfig {
    /// Task.
    pub task: EvalTask,
    /// Episodes.
    pub episodes: usize,
    /// Base seed (episode i runs with [`eval_seed`]`(seed, i)`).
    pub seed: u64,
    /// Parallel episodes.
    pub workers: usize,
    /// Step limit per episode.
    pub max_steps: usize,
    /// Cameras rendered into observations (empty: none).
    pub cameras: Vec<String>,
    /// Camera image size.
    pub width: u32,
    /// Camera image size.
    pub height: u32,
    /// How the cameras render.
    pub render_quality: RenderQuality,
    /// Keep the frames of the first `record_video` episodes (camera `cameras[0]`).
    pub record_video: usize,
    /// The policy looks at the cameras: render the observations it reads (every one in the video
    /// episodes; otherwise only video episodes render at all).
    pub policy_uses_images: bool,
    /// Perturbations applied to every episode (none by default): robustness tests of a policy.
    pub perturb: Perturbation,
    /// Run only these episode numbers of `0..episodes` (a rank's share of a sharded
    /// evaluation; `None`: all). Episode `i` keeps its seed whoever runs it.
    pub only: Option<std::ops::Range<usize>>,
}

impl EvalConfig {
    /// 50 episodes, no cameras, one worker.
    pub fn new(task: impl Into<EvalTask>) -> Self {
        let task = task.into();
        Self {
            task,
            episodes: 50,
            seed: 0,
            workers: 1,
            max_steps: task.default_steps(),
            cameras: Vec::new(),
            width: 640,
            height: 480,
            render_quality: RenderQuality::Reference,
            record_video: 0,
            policy_uses_images: false,
            perturb: Perturbation::default(),
            only: None,
        }
    }
}

/// Perturbations of an evaluation episode, drawn from the episode's seed alone (the same for any
/// policy and any number of workers): how a policy recovers from states its demonstrations never
/// showed.
#[derive(Debug, Clone, Copy, Default, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct Perturbation {
    /// Standard deviation of Gaussian noise added to every arm joint of the executed action
    /// (radians; grippers untouched). 0: none.
    pub noise: f64,
    /// The noise applies to the first `noise_steps` control steps.
    pub noise_steps: usize,
    /// At control step `push_step` the first object (cube, peg) is moved this far (m) on the
    /// table, in a direction drawn from the seed, if it still rests there. 0: never.
    pub push: f64,
    /// When the push happens.
    pub push_step: usize,
}

impl Perturbation {
    /// Nothing is perturbed.
    pub fn is_none(&self) -> bool {
        self.noise <= 0.0 && self.push <= 0.0
    }
}

/// `action` with Gaussian noise of `std` on every arm joint (not the grippers, indices 6 and 13
/// of a 14-joint action) on a `fraction` of the steps, drawn from `rng`: the executed action of
/// a DART recording step or a perturbed evaluation step.
pub fn perturb(action: &[f32], std: f64, fraction: f64, rng: &mut mimic_core::rng::SplitMix64) -> Vec<f32> {
    let mut out = action.to_vec();
    if std <= 0.0 || rng.next_f64() >= fraction {
        return out;
    }
    for (j, a) in out.iter_mut().enumerate() {
        if action.len() == 14 && (j == 6 || j == 13) {
            continue;
        }
        // Box-Muller.
        let (u1, u2) = (rng.next_f64().max(1e-300), rng.next_f64());
        *a += (std * (-2.0 * u1.ln()).sqrt() * (std::f64::consts::TAU * u2).cos()) as f32;
    }
    out
}

/// One episode's outcome.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct EpisodeResult {
    /// Episode number.
    pub episode: usize,
    /// Simulator seed.
    pub seed: u64,
    /// Reward 4 was reached.
    pub success: bool,
    /// Highest reward stage reached.
    pub max_reward: u8,
    /// Steps run (fewer than the limit when successful).
    pub steps: usize,
    /// Why the episode failed early (unstable simulation, policy error).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub error: Option<String>,
    /// The mode the policy took (a mixture of ProMPs: the component it chose), where it chooses.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub mode: Option<usize>,
}

/// A whole evaluation.
#[derive(Debug, Clone, Serialize)]
pub struct EvalReport {
    /// Task name.
    pub task: String,
    /// Policy name.
    pub policy: String,
    /// Episodes run.
    pub episodes: usize,
    /// Fraction successful.
    pub success_rate: f64,
    /// Wilson 95% interval of the success rate.
    pub success_ci95: [f64; 2],
    /// Mean of the episodes' highest reward stage.
    pub mean_max_reward: f64,
    /// Fraction of episodes that reached reward >= 1, 2, 3, 4.
    pub reached_stage: [f64; 4],
    /// Episodes that ended in an error.
    pub errors: usize,
    /// Wall-clock seconds.
    pub seconds: f64,
    /// Per episode.
    pub per_episode: Vec<EpisodeResult>,
    /// Recorded frames of the first episodes (not serialized).
    #[serde(skip)]
    pub video: Vec<Vec<CameraImage>>,
}

/// Wilson score interval for `k` successes in `n` trials at z = 1.96.
pub fn wilson95(k: usize, n: usize) -> [f64; 2] {
    if n == 0 {
        return [0.0, 1.0];
    }
    let (z, n_f) = (1.96f64, n as f64);
    let p = k as f64 / n_f;
    let denom = 1.0 + z * z / n_f;
    let centre = (p + z * z / (2.0 * n_f)) / denom;
    let half = z * ((p * (1.0 - p) / n_f) + z * z / (4.0 * n_f * n_f)).sqrt() / denom;
    [(centre - half).max(0.0), (centre + half).min(1.0)]
}

/// Runs one episode. With `uses_images` the cameras render the observations the policy will read
/// ([`Policy::reads_images_next`]; every one while `keep_video` keeps the frames), and none
/// without it.
fn run_episode(
    env: &mut dyn ClosedLoopEnv,
    policy: &mut dyn Policy,
    episode: usize,
    seed: u64,
    uses_images: bool,
    keep_video: Option<&str>,
    perturbation: &Perturbation,
) -> (EpisodeResult, Vec<CameraImage>) {
    let mut rng = mimic_core::rng::SplitMix64::new(seed ^ 0x9E57_0000_0000_0002);
    let mut frames = Vec::new();
    let mut result = EpisodeResult { episode, seed, success: false, max_reward: 0, steps: 0, error: None, mode: None };
    policy.reset();
    env.set_rendering(uses_images || keep_video.is_some());
    let mut obs = match env.reset(seed) {
        Ok(o) => o,
        Err(e) => {
            result.error = Some(e.to_string());
            return (result, frames);
        }
    };
    loop {
        if let Some(cam) = keep_video {
            if let Some(img) = obs.images.get(cam) {
                frames.push(img.clone());
            }
        }
        let action = match policy.act(&obs) {
            Ok(a) if a.len() == env.action_dim() && a.iter().all(|x| x.is_finite()) => a,
            Ok(a) => {
                result.error = Some(format!("the policy returned an invalid action ({} values, finite: {})", a.len(), a.iter().all(|x| x.is_finite())));
                break;
            }
            Err(e) => {
                result.error = Some(format!("policy error: {e}"));
                break;
            }
        };
        let action = if perturbation.noise > 0.0 && result.steps < perturbation.noise_steps {
            perturb(&action, perturbation.noise, 1.0, &mut rng)
        } else {
            action
        };
        if uses_images && keep_video.is_none() {
            // The frames of a step the policy acts on from its queue are never looked at.
            env.set_rendering(policy.reads_images_next());
        }
        match env.step(&action) {
            Ok(step) => {
                result.steps += 1;
                result.max_reward = result.max_reward.max(step.reward);
                obs = step.obs;
                if perturbation.push > 0.0 && result.steps == perturbation.push_step && !step.terminated {
                    let angle = std::f64::consts::TAU * rng.next_f64();
                    match env.move_object([perturbation.push * angle.cos(), perturbation.push * angle.sin()]) {
                        Ok(Some(moved)) => obs = moved,
                        Ok(None) => {}
                        Err(e) => {
                            result.error = Some(e.to_string());
                            break;
                        }
                    }
                }
                if step.terminated {
                    result.success = true;
                    break;
                }
                if step.truncated {
                    break;
                }
            }
            Err(e) => {
                result.error = Some(e.to_string());
                break;
            }
        }
    }
    result.mode = policy.episode_mode();
    (result, frames)
}

/// What runs evaluation episodes by number: one simulation and policy in this process
/// ([`EpisodeRunner`]), or one in another process (the CLI's worker processes).
pub trait EpisodeWorker {
    /// The policy's name in reports.
    fn policy_name(&self) -> String;
    /// Runs episode `episode` of the evaluation (with its seed [`eval_seed`]); its frames when
    /// it is one of the video episodes. An `Err` is a broken worker, not a failed episode (those
    /// are results with `error` set).
    fn run(&mut self, episode: usize) -> Result<(EpisodeResult, Vec<CameraImage>), crate::SimError>;
}

/// One worker's environment and policy for `cfg`'s episodes.
pub struct EpisodeRunner {
    cfg: EvalConfig,
    env: Box<dyn ClosedLoopEnv>,
    policy: Box<dyn Policy>,
}

impl std::fmt::Debug for EpisodeRunner {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("EpisodeRunner").field("task", &self.cfg.task).field("policy", &self.policy.name()).finish_non_exhaustive()
    }
}

impl EpisodeRunner {
    /// Opens `cfg`'s environment (its cameras and renderers) for `policy`.
    pub fn new(cfg: &EvalConfig, policy: Box<dyn Policy>) -> Result<Self, crate::SimError> {
        let cams: Vec<&str> = cfg.cameras.iter().map(String::as_str).collect();
        let mut env = cfg.task.make_env(&cams, cfg.width, cfg.height, cfg.render_quality)?;
        env.set_max_steps(cfg.max_steps);
        Ok(Self { cfg: cfg.clone(), env, policy })
    }
}

impl EpisodeWorker for EpisodeRunner {
    fn policy_name(&self) -> String {
        self.policy.name()
    }

    fn run(&mut self, i: usize) -> Result<(EpisodeResult, Vec<CameraImage>), crate::SimError> {
        let cfg = &self.cfg;
        let cam = (i < cfg.record_video).then(|| cfg.cameras.first().map(String::as_str)).flatten();
        Ok(run_episode(self.env.as_mut(), self.policy.as_mut(), i, eval_seed(cfg.seed, i), cfg.policy_uses_images, cam, &cfg.perturb))
    }
}

/// Evaluates policies made by `make_policy` (one per worker thread).
pub fn evaluate<F>(cfg: &EvalConfig, make_policy: F, progress: impl FnMut(usize, usize) + Send) -> Result<EvalReport, crate::SimError>
where
    F: Fn() -> Result<Box<dyn Policy>, String> + Sync,
{
    evaluate_on(
        cfg,
        |_| {
            let policy = make_policy().map_err(|e| crate::SimError::SceneLoad { path: "(policy)".into(), message: e })?;
            Ok(Box::new(EpisodeRunner::new(cfg, policy)?) as Box<dyn EpisodeWorker>)
        },
        progress,
    )
}

/// Evaluates `cfg` on `cfg.workers` workers made by `make_worker(k)` (k = 0, 1, ...), each
/// driven by a thread of its own: a worker takes the next episode number when it finishes one,
/// so long and short episodes balance out. The first worker error ends the evaluation.
pub fn evaluate_on<F>(cfg: &EvalConfig, make_worker: F, mut progress: impl FnMut(usize, usize) + Send) -> Result<EvalReport, crate::SimError>
where
    F: Fn(usize) -> Result<Box<dyn EpisodeWorker>, crate::SimError> + Sync,
{
    let start = std::time::Instant::now();
    let range = cfg.only.clone().unwrap_or(0..cfg.episodes);
    let range = range.start.min(cfg.episodes)..range.end.min(cfg.episodes);
    let next = AtomicUsize::new(range.start);
    let results: Mutex<Vec<(EpisodeResult, Vec<CameraImage>)>> = Mutex::new(Vec::new());
    let done = AtomicUsize::new(0);
    let progress = Mutex::new(&mut progress);
    let first_error: Mutex<Option<crate::SimError>> = Mutex::new(None);
    let mut policy_name = String::new();
    let name_slot = Mutex::new(&mut policy_name);
    let workers = cfg.workers.max(1).min(range.len().max(1));
    let fail = |e: crate::SimError| {
        first_error.lock().expect("lock").get_or_insert(e);
    };
    // Once a worker has failed, the others stop at their next episode.
    let failed = || first_error.lock().expect("lock").is_some();
    std::thread::scope(|s| {
        for k in 0..workers {
            let (make_worker, fail, failed, next, results, done, progress, name_slot, range) = (&make_worker, &fail, &failed, &next, &results, &done, &progress, &name_slot, &range);
            s.spawn(move || {
                let mut worker = match make_worker(k) {
                    Ok(w) => w,
                    Err(e) => return fail(e),
                };
                **name_slot.lock().expect("lock") = worker.policy_name();
                while !failed() {
                    let i = next.fetch_add(1, Ordering::SeqCst);
                    if i >= range.end {
                        break;
                    }
                    match worker.run(i) {
                        Ok(r) => results.lock().expect("lock").push(r),
                        Err(e) => return fail(e),
                    }
                    // Counted under the lock, so the callback sees 1, 2, 3... in order.
                    let mut report = progress.lock().expect("lock");
                    let d = done.fetch_add(1, Ordering::SeqCst) + 1;
                    (report)(d, range.len());
                }
            });
        }
    });
    if let Some(e) = first_error.into_inner().expect("lock") {
        return Err(e);
    }
    let mut results = results.into_inner().expect("lock");
    results.sort_by_key(|r| r.0.episode);
    let (episodes, video) = results.into_iter().unzip();
    Ok(EvalReport::from_episodes(cfg.task.name(), policy_name, episodes, video, start.elapsed().as_secs_f64()))
}

impl EvalReport {
    /// The report of `per_episode` (sorted by episode; `video` the frames kept per episode, in
    /// the same order, empty where none were kept).
    pub fn from_episodes(task: String, policy: String, per_episode: Vec<EpisodeResult>, video: Vec<Vec<CameraImage>>, seconds: f64) -> Self {
        let mut results: Vec<(EpisodeResult, Vec<CameraImage>)> = per_episode.into_iter().zip(video.into_iter().chain(std::iter::repeat_with(Vec::new))).collect();
        results.sort_by_key(|r| r.0.episode);
        report_of(task, policy, results, seconds)
    }
}

fn report_of(task: String, policy_name: String, mut results: Vec<(EpisodeResult, Vec<CameraImage>)>, seconds: f64) -> EvalReport {
    let n = results.len();
    let k = results.iter().filter(|r| r.0.success).count();
    let reached = [1u8, 2, 3, 4].map(|s| results.iter().filter(|r| r.0.max_reward >= s).count() as f64 / n.max(1) as f64);
    let video = results.iter_mut().filter(|r| !r.1.is_empty()).map(|r| std::mem::take(&mut r.1)).collect();
    EvalReport {
        task,
        policy: policy_name,
        episodes: n,
        success_rate: k as f64 / n.max(1) as f64,
        success_ci95: wilson95(k, n),
        mean_max_reward: results.iter().map(|r| f64::from(r.0.max_reward)).sum::<f64>() / n.max(1) as f64,
        reached_stage: reached,
        errors: results.iter().filter(|r| r.0.error.is_some()).count(),
        seconds,
        per_episode: results.into_iter().map(|r| r.0).collect(),
        video,
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn wilson_interval_matches_the_formula() {
        // 45 of 50: p = 0.9; known Wilson 95% interval [0.786, 0.957].
        let [lo, hi] = wilson95(45, 50);
        assert!((lo - 0.7864).abs() < 1e-3 && (hi - 0.9565).abs() < 1e-3, "{lo} {hi}");
        let [lo, hi] = wilson95(0, 10);
        assert_eq!(lo, 0.0);
        assert!((hi - 0.2775).abs() < 1e-3, "{hi}");
        assert_eq!(wilson95(0, 0), [0.0, 1.0]);
    }

    #[test]
    fn eval_seeds_never_meet_recording_seeds() {
        assert!(eval_seed(0, 0) >= EVAL_SEED_OFFSET);
        assert_eq!(eval_seed(5, 3), EVAL_SEED_OFFSET + 8);
    }
}
