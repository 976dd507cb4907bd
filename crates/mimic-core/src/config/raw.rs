//! The experiment config as written in TOML: every section and key, with its default.
//!
//! These types only describe the file; [`super::validate`] turns them into the checked types
//! the rest of mimic uses. Defaults are filled in here, so a `RawExperiment` serialized back to
//! TOML is the fully resolved config that gets saved with a run.

use serde::{Deserialize, Serialize};

/// A whole experiment file.
#[derive(Debug, Clone, PartialEq, Deserialize, Serialize)]
#[serde(deny_unknown_fields)]
pub struct RawExperiment {
    /// `[run]`: naming, seeding and where outputs go.
    pub run: RawRun,
    /// `[dataset]`: which demonstrations, how they are split and resized.
    pub dataset: RawDataset,
    /// `[policy]`: the policy family (`type = ...`) and its hyperparameters.
    pub policy: RawPolicy,
    /// `[train]`: optimization.
    #[serde(default)]
    pub train: RawTrain,
    /// `[eval]`: offline and closed-loop evaluation.
    #[serde(default)]
    pub eval: RawEval,
    /// `[dagger]`: the settings of `mimic dagger` (absent: its defaults and flags).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub dagger: Option<RawDagger>,
}

/// `[dagger]`: DAgger rounds over this experiment (`mimic dagger`; its flags take precedence).
/// Every key may be left out.
#[derive(Debug, Clone, Default, PartialEq, Deserialize, Serialize)]
#[serde(deny_unknown_fields)]
pub struct RawDagger {
    /// The ALOHA task the rollouts run in (default: the one the dataset's task text names).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub task: Option<String>,
    /// Rounds after the first training on the demonstrations.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub rounds: Option<i64>,
    /// Rollout episodes added per round.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub episodes: Option<i64>,
    /// Probability that the expert acts at a step of round 1's rollouts; round k uses beta^k.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub beta: Option<f64>,
    /// Closed-loop evaluation episodes after each round's training (default: `[eval] episodes`).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub eval_episodes: Option<i64>,
    /// Camera rendering of the rollouts: `reference`, `fast` or `draft` (as the demonstrations
    /// were recorded; default `reference`).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub render_quality: Option<String>,
    /// The expert that labels the rollouts: `replanning` (the default) or `hybrid` (the
    /// open-loop plan's action while a state is on the plan, re-planning off it).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub expert: Option<String>,
    /// Takeover rollouts `[FROM, TO]`: the learner drives alone to a step drawn from FROM..=TO,
    /// the expert takes over, and only its part is recorded (unset: every state labelled, beta).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub takeover: Option<Vec<i64>>,
}

/// `[run]`
#[derive(Debug, Clone, PartialEq, Deserialize, Serialize)]
#[serde(deny_unknown_fields)]
pub struct RawRun {
    /// Name of the run; the run's folder is `output_dir/name`.
    pub name: String,
    /// Seed for every random choice of the run (initialization, shuffling, noise).
    #[serde(default)]
    pub seed: u64,
    /// Folder under which run folders are made.
    #[serde(default = "default_output_dir")]
    pub output_dir: String,
    /// Compute device: `cpu`, `cuda`, `cuda:N`, `wgpu`, `vulkan` (the GPU backends only in builds
    /// with their cargo feature).
    #[serde(default = "default_device")]
    pub device: String,
}

fn default_output_dir() -> String {
    "checkpoints".into()
}
fn default_device() -> String {
    "cpu".into()
}

/// `[dataset]`
#[derive(Debug, Clone, PartialEq, Deserialize, Serialize)]
#[serde(deny_unknown_fields)]
pub struct RawDataset {
    /// Root folder of a LeRobot dataset (the one holding `meta/info.json`).
    pub path: String,
    /// Fraction of episodes held out from training (the last ones by index), in [0, 1).
    /// Ignored when `held_out_episodes` is given; default 0.1 otherwise.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub held_out_fraction: Option<f64>,
    /// Explicit held-out episode indices.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub held_out_episodes: Option<Vec<u64>>,
    /// Explicit training episode indices (default: every episode not held out).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub train_episodes: Option<Vec<u64>>,
    /// Camera images are resized to `[height, width]`; absent keeps the dataset's size.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub image_size: Option<Vec<i64>>,
}

/// `[policy]`: one table per policy family, chosen by `type`.
#[derive(Debug, Clone, PartialEq, Deserialize, Serialize)]
#[serde(tag = "type", rename_all = "snake_case")]
pub enum RawPolicy {
    /// Explicit behavioral cloning: an MLP regressing actions from the state.
    Bc(RawBcPolicy),
    /// Implicit (energy-based) behavioral cloning: an energy MLP minimized over actions.
    Ibc(RawIbcPolicy),
    /// ACT: the CVAE action-chunking transformer with a ResNet image backbone.
    Act(RawActPolicy),
    /// A probabilistic movement primitive over the action trajectory, conditioned on the objects.
    Promp(RawPrompPolicy),
    /// A DMP replaying the demonstration whose objects were nearest, goal-adapted.
    Dmp(RawDmpPolicy),
}

/// `[policy] type = "dmp"`
#[derive(Debug, Clone, PartialEq, Deserialize, Serialize)]
#[serde(deny_unknown_fields)]
pub struct RawDmpPolicy {
    /// Basis functions per action dimension.
    #[serde(default = "default_dmp_weights")]
    pub n_weights: i64,
    /// Move the goal with the objects (a linear map from object positions to final targets,
    /// fitted over the demonstrations).
    #[serde(default = "default_true")]
    pub adapt_goal: bool,
}

fn default_dmp_weights() -> i64 {
    50
}

/// `[policy] type = "promp"`
#[derive(Debug, Clone, PartialEq, Deserialize, Serialize)]
#[serde(deny_unknown_fields)]
pub struct RawPrompPolicy {
    /// Basis functions per action dimension.
    #[serde(default = "default_promp_bases")]
    pub n_basis: i64,
    /// Ridge coefficient of the per-episode weight fits.
    #[serde(default = "default_promp_ridge")]
    pub ridge: f64,
    /// Learn the objects' initial positions as context and condition on them at reset.
    #[serde(default = "default_true")]
    pub object_context: bool,
    /// Mixture components (EM over the demos' weights; 1: one ProMP; 0: chosen by BIC).
    #[serde(default = "one_component", skip_serializing_if = "is_one")]
    pub components: i64,
    /// How the policy acts: `mean` (play the conditioned mean) or `stochastic_feedback` (the
    /// ProMP's feedback controller on the arm joints).
    #[serde(default = "mean_control", skip_serializing_if = "is_mean_control")]
    pub control: String,
    /// The feedback controller's steps ahead.
    #[serde(default = "default_feedback_horizon", skip_serializing_if = "is_default_feedback_horizon")]
    pub feedback_horizon: i64,
    /// The feedback controller's diagonal loading of the state covariance (rad^2).
    #[serde(default = "default_feedback_reg", skip_serializing_if = "is_default_feedback_reg")]
    pub feedback_reg: f64,
}

fn default_feedback_horizon() -> i64 {
    10
}
fn is_default_feedback_horizon(v: &i64) -> bool {
    *v == 10
}
fn default_feedback_reg() -> f64 {
    0.1
}
fn is_default_feedback_reg(v: &f64) -> bool {
    *v == 0.1
}

fn mean_control() -> String {
    "mean".into()
}
fn is_mean_control(v: &String) -> bool {
    v == "mean"
}

fn one_component() -> i64 {
    1
}
fn is_one(v: &i64) -> bool {
    *v == 1
}

fn default_promp_bases() -> i64 {
    30
}
fn default_promp_ridge() -> f64 {
    1e-6
}

/// `[policy] type = "bc"`
#[derive(Debug, Clone, PartialEq, Deserialize, Serialize)]
#[serde(deny_unknown_fields)]
pub struct RawBcPolicy {
    /// Hidden layer widths; empty makes a linear policy.
    #[serde(default = "default_bc_hidden")]
    pub hidden: Vec<i64>,
    /// Hidden activation: `relu`, `gelu` or `mish`.
    #[serde(default = "default_activation")]
    pub activation: String,
    /// Regression loss: `mse` or `l1`.
    #[serde(default = "default_bc_loss")]
    pub loss: String,
    /// Feed `observation.environment_state` (object poses) besides the robot state.
    #[serde(default = "default_true")]
    pub use_environment_state: bool,
    /// Actions predicted per query (1: one step).
    #[serde(default = "default_one")]
    pub chunk_size: i64,
    /// Output head: `deterministic` (regression), `gaussian` (diagonal Gaussian, NLL) or
    /// `mixture` (a mixture density network of `n_components` Gaussians, NLL).
    #[serde(default = "default_bc_head")]
    pub head: String,
    /// Gaussians of the `mixture` head.
    #[serde(default = "default_components")]
    pub n_components: i64,
    /// Actions of each chunk executed before the next query; absent: the whole chunk.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub n_action_steps: Option<i64>,
    /// Temporal ensembling coefficient m (query every step, average the overlapping chunks
    /// with weights exp(-m i)); needs `n_action_steps = 1`.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub temporal_ensemble_coeff: Option<f64>,
    /// Dropout after each hidden layer.
    #[serde(default)]
    pub dropout: f64,
    /// Cameras read through the image trunk, late-fused with the state; empty: state only.
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub cameras: Vec<String>,
    /// Image trunk per camera, globally average-pooled: `cnn` (4 stride-2 3x3 convolutions,
    /// 32-256 channels, as the IBC paper's pixel networks), or a ResNet with frozen batch norm
    /// on ImageNet-normalized pixels, as ACT's backbone: `resnet18`, `resnet34`, `resnet10`,
    /// `small`.
    #[serde(default = "default_bc_trunk")]
    pub trunk: String,
}

fn default_bc_trunk() -> String {
    "cnn".into()
}

fn default_bc_head() -> String {
    "deterministic".into()
}
fn default_components() -> i64 {
    5
}

/// `[policy] type = "act"` (defaults: LeRobot's ACTConfig).
#[derive(Debug, Clone, PartialEq, Deserialize, Serialize)]
#[serde(deny_unknown_fields)]
pub struct RawActPolicy {
    /// Cameras fed to the backbone (dataset keys without `observation.images.`).
    #[serde(default = "default_act_cameras")]
    pub cameras: Vec<String>,
    /// Feed `observation.environment_state` as one more encoder token.
    #[serde(default)]
    pub use_environment_state: bool,
    /// Actions per chunk.
    #[serde(default = "default_act_chunk")]
    pub chunk_size: i64,
    /// Actions executed per query; absent: the whole chunk (1 with temporal ensembling).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub n_action_steps: Option<i64>,
    /// Temporal ensembling coefficient m (needs n_action_steps = 1).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub temporal_ensemble_coeff: Option<f64>,
    /// Image trunk: `resnet18`, `resnet34`, `resnet10` (one block per stage) or `small`
    /// (one block per stage, 16-128 channels: for CPU training at small image sizes).
    #[serde(default = "default_act_backbone")]
    pub backbone: String,
    /// Normalization after each of the trunk's convolutions: `frozen_batch_norm` (ACT's: fixed
    /// statistics, the identity in a trunk trained from scratch) or `group_norm` (trained
    /// GroupNorm over groups of 16 channels, for a trunk trained from scratch; LeRobot has no
    /// such trunk, so `mimic export lerobot-act` refuses it).
    #[serde(default = "default_backbone_norm", skip_serializing_if = "is_default_backbone_norm")]
    pub backbone_norm: String,
    /// Transformer width.
    #[serde(default = "default_act_dim")]
    pub dim_model: i64,
    /// Attention heads.
    #[serde(default = "default_act_heads")]
    pub n_heads: i64,
    /// Feed-forward width.
    #[serde(default = "default_act_ff")]
    pub dim_feedforward: i64,
    /// Encoder layers.
    #[serde(default = "default_act_layers")]
    pub n_encoder_layers: i64,
    /// Decoder layers (1, as the original code effectively used).
    #[serde(default = "default_one")]
    pub n_decoder_layers: i64,
    /// VAE encoder layers.
    #[serde(default = "default_act_layers")]
    pub n_vae_encoder_layers: i64,
    /// Latent width.
    #[serde(default = "default_act_latent")]
    pub latent_dim: i64,
    /// Train the CVAE (false: a deterministic transformer).
    #[serde(default = "default_true")]
    pub use_vae: bool,
    /// Dropout in the transformer.
    #[serde(default = "default_act_dropout")]
    pub dropout: f64,
    /// Weight of the KL term.
    #[serde(default = "default_act_kl")]
    pub kl_weight: f64,
    /// Pre-norm transformer layers (default post-norm).
    #[serde(default)]
    pub pre_norm: bool,
}

fn default_act_cameras() -> Vec<String> {
    vec!["top".into()]
}
fn default_act_chunk() -> i64 {
    100
}
fn default_act_backbone() -> String {
    "resnet18".into()
}
fn default_backbone_norm() -> String {
    "frozen_batch_norm".into()
}
fn is_default_backbone_norm(s: &str) -> bool {
    s == "frozen_batch_norm"
}
fn default_act_dim() -> i64 {
    512
}
fn default_act_heads() -> i64 {
    8
}
fn default_act_ff() -> i64 {
    3200
}
fn default_act_layers() -> i64 {
    4
}
fn default_act_latent() -> i64 {
    32
}
fn default_act_dropout() -> f64 {
    0.1
}
fn default_act_kl() -> f64 {
    10.0
}

/// `[policy] type = "ibc"`
#[derive(Debug, Clone, PartialEq, Deserialize, Serialize)]
#[serde(deny_unknown_fields)]
pub struct RawIbcPolicy {
    /// Width of the energy MLP.
    #[serde(default = "default_ibc_width")]
    pub width: i64,
    /// Dense residual blocks (two linear layers each) of the energy MLP.
    #[serde(default = "default_ibc_blocks")]
    pub blocks: i64,
    /// Dropout inside the blocks.
    #[serde(default)]
    pub dropout: f64,
    /// Feed `observation.environment_state` besides the robot state.
    #[serde(default = "default_true")]
    pub use_environment_state: bool,
    /// Counter-examples per demonstration in the InfoNCE loss.
    #[serde(default = "default_counter_examples")]
    pub counter_examples: i64,
    /// Softmax temperature of the InfoNCE logits (-E / temperature).
    #[serde(default = "default_temperature")]
    pub temperature: f64,
    /// Fraction of the counter-examples drawn near the demonstrated action (Gaussian, std
    /// `local_noise` of the range) instead of uniformly: harder negatives that shape the energy
    /// near its minimum. 0 is the paper's uniform-only InfoNCE.
    #[serde(default)]
    pub local_fraction: f64,
    /// Std of the local counter-examples, as a fraction of the bounds' range.
    #[serde(default = "default_local_noise")]
    pub local_noise: f64,
    /// The action bounds are the training min/max widened by this fraction of the range.
    #[serde(default = "default_bounds_margin")]
    pub bounds_margin: f64,
    /// Langevin steps that refine the counter-examples during training, with the `langevin_*`
    /// step schedule, noise and clip (0: uniform counter-examples, as with DFO).
    #[serde(default)]
    pub train_langevin_steps: i64,
    /// Weight of the gradient penalty `mean(max(0, |dE/da|_inf - gradient_margin)^2)` on the
    /// counter-examples (0: off).
    #[serde(default)]
    pub gradient_penalty: f64,
    /// Its margin.
    #[serde(default = "default_gradient_margin")]
    pub gradient_margin: f64,
    /// Spectrally normalize every linear layer of the energy network (largest singular value
    /// by power iteration), as the reference recommends with Langevin.
    #[serde(default)]
    pub spectral_norm: bool,
    /// Inference: `dfo` (derivative-free optimization) or `langevin` (Langevin MCMC).
    #[serde(default = "default_ibc_inference")]
    pub inference: String,
    /// DFO: action samples.
    #[serde(default = "default_dfo_samples")]
    pub dfo_samples: i64,
    /// DFO: resample-and-perturb iterations.
    #[serde(default = "default_dfo_iterations")]
    pub dfo_iterations: i64,
    /// DFO: initial perturbation std, as a fraction of the bounds' range.
    #[serde(default = "default_dfo_noise")]
    pub dfo_noise: f64,
    /// DFO: the std is multiplied by this after each iteration.
    #[serde(default = "default_dfo_shrink")]
    pub dfo_shrink: f64,
    /// Langevin: steps.
    #[serde(default = "default_langevin_steps")]
    pub langevin_steps: i64,
    /// Langevin: samples run in parallel (the lowest-energy one is taken).
    #[serde(default = "default_langevin_samples")]
    pub langevin_samples: i64,
    /// Langevin: first step size (decays polynomially, power 2, to `langevin_step_end`).
    #[serde(default = "default_langevin_step_start")]
    pub langevin_step_start: f64,
    /// Langevin: last step size.
    #[serde(default = "default_langevin_step_end")]
    pub langevin_step_end: f64,
    /// Langevin: noise scale of each step.
    #[serde(default = "default_langevin_noise")]
    pub langevin_noise: f64,
    /// Langevin: each step's change is clipped to this fraction of the bounds' range.
    #[serde(default = "default_langevin_delta_clip")]
    pub langevin_delta_clip: f64,
}

fn default_ibc_width() -> i64 {
    256
}
fn default_ibc_blocks() -> i64 {
    2
}
fn default_counter_examples() -> i64 {
    256
}
fn default_temperature() -> f64 {
    1.0
}
fn default_local_noise() -> f64 {
    0.05
}
fn default_bounds_margin() -> f64 {
    0.05
}
fn default_gradient_margin() -> f64 {
    1.0
}
fn default_ibc_inference() -> String {
    "dfo".into()
}
fn default_dfo_samples() -> i64 {
    4096
}
fn default_dfo_iterations() -> i64 {
    3
}
fn default_dfo_noise() -> f64 {
    0.33
}
fn default_dfo_shrink() -> f64 {
    0.5
}
fn default_langevin_steps() -> i64 {
    50
}
fn default_langevin_samples() -> i64 {
    64
}
fn default_langevin_step_start() -> f64 {
    0.1
}
fn default_langevin_step_end() -> f64 {
    1e-5
}
fn default_langevin_noise() -> f64 {
    0.5
}
fn default_langevin_delta_clip() -> f64 {
    0.1
}

fn default_bc_hidden() -> Vec<i64> {
    vec![256, 256]
}
fn default_activation() -> String {
    "relu".into()
}
fn default_bc_loss() -> String {
    "mse".into()
}
fn default_true() -> bool {
    true
}
fn default_one() -> i64 {
    1
}

/// `[train]`
#[derive(Debug, Clone, PartialEq, Deserialize, Serialize)]
#[serde(deny_unknown_fields)]
pub struct RawTrain {
    /// Optimizer steps.
    #[serde(default = "default_steps")]
    pub steps: i64,
    /// Samples per step.
    #[serde(default = "default_batch_size")]
    pub batch_size: i64,
    /// Gradient clipping by global norm; absent disables it.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub grad_clip_norm: Option<f64>,
    /// Steps between log lines (and `metrics.jsonl` rows).
    #[serde(default = "default_log_every")]
    pub log_every: i64,
    /// Steps between checkpoints.
    #[serde(default = "default_checkpoint_every")]
    pub checkpoint_every: i64,
    /// Steps between held-out loss evaluations (0 disables).
    #[serde(default = "default_checkpoint_every")]
    pub eval_every: i64,
    /// How many of the latest checkpoints to keep (the best one is kept besides).
    #[serde(default = "default_keep_last")]
    pub keep_last: i64,
    /// Random-shift augmentation of camera images: each training image moves by up to this many
    /// pixels on each axis, its border repeated (0, the default, turns it off).
    #[serde(default, skip_serializing_if = "is_zero")]
    pub augment_shift: i64,
    /// An exponential moving average of the weights with this decay per step (e.g. 0.999): the
    /// checkpoints hold the average, what is evaluated and exported (off unless set).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub ema_decay: Option<f64>,
    /// TensorBoard event files in `RUN/tb/` as the run goes (on unless `false`).
    #[serde(default = "yes", skip_serializing_if = "is_true")]
    pub tensorboard: bool,
    /// `[train.optimizer]`
    #[serde(default)]
    pub optimizer: RawOptimizer,
    /// `[train.schedule]`
    #[serde(default)]
    pub schedule: RawSchedule,
    /// `[[train.lr_groups]]`: parameters whose path contains `path_contains` train at their own
    /// peak `lr` (same schedule shape), e.g. an image backbone.
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub lr_groups: Vec<RawLrGroup>,
}

/// `[[train.lr_groups]]`
#[derive(Debug, Clone, PartialEq, Deserialize, Serialize)]
#[serde(deny_unknown_fields)]
pub struct RawLrGroup {
    /// A part of the parameter path (e.g. `backbone`).
    pub path_contains: String,
    /// Peak learning rate of these parameters.
    pub lr: f64,
}

fn default_steps() -> i64 {
    10_000
}
fn default_batch_size() -> i64 {
    64
}
fn default_log_every() -> i64 {
    100
}
fn default_checkpoint_every() -> i64 {
    1_000
}
fn default_keep_last() -> i64 {
    3
}
fn is_zero(v: &i64) -> bool {
    *v == 0
}
fn yes() -> bool {
    true
}
fn is_true(v: &bool) -> bool {
    *v
}

impl Default for RawTrain {
    fn default() -> Self {
        Self {
            steps: default_steps(),
            batch_size: default_batch_size(),
            grad_clip_norm: None,
            log_every: default_log_every(),
            checkpoint_every: default_checkpoint_every(),
            eval_every: default_checkpoint_every(),
            keep_last: default_keep_last(),
            augment_shift: 0,
            ema_decay: None,
            tensorboard: true,
            optimizer: RawOptimizer::default(),
            schedule: RawSchedule::default(),
            lr_groups: Vec::new(),
        }
    }
}

/// `[train.optimizer]`
#[derive(Debug, Clone, PartialEq, Deserialize, Serialize)]
#[serde(tag = "type", rename_all = "snake_case")]
pub enum RawOptimizer {
    /// AdamW (decoupled weight decay).
    Adamw(RawAdamW),
}

impl Default for RawOptimizer {
    fn default() -> Self {
        Self::Adamw(RawAdamW::default())
    }
}

/// `[train.optimizer] type = "adamw"`
#[derive(Debug, Clone, PartialEq, Deserialize, Serialize)]
#[serde(deny_unknown_fields)]
pub struct RawAdamW {
    /// Peak learning rate.
    #[serde(default = "default_lr")]
    pub lr: f64,
    /// Decoupled weight decay.
    #[serde(default = "default_weight_decay")]
    pub weight_decay: f64,
    /// `[beta1, beta2]`.
    #[serde(default = "default_betas")]
    pub betas: Vec<f64>,
    /// Denominator epsilon.
    #[serde(default = "default_eps")]
    pub eps: f64,
}

fn default_lr() -> f64 {
    1e-4
}
fn default_weight_decay() -> f64 {
    1e-4
}
fn default_betas() -> Vec<f64> {
    vec![0.9, 0.999]
}
fn default_eps() -> f64 {
    1e-8
}

impl Default for RawAdamW {
    fn default() -> Self {
        Self {
            lr: default_lr(),
            weight_decay: default_weight_decay(),
            betas: default_betas(),
            eps: default_eps(),
        }
    }
}

/// `[train.schedule]`: the learning rate over steps.
#[derive(Debug, Clone, PartialEq, Deserialize, Serialize)]
#[serde(tag = "type", rename_all = "snake_case")]
pub enum RawSchedule {
    /// The optimizer's lr at every step.
    Constant(RawConstantSchedule),
    /// Linear warmup from 0, then cosine decay to `min_lr` at the last step.
    WarmupCosine(RawWarmupCosine),
}

impl Default for RawSchedule {
    fn default() -> Self {
        Self::Constant(RawConstantSchedule {})
    }
}

/// `[train.schedule] type = "constant"`
#[derive(Debug, Clone, PartialEq, Deserialize, Serialize)]
#[serde(deny_unknown_fields)]
pub struct RawConstantSchedule {}

/// `[train.schedule] type = "warmup_cosine"`
#[derive(Debug, Clone, PartialEq, Deserialize, Serialize)]
#[serde(deny_unknown_fields)]
pub struct RawWarmupCosine {
    /// Steps of linear warmup.
    #[serde(default)]
    pub warmup_steps: i64,
    /// Learning rate reached at the last step.
    #[serde(default)]
    pub min_lr: f64,
}

/// `[eval]`
#[derive(Debug, Clone, PartialEq, Deserialize, Serialize)]
#[serde(deny_unknown_fields)]
pub struct RawEval {
    /// Closed-loop episodes per evaluation.
    #[serde(default = "default_eval_episodes")]
    pub episodes: i64,
    /// First seed of the evaluation episodes.
    #[serde(default = "default_eval_seed")]
    pub seed: u64,
    /// Episodes run in parallel.
    #[serde(default = "default_one")]
    pub workers: i64,
    /// Control steps per episode; absent uses the task's own limit.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub max_steps: Option<i64>,
    /// Held-out episodes plotted by offline evaluation.
    #[serde(default = "default_plot_episodes")]
    pub plot_episodes: i64,
}

fn default_eval_episodes() -> i64 {
    50
}
fn default_eval_seed() -> u64 {
    1_000_000
}
fn default_plot_episodes() -> i64 {
    3
}

impl Default for RawEval {
    fn default() -> Self {
        Self {
            episodes: default_eval_episodes(),
            seed: default_eval_seed(),
            workers: 1,
            max_steps: None,
            plot_episodes: default_plot_episodes(),
        }
    }
}
