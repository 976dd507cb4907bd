//! The training loop every neural policy shares.
//!
//! Step-based: step `s` trains on batch `s mod n` of epoch `s / n` (each epoch a seeded shuffle
//! of the training rows), and all randomness of a step (dropout, counter-examples, latent noise)
//! is seeded from the run seed and `s`. So a run is a pure function of its config, and a run
//! resumed from a checkpoint continues the very same loss curve.
//!
//! AdamW (one fused pass per parameter, [`crate::optim::FusedAdamW`]) with a warmup + cosine or
//! constant schedule, per-group learning rates, and gradient clipping by the global norm over all
//! parameters (as PyTorch's `clip_grad_norm_`; burn's own clipping works per parameter), applied
//! as the optimizer reads each gradient. Checkpoints are folders written into a temporary sibling
//! and renamed into place.

use std::io::Write;
use std::path::{Path, PathBuf};
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::Instant;

use burn::lr_scheduler::{LrScheduler, LrSchedulerRecord, module_lr_scheduler::ModuleLrScheduler};
use burn::module::{Module, ModuleMapper, ModuleVisitor, Param, ParamGroup, ParamId};
use burn::optim::{GradientsParams, ModuleOptimizer};
use burn::store::{ModuleSnapshot, SafetensorsStore};
use burn::tensor::{Device, Tensor};
use mimic_core::config::{Experiment, Optimizer, Schedule};
use mimic_core::normalize::Normalizer;
use mimic_core::rng::SplitMix64;
use mimic_data::loader::{Loader, LoaderConfig, epoch_order, make_batch};
use mimic_data::{LeRobotDataset, VideoCache};
use rayon::prelude::*;
use serde_json::{Value, json};

use crate::data::{Features, TensorBatch, to_tensors};
use crate::error::{PoliciesError, Result};
use crate::weights::write_atomic;

/// A loss and its named parts (all scalars `[1]`).
#[derive(Debug)]
pub struct LossTerms {
    /// What is minimized.
    pub total: Tensor<1>,
    /// Parts reported beside it (e.g. `l1`, `kld`).
    pub parts: Vec<(&'static str, Tensor<1>)>,
}

/// A model the loop can train.
pub trait TrainableModel: Module + Clone + Send + Sync + std::fmt::Debug + 'static {
    /// The loss on a batch; `rng` is the step's seeded source for any sampling.
    fn loss(&self, batch: &TensorBatch, rng: &mut SplitMix64) -> LossTerms;
}

/// What the loop needs besides the model.
#[derive(Debug, Clone)]
pub struct TrainOptions {
    /// The run folder (created; must be empty unless resuming).
    pub run_dir: PathBuf,
    /// A checkpoint folder (or a run folder: its latest checkpoint) to continue from.
    pub resume: Option<PathBuf>,
    /// Set (by Ctrl-C) to stop after the current step with a checkpoint.
    pub interrupt: Arc<AtomicBool>,
    /// Draw a progress bar on a terminal.
    pub progress: bool,
    /// Loader threads decoding ahead.
    pub workers: usize,
    /// Behave as if interrupted once this step is done (scripted interruptions for tests and
    /// time-boxed runs).
    pub stop_after: Option<u64>,
    /// On resume: the config keys changed against the run's saved config (`{key: [before,
    /// after]}`). Once the checkpoint is loaded and the new length checked against its step,
    /// the experiment is written into the run's `config.toml` and the change recorded in
    /// `metrics.jsonl` and the outcome.
    pub resume_changes: Option<Value>,
}

/// How a run ended.
#[derive(Debug, Clone, serde::Serialize)]
pub struct TrainOutcome {
    /// Steps completed in all (resumed runs count the earlier ones).
    pub steps: u64,
    /// Stopped early by an interrupt.
    pub interrupted: bool,
    /// The last logged training loss.
    pub last_loss: f32,
    /// The best held-out loss, if evaluated.
    pub best_held_out_loss: Option<f32>,
    /// Wall-clock seconds of this invocation.
    pub seconds: f64,
    /// Optimizer steps per second in this invocation.
    pub steps_per_second: f64,
    /// The last checkpoint written.
    pub last_checkpoint: PathBuf,
    /// Set when this invocation resumed the run: the step it started from and the config keys
    /// it changed (`{"from_step": S, "changed": {key: [before, after]}}`).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub resumed: Option<Value>,
}

/// Files of a checkpoint folder.
pub const WEIGHTS: &str = "model.safetensors";
/// The optimizer state.
pub const OPTIMIZER: &str = "optimizer.bin";
/// Step, best loss.
pub const TRAIN_STATE: &str = "train_state.json";
/// The policy's own description (features and extras).
pub const POLICY_META: &str = "policy.json";
/// In a run with `train.ema_decay`: the weights the optimizer trains, beside the moving average
/// in [`WEIGHTS`] (what is evaluated, exported and loaded as the policy).
pub const TRAINING_WEIGHTS: &str = "training.safetensors";

/// Every float parameter's values, in module order.
fn param_values<M: Module>(model: &M) -> Vec<Vec<f32>> {
    struct Values(Vec<Vec<f32>>);
    impl ModuleVisitor for Values {
        fn visit_float<const D: usize>(&mut self, param: &Param<Tensor<D>>) {
            let data = param.val().into_data();
            self.0.push(match data.as_slice::<f32>() {
                Ok(v) => v.to_vec(),
                Err(_) => data.iter::<f32>().collect(),
            });
        }
    }
    let mut v = Values(Vec::new());
    model.visit(&mut v);
    v.0
}

/// Sets every float parameter of a module to the given values (module order), keeping its id,
/// shape, device and whether it trains.
struct SetValues<'a> {
    values: &'a [Vec<f32>],
    next: usize,
}

impl ModuleMapper for SetValues<'_> {
    fn map_float<const D: usize>(&mut self, param: Param<Tensor<D>>) -> Param<Tensor<D>> {
        let Some(values) = self.values.get(self.next) else { return param };
        self.next += 1;
        param.map(|t| {
            let (dims, device, grad) = (t.dims(), t.device(), t.is_require_grad());
            Tensor::<D>::from_data(burn::tensor::TensorData::new(values.clone(), dims), &device).set_require_grad(grad)
        })
    }
}

/// An exponential moving average of a model's parameters (`train.ema_decay`).
///
/// After optimizer step `n` (1-based) every average moves as `avg = d avg + (1 - d) w` with
/// `d = min(decay, (1 + n) / (10 + n))`: the early steps, when `d` is small, do not keep the
/// initial weights in the average for thousands of steps. The decay depends on the step alone, so
/// a resumed run continues the same average.
#[derive(Debug, Clone)]
pub struct WeightAverage {
    decay: f64,
    values: Vec<Vec<f32>>,
}

impl WeightAverage {
    /// An average that starts at `model`'s current weights.
    pub fn new<M: Module>(model: &M, decay: f64) -> Self {
        Self { decay, values: param_values(model) }
    }

    /// The decay applied after step `n`.
    pub fn decay_at(&self, n: u64) -> f64 {
        self.decay.min((1.0 + n as f64) / (10.0 + n as f64))
    }

    /// Moves the average towards `model`'s weights after step `n`.
    ///
    /// The average is blended in place, parameter by parameter, straight from each tensor's
    /// data: no second copy of the whole model is made each step.
    pub fn update<M: Module>(&mut self, model: &M, n: u64) {
        struct Blend<'a> {
            values: &'a mut [Vec<f32>],
            next: usize,
            d: f32,
        }
        impl ModuleVisitor for Blend<'_> {
            fn visit_float<const D: usize>(&mut self, param: &Param<Tensor<D>>) {
                let Some(avg) = self.values.get_mut(self.next) else { return };
                self.next += 1;
                let (d, data) = (self.d, param.val().into_data());
                let blend = move |a: &mut f32, w: f32| *a = d * *a + (1.0 - d) * w;
                match data.as_slice::<f32>() {
                    Ok(w) => avg.par_chunks_mut(BLEND_CHUNK).zip(w.par_chunks(BLEND_CHUNK)).for_each(|(a, w)| {
                        a.iter_mut().zip(w).for_each(|(a, &w)| blend(a, w));
                    }),
                    Err(_) => avg.iter_mut().zip(data.iter::<f32>()).for_each(|(a, w)| blend(a, w)),
                }
            }
        }
        const BLEND_CHUNK: usize = 1 << 15;
        let d = self.decay_at(n) as f32;
        model.visit(&mut Blend { values: &mut self.values, next: 0, d });
    }

    /// `model` with the averaged weights in place of its own.
    pub fn apply<M: Module>(&self, model: M) -> M {
        model.map(&mut SetValues { values: &self.values, next: 0 })
    }
}

/// The learning rate at 0-based `step`, for a peak of `peak`.
pub fn learning_rate(schedule: &Schedule, peak: f64, step: u64, total: u64) -> f64 {
    match schedule {
        Schedule::Constant => peak,
        Schedule::WarmupCosine { warmup_steps, min_lr } => {
            let (w, min) = (*warmup_steps, min_lr.min(peak));
            if step < w {
                return peak * (step + 1) as f64 / w as f64;
            }
            let span = total.saturating_sub(w).max(1) as f64;
            let t = ((step - w) as f64 / span).min(1.0);
            min + (peak - min) * 0.5 * (1.0 + (std::f64::consts::PI * t).cos())
        }
    }
}

#[derive(Clone)]
struct FixedLr(f64);

impl LrScheduler for FixedLr {
    fn step(&mut self) -> f64 {
        self.0
    }
    fn to_record(&self) -> LrSchedulerRecord {
        LrSchedulerRecord::new()
    }
    fn load_record(&mut self, _record: LrSchedulerRecord) {}
}

/// Collects the gradient of every parameter that has one, flattened, in module order.
struct ParamGradients<'a> {
    grads: &'a GradientsParams,
    found: Vec<Tensor<1>>,
}

impl ModuleVisitor for ParamGradients<'_> {
    fn visit_float<const D: usize>(&mut self, param: &Param<Tensor<D>>) {
        if let Some(g) = self.grads.get::<D>(param.id) {
            self.found.push(g.flatten(0, D - 1));
        }
    }
}

/// Every gradient of `model` (in module order) in one buffer: the values of each parameter's
/// gradient times `weight`, then `extra`. With the parameters' ids, shapes and devices to
/// unpack it.
struct Packed {
    values: Vec<f32>,
    pieces: Vec<(ParamId, Vec<usize>, Device)>,
}

struct PackGradients<'a> {
    grads: &'a GradientsParams,
    weight: f32,
    out: Packed,
}

impl ModuleVisitor for PackGradients<'_> {
    fn visit_float<const D: usize>(&mut self, param: &Param<Tensor<D>>) {
        if let Some(g) = self.grads.get::<D>(param.id) {
            let (dims, device) = (g.dims().to_vec(), g.device());
            let data = g.into_data();
            let w = self.weight;
            match data.as_slice::<f32>() {
                Ok(values) => self.out.values.extend(values.iter().map(|v| v * w)),
                Err(_) => self.out.values.extend(data.iter::<f32>().map(|v| v * w)),
            }
            self.out.pieces.push((param.id, dims, device));
        }
    }
}

struct UnpackGradients<'a> {
    values: &'a [f32],
    pieces: std::vec::IntoIter<(ParamId, Vec<usize>, Device)>,
    out: GradientsParams,
}

impl ModuleVisitor for UnpackGradients<'_> {
    fn visit_float<const D: usize>(&mut self, param: &Param<Tensor<D>>) {
        if self.pieces.as_slice().first().is_some_and(|p| p.0 == param.id) {
            let Some((id, dims, device)) = self.pieces.next() else { return };
            let n: usize = dims.iter().product();
            let (mine, rest) = self.values.split_at(n.min(self.values.len()));
            self.values = rest;
            let shape: [usize; D] = std::array::from_fn(|i| dims[i]);
            self.out.register::<D>(id, Tensor::<D>::from_data(burn::tensor::TensorData::new(mine.to_vec(), shape), &device));
        }
    }
}

/// Sums the gradients over the job's ranks, each rank's weighted by `weight` (its share of the
/// global batch, so the sum is the whole batch's mean gradient), in one all-reduce of one buffer
/// (pieces of at most 2^26 values), `extra` values summed in the same call. Every rank ends with
/// the same gradients.
fn all_reduce_gradients<M: Module>(model: &M, grads: GradientsParams, weight: f32, extra: &mut [f32], world: &dyn mimic_core::dist::Collective) -> GradientsParams {
    let mut pack = PackGradients { grads: &grads, weight, out: Packed { values: Vec::new(), pieces: Vec::new() } };
    model.visit(&mut pack);
    let Packed { mut values, pieces } = pack.out;
    let n = values.len();
    values.extend_from_slice(extra);
    world.all_reduce_sum(&mut values);
    extra.copy_from_slice(&values[n..]);
    let mut unpack = UnpackGradients { values: &values[..n], pieces: pieces.into_iter(), out: GradientsParams::new() };
    model.visit(&mut unpack);
    unpack.out
}

/// Initializes every parameter now, in module order. burn initializes a parameter when it is
/// first read, so a model left lazy draws its initial values from the device's generator in the
/// order the first forward pass reads them, between that pass's other draws (dropout seeds):
/// a first step on part of a batch, or any change to the forward pass, would then start from
/// other weights.
pub fn materialize<M: Module>(model: &M) {
    struct Touch;
    impl ModuleVisitor for Touch {
        fn visit_float<const D: usize>(&mut self, param: &Param<Tensor<D>>) {
            let _ = param.val();
        }
    }
    model.visit(&mut Touch);
}

/// A hash of every parameter's values (module order), to check that the ranks of a job start
/// from the same model.
fn model_fingerprint<M: Module>(model: &M) -> u64 {
    struct Hash(u64);
    impl ModuleVisitor for Hash {
        fn visit_float<const D: usize>(&mut self, param: &Param<Tensor<D>>) {
            for v in param.val().into_data().try_to_vec::<f32>().unwrap_or_default() {
                self.0 = (self.0 ^ u64::from(v.to_bits())).wrapping_mul(0x0000_0100_0000_01B3);
            }
        }
    }
    let mut h = Hash(0xCBF2_9CE4_8422_2325);
    model.visit(&mut h);
    h.0
}

/// The global L2 norm of `grads` and the factor that clips it to at most `max_norm` (1 when it
/// is within, or when there is no limit).
pub fn global_norm_factor<M: Module>(model: &M, grads: &GradientsParams, max_norm: Option<f64>) -> (f32, f32) {
    let mut v = ParamGradients { grads, found: Vec::new() };
    model.visit(&mut v);
    // The parameters' sums in parallel (most are too small to split), added in module order.
    let sums: Vec<f64> = v.found.into_par_iter().map(crate::optim::sum_squares).collect();
    let norm = sums.iter().sum::<f64>().sqrt() as f32;
    let factor = match max_norm {
        Some(max) if norm.is_finite() && norm > max as f32 => max as f32 / (norm + 1e-6),
        _ => 1.0,
    };
    (norm, factor)
}

struct NumberParams(u64);

impl ModuleMapper for NumberParams {
    fn map_float<const D: usize>(&mut self, mut param: Param<Tensor<D>>) -> Param<Tensor<D>> {
        param.id = ParamId::from(self.0);
        self.0 += 1;
        param
    }
}

/// Gives the parameters ids by their order in the module, the same in every process: the
/// optimizer keys its saved state by parameter id, and a model built afresh for resuming must
/// find its moments again.
pub fn number_params<M: Module>(model: M) -> M {
    model.map(&mut NumberParams(1 << 40))
}

#[derive(Debug, Clone, serde::Serialize, serde::Deserialize)]
struct TrainState {
    step: u64,
    best_held_out_loss: Option<f32>,
    last_loss: f32,
}

/// The name of the lock file inside a run folder.
pub const LOCK_FILE: &str = ".lock";

/// An advisory lock on a run folder, held for as long as the value lives. The operating system
/// releases it when the process ends, however it ends, so a killed run leaves nothing stuck.
#[derive(Debug)]
pub struct RunLock {
    _file: std::fs::File,
}

/// Takes the lock of `run_dir` (creating the folder and its lock file), or fails naming the
/// folder when another process holds it.
pub fn lock_run_dir(run_dir: &Path) -> Result<RunLock> {
    std::fs::create_dir_all(run_dir).map_err(|e| PoliciesError::file(run_dir, e))?;
    let path = run_dir.join(LOCK_FILE);
    let file = std::fs::OpenOptions::new().create(true).truncate(false).write(true).open(&path).map_err(|e| PoliciesError::file(&path, e))?;
    match file.try_lock() {
        Ok(()) => Ok(RunLock { _file: file }),
        Err(std::fs::TryLockError::WouldBlock) => Err(PoliciesError::file(
            run_dir,
            "the run folder is in use by another `mimic train` (its lock file .lock is held); wait for it to finish or stop it first",
        )),
        Err(std::fs::TryLockError::Error(e)) => Err(PoliciesError::file(&path, format!("cannot lock the run folder: {e}"))),
    }
}

/// Whether `run_dir` holds anything besides its lock file.
fn run_dir_occupied(run_dir: &Path) -> bool {
    std::fs::read_dir(run_dir).map(|d| d.filter_map(|e| e.ok()).any(|e| e.file_name() != LOCK_FILE)).unwrap_or(false)
}

/// The kept step checkpoints of a run folder (`checkpoints/step_*/` holding weights), oldest
/// first.
pub fn step_checkpoints(run_dir: &Path) -> Vec<PathBuf> {
    let mut steps: Vec<PathBuf> = std::fs::read_dir(run_dir.join("checkpoints"))
        .map(|d| d.filter_map(|e| e.ok().map(|e| e.path())).filter(|p| p.join(WEIGHTS).is_file()).collect())
        .unwrap_or_default();
    steps.sort();
    steps
}

/// The latest checkpoint of a run folder, if it has one (`None` when no step was saved yet).
fn latest_checkpoint(run_dir: &Path) -> Option<PathBuf> {
    step_checkpoints(run_dir).pop()
}

/// A checkpoint folder's training state (`train_state.json`).
fn read_train_state(ckpt: &Path) -> Result<TrainState> {
    let path = ckpt.join(TRAIN_STATE);
    let text = std::fs::read_to_string(&path).map_err(|e| PoliciesError::file(&path, e))?;
    serde_json::from_str(&text).map_err(|e| PoliciesError::file(&path, format!("not a valid training state: {e}")))
}

/// The step a checkpoint folder was saved at.
pub fn checkpoint_step(ckpt: &Path) -> Result<u64> {
    Ok(read_train_state(ckpt)?.step)
}

/// The checkpoint folder a path names: itself when it holds weights, else a run folder's latest
/// checkpoint (by step), else its `best`.
pub fn resolve_checkpoint(path: &Path, prefer_best: bool) -> Result<PathBuf> {
    if path.join(WEIGHTS).is_file() {
        return Ok(path.to_path_buf());
    }
    let best = path.join("best");
    if prefer_best && best.join(WEIGHTS).is_file() {
        return Ok(best);
    }
    if let Some(last) = latest_checkpoint(path) {
        return Ok(last);
    }
    if best.join(WEIGHTS).is_file() {
        return Ok(best);
    }
    Err(PoliciesError::file(path, format!("no checkpoint here (no {WEIGHTS}, no checkpoints/step_*/, no best/)")))
}

/// Writes the model's weights to `path` (safetensors).
pub fn save_weights<M: Module>(model: &M, path: &Path) -> Result<()> {
    let tmp = path.with_extension("partial");
    let mut store = SafetensorsStore::from_file(&tmp);
    model.save_into(&mut store).map_err(|e| PoliciesError::file(path, format!("cannot write weights: {e}")))?;
    std::fs::rename(&tmp, path).map_err(|e| PoliciesError::file(path, e))
}

/// Loads weights from `path` into `model` (every tensor must be present with its shape).
pub fn load_weights<M: Module>(mut model: M, path: &Path) -> Result<M> {
    if !path.is_file() {
        return Err(PoliciesError::file(path, "missing"));
    }
    let mut store = SafetensorsStore::from_file(path);
    let result = model.load_from(&mut store).map_err(|e| PoliciesError::file(path, format!("cannot load weights: {e}")))?;
    if !result.is_success() || !result.missing.is_empty() {
        return Err(PoliciesError::file(path, format!("the weights do not fit the model: {result}")));
    }
    Ok(model)
}

/// Loads AdamW's saved state as an error naming the file when it is missing, empty or damaged;
/// burn's reader panics on some damaged records (found by the `checkpoint` fuzz target), which
/// is caught and reported the same way.
pub fn load_optimizer(optim: ModuleOptimizer, path: &Path) -> Result<ModuleOptimizer> {
    let len = std::fs::metadata(path).map_err(|e| PoliciesError::file(path, e))?.len();
    if len == 0 {
        return Err(PoliciesError::file(path, "empty optimizer state"));
    }
    match mimic_core::panic_guard::catch(|| optim.load(path)) {
        Ok(Ok(o)) => Ok(o),
        Ok(Err(e)) => Err(PoliciesError::file(path, format!("cannot read the optimizer state: {}", record_error(&e)))),
        Err(panic) => Err(PoliciesError::file(path, format!("cannot read the optimizer state: the file is damaged ({panic})"))),
    }
}

/// burn's record error in words, without its wrapper ("Record I/O error: ...").
fn record_error(e: &burn::store::RecordError) -> &str {
    match e {
        burn::store::RecordError::Io(m) | burn::store::RecordError::Validation(m) => m,
    }
}

/// A failed checkpoint write as the user reads it: what was written, the file and the reason in
/// words (no temporary names), the last checkpoint that is intact, and how to go on.
fn checkpoint_write_error(e: PoliciesError, what: &str, run_dir: &Path) -> PoliciesError {
    let reason = match &e {
        PoliciesError::File { path, message } => {
            let file = path.strip_prefix(run_dir).unwrap_or(path);
            format!("{}: {message}", file.display())
        }
        other => other.to_string(),
    };
    let resume = format!("mimic train --resume {}", run_dir.display());
    let intact = match latest_checkpoint(run_dir) {
        Some(last) => {
            let step = last.file_name().map(|n| n.to_string_lossy().trim_start_matches("step_").trim_start_matches('0').to_string()).unwrap_or_default();
            format!("step {} is intact; free space and resume with `{resume}`", if step.is_empty() { "0".into() } else { step })
        }
        None => format!("no checkpoint of this run is written yet; free space and start again, or resume with `{resume}`"),
    };
    PoliciesError::CheckpointWrite { what: what.to_string(), run: run_dir.to_path_buf(), reason, intact }
}

/// Writes a complete checkpoint folder at `dir` (replacing one that is there): `model` as the
/// policy's weights and, in a run with a weight average, `trained` (the weights the optimizer
/// goes on from) beside them.
fn write_checkpoint<M: Module>(dir: &Path, model: &M, trained: Option<&M>, optim: &ModuleOptimizer, state: &TrainState, common: &Path) -> Result<()> {
    let parent = dir.parent().unwrap_or(Path::new("."));
    std::fs::create_dir_all(parent).map_err(|e| PoliciesError::file(parent, e))?;
    let name = dir.file_name().map(|n| n.to_string_lossy().into_owned()).unwrap_or_default();
    let tmp = parent.join(format!(".{name}.partial"));
    let _ = std::fs::remove_dir_all(&tmp);
    std::fs::create_dir_all(&tmp).map_err(|e| PoliciesError::file(&tmp, e))?;
    let result = (|| {
        save_weights(model, &tmp.join(WEIGHTS))?;
        if let Some(trained) = trained {
            save_weights(trained, &tmp.join(TRAINING_WEIGHTS))?;
        }
        // Tests stop or fail a checkpoint half-written here (see mimic_core::fsutil).
        mimic_core::fsutil::fault("checkpoint.write").map_err(|e| PoliciesError::file(tmp.join(OPTIMIZER), e))?;
        optim.save(tmp.join(OPTIMIZER)).map_err(|e| PoliciesError::file(tmp.join(OPTIMIZER), format!("cannot write the optimizer state: {}", record_error(&e))))?;
        let text = serde_json::to_string_pretty(state).map_err(|e| PoliciesError::file(&tmp, e))?;
        write_atomic(&tmp.join(TRAIN_STATE), text.as_bytes())?;
        for f in ["config.toml", "stats.json", POLICY_META, "metrics.jsonl"] {
            let src = common.join(f);
            if src.is_file() {
                std::fs::copy(&src, tmp.join(f)).map_err(|e| PoliciesError::file(&src, e))?;
            }
        }
        Ok(())
    })();
    if let Err(e) = result {
        let _ = std::fs::remove_dir_all(&tmp);
        return Err(e);
    }
    let old = parent.join(format!(".{name}.old"));
    let _ = std::fs::remove_dir_all(&old);
    if dir.exists() {
        std::fs::rename(dir, &old).map_err(|e| PoliciesError::file(dir, e))?;
    }
    std::fs::rename(&tmp, dir).map_err(|e| PoliciesError::file(dir, e))?;
    let _ = std::fs::remove_dir_all(&old);
    Ok(())
}

/// Writes `config.toml`, `stats.json` and `policy.json` into a fresh run folder.
pub fn start_run_dir(run_dir: &Path, exp: &Experiment, norm: &Normalizer, meta: &Value) -> Result<()> {
    if run_dir_occupied(run_dir) {
        return Err(PoliciesError::file(run_dir, "the run folder exists and is not empty; choose another name (--set run.name=...) or continue it with --resume"));
    }
    std::fs::create_dir_all(run_dir).map_err(|e| PoliciesError::file(run_dir, e))?;
    write_atomic(&run_dir.join("config.toml"), exp.to_toml().as_bytes())?;
    norm.save(&run_dir.join("stats.json"))?;
    let text = serde_json::to_string_pretty(meta).map_err(|e| PoliciesError::file(run_dir, e))?;
    write_atomic(&run_dir.join(POLICY_META), text.as_bytes())?;
    Ok(())
}

/// The step seed of the loop's randomness.
pub fn step_seed(seed: u64, step: u64) -> u64 {
    seed ^ step.wrapping_add(1).wrapping_mul(0xD134_2543_DE82_EF95)
}

/// Mean loss over (up to 16 batches of) `rows`, with fixed randomness, on the inference device
/// (called from the training loop, on its pool worker).
fn held_out_loss<M: TrainableModel>(model: &M, ds: &LeRobotDataset, rows: &[usize], cfg: &LoaderConfig, norm: &Normalizer, f: &Features) -> Result<Option<f32>> {
    if rows.is_empty() {
        return Ok(None);
    }
    let device = crate::inference_device();
    let valid = model.valid();
    let mut cache = VideoCache::default();
    let (mut sum, mut n) = (0f64, 0usize);
    let stride = (rows.len() / (16 * cfg.batch_size)).max(1);
    let picked: Vec<usize> = rows.iter().step_by(stride).copied().collect();
    for (i, chunk) in picked.chunks(cfg.batch_size.max(1)).take(16).enumerate() {
        let batch = make_batch(ds, chunk, cfg, &mut cache)?;
        let tb = to_tensors(&batch, norm, f, &device)?;
        let mut rng = SplitMix64::new(0x5EED_0000 + i as u64);
        let l = valid
            .loss(&tb, &mut rng)
            .total
            .try_into_scalar::<f32>()
            .map_err(|e| PoliciesError::device(&device, "in the held-out loss", e))?;
        sum += f64::from(l) * chunk.len() as f64;
        n += chunk.len();
    }
    Ok(Some((sum / n.max(1) as f64) as f32))
}

fn append_metrics(path: &Path, row: &Value) -> Result<()> {
    let mut f = std::fs::OpenOptions::new().create(true).append(true).open(path).map_err(|e| PoliciesError::file(path, e))?;
    writeln!(f, "{row}").map_err(|e| PoliciesError::file(path, e))
}

/// A row of the run's history: into `metrics.jsonl`, and its numbers into the TensorBoard log.
fn log_row(path: &Path, events: Option<&mut mimic_core::tfevents::EventLog>, row: &Value) -> Result<()> {
    append_metrics(path, row)?;
    if let Some(events) = events {
        events.row(row);
    }
    Ok(())
}

/// Keeps only the rows of `metrics.jsonl` up to `step` (a resumed run rewrites what follows).
fn truncate_metrics(path: &Path, step: u64) -> Result<()> {
    let Ok(text) = std::fs::read_to_string(path) else { return Ok(()) };
    let kept: String = text
        .lines()
        .filter(|l| serde_json::from_str::<Value>(l).ok().and_then(|v| v["step"].as_u64()).is_some_and(|s| s <= step))
        .map(|l| format!("{l}\n"))
        .collect();
    Ok(write_atomic(path, kept.as_bytes())?)
}

/// Trains `model` (already on the training device) per the experiment, writing the run folder.
///
/// The run folder must have been started by [`start_run_dir`] (or be resumed).
///
/// The whole loop runs as one task on a worker thread of the rayon pool, so every step's
/// tensors come from that one thread's malloc arena: with the forward, backward and optimizer
/// each handed to whichever worker took them, glibc's per-thread arenas each kept a step's worth
/// of freed memory, and the checkpoints' serialization buffers came from yet another: a ResNet18
/// ACT's training at 120x160 peaked at 734-756 MB that way, at 460-471 MB this way
/// (`scripts/bench/train_memory.sh`, docs/performance.md). Being on a worker already, the
/// loop's parallel passes fork and join there without being handed over. The loop waits on the
/// loader's threads and on the MPI job, neither of which uses the pool.
pub fn fit<M: TrainableModel>(exp: &Experiment, ds: Arc<LeRobotDataset>, train_rows: &[usize], held_rows: &[usize], norm: &Normalizer, f: &Features, model: M, opts: &TrainOptions) -> Result<(M, TrainOutcome)> {
    crate::on_pool(|| fit_here(exp, ds, train_rows, held_rows, norm, f, model, opts))
}

/// [`fit`] on the calling thread: a pool worker, for its passes to fork and join in place.
#[allow(clippy::too_many_arguments)]
fn fit_here<M: TrainableModel>(exp: &Experiment, ds: Arc<LeRobotDataset>, train_rows: &[usize], held_rows: &[usize], norm: &Normalizer, f: &Features, mut model: M, opts: &TrainOptions) -> Result<(M, TrainOutcome)> {
    let t = &exp.train;
    let device: Device = crate::training_device();
    let run_dir = &opts.run_dir;
    // A data-parallel job: every rank trains the same model on its share of each step's batch;
    // rank 0 alone writes the run folder and evaluates.
    let world = mimic_core::dist::world();
    let (rank, ranks) = (world.rank(), world.size());
    let root = rank == 0;
    let metrics_path = run_dir.join("metrics.jsonl");
    let Optimizer::AdamW(o) = &t.optimizer;
    // Clipping sets the optimizer's gradient scale instead of rewriting the gradients.
    let adamw = crate::optim::FusedAdamW::new(o.betas.0 as f32, o.betas.1 as f32, o.eps as f32, o.weight_decay as f32);
    let grad_scale = adamw.grad_scale();
    let make_optim = || adamw.clone().init();
    let mut optim = make_optim();
    model = number_params(model);
    let mut state = TrainState { step: 0, best_held_out_loss: None, last_loss: f32::NAN };
    let mut resumed = None;
    let mut average: Option<WeightAverage> = None;
    if let Some(resume) = &opts.resume {
        // A run folder killed before its first checkpoint starts again at step 0 from its saved
        // config and statistics; a checkpoint folder named explicitly must hold one.
        let no_checkpoint_yet = resume == run_dir && latest_checkpoint(run_dir).is_none() && !run_dir.join("best").join(WEIGHTS).is_file();
        if no_checkpoint_yet {
            tracing::warn!("{}: no checkpoint was written yet; starting again at step 0", run_dir.display());
        } else {
            let ckpt = resolve_checkpoint(resume, false)?;
            if let Some(decay) = t.ema_decay {
                // The average is the checkpoint's policy; the optimizer goes on from the weights
                // it trained.
                let trained = ckpt.join(TRAINING_WEIGHTS);
                if !trained.is_file() {
                    return Err(PoliciesError::file(
                        &trained,
                        "missing: a run with train.ema_decay keeps the weights it trains here, beside the averaged model.safetensors, and this checkpoint has none",
                    ));
                }
                average = Some(WeightAverage::new(&load_weights(model.clone(), &ckpt.join(WEIGHTS))?, decay));
                model = load_weights(model, &trained)?;
            } else {
                model = load_weights(model, &ckpt.join(WEIGHTS))?;
            }
            optim = load_optimizer(make_optim(), &ckpt.join(OPTIMIZER))?;
            state = read_train_state(&ckpt)?;
            let snapshot = ckpt.join("metrics.jsonl");
            if root && snapshot.is_file() && snapshot != metrics_path {
                let text = std::fs::read(&snapshot).map_err(|e| PoliciesError::file(&snapshot, e))?;
                write_atomic(&metrics_path, &text)?;
            }
            tracing::info!("resuming {} at step {}", ckpt.display(), state.step);
        }
        if state.step > t.steps {
            return Err(PoliciesError::Config(format!(
                "{}: the run is at step {}, past train.steps = {}; resume with train.steps of at least {}",
                run_dir.display(),
                state.step,
                t.steps,
                state.step
            )));
        }
        if root {
            truncate_metrics(&metrics_path, state.step)?;
        }
        let changed = opts.resume_changes.clone().unwrap_or_else(|| json!({}));
        // A resume that changes the config (a longer run, another cadence) is a row of the
        // run's history and the run's config from now on; a plain resume continues the same
        // curve and adds nothing.
        if root && changed.as_object().is_some_and(|c| !c.is_empty()) {
            write_atomic(&run_dir.join("config.toml"), exp.to_toml().as_bytes())?;
            append_metrics(&metrics_path, &json!({"step": state.step, "resumed": true, "changed": changed}))?;
            tracing::info!("resuming {} at step {} with {changed} (written into config.toml and metrics.jsonl)", run_dir.display(), state.step);
            if changed.get("train.steps").is_some() && matches!(t.schedule, Schedule::WarmupCosine { .. }) {
                tracing::warn!("the cosine schedule now spans the new train.steps; the steps before {} followed the old one", state.step);
            }
        }
        resumed = Some(json!({"from_step": state.step, "changed": changed}));
    }

    // TensorBoard: rank 0 logs every metrics.jsonl row into RUN/tb/ as the run goes; a resumed
    // run's file tells TensorBoard to drop what the interrupted one logged past the checkpoint.
    let mut events = (root && t.tensorboard).then(|| mimic_core::tfevents::EventLog::create(&run_dir.join("tb"), resumed.as_ref().map(|_| state.step)));
    materialize(&model);
    // Rank 0 alone keeps the average: it alone evaluates and writes checkpoints.
    let mut average = match t.ema_decay {
        Some(decay) if root => Some(average.take().unwrap_or_else(|| WeightAverage::new(&model, decay))),
        _ => None,
    };
    let bs = t.batch_size.min(train_rows.len()).max(1);
    if ranks > bs {
        return Err(PoliciesError::Config(format!("train.batch_size is {bs} rows per step, fewer than the job's {ranks} ranks: each rank needs at least one row; raise train.batch_size or launch fewer ranks")));
    }
    // This rank's rows of every global batch (the same rule on every rank, crate::shard).
    let part = mimic_core::dist::shard(bs, rank, ranks);
    let local = part.len();
    let shard = (ranks > 1).then_some(crate::shard::BatchShard { offset: part.start, local, global: bs });
    let weight = local as f32 / bs as f32;
    if ranks > 1 {
        // Every rank must start from the same weights and step (same config, data, checkpoint).
        let mine = [model_fingerprint(&model).to_le_bytes(), state.step.to_le_bytes()].concat();
        let all = world.gather(&mine);
        if let Some(r) = all.iter().position(|b| *b != mine) {
            return Err(PoliciesError::Config(format!(
                "rank {r} of the job starts from other weights or another step than rank 0: every rank must read the same config, dataset and checkpoint"
            )));
        }
        if root {
            tracing::info!("data-parallel training on {ranks} ranks: {bs} rows per step, rank 0 computes {local}");
        }
    }
    let cfg = LoaderConfig {
        batch_size: bs,
        chunk: f.chunk,
        image_size: exp.dataset.image_size.map(|s| (s.height, s.width)),
        images: !f.cameras.is_empty(),
        shuffle: true,
        seed: exp.run.seed,
        workers: opts.workers.max(1),
        prefetch: 4,
        drop_last: true,
    };
    if train_rows.is_empty() {
        return Err(PoliciesError::Config(format!("{}: no training rows (check dataset.held_out_*)", ds.root().display())));
    }
    let per_epoch = (train_rows.len() / bs).max(1) as u64;
    let groups: Vec<(ParamGroup, f64)> = t.lr_groups.iter().map(|(p, lr)| (ParamGroup::from_predicate(p.clone()), *lr)).collect();

    let bar = if opts.progress && root {
        let pb = indicatif::ProgressBar::new(t.steps);
        pb.set_style(
            indicatif::ProgressStyle::with_template("{bar:30} {pos}/{len} steps  {msg}  [{elapsed_precise} < {eta_precise}]")
                .unwrap_or_else(|_| indicatif::ProgressStyle::default_bar()),
        );
        pb.set_position(state.step);
        pb
    } else {
        indicatif::ProgressBar::hidden()
    };

    let start = Instant::now();
    let first_step = state.step;
    let mut last_ckpt = PathBuf::new();
    let mut window = (Instant::now(), state.step);
    // Seconds spent packing, all-reducing and unpacking gradients in the current log window.
    let mut reduce_s = 0f64;
    let mut interrupted = false;
    let mut loader: Option<(u64, Loader)> = None;
    while state.step < t.steps {
        let step = state.step;
        let (epoch, idx) = (step / per_epoch, step % per_epoch);
        if loader.as_ref().is_none_or(|(e, _)| *e != epoch) {
            let order = epoch_order(train_rows, &cfg, epoch);
            // The rest of the epoch's batches, each cut to this rank's rows.
            let rows: Vec<usize> = (idx as usize..per_epoch as usize).flat_map(|k| order[(k * bs + part.start).min(order.len())..(k * bs + part.end).min(order.len())].iter().copied()).collect();
            let plain = LoaderConfig { shuffle: false, drop_last: true, batch_size: local, ..cfg.clone() };
            loader = Some((epoch, Loader::epoch(ds.clone(), &rows, epoch, &plain)));
        }
        let batch = match loader.as_mut().and_then(|(_, l)| l.next()) {
            Some(b) => b?,
            None => return Err(PoliciesError::Config(format!("the loader ran dry at step {step}"))),
        };
        let mut batch = batch;
        // The shifts draw from their own stream of the step seed: the model's randomness is
        // the same with and without them.
        crate::augment::random_shift(&mut batch, t.augment_shift, step_seed(exp.run.seed, step) ^ 0xA5A5_1F0F_3C3C_9696, part.start);
        let tb = to_tensors(&batch, norm, f, &device)?;
        let seed = step_seed(exp.run.seed, step);
        device.seed(seed);
        // Dropout seeds come from the CPU's generator off flex (the device itself on flex).
        crate::draw_device(&device).seed(seed);
        let mut rng = SplitMix64::new(seed);
        let (total, mut parts, mut value) = crate::shard::with_shard(shard, || {
            let terms = model.loss(&tb, &mut rng);
            let value = terms.total.clone().try_into_scalar::<f32>()?;
            let parts = terms
                .parts
                .into_iter()
                .map(|(name, t)| t.try_into_scalar::<f32>().map(|v| (name, v)))
                .collect::<std::result::Result<Vec<(&'static str, f32)>, _>>()?;
            Ok((terms.total, parts, value))
        })
        .map_err(|e: burn::tensor::TensorReadError| PoliciesError::device(&device, format!("at training step {step}"), e))?;
        let mut grads = GradientsParams::from_grads(total.backward(), &model);
        let mut stop = opts.interrupt.load(Ordering::SeqCst);
        if ranks > 1 {
            // The whole batch's mean gradient and loss on every rank; any rank's interrupt
            // stops all of them after this step.
            let mut extra: Vec<f32> = std::iter::once(value * weight).chain(parts.iter().map(|p| p.1 * weight)).chain([f32::from(u8::from(stop))]).collect();
            let t0 = Instant::now();
            grads = all_reduce_gradients(&model, grads, weight, &mut extra, world);
            reduce_s += t0.elapsed().as_secs_f64();
            value = extra[0];
            for (p, v) in parts.iter_mut().zip(&extra[1..]) {
                p.1 = *v;
            }
            stop = extra.last().is_some_and(|f| *f > 0.0);
        }
        if !value.is_finite() {
            bar.abandon();
            let kept = if last_ckpt.as_os_str().is_empty() { String::from(": none was written yet") } else { format!(": {}", last_ckpt.display()) };
            if root {
                let _ = append_metrics(&metrics_path, &json!({"step": step + 1, "diverged": true, "loss": value.to_string()}));
            }
            return Err(PoliciesError::Diverged { step: step + 1, value, kept });
        }
        let lr = learning_rate(&t.schedule, o.lr, step, t.steps);
        let mut sched = ModuleLrScheduler::new(FixedLr(lr));
        for (g, glr) in &groups {
            sched = sched.with_group(g.clone(), FixedLr(learning_rate(&t.schedule, *glr, step, t.steps)));
        }
        let (grad_norm, factor) = global_norm_factor(&model, &grads, t.grad_clip_norm);
        grad_scale.set(factor);
        model = optim.step(sched.step(), model, grads);
        state.step += 1;
        state.last_loss = value;
        if let Some(avg) = average.as_mut() {
            avg.update(&model, state.step);
        }
        // Tests kill a training process (or one rank of a job) here, between two steps.
        mimic_core::fsutil::fault("train.step").map_err(|e| PoliciesError::Config(format!("step {}: {e}", state.step)))?;
        bar.set_position(state.step);

        let done = state.step == t.steps;
        if root && (state.step % t.log_every == 0 || done) {
            let dt = window.0.elapsed().as_secs_f64().max(1e-9);
            let window_steps = (state.step - window.1) as f64;
            let sps = window_steps / dt;
            window = (Instant::now(), state.step);
            let mut row = json!({"step": state.step, "loss": value, "lr": lr, "grad_norm": grad_norm, "steps_per_s": sps, "samples_per_s": sps * bs as f64, "elapsed_s": start.elapsed().as_secs_f64()});
            for (name, part) in &parts {
                row[*name] = json!(part);
            }
            if ranks > 1 {
                // Time per step in the gradient exchange (packing, all-reduce, unpacking), and
                // its share of the step, over this log window.
                row["ranks"] = json!(ranks);
                row["allreduce_ms"] = json!(1e3 * reduce_s / window_steps.max(1.0));
                row["allreduce_share"] = json!(reduce_s / dt);
            }
            reduce_s = 0.0;
            log_row(&metrics_path, events.as_mut(), &row)?;
            bar.set_message(format!("loss {value:.4}  lr {lr:.2e}  {sps:.1} steps/s"));
            if !opts.progress {
                tracing::info!("step {}/{}: loss {value:.5}, lr {lr:.3e}, {sps:.1} steps/s", state.step, t.steps);
            }
        }
        let interrupt = stop || opts.stop_after.is_some_and(|s| state.step >= s);
        let evaluate = root && (t.eval_every.is_some_and(|e| state.step % e == 0) || (done && t.eval_every.is_some()));
        let save = root && (state.step % t.checkpoint_every == 0 || done || interrupt);
        // With a weight average, the average is what is evaluated and saved as the policy.
        let averaged = average.as_ref().filter(|_| evaluate || save).map(|a| a.apply(model.clone()));
        let (policy, trained) = match &averaged {
            Some(a) => (a, Some(&model)),
            None => (&model, None),
        };
        if evaluate {
            if let Some(h) = held_out_loss(policy, &ds, held_rows, &cfg, norm, f)? {
                log_row(&metrics_path, events.as_mut(), &json!({"step": state.step, "held_out_loss": h}))?;
                if state.best_held_out_loss.is_none_or(|b| h < b) {
                    state.best_held_out_loss = Some(h);
                    write_checkpoint(&run_dir.join("best"), policy, trained, &optim, &state, run_dir)
                        .map_err(|e| checkpoint_write_error(e, &format!("the best checkpoint (step {})", state.step), run_dir))?;
                }
            }
        }
        if save {
            last_ckpt = run_dir.join("checkpoints").join(format!("step_{:08}", state.step));
            write_checkpoint(&last_ckpt, policy, trained, &optim, &state, run_dir)
                .map_err(|e| checkpoint_write_error(e, &format!("checkpoint step {}", state.step), run_dir))?;
            prune(&run_dir.join("checkpoints"), t.keep_last);
            crate::plot::loss_plot(&metrics_path, &run_dir.join("loss.svg"));
        }
        if interrupt && !done {
            interrupted = true;
            bar.abandon_with_message(format!("interrupted at step {}; checkpoint {}", state.step, last_ckpt.display()));
            break;
        }
    }
    bar.finish_and_clear();
    let seconds = start.elapsed().as_secs_f64();
    let steps = state.step - first_step;
    // The trained policy: the average where there is one.
    if let Some(avg) = &average {
        model = avg.apply(model);
    }
    Ok((
        model,
        TrainOutcome {
            steps: state.step,
            interrupted,
            last_loss: state.last_loss,
            best_held_out_loss: state.best_held_out_loss,
            seconds,
            steps_per_second: steps as f64 / seconds.max(1e-9),
            last_checkpoint: last_ckpt,
            resumed,
        },
    ))
}

/// Removes all but the newest `keep` step folders.
fn prune(dir: &Path, keep: usize) {
    let mut steps: Vec<PathBuf> = std::fs::read_dir(dir)
        .map(|d| d.filter_map(|e| e.ok().map(|e| e.path())).filter(|p| p.file_name().is_some_and(|n| n.to_string_lossy().starts_with("step_"))).collect())
        .unwrap_or_default();
    steps.sort();
    let n = steps.len().saturating_sub(keep);
    for p in steps.into_iter().take(n) {
        let _ = std::fs::remove_dir_all(p);
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use burn::nn::LinearConfig;
    use burn::tensor::TensorData;

    /// A damaged optimizer state is an error in words naming the file, without burn's Debug
    /// wrappers (`Io("...")`) or its "Record I/O error" prefix.
    #[test]
    fn damaged_optimizer_state_is_an_error_in_words() {
        let dir = tempfile::tempdir().expect("tempdir");
        let path = dir.path().join(OPTIMIZER);
        let optim = || crate::optim::FusedAdamW::new(0.9, 0.999, 1e-8, 0.01).init();
        for bytes in [&b"not an optimizer state at all"[..], &[0xFF; 64][..]] {
            std::fs::write(&path, bytes).expect("write");
            let e = load_optimizer(optim(), &path).map(|_| ()).unwrap_err().to_string();
            let prefix = format!("{}: cannot read the optimizer state: ", path.display());
            assert!(e.starts_with(&prefix), "{e}");
            for wrapper in ["Io(", "Validation(", "Record I/O error", "\\\""] {
                assert!(!e.contains(wrapper), "a Debug wrapper `{wrapper}` in: {e}");
            }
            assert!(e.len() > prefix.len(), "a reason follows: {e}");
        }
        std::fs::write(&path, b"").expect("write");
        assert_eq!(load_optimizer(optim(), &path).map(|_| ()).unwrap_err().to_string(), format!("{}: empty optimizer state", path.display()));
    }

    /// The average starts at the model's weights, moves by `1 - d` towards the new weights with
    /// `d = min(decay, (1 + n) / (10 + n))`, and is put back into a model with the same shapes.
    #[test]
    fn weight_average_moves_by_its_decay() {
        let device = crate::inference_device();
        let set = |w: [[f32; 1]; 2], b: f32| {
            let weight = Tensor::<2>::from_data(TensorData::from(w), &device);
            let bias = Tensor::<1>::from_data(TensorData::from([b]), &device);
            burn::nn::Linear { weight: Param::from_tensor(weight), bias: Some(Param::from_tensor(bias)) }
        };
        let mut avg = WeightAverage::new(&set([[1.0], [2.0]], 4.0), 0.5);
        assert!((avg.decay_at(1) - 2.0 / 11.0).abs() < 1e-12 && avg.decay_at(100) == 0.5);
        avg.update(&set([[3.0], [-2.0]], 0.0), 1);
        let d = 2.0f32 / 11.0;
        let out = avg.apply(set([[0.0], [0.0]], 0.0));
        let w = out.weight.val().into_data().try_to_vec::<f32>().expect("f32");
        let b = out.bias.as_ref().expect("bias").val().into_data().try_to_vec::<f32>().expect("f32");
        let near = |x: f32, y: f32| (x - y).abs() < 1e-6;
        assert!(near(w[0], d + 3.0 * (1.0 - d)) && near(w[1], 2.0 * d - 2.0 * (1.0 - d)), "{w:?}");
        assert!(near(b[0], 4.0 * d), "{b:?}");
        avg.update(&set([[3.0], [-2.0]], 0.0), 100);
        let w2 = avg.apply(set([[0.0], [0.0]], 0.0)).weight.val().into_data().try_to_vec::<f32>().expect("f32");
        assert!(near(w2[0], 0.5 * w[0] + 1.5), "{w2:?}");
    }

    /// The global norm runs over every parameter's gradient; the factor clips it to the limit
    /// and is 1 within it or without one.
    #[test]
    fn global_norm_and_clipping_factor() {
        let device = crate::training_device();
        let layer = LinearConfig::new(2, 1).init(&device);
        // loss = sum(x @ w + b) over one row x = [3, 4]: dL/dw = [3, 4], dL/db = 1.
        let x = Tensor::<2>::from_data(TensorData::from([[3.0f32, 4.0]]), &device);
        let grads = GradientsParams::from_grads(layer.forward(x).sum().backward(), &layer);
        let norm = (9.0f32 + 16.0 + 1.0).sqrt();
        let (n, f) = global_norm_factor(&layer, &grads, Some(1.0));
        assert!((n - norm).abs() < 1e-5, "norm {n}, expected {norm}");
        assert!((f - 1.0 / (norm + 1e-6)).abs() < 1e-6, "factor {f}");
        assert_eq!(global_norm_factor(&layer, &grads, Some(10.0)).1, 1.0, "within the limit");
        assert_eq!(global_norm_factor(&layer, &grads, None).1, 1.0, "no limit");
    }
}
