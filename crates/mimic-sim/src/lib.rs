//! MuJoCo simulation for mimic: the ALOHA bimanual scenes from gym-aloha, loaded with mujoco-rs
//! (MuJoCo 3.17.0), stepped, and rendered headless through EGL; the transfer-cube and insertion
//! tasks, their scripted experts, and closed-loop evaluation of any policy.
#![warn(missing_docs)]

pub mod aloha;
pub mod env;
pub mod eval;
pub mod expert;
pub mod hybrid;
pub mod particle;
pub mod replan;
mod scene;

pub use mujoco_rs::prelude::MjtObjBase;
pub use scene::{Frame, RenderQuality, Scene, SceneData, SceneRenderer, SimError, mujoco_version, scene_path};
