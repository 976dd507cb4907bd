//! Loading, stepping and rendering one MuJoCo scene.

use std::path::{Path, PathBuf};
use std::sync::Arc;

use mujoco_rs::prelude::*;
use mujoco_rs::renderer::MjRenderer;
use mujoco_rs::wrappers::mj_auxiliary::MjVfs;

/// Errors of the simulation crate.
#[derive(Debug, thiserror::Error)]
pub enum SimError {
    /// The policy's action does not fit the environment.
    #[error("{0}")]
    BadAction(String),
    /// The scene file does not exist.
    #[error("{path}: scene file not found ({hint})")]
    SceneMissing {
        /// The expected file.
        path: PathBuf,
        /// What to run.
        hint: &'static str,
    },
    /// MuJoCo refused the scene.
    #[error("{path}: MuJoCo could not load the scene: {message}")]
    SceneLoad {
        /// The scene file.
        path: PathBuf,
        /// MuJoCo's message.
        message: String,
    },
    /// The scene has no camera of that name.
    #[error("{path}: no camera named `{camera}` (cameras: {available})")]
    NoCamera {
        /// The scene file.
        path: PathBuf,
        /// The requested camera.
        camera: String,
        /// The cameras the scene has.
        available: String,
    },
    /// Headless rendering failed (no EGL device, no context...).
    #[error("rendering {width}x{height} failed: {message}")]
    Render {
        /// Requested width.
        width: u32,
        /// Requested height.
        height: u32,
        /// The renderer's message.
        message: String,
    },
    /// A worker process of a parallel evaluation or recording failed.
    #[error("{0}")]
    Worker(String),
    /// The physics produced NaN or infinite state.
    #[error("the simulation went unstable (non-finite state) at time {time:.3} s")]
    Unstable {
        /// Simulated time when detected.
        time: f64,
    },
}

/// The version string of the MuJoCo library this process loaded.
pub fn mujoco_version() -> &'static str {
    mujoco_rs::mujoco_version()
}

/// Path of a gym-aloha scene by file name, e.g. `bimanual_viperx_transfer_cube.xml`.
pub fn scene_path(file: &str) -> PathBuf {
    mimic_core::third_party::aloha_assets().join(file)
}

/// How cameras render a scene.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub enum RenderQuality {
    /// As gym-aloha ships the scenes: a 4096 shadow map and 4x multisampling, the look of the
    /// ALOHA sim datasets users already have.
    #[default]
    Reference,
    /// A 1024 shadow map and no multisampling: several times faster on a CPU (llvmpipe) renderer,
    /// with blockier shadows and aliased edges. Train and evaluate image policies with the same
    /// quality.
    Fast,
    /// No shadows and no multisampling: the shadow map's pass over the scene is most of a
    /// CPU renderer's frame, so recording and evaluating camera policies take about half the
    /// time of `fast` (the same lights and materials; flat where the shadows were).
    Draft,
}

impl RenderQuality {
    /// `reference` or `fast`.
    pub fn parse(name: &str) -> Option<Self> {
        match name {
            "reference" => Some(Self::Reference),
            "fast" => Some(Self::Fast),
            "draft" => Some(Self::Draft),
            _ => None,
        }
    }

    /// The name `parse` takes.
    pub fn name(self) -> &'static str {
        match self {
            Self::Reference => "reference",
            Self::Fast => "fast",
            Self::Draft => "draft",
        }
    }
}

/// The shared part of the ALOHA scenes, which carries the `<visual><quality>` settings.
const SHARED_SCENE: &str = "scene.xml";
const FAST_SHADOW_SIZE: i32 = 1024;

/// A loaded MuJoCo model.
#[derive(Debug)]
pub struct Scene {
    model: Arc<MjModel>,
    path: PathBuf,
}

/// The simulation state of one episode on a [`Scene`] (shares the model).
pub type SceneData = MjData<Arc<MjModel>>;

/// One rendered RGB image, row-major HWC, top row first.
#[derive(Debug, Clone, PartialEq)]
pub struct Frame {
    /// Columns.
    pub width: u32,
    /// Rows.
    pub height: u32,
    /// `height * width * 3` bytes.
    pub rgb: Vec<u8>,
}

impl Scene {
    /// Loads an MJCF file (its meshes are resolved relative to it).
    pub fn load(path: &Path) -> Result<Self, SimError> {
        if !path.is_file() {
            return Err(SimError::SceneMissing {
                path: path.to_path_buf(),
                hint: mimic_core::third_party::FIX_HINT,
            });
        }
        let model = MjModel::from_xml(path).map_err(|e| SimError::SceneLoad {
            path: path.to_path_buf(),
            message: e.to_string(),
        })?;
        Ok(Self {
            model: Arc::new(model),
            path: path.to_path_buf(),
        })
    }

    /// Loads an MJCF file that includes the ALOHA `scene.xml`, with that file's render quality
    /// replaced by `quality` (and, for `draft`, its lights' shadows off; the files on disk are
    /// not touched: the edited `scene.xml` is served from memory).
    pub fn load_with_quality(path: &Path, quality: RenderQuality) -> Result<Self, SimError> {
        if quality == RenderQuality::Reference || !path.is_file() {
            // `load` reports a missing file with the fix.
            return Self::load(path);
        }
        let load_err = |message: String| SimError::SceneLoad { path: path.to_path_buf(), message };
        let shared = path.with_file_name(SHARED_SCENE);
        let text = std::fs::read_to_string(&shared).map_err(|e| SimError::SceneLoad {
            path: shared.clone(),
            message: format!("cannot read it for fast rendering: {e}"),
        })?;
        let tag = "<quality ";
        let start = text.find(tag).ok_or_else(|| load_err(format!("{} has no <quality> element to change", shared.display())))?;
        let end = start + text[start..].find("/>").ok_or_else(|| load_err(format!("{}: unterminated <quality> element", shared.display())))? + 2;
        let mut fast = format!(
            "{}<quality shadowsize=\"{FAST_SHADOW_SIZE}\" offsamples=\"0\"/>{}",
            &text[..start],
            &text[end..]
        );
        if quality == RenderQuality::Draft {
            // Every light casts none (an element that says already is left as it is).
            let mut out = String::with_capacity(fast.len() + 64);
            let mut rest = fast.as_str();
            while let Some(i) = rest.find("<light ") {
                let close = rest[i..].find('>').map_or(rest.len(), |e| i + e);
                out.push_str(&rest[..i + 7]);
                if !rest[i..close].contains("castshadow") {
                    out.push_str("castshadow=\"false\" ");
                }
                rest = &rest[i + 7..];
            }
            out.push_str(rest);
            fast = out;
        }
        let mut vfs = MjVfs::new();
        vfs.add_from_buffer(SHARED_SCENE, fast.as_bytes()).map_err(|e| load_err(e.to_string()))?;
        let model = MjModel::from_xml_vfs(path, &vfs).map_err(|e| load_err(e.to_string()))?;
        let q = &model.ffi().vis.quality;
        if q.offsamples != 0 || q.shadowsize != FAST_SHADOW_SIZE {
            return Err(load_err(format!("does not include {SHARED_SCENE}, so {} rendering cannot be applied", quality.name())));
        }
        Ok(Self { model: Arc::new(model), path: path.to_path_buf() })
    }

    /// Wraps a model compiled from an edited spec; `path` names it in errors.
    pub fn from_model(model: MjModel, path: &Path) -> Self {
        Self { model: Arc::new(model), path: path.to_path_buf() }
    }

    /// The file the scene came from.
    pub fn path(&self) -> &Path {
        &self.path
    }

    /// The MuJoCo model.
    pub fn model(&self) -> &MjModel {
        &self.model
    }

    /// Physics timestep in seconds.
    pub fn timestep(&self) -> f64 {
        self.model.ffi().opt.timestep
    }

    /// Number of generalized positions.
    pub fn nq(&self) -> usize {
        self.model.ffi().nq as usize
    }

    /// Number of actuators.
    pub fn nu(&self) -> usize {
        self.model.ffi().nu as usize
    }

    /// Id of the named object of `kind`, if the scene has one.
    pub fn id(&self, kind: MjtObjBase, name: &str) -> Option<usize> {
        self.model.name_to_id(kind, name)
    }

    /// Names of the scene's cameras, in model order.
    pub fn camera_names(&self) -> Vec<String> {
        (0..self.model.ffi().ncam as usize)
            .filter_map(|i| self.model.id_to_name(MjtObjBase::mjOBJ_CAMERA, i).map(str::to_string))
            .collect()
    }

    /// Fresh simulation state at the model's initial configuration (forward kinematics done).
    pub fn new_data(&self) -> SceneData {
        let mut data = MjData::new(self.model.clone());
        data.forward();
        data
    }

    /// Advances `data` by `substeps` physics steps; fails if the state stops being finite.
    pub fn step(&self, data: &mut SceneData, substeps: usize) -> Result<(), SimError> {
        for _ in 0..substeps {
            data.step();
        }
        if data.qpos().iter().chain(data.qvel()).all(|x| x.is_finite()) {
            Ok(())
        } else {
            Err(SimError::Unstable { time: data.time() })
        }
    }

    /// Renders `data` from the named fixed camera at `width` x `height`, headless.
    ///
    /// This opens a renderer for one frame; loops that render every step keep a
    /// [`SceneRenderer`] instead.
    pub fn render_once(
        &self,
        data: &mut SceneData,
        camera: &str,
        width: u32,
        height: u32,
    ) -> Result<Frame, SimError> {
        let mut r = SceneRenderer::new(self, camera, width, height)?;
        r.render(data)
    }
}

/// Serializes every OpenGL call of the process: creating, using and dropping renderers. Each
/// renderer has its own EGL context, but two camera evaluations with two workers ended in a
/// segmentation fault inside Mesa's software driver (`swrast_dri.so`, the same address both
/// times, mid-run) while the two threads rendered at once. The lock costs parallel evaluation
/// time where rendering dominates: 4 insertion episodes (96x128, fast quality, a chunk of 25
/// actions per query) on two workers took 37-44 s with it, 26-27 s without and 41-45 s on one
/// worker; with a policy query every step (temporal ensembling) 50 episodes took 463 s with it
/// and 479 s without. (Three later runs of 12 camera-ACT episodes on two unlocked threads did not
/// crash, so the fault is rare rather than gone.) The CLI therefore runs parallel evaluation
/// and recording with cameras as worker processes, each with its own renderer and no lock to
/// share (`mimic-cli/src/workers.rs`); threads here are for physics-only work and for callers
/// inside one process (the Python package's vector env).
static GL: std::sync::Mutex<()> = std::sync::Mutex::new(());

fn gl_lock() -> std::sync::MutexGuard<'static, ()> {
    // A panic while rendering poisons nothing the lock protects (it guards no data).
    GL.lock().unwrap_or_else(std::sync::PoisonError::into_inner)
}

/// A headless renderer bound to one camera of a scene.
#[derive(Debug)]
pub struct SceneRenderer {
    /// Always `Some` but while dropping (taken out to drop under the GL lock).
    renderer: Option<MjRenderer>,
    width: u32,
    height: u32,
}

impl Drop for SceneRenderer {
    fn drop(&mut self) {
        let _gl = gl_lock();
        drop(self.renderer.take());
    }
}

impl SceneRenderer {
    /// Opens an offscreen EGL context and binds the named camera.
    pub fn new(scene: &Scene, camera: &str, width: u32, height: u32) -> Result<Self, SimError> {
        let render_err = |message: String| SimError::Render {
            width,
            height,
            message,
        };
        let id = scene.model.name_to_id(MjtObjBase::mjOBJ_CAMERA, camera).ok_or_else(|| {
            SimError::NoCamera {
                path: scene.path.clone(),
                camera: camera.to_string(),
                available: scene.camera_names().join(", "),
            }
        })?;
        let _gl = gl_lock();
        let renderer = MjRenderer::builder()
            .width(width)
            .height(height)
            .rgb(true)
            .depth(false)
            .camera(MjvCamera::new_fixed(id))
            .build(&scene.model)
            .map_err(|e| render_err(e.to_string()))?;
        Ok(Self {
            renderer: Some(renderer),
            width,
            height,
        })
    }

    /// Renders the current state.
    pub fn render(&mut self, data: &mut SceneData) -> Result<Frame, SimError> {
        let render_err = |message: String| SimError::Render {
            width: self.width,
            height: self.height,
            message,
        };
        let _gl = gl_lock();
        let renderer = self.renderer.as_mut().ok_or_else(|| render_err("the renderer was dropped".into()))?;
        renderer.sync_data(data).map_err(|e| render_err(e.to_string()))?;
        renderer.render().map_err(|e| render_err(e.to_string()))?;
        let rgb = renderer
            .rgb_flat()
            .ok_or_else(|| render_err("the renderer returned no RGB buffer".into()))?
            .to_vec();
        Ok(Frame {
            width: self.width,
            height: self.height,
            rgb,
        })
    }
}
