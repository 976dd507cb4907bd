//! ACT (Action Chunking with Transformers, Zhao et al. 2023): the CVAE transformer policy,
//! weight-compatible with LeRobot 0.4.4.
//!
//! - [`config`]: [`ActConfig`] (LeRobot's defaults) and the backbone's [`ResNetConfig`];
//! - [`model`]: the network ([`Act`]), its forwards and [`act_loss`];
//! - [`backbone`]: ResNet with frozen batch norm;
//! - [`lerobot`]: import and export of LeRobot checkpoints;
//! - [`policy`]: [`ActPolicy`] (the closed-loop [`mimic_core::policy::Policy`]) and mimic's
//!   checkpoint directory.

pub mod backbone;
pub mod config;
pub mod lerobot;
pub mod model;
pub mod policy;
pub mod train;

pub use config::{ActConfig, Activation, ResNetConfig};
pub use model::{Act, ActInput, ActLoss, ActTrainOutput, act_loss};
pub use lerobot::{FeatureStats, LeRobotAct, NormStats, load_lerobot, save_lerobot};
pub use policy::{ActPolicy, load_checkpoint, save_checkpoint};
