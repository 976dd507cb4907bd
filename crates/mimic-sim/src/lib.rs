//! MuJoCo simulation for mimic: the ALOHA bimanual scenes from gym-aloha, loaded with mujoco-rs
//! (MuJoCo 3.17.0), stepped, and rendered headless through EGL.
//!
//! So far this crate loads scenes, steps them and renders camera frames; the tasks, scripted
//! experts and the evaluator build on it.
#![warn(missing_docs)]

mod scene;

pub use scene::{Frame, Scene, SceneData, SceneRenderer, SimError, mujoco_version, scene_path};
