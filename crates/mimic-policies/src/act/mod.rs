//! ACT (Action Chunking with Transformers, Zhao et al. 2023): the CVAE transformer policy,
//! weight-compatible with LeRobot 0.4.4.
//!
//! - [`config`]: [`ActConfig`] (LeRobot's defaults) and the backbone's [`ResNetConfig`];
//! - [`model`]: the network ([`Act`]), its forwards and [`act_loss`];
//! - [`backbone`]: ResNet with frozen batch norm;
//! - [`lerobot`]: import and export of LeRobot checkpoints;
//! - [`stats`]: normalization statistics ([`NormStats`]) and the ImageNet channel statistics;
//! - [`policy`]: [`ActPolicy`] (the closed-loop [`mimic_core::policy::Policy`]) and mimic's
//!   checkpoint directory.

pub mod backbone;
pub mod config;
pub mod lerobot;
pub mod model;
pub mod policy;
pub mod stats;
pub mod train;

pub use config::{ActConfig, Activation, ResNetConfig};
pub use model::{Act, ActInput, ActLoss, ActTrainOutput, act_loss};
pub use lerobot::{LeRobotAct, load_lerobot, save_lerobot};
pub use stats::{FeatureStats, IMAGENET_MEAN, IMAGENET_STD, NormStats};
pub use policy::{ActPolicy, load_checkpoint, save_checkpoint};
