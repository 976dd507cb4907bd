//! The checked experiment config, and the validation that produces it from the raw one.

use std::path::PathBuf;

use super::limits::{self, MAX_BASES, MAX_CAMERAS, MAX_CHUNK_SIZE, MAX_COMPONENTS, MAX_LAYERS, MAX_SAMPLES, MAX_WIDTH};
use super::raw::{RawExperiment, RawOptimizer, RawPolicy, RawSchedule};

/// A validation failure: the dotted key path and the reason.
pub(super) type Invalid = (String, String);

fn invalid(key: &str, reason: impl Into<String>) -> Invalid {
    (key.to_string(), reason.into())
}

/// A validated experiment. Built only by [`super::load`] or [`super::parse`].
#[derive(Debug, Clone, PartialEq)]
pub struct Experiment {
    /// `[run]`
    pub run: Run,
    /// `[dataset]`
    pub dataset: Dataset,
    /// `[policy]`
    pub policy: PolicyConfig,
    /// `[train]`
    pub train: Train,
    /// `[eval]`
    pub eval: Eval,
    resolved: RawExperiment,
}

impl Experiment {
    /// The resolved config (defaults filled, overrides applied) as TOML: what is saved with a run.
    /// Parsing it again gives the same experiment.
    pub fn to_toml(&self) -> String {
        // Serializing plain data structs into TOML cannot fail.
        toml::to_string(&self.resolved).unwrap_or_else(|e| format!("# cannot serialize: {e}\n"))
    }

    /// The resolved raw config.
    pub fn resolved(&self) -> &RawExperiment {
        &self.resolved
    }

    /// The run's own folder: `output_dir/name`.
    pub fn run_dir(&self) -> PathBuf {
        self.run.output_dir.join(&self.run.name)
    }
}

/// `[run]`
#[derive(Debug, Clone, PartialEq)]
pub struct Run {
    /// Run name (a single path component).
    pub name: String,
    /// Seed of the run.
    pub seed: u64,
    /// Where run folders go.
    pub output_dir: PathBuf,
    /// Compute device.
    pub device: Device,
}

/// Where tensors live (`run.device`, `--device`).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Device {
    /// burn's `flex` CPU backend: `cpu`.
    Cpu,
    /// An NVIDIA GPU by index through burn's CUDA backend: `cuda` (index 0) or `cuda:N`.
    Cuda(usize),
    /// burn's wgpu backend on the best adapter wgpu finds: `wgpu`.
    Wgpu,
    /// burn's wgpu backend held to Vulkan: `vulkan`.
    Vulkan,
}

impl Device {
    /// Reads `cpu`, `cuda`, `cuda:N`, `wgpu` or `vulkan`. Whether this build can open the
    /// device is the tool's question, not the config's.
    pub fn parse(s: &str) -> Result<Self, String> {
        match s.trim() {
            "cpu" => Ok(Self::Cpu),
            "cuda" => Ok(Self::Cuda(0)),
            "wgpu" => Ok(Self::Wgpu),
            "vulkan" => Ok(Self::Vulkan),
            other => match other.strip_prefix("cuda:").map(str::parse::<usize>) {
                Some(Ok(i)) => Ok(Self::Cuda(i)),
                _ => Err(format!("unknown device `{other}`, expected `cpu`, `cuda`, `cuda:N`, `wgpu` or `vulkan`")),
            },
        }
    }

    /// The name [`Device::parse`] reads.
    pub fn name(&self) -> String {
        match self {
            Self::Cpu => "cpu".into(),
            Self::Cuda(i) => format!("cuda:{i}"),
            Self::Wgpu => "wgpu".into(),
            Self::Vulkan => "vulkan".into(),
        }
    }
}

/// `[dataset]`
#[derive(Debug, Clone, PartialEq)]
pub struct Dataset {
    /// Dataset root.
    pub path: PathBuf,
    /// Which episodes train and which are held out.
    pub split: EpisodeSplit,
    /// Resize target for camera images.
    pub image_size: Option<ImageSize>,
}

/// Image size, height first as in CHW tensors.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct ImageSize {
    /// Rows.
    pub height: u32,
    /// Columns.
    pub width: u32,
}

/// The episode-level split between training and held-out evaluation.
#[derive(Debug, Clone, PartialEq)]
pub enum EpisodeSplit {
    /// The last `ceil(fraction * episodes)` episodes by index are held out.
    HeldOutFraction(f64),
    /// Explicit lists; `train: None` means every episode not held out.
    Explicit {
        /// Training episodes.
        train: Option<Vec<u64>>,
        /// Held-out episodes.
        held_out: Vec<u64>,
    },
}

/// `[policy]`
#[derive(Debug, Clone, PartialEq)]
pub enum PolicyConfig {
    /// `type = "bc"`
    Bc(BcPolicy),
    /// `type = "ibc"`
    Ibc(IbcPolicy),
    /// `type = "act"`
    Act(ActPolicy),
    /// `type = "promp"`
    Promp(PrompPolicy),
    /// `type = "dmp"`
    Dmp(DmpPolicy),
}

/// DMP policy hyperparameters.
#[derive(Debug, Clone, PartialEq)]
pub struct DmpPolicy {
    /// Bases per action dimension.
    pub n_weights: usize,
    /// Adapt the goal to the objects.
    pub adapt_goal: bool,
}

/// ProMP policy hyperparameters.
#[derive(Debug, Clone, PartialEq)]
pub struct PrompPolicy {
    /// Bases per action dimension.
    pub n_basis: usize,
    /// Ridge coefficient.
    pub ridge: f64,
    /// Condition on the objects' initial positions.
    pub object_context: bool,
    /// Mixture components (1: one ProMP; 0: chosen by BIC).
    pub components: usize,
    /// `mean` or `stochastic_feedback`.
    pub control: String,
    /// Steps ahead the feedback law aims at.
    pub feedback_horizon: usize,
    /// Diagonal loading of the state covariance before the feedback law inverts it.
    pub feedback_reg: f64,
}

impl PolicyConfig {
    /// The `type` name as written in configs.
    pub fn type_name(&self) -> &'static str {
        match self {
            PolicyConfig::Bc(_) => "bc",
            PolicyConfig::Ibc(_) => "ibc",
            PolicyConfig::Act(_) => "act",
            PolicyConfig::Promp(_) => "promp",
            PolicyConfig::Dmp(_) => "dmp",
        }
    }
}

/// Explicit BC hyperparameters.
#[derive(Debug, Clone, PartialEq)]
pub struct BcPolicy {
    /// Hidden widths (empty: linear policy).
    pub hidden: Vec<usize>,
    /// Hidden activation.
    pub activation: Activation,
    /// Regression loss.
    pub loss: RegressionLoss,
    /// Whether the environment state is an input.
    pub use_environment_state: bool,
    /// Actions per query.
    pub chunk_size: usize,
    /// The output head.
    pub head: BcHead,
    /// Actions executed per query (`<= chunk_size`).
    pub n_action_steps: usize,
    /// Temporal ensembling coefficient (then `n_action_steps == 1`).
    pub temporal_ensemble_coeff: Option<f64>,
    /// Dropout after hidden layers.
    pub dropout: f64,
    /// Cameras through the CNN trunk.
    pub cameras: Vec<String>,
    /// Image trunk: `cnn`, `resnet18`, `resnet34`, `resnet10` or `small`.
    pub trunk: String,
}

/// The output head of explicit BC.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum BcHead {
    /// Point prediction trained with the regression loss.
    Deterministic,
    /// Diagonal Gaussian trained by negative log-likelihood.
    Gaussian,
    /// Mixture of this many diagonal Gaussians trained by negative log-likelihood.
    Mixture(usize),
}

/// How an energy model picks its action.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum IbcInference {
    /// Derivative-free optimization: sample, score, resample by softmax(-E), perturb, shrink.
    Dfo {
        /// Samples.
        samples: usize,
        /// Iterations.
        iterations: usize,
        /// Initial std (fraction of the range).
        noise: f64,
        /// Std factor per iteration.
        shrink: f64,
    },
    /// Langevin MCMC on the energy.
    Langevin {
        /// Steps.
        steps: usize,
        /// Chains.
        samples: usize,
        /// First step size.
        step_start: f64,
        /// Last step size.
        step_end: f64,
        /// Noise scale.
        noise: f64,
        /// Per-step change clip (fraction of the range).
        delta_clip: f64,
    },
}

/// ACT hyperparameters.
#[derive(Debug, Clone, PartialEq)]
pub struct ActPolicy {
    /// Camera names.
    pub cameras: Vec<String>,
    /// Environment state token.
    pub use_environment_state: bool,
    /// Chunk length.
    pub chunk_size: usize,
    /// Actions executed per query.
    pub n_action_steps: usize,
    /// Temporal ensembling coefficient.
    pub temporal_ensemble_coeff: Option<f64>,
    /// `resnet18`, `resnet34`, `resnet10` or `small`.
    pub backbone: String,
    /// `frozen_batch_norm` or `group_norm`.
    pub backbone_norm: String,
    /// Width.
    pub dim_model: usize,
    /// Heads.
    pub n_heads: usize,
    /// Feed-forward width.
    pub dim_feedforward: usize,
    /// Encoder layers.
    pub n_encoder_layers: usize,
    /// Decoder layers.
    pub n_decoder_layers: usize,
    /// VAE encoder layers.
    pub n_vae_encoder_layers: usize,
    /// Latent width.
    pub latent_dim: usize,
    /// CVAE on.
    pub use_vae: bool,
    /// Dropout.
    pub dropout: f64,
    /// KL weight.
    pub kl_weight: f64,
    /// Pre-norm.
    pub pre_norm: bool,
}

/// Implicit BC hyperparameters.
#[derive(Debug, Clone, PartialEq)]
pub struct IbcPolicy {
    /// MLP width.
    pub width: usize,
    /// Residual blocks.
    pub blocks: usize,
    /// Dropout.
    pub dropout: f64,
    /// Whether the environment state is an input.
    pub use_environment_state: bool,
    /// Counter-examples per sample.
    pub counter_examples: usize,
    /// InfoNCE temperature.
    pub temperature: f64,
    /// Fraction of local counter-examples.
    pub local_fraction: f64,
    /// Their std (fraction of the range).
    pub local_noise: f64,
    /// Bounds widening (fraction of the range).
    pub bounds_margin: f64,
    /// Inference.
    pub inference: IbcInference,
    /// Langevin refinement of the training counter-examples (absent: uniform ones).
    pub train_langevin: Option<LangevinSchedule>,
    /// Weight of the gradient penalty (0: off).
    pub gradient_penalty: f64,
    /// Its margin on `|dE/da|_inf`.
    pub gradient_margin: f64,
    /// Spectrally normalized linear layers.
    pub spectral_norm: bool,
}

/// A Langevin MCMC schedule: `steps` updates `a -= clip(lr (0.5 dE/da + noise w))`, `w` standard
/// normal, `lr` decaying polynomially (power 2) from `step_start` to `step_end`, the update
/// clipped to `delta_clip` of each dimension's range.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct LangevinSchedule {
    /// Updates.
    pub steps: usize,
    /// First step size.
    pub step_start: f64,
    /// Last step size.
    pub step_end: f64,
    /// Noise scale.
    pub noise: f64,
    /// Largest update, as a fraction of the range.
    pub delta_clip: f64,
}

/// Hidden-layer nonlinearity.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Activation {
    /// max(0, x)
    Relu,
    /// Gaussian error linear unit.
    Gelu,
    /// x * tanh(softplus(x))
    Mish,
}

/// Regression loss of explicit BC.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum RegressionLoss {
    /// Mean squared error.
    Mse,
    /// Mean absolute error.
    L1,
}

/// `[train]`
#[derive(Debug, Clone, PartialEq)]
pub struct Train {
    /// Optimizer steps.
    pub steps: u64,
    /// Samples per step.
    pub batch_size: usize,
    /// Global-norm gradient clipping.
    pub grad_clip_norm: Option<f64>,
    /// Steps between log lines.
    pub log_every: u64,
    /// Steps between checkpoints.
    pub checkpoint_every: u64,
    /// Steps between held-out evaluations; `None` disables them.
    pub eval_every: Option<u64>,
    /// Latest checkpoints kept.
    pub keep_last: usize,
    /// Random-shift augmentation of camera images, in pixels (0: off).
    pub augment_shift: usize,
    /// The decay of the weights' exponential moving average (`None`: off); the checkpoints hold
    /// the average.
    pub ema_decay: Option<f64>,
    /// TensorBoard event files in `RUN/tb/`.
    pub tensorboard: bool,
    /// The optimizer.
    pub optimizer: Optimizer,
    /// Parameter groups with their own peak learning rate: `(path part, lr)`.
    pub lr_groups: Vec<(String, f64)>,
    /// The learning-rate schedule.
    pub schedule: Schedule,
}

/// The optimizer and its settings.
#[derive(Debug, Clone, PartialEq)]
pub enum Optimizer {
    /// AdamW.
    AdamW(AdamW),
}

/// AdamW settings.
#[derive(Debug, Clone, PartialEq)]
pub struct AdamW {
    /// Peak learning rate.
    pub lr: f64,
    /// Decoupled weight decay.
    pub weight_decay: f64,
    /// First and second moment decay.
    pub betas: (f64, f64),
    /// Denominator epsilon.
    pub eps: f64,
}

/// Learning rate as a function of the step.
#[derive(Debug, Clone, PartialEq)]
pub enum Schedule {
    /// Always the optimizer's lr.
    Constant,
    /// Linear warmup, then cosine decay to `min_lr`.
    WarmupCosine {
        /// Warmup steps.
        warmup_steps: u64,
        /// Final learning rate.
        min_lr: f64,
    },
}

impl Schedule {
    /// Learning rate at `step` (0-based) of `total` steps with peak `lr`.
    pub fn lr_at(&self, lr: f64, step: u64, total: u64) -> f64 {
        match *self {
            Schedule::Constant => lr,
            Schedule::WarmupCosine {
                warmup_steps,
                min_lr,
            } => {
                if step < warmup_steps {
                    lr * (step + 1) as f64 / warmup_steps as f64
                } else {
                    let span = total.saturating_sub(warmup_steps).max(1) as f64;
                    let t = ((step - warmup_steps) as f64 / span).min(1.0);
                    min_lr + 0.5 * (lr - min_lr) * (1.0 + (std::f64::consts::PI * t).cos())
                }
            }
        }
    }
}

/// `[eval]`
#[derive(Debug, Clone, PartialEq)]
pub struct Eval {
    /// Closed-loop episodes.
    pub episodes: usize,
    /// First evaluation seed.
    pub seed: u64,
    /// Parallel episodes.
    pub workers: usize,
    /// Episode length override.
    pub max_steps: Option<u64>,
    /// Held-out episodes plotted offline.
    pub plot_episodes: usize,
}

fn positive(key: &str, v: i64) -> Result<u64, Invalid> {
    if v > 0 {
        Ok(v as u64)
    } else {
        Err(invalid(key, format!("must be greater than 0 (got {v})")))
    }
}

/// A size that allocates: greater than 0 and at most `max` (a bound of [`limits`]).
fn size(key: &str, v: i64, max: usize) -> Result<usize, Invalid> {
    let v = positive(key, v)?;
    let v = usize::try_from(v).map_err(|_| invalid(key, format!("{v} is above the largest supported {max}")))?;
    limits::at_most(v, max).map_err(|reason| invalid(key, reason))
}

/// A count that may be 0 and is at most `max`.
fn count(key: &str, v: i64, max: usize) -> Result<usize, Invalid> {
    let v = non_negative(key, v)?;
    let v = usize::try_from(v).map_err(|_| invalid(key, format!("{v} is above the largest supported {max}")))?;
    limits::at_most(v, max).map_err(|reason| invalid(key, reason))
}

fn cameras(key: &str, cameras: &[String]) -> Result<Vec<String>, Invalid> {
    limits::at_most(cameras.len(), MAX_CAMERAS).map_err(|r| invalid(key, format!("{r} cameras")))?;
    Ok(cameras.to_vec())
}

fn non_negative(key: &str, v: i64) -> Result<u64, Invalid> {
    u64::try_from(v).map_err(|_| invalid(key, format!("must not be negative (got {v})")))
}

fn finite_positive(key: &str, v: f64) -> Result<f64, Invalid> {
    if v.is_finite() && v > 0.0 {
        Ok(v)
    } else {
        Err(invalid(key, format!("must be a finite number greater than 0 (got {v})")))
    }
}

fn finite_non_negative(key: &str, v: f64) -> Result<f64, Invalid> {
    if v.is_finite() && v >= 0.0 {
        Ok(v)
    } else {
        Err(invalid(key, format!("must be a finite number >= 0 (got {v})")))
    }
}

/// `n_action_steps` of a chunked policy: at most the chunk, 1 with temporal ensembling.
fn chunk_execution(chunk_size: usize, n_action_steps: Option<i64>, coeff: Option<f64>) -> Result<usize, Invalid> {
    let n = match n_action_steps {
        None if coeff.is_some() => 1,
        None => chunk_size,
        Some(n) => {
            let n = positive("policy.n_action_steps", n)? as usize;
            if n > chunk_size {
                return Err(invalid("policy.n_action_steps", format!("must not exceed policy.chunk_size ({n} > {chunk_size})")));
            }
            n
        }
    };
    if let Some(m) = coeff {
        finite_non_negative("policy.temporal_ensemble_coeff", m)?;
        if n != 1 {
            return Err(invalid("policy.temporal_ensemble_coeff", format!("needs policy.n_action_steps = 1 (got {n})")));
        }
    }
    Ok(n)
}

fn probability(key: &str, v: f64) -> Result<f64, Invalid> {
    if (0.0..1.0).contains(&v) {
        Ok(v)
    } else {
        Err(invalid(key, format!("must be in [0, 1) (got {v})")))
    }
}

fn one_of<T: Copy>(key: &str, v: &str, choices: &[(&str, T)]) -> Result<T, Invalid> {
    choices
        .iter()
        .find(|(name, _)| *name == v)
        .map(|(_, t)| *t)
        .ok_or_else(|| {
            let names: Vec<String> = choices.iter().map(|(n, _)| format!("`{n}`")).collect();
            invalid(key, format!("unknown value `{v}`, expected one of {}", names.join(", ")))
        })
}

fn episode_list(key: &str, v: &[u64]) -> Result<Vec<u64>, Invalid> {
    let mut seen = std::collections::BTreeSet::new();
    for e in v {
        if !seen.insert(*e) {
            return Err(invalid(key, format!("episode {e} is listed twice")));
        }
    }
    Ok(v.to_vec())
}

pub(super) fn validate(raw: RawExperiment) -> Result<Experiment, Invalid> {
    let r = &raw.run;
    if r.name.is_empty()
        || r.name == "."
        || r.name == ".."
        || r.name.contains(['/', '\\'])
        || r.name.chars().any(char::is_control)
    {
        return Err(invalid(
            "run.name",
            format!("must be a plain folder name, without slashes (got {:?})", r.name),
        ));
    }
    if r.output_dir.is_empty() {
        return Err(invalid("run.output_dir", "must not be empty"));
    }
    let device = Device::parse(&r.device).map_err(|e| invalid("run.device", e))?;
    let run = Run {
        name: r.name.clone(),
        seed: r.seed,
        output_dir: PathBuf::from(&r.output_dir),
        device,
    };

    let d = &raw.dataset;
    if d.path.is_empty() {
        return Err(invalid("dataset.path", "must not be empty"));
    }
    let split = match (&d.held_out_episodes, &d.train_episodes, d.held_out_fraction) {
        (Some(_), _, Some(_)) => {
            return Err(invalid(
                "dataset.held_out_fraction",
                "give either held_out_fraction or held_out_episodes, not both",
            ));
        }
        (None, Some(_), _) => {
            return Err(invalid(
                "dataset.train_episodes",
                "needs held_out_episodes beside it (an explicit split names the held-out episodes)",
            ));
        }
        (Some(held), train, None) => {
            let held = episode_list("dataset.held_out_episodes", held)?;
            let train = match train {
                Some(t) => {
                    let t = episode_list("dataset.train_episodes", t)?;
                    if let Some(e) = t.iter().find(|e| held.contains(e)) {
                        return Err(invalid(
                            "dataset.train_episodes",
                            format!("episode {e} is also held out: the two lists must not overlap"),
                        ));
                    }
                    if t.is_empty() {
                        return Err(invalid("dataset.train_episodes", "must not be empty"));
                    }
                    Some(t)
                }
                None => None,
            };
            EpisodeSplit::Explicit {
                train,
                held_out: held,
            }
        }
        (None, None, fraction) => {
            let f = fraction.unwrap_or(0.1);
            if !(f.is_finite() && (0.0..1.0).contains(&f)) {
                return Err(invalid(
                    "dataset.held_out_fraction",
                    format!("must be in [0, 1) (got {f})"),
                ));
            }
            EpisodeSplit::HeldOutFraction(f)
        }
    };
    let image_size = match &d.image_size {
        None => None,
        Some(v) => {
            let [h, w] = v.as_slice() else {
                return Err(invalid(
                    "dataset.image_size",
                    format!("must be [height, width] (got {} numbers)", v.len()),
                ));
            };
            let check = |x: i64| {
                if (1..=4096).contains(&x) {
                    Ok(x as u32)
                } else {
                    Err(invalid(
                        "dataset.image_size",
                        format!("each side must be in 1..=4096 pixels (got {x})"),
                    ))
                }
            };
            Some(ImageSize {
                height: check(*h)?,
                width: check(*w)?,
            })
        }
    };
    let dataset = Dataset {
        path: PathBuf::from(&d.path),
        split,
        image_size,
    };

    let policy = match &raw.policy {
        RawPolicy::Bc(p) => {
            limits::at_most(p.hidden.len(), MAX_LAYERS).map_err(|r| invalid("policy.hidden", format!("{r} hidden layers")))?;
            let hidden = p
                .hidden
                .iter()
                .enumerate()
                .map(|(i, &h)| size("policy.hidden", h, MAX_WIDTH).map_err(|(k, r)| (k, format!("layer {i}: {r}"))))
                .collect::<Result<Vec<_>, _>>()?;
            limits::parameters_at_most(limits::mlp_weights(&hidden)).map_err(|r| invalid("policy.hidden", r))?;
            let chunk_size = size("policy.chunk_size", p.chunk_size, MAX_CHUNK_SIZE)?;
            let n_action_steps = chunk_execution(chunk_size, p.n_action_steps, p.temporal_ensemble_coeff)?;
            PolicyConfig::Bc(BcPolicy {
                hidden,
                activation: one_of(
                    "policy.activation",
                    &p.activation,
                    &[
                        ("relu", Activation::Relu),
                        ("gelu", Activation::Gelu),
                        ("mish", Activation::Mish),
                    ],
                )?,
                loss: one_of(
                    "policy.loss",
                    &p.loss,
                    &[("mse", RegressionLoss::Mse), ("l1", RegressionLoss::L1)],
                )?,
                use_environment_state: p.use_environment_state,
                chunk_size,
                head: one_of(
                    "policy.head",
                    &p.head,
                    &[
                        ("deterministic", BcHead::Deterministic),
                        ("gaussian", BcHead::Gaussian),
                        ("mixture", BcHead::Mixture(0)),
                    ],
                )
                .and_then(|h| match h {
                    BcHead::Mixture(_) => Ok(BcHead::Mixture(size("policy.n_components", p.n_components, MAX_COMPONENTS)?)),
                    h => Ok(h),
                })?,
                n_action_steps,
                temporal_ensemble_coeff: p.temporal_ensemble_coeff,
                dropout: probability("policy.dropout", p.dropout)?,
                cameras: cameras("policy.cameras", &p.cameras)?,
                trunk: one_of(
                    "policy.trunk",
                    &p.trunk,
                    &[("cnn", "cnn"), ("resnet18", "resnet18"), ("resnet34", "resnet34"), ("resnet10", "resnet10"), ("small", "small")],
                )?
                .to_string(),
            })
        }
        RawPolicy::Act(p) => {
            let chunk_size = size("policy.chunk_size", p.chunk_size, MAX_CHUNK_SIZE)?;
            let n_action_steps = chunk_execution(chunk_size, p.n_action_steps, p.temporal_ensemble_coeff)?;
            let dim_model = size("policy.dim_model", p.dim_model, MAX_WIDTH)?;
            let n_heads = size("policy.n_heads", p.n_heads, MAX_WIDTH)?;
            if dim_model % n_heads != 0 {
                return Err(invalid("policy.n_heads", format!("must divide policy.dim_model ({dim_model} % {n_heads} != 0)")));
            }
            if p.cameras.is_empty() && !p.use_environment_state {
                return Err(invalid("policy.cameras", "ACT needs at least one camera or use_environment_state = true"));
            }
            let dim_feedforward = size("policy.dim_feedforward", p.dim_feedforward, MAX_WIDTH)?;
            let n_encoder_layers = size("policy.n_encoder_layers", p.n_encoder_layers, MAX_LAYERS)?;
            let n_decoder_layers = size("policy.n_decoder_layers", p.n_decoder_layers, MAX_LAYERS)?;
            let n_vae_encoder_layers = size("policy.n_vae_encoder_layers", p.n_vae_encoder_layers, MAX_LAYERS)?;
            let vae_layers = if p.use_vae { n_vae_encoder_layers } else { 0 };
            limits::parameters_at_most(limits::transformer_weights(dim_model, dim_feedforward, n_encoder_layers, n_decoder_layers, vae_layers))
                .map_err(|r| invalid("policy.dim_model", format!("{dim_model} with dim_feedforward {dim_feedforward}: {r}")))?;
            PolicyConfig::Act(ActPolicy {
                cameras: cameras("policy.cameras", &p.cameras)?,
                use_environment_state: p.use_environment_state,
                chunk_size,
                n_action_steps,
                temporal_ensemble_coeff: p.temporal_ensemble_coeff,
                backbone: one_of("policy.backbone", &p.backbone, &[("resnet18", "resnet18"), ("resnet34", "resnet34"), ("resnet10", "resnet10"), ("small", "small")])?.to_string(),
                backbone_norm: one_of("policy.backbone_norm", &p.backbone_norm, &[("frozen_batch_norm", "frozen_batch_norm"), ("group_norm", "group_norm")])?.to_string(),
                dim_model,
                n_heads,
                dim_feedforward,
                n_encoder_layers,
                n_decoder_layers,
                n_vae_encoder_layers,
                latent_dim: size("policy.latent_dim", p.latent_dim, MAX_WIDTH)?,
                use_vae: p.use_vae,
                dropout: probability("policy.dropout", p.dropout)?,
                kl_weight: finite_non_negative("policy.kl_weight", p.kl_weight)?,
                pre_norm: p.pre_norm,
            })
        }
        RawPolicy::Ibc(p) => {
            let inference = match one_of("policy.inference", &p.inference, &[("dfo", 0), ("langevin", 1)])? {
                0 => IbcInference::Dfo {
                    samples: size("policy.dfo_samples", p.dfo_samples, MAX_SAMPLES)?,
                    iterations: count("policy.dfo_iterations", p.dfo_iterations, MAX_SAMPLES)?,
                    noise: finite_positive("policy.dfo_noise", p.dfo_noise)?,
                    shrink: finite_positive("policy.dfo_shrink", p.dfo_shrink)?,
                },
                _ => IbcInference::Langevin {
                    steps: size("policy.langevin_steps", p.langevin_steps, MAX_SAMPLES)?,
                    samples: size("policy.langevin_samples", p.langevin_samples, MAX_SAMPLES)?,
                    step_start: finite_positive("policy.langevin_step_start", p.langevin_step_start)?,
                    step_end: finite_positive("policy.langevin_step_end", p.langevin_step_end)?,
                    noise: finite_non_negative("policy.langevin_noise", p.langevin_noise)?,
                    delta_clip: finite_positive("policy.langevin_delta_clip", p.langevin_delta_clip)?,
                },
            };
            let width = size("policy.width", p.width, MAX_WIDTH)?;
            let blocks = count("policy.blocks", p.blocks, MAX_LAYERS)?;
            let block_weights = limits::mlp_weights(&[width, width]).and_then(|w| w.checked_mul(2 * blocks as u64));
            limits::parameters_at_most(block_weights).map_err(|r| invalid("policy.width", format!("{width} with {blocks} blocks: {r}")))?;
            PolicyConfig::Ibc(IbcPolicy {
                width,
                blocks,
                dropout: probability("policy.dropout", p.dropout)?,
                use_environment_state: p.use_environment_state,
                counter_examples: size("policy.counter_examples", p.counter_examples, MAX_SAMPLES)?,
                temperature: finite_positive("policy.temperature", p.temperature)?,
                local_fraction: probability("policy.local_fraction", p.local_fraction)?,
                local_noise: finite_positive("policy.local_noise", p.local_noise)?,
                bounds_margin: finite_non_negative("policy.bounds_margin", p.bounds_margin)?,
                inference,
                train_langevin: match count("policy.train_langevin_steps", p.train_langevin_steps, MAX_SAMPLES)? {
                    0 => None,
                    steps => Some(LangevinSchedule {
                        steps,
                        step_start: finite_positive("policy.langevin_step_start", p.langevin_step_start)?,
                        step_end: finite_positive("policy.langevin_step_end", p.langevin_step_end)?,
                        noise: finite_non_negative("policy.langevin_noise", p.langevin_noise)?,
                        delta_clip: finite_positive("policy.langevin_delta_clip", p.langevin_delta_clip)?,
                    }),
                },
                gradient_penalty: finite_non_negative("policy.gradient_penalty", p.gradient_penalty)?,
                gradient_margin: finite_non_negative("policy.gradient_margin", p.gradient_margin)?,
                spectral_norm: p.spectral_norm,
            })
        }

        RawPolicy::Promp(p) => PolicyConfig::Promp(PrompPolicy {
            n_basis: size("policy.n_basis", p.n_basis, MAX_BASES)?,
            ridge: finite_positive("policy.ridge", p.ridge)?,
            object_context: p.object_context,
            components: count("policy.components", p.components, limits::MAX_PROMP_COMPONENTS)?,
            control: match p.control.as_str() {
                "mean" | "stochastic_feedback" => p.control.clone(),
                other => return Err(invalid("policy.control", format!("unknown control `{other}` (known: mean, stochastic_feedback)"))),
            },
            feedback_horizon: size("policy.feedback_horizon", p.feedback_horizon, limits::MAX_CHUNK_SIZE)?,
            feedback_reg: finite_positive("policy.feedback_reg", p.feedback_reg)?,
        }),
        RawPolicy::Dmp(p) => PolicyConfig::Dmp(DmpPolicy {
            n_weights: size("policy.n_weights", p.n_weights, MAX_BASES)?,
            adapt_goal: p.adapt_goal,
        }),
    };

    let t = &raw.train;
    let steps = positive("train.steps", t.steps)?;
    let optimizer = match &t.optimizer {
        RawOptimizer::Adamw(o) => {
            let betas = match o.betas.as_slice() {
                [b1, b2] if (0.0..1.0).contains(b1) && (0.0..1.0).contains(b2) => (*b1, *b2),
                _ => {
                    return Err(invalid(
                        "train.optimizer.betas",
                        format!("must be two numbers in [0, 1) (got {:?})", o.betas),
                    ));
                }
            };
            Optimizer::AdamW(AdamW {
                lr: finite_positive("train.optimizer.lr", o.lr)?,
                weight_decay: finite_non_negative("train.optimizer.weight_decay", o.weight_decay)?,
                betas,
                eps: finite_positive("train.optimizer.eps", o.eps)?,
            })
        }
    };
    let schedule = match &t.schedule {
        RawSchedule::Constant(_) => Schedule::Constant,
        RawSchedule::WarmupCosine(s) => {
            let warmup_steps = non_negative("train.schedule.warmup_steps", s.warmup_steps)?;
            if warmup_steps >= steps {
                return Err(invalid(
                    "train.schedule.warmup_steps",
                    format!("must be fewer than train.steps ({warmup_steps} >= {steps})"),
                ));
            }
            let min_lr = finite_non_negative("train.schedule.min_lr", s.min_lr)?;
            let Optimizer::AdamW(o) = &optimizer;
            if min_lr > o.lr {
                return Err(invalid(
                    "train.schedule.min_lr",
                    format!("must not exceed the optimizer's lr ({min_lr} > {})", o.lr),
                ));
            }
            Schedule::WarmupCosine {
                warmup_steps,
                min_lr,
            }
        }
    };
    let grad_clip_norm = match t.grad_clip_norm {
        Some(g) => Some(finite_positive("train.grad_clip_norm", g)?),
        None => None,
    };
    let eval_every = non_negative("train.eval_every", t.eval_every)?;
    let train = Train {
        steps,
        batch_size: positive("train.batch_size", t.batch_size)? as usize,
        grad_clip_norm,
        log_every: positive("train.log_every", t.log_every)?,
        checkpoint_every: positive("train.checkpoint_every", t.checkpoint_every)?,
        eval_every: (eval_every > 0).then_some(eval_every),
        keep_last: positive("train.keep_last", t.keep_last)? as usize,
        augment_shift: match non_negative("train.augment_shift", t.augment_shift)? {
            s if s > 64 => return Err(invalid("train.augment_shift", &format!("{s} pixels is more than 64; a shift moves the image by at most a few pixels"))),
            s => s as usize,
        },
        ema_decay: match t.ema_decay {
            None => None,
            Some(d) if d.is_finite() && d > 0.0 && d < 1.0 => Some(d),
            Some(d) => return Err(invalid("train.ema_decay", &format!("{d} is not between 0 and 1 (exclusive); 0.999 averages over about the last 1000 steps"))),
        },
        tensorboard: t.tensorboard,
        optimizer,
        schedule,
        lr_groups: t
            .lr_groups
            .iter()
            .enumerate()
            .map(|(i, g)| {
                if g.path_contains.is_empty() {
                    return Err(invalid(&format!("train.lr_groups[{i}].path_contains"), "must not be empty"));
                }
                Ok((g.path_contains.clone(), finite_positive(&format!("train.lr_groups[{i}].lr"), g.lr)?))
            })
            .collect::<Result<Vec<_>, _>>()?,
    };

    let reads_cameras = match &policy {
        PolicyConfig::Act(p) => !p.cameras.is_empty(),
        PolicyConfig::Bc(p) => !p.cameras.is_empty(),
        _ => false,
    };
    if train.augment_shift > 0 && !reads_cameras {
        return Err(invalid(
            "train.augment_shift",
            format!("train.augment_shift = {} shifts camera images, and this {} policy reads none (policy.cameras is empty)", train.augment_shift, policy.type_name()),
        ));
    }

    let e = &raw.eval;
    let eval = Eval {
        episodes: positive("eval.episodes", e.episodes)? as usize,
        seed: e.seed,
        workers: positive("eval.workers", e.workers)? as usize,
        max_steps: match e.max_steps {
            Some(m) => Some(positive("eval.max_steps", m)?),
            None => None,
        },
        plot_episodes: non_negative("eval.plot_episodes", e.plot_episodes)? as usize,
    };

    Ok(Experiment {
        run,
        dataset,
        policy,
        train,
        eval,
        resolved: raw,
    })
}
