//! The ALOHA bimanual tasks of gym-aloha (transfer cube, insertion) in joint-position control,
//! with a Gymnasium-like `reset(seed)` / `step(action)` API.
//!
//! Semantics follow the reference environment (gym-aloha 0.1.5 / the ACT sim scripts): 50 Hz
//! control with 10 physics substeps of 2 ms, the gripper normalization, the start pose, object
//! poses drawn uniformly from a seed, and the 0-4 reward stages from contacts; success is reward
//! 4. Seeds draw through mimic's SplitMix64, so a seed gives the same pose in every mimic build
//! but not the pose NumPy would give gym-aloha for that seed.

use std::collections::BTreeMap;

use mimic_core::policy::{CameraImage, Observation};
use mimic_core::rng::SplitMix64;
use mujoco_rs::prelude::MjtObjBase;
use mujoco_rs::wrappers::mj_editing::MjSpec;

use crate::scene::{RenderQuality, Scene, SceneData, SceneRenderer, SimError, scene_path};

/// Physics substeps per control step (0.02 s / 0.002 s).
pub const SUBSTEPS: usize = 10;
/// Control steps per episode.
pub const EPISODE_STEPS: usize = 400;
/// Control frequency.
pub const FPS: u32 = 50;
/// Finger joint position of a closed gripper.
pub const GRIPPER_CLOSE: f64 = 0.01844;
/// Finger joint position of an open gripper.
pub const GRIPPER_OPEN: f64 = 0.058;
/// Joint positions (and controls) at reset: per arm 6 joints and the two fingers.
pub const START_ARM_POSE: [f64; 16] = [
    0.0, -0.96, 1.16, 0.0, -0.3, 0.0, 0.02239, -0.02239, 0.0, -0.96, 1.16, 0.0, -0.3, 0.0, 0.02239, -0.02239,
];

/// Finger position -> [0 closed, 1 open].
pub fn normalize_gripper(q: f64) -> f64 {
    (q - GRIPPER_CLOSE) / (GRIPPER_OPEN - GRIPPER_CLOSE)
}

/// [0 closed, 1 open] -> finger position.
pub fn unnormalize_gripper(x: f64) -> f64 {
    x * (GRIPPER_OPEN - GRIPPER_CLOSE) + GRIPPER_CLOSE
}

/// Which task.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum AlohaTask {
    /// Pick the cube with the right arm and hand it to the left.
    TransferCube,
    /// Pick peg and socket, one per arm, and insert the peg.
    Insertion,
}

impl AlohaTask {
    /// Parses `transfer_cube` / `insertion`.
    pub fn parse(name: &str) -> Option<Self> {
        match name {
            "transfer_cube" | "transfer-cube" | "AlohaTransferCube-v0" => Some(Self::TransferCube),
            "insertion" | "AlohaInsertion-v0" => Some(Self::Insertion),
            _ => None,
        }
    }

    /// The CLI name.
    pub fn name(self) -> &'static str {
        match self {
            Self::TransferCube => "transfer_cube",
            Self::Insertion => "insertion",
        }
    }

    /// The task string written to datasets.
    pub fn instruction(self) -> &'static str {
        match self {
            Self::TransferCube => "Pick up the cube with the right arm and transfer it to the left arm.",
            Self::Insertion => "Insert the peg into the socket.",
        }
    }

    /// The joint-controlled scene file.
    pub fn scene_file(self) -> &'static str {
        match self {
            Self::TransferCube => "bimanual_viperx_transfer_cube.xml",
            Self::Insertion => "bimanual_viperx_insertion.xml",
        }
    }

    /// The end-effector (mocap) twin's scene file.
    pub fn ee_scene_file(self) -> &'static str {
        match self {
            Self::TransferCube => "bimanual_viperx_end_effector_transfer_cube.xml",
            Self::Insertion => "bimanual_viperx_end_effector_insertion.xml",
        }
    }

    /// Length of the environment state (the objects' free-joint qpos).
    pub fn object_dof(self) -> usize {
        match self {
            Self::TransferCube => 7,
            Self::Insertion => 14,
        }
    }

    /// Object poses for `seed`: cube x~U[0,0.2], y~U[0.4,0.6]; peg x~U[0.1,0.2], socket
    /// x~U[-0.2,-0.1], both y~U[0.4,0.6]; z 0.05 and identity quaternions.
    pub fn sample_objects(self, seed: u64) -> Vec<f64> {
        let mut rng = SplitMix64::new(seed);
        let mut u = |lo: f64, hi: f64| lo + (hi - lo) * rng.next_f64();
        match self {
            Self::TransferCube => vec![u(0.0, 0.2), u(0.4, 0.6), 0.05, 1.0, 0.0, 0.0, 0.0],
            Self::Insertion => {
                let (px, py) = (u(0.1, 0.2), u(0.4, 0.6));
                let (sx, sy) = (u(-0.2, -0.1), u(0.4, 0.6));
                vec![px, py, 0.05, 1.0, 0.0, 0.0, 0.0, sx, sy, 0.05, 1.0, 0.0, 0.0, 0.0]
            }
        }
    }
}

/// Geom ids the reward looks at.
#[derive(Debug, Clone)]
struct ContactIds {
    left_finger: usize,
    right_finger: usize,
    table: usize,
    /// Transfer cube: the box. Insertion: the peg.
    object: usize,
    /// Insertion: socket walls.
    sockets: Vec<usize>,
    /// Insertion: the pin inside the socket.
    pin: Option<usize>,
}

impl ContactIds {
    fn find(scene: &Scene, task: AlohaTask) -> Result<Self, SimError> {
        let id = |name: &str| {
            scene.id(MjtObjBase::mjOBJ_GEOM, name).ok_or_else(|| SimError::SceneLoad {
                path: scene.path().to_path_buf(),
                message: format!("no geom named `{name}`"),
            })
        };
        Ok(match task {
            AlohaTask::TransferCube => Self {
                left_finger: id("vx300s_left/10_left_gripper_finger")?,
                right_finger: id("vx300s_right/10_right_gripper_finger")?,
                table: id("table")?,
                object: id("red_box")?,
                sockets: Vec::new(),
                pin: None,
            },
            AlohaTask::Insertion => Self {
                left_finger: id("vx300s_left/10_left_gripper_finger")?,
                right_finger: id("vx300s_right/10_right_gripper_finger")?,
                table: id("table")?,
                object: id("red_peg")?,
                sockets: (1..=4).map(|i| id(&format!("socket-{i}"))).collect::<Result<_, _>>()?,
                pin: Some(id("pin")?),
            },
        })
    }
}

/// The reward stage (0-4) of the current contacts.
fn reward(task: AlohaTask, ids: &ContactIds, data: &SceneData) -> u8 {
    let pairs: Vec<(usize, usize)> =
        data.contact().iter().map(|c| (c.geom[0] as usize, c.geom[1] as usize)).collect();
    let touch = |a: usize, b: usize| pairs.iter().any(|&(x, y)| (x == a && y == b) || (x == b && y == a));
    let touch_any = |set: &[usize], b: usize| set.iter().any(|&a| touch(a, b));
    match task {
        AlohaTask::TransferCube => {
            let right = touch(ids.object, ids.right_finger);
            let left = touch(ids.object, ids.left_finger);
            let on_table = touch(ids.object, ids.table);
            let mut r = 0;
            if right {
                r = 1;
            }
            if right && !on_table {
                r = 2;
            }
            if left {
                r = 3;
            }
            if left && !on_table {
                r = 4;
            }
            r
        }
        AlohaTask::Insertion => {
            let left = touch_any(&ids.sockets, ids.left_finger);
            let right = touch(ids.object, ids.right_finger);
            let peg_table = touch(ids.object, ids.table);
            let socket_table = touch_any(&ids.sockets, ids.table);
            let peg_socket = touch_any(&ids.sockets, ids.object);
            let pin = ids.pin.is_some_and(|p| touch(ids.object, p));
            let mut r = 0;
            if left && right {
                r = 1;
            }
            if left && right && !peg_table && !socket_table {
                r = 2;
            }
            if peg_socket && !peg_table && !socket_table {
                r = 3;
            }
            if pin {
                r = 4;
            }
            r
        }
    }
}

/// Robot state from qpos/qvel: 6 arm joints and the normalized gripper, per arm.
fn robot_state(data: &SceneData) -> (Vec<f32>, Vec<f32>) {
    let (q, v) = (data.qpos(), data.qvel());
    let mut pos = Vec::with_capacity(14);
    let mut vel = Vec::with_capacity(14);
    for arm in 0..2 {
        let o = arm * 8;
        pos.extend(q[o..o + 6].iter().map(|&x| x as f32));
        pos.push(normalize_gripper(q[o + 6]) as f32);
        vel.extend(v[o..o + 6].iter().map(|&x| x as f32));
        vel.push((v[o + 6] / (GRIPPER_OPEN - GRIPPER_CLOSE)) as f32);
    }
    (pos, vel)
}

/// What one `step` returns.
#[derive(Debug, Clone)]
pub struct Step {
    /// The observation after the step.
    pub obs: Observation,
    /// Reward stage 0-4.
    pub reward: u8,
    /// Success (reward 4) was reached at this step.
    pub terminated: bool,
    /// The episode's step limit was reached.
    pub truncated: bool,
}

/// The objects' free-joint poses (an observation's `environment_state`).
fn object_poses(data: &SceneData) -> Vec<f32> {
    data.qpos()[16..].iter().map(|&x| x as f32).collect()
}

/// Puts `data` at the start of an episode with the given object poses.
fn reset_data(data: &mut SceneData, objects: &[f64]) {
    data.reset();
    data.qpos_mut()[..16].copy_from_slice(&START_ARM_POSE);
    data.qpos_mut()[16..16 + objects.len()].copy_from_slice(objects);
    data.ctrl_mut()[..16].copy_from_slice(&START_ARM_POSE);
    data.forward();
}

/// One control step of a 14-D action (6 arm targets and a [0, 1] gripper, per arm).
fn step_data(scene: &Scene, data: &mut SceneData, action: &[f32]) -> Result<(), SimError> {
    assert_eq!(action.len(), 14, "ALOHA actions have 14 values");
    let mut ctrl = [0.0f64; 16];
    for arm in 0..2 {
        let (a, c) = (arm * 7, arm * 8);
        for j in 0..6 {
            ctrl[c + j] = f64::from(action[a + j]);
        }
        let g = unnormalize_gripper(f64::from(action[a + 6]));
        ctrl[c + 6] = g;
        ctrl[c + 7] = -g;
    }
    data.ctrl_mut()[..16].copy_from_slice(&ctrl);
    scene.step(data, SUBSTEPS)
}

/// The joint-controlled scene without cameras: the physics of [`AlohaEnv`], step for step the
/// same, in a form an expert can keep (it holds no renderer, so it moves between threads).
#[derive(Debug)]
pub struct AlohaPhysics {
    task: AlohaTask,
    scene: Scene,
    data: SceneData,
}

impl AlohaPhysics {
    /// Loads the task's scene.
    pub fn new(task: AlohaTask) -> Result<Self, SimError> {
        let scene = Scene::load(&scene_path(task.scene_file()))?;
        let data = scene.new_data();
        Ok(Self { task, scene, data })
    }

    /// Starts an episode with the given object poses.
    pub fn reset_with_objects(&mut self, objects: &[f64]) {
        assert_eq!(objects.len(), self.task.object_dof(), "object pose length");
        reset_data(&mut self.data, objects);
    }

    /// One control step (as [`AlohaEnv::step`]).
    pub fn step(&mut self, action: &[f32]) -> Result<(), SimError> {
        step_data(&self.scene, &mut self.data, action)
    }

    /// The robot state (an observation's `state`) and the objects' poses (its
    /// `environment_state`).
    pub fn observed(&self) -> (Vec<f32>, Vec<f32>) {
        (robot_state(&self.data).0, object_poses(&self.data))
    }
}

/// One ALOHA environment: the joint-controlled scene, its state and its cameras.
#[derive(Debug)]
pub struct AlohaEnv {
    task: AlohaTask,
    scene: Scene,
    data: SceneData,
    ids: ContactIds,
    renderers: Vec<(String, SceneRenderer)>,
    /// Renderers of [`AlohaEnv::render_view`], made on first use: (camera, width, height).
    views: Vec<((String, u32, u32), SceneRenderer)>,
    render: bool,
    steps: usize,
    max_steps: usize,
}

impl AlohaEnv {
    /// Loads the task's scene; `cameras` are rendered at `width` x `height` into every
    /// observation (none: no rendering at all).
    pub fn new(task: AlohaTask, cameras: &[&str], width: u32, height: u32) -> Result<Self, SimError> {
        Self::with_quality(task, cameras, width, height, RenderQuality::Reference)
    }

    /// As [`AlohaEnv::new`], with the cameras rendered at `quality`.
    pub fn with_quality(task: AlohaTask, cameras: &[&str], width: u32, height: u32, quality: RenderQuality) -> Result<Self, SimError> {
        let scene = Scene::load_with_quality(&scene_path(task.scene_file()), quality)?;
        let ids = ContactIds::find(&scene, task)?;
        let mut renderers = Vec::new();
        for cam in cameras {
            renderers.push((cam.to_string(), SceneRenderer::new(&scene, cam, width, height)?));
        }
        let data = scene.new_data();
        Ok(Self { task, scene, data, ids, renderers, views: Vec::new(), render: true, steps: 0, max_steps: EPISODE_STEPS })
    }

    /// The task.
    pub fn task(&self) -> AlohaTask {
        self.task
    }

    /// Turns camera rendering on or off (on by default when cameras were given); off, the
    /// observations carry no images.
    pub fn set_rendering(&mut self, on: bool) {
        self.render = on;
    }

    /// Changes the step limit (default 400).
    pub fn set_max_steps(&mut self, n: usize) {
        self.max_steps = n.max(1);
    }

    /// Control steps taken in this episode.
    pub fn steps(&self) -> usize {
        self.steps
    }

    /// Starts an episode with object poses drawn from `seed`.
    pub fn reset(&mut self, seed: u64) -> Result<Observation, SimError> {
        let objects = self.task.sample_objects(seed);
        self.reset_with_objects(&objects)
    }

    /// Starts an episode with the given object poses (the environment state).
    pub fn reset_with_objects(&mut self, objects: &[f64]) -> Result<Observation, SimError> {
        assert_eq!(objects.len(), self.task.object_dof(), "object pose length");
        reset_data(&mut self.data, objects);
        self.steps = 0;
        self.observe()
    }

    /// Applies a 14-D action (6 arm targets and a [0, 1] gripper, per arm) for one control step.
    pub fn step(&mut self, action: &[f32]) -> Result<Step, SimError> {
        step_data(&self.scene, &mut self.data, action)?;
        self.steps += 1;
        let reward = reward(self.task, &self.ids, &self.data);
        let obs = self.observe()?;
        Ok(Step { obs, reward, terminated: reward == 4, truncated: self.steps >= self.max_steps })
    }

    /// Moves the first object (cube, peg) by `dxy`, at rest, if it is still low (its centre at
    /// most 6 cm up: on the table, or barely lifted), and returns the new observation; `None`
    /// where it is higher (carried).
    pub fn move_object(&mut self, dxy: [f64; 2]) -> Result<Option<Observation>, SimError> {
        let q = self.data.qpos();
        if q[18] > 0.06 {
            return Ok(None);
        }
        self.data.qpos_mut()[16] += dxy[0];
        self.data.qpos_mut()[17] += dxy[1];
        for v in &mut self.data.qvel_mut()[16..22] {
            *v = 0.0;
        }
        self.data.forward();
        self.observe().map(Some)
    }

    /// Renders `camera` at `width` x `height` now, whatever the observations carry (a viewer's
    /// frame: gymnasium's `render()`). The renderer is made on the first call for that camera
    /// and size and kept.
    pub fn render_view(&mut self, camera: &str, width: u32, height: u32) -> Result<CameraImage, SimError> {
        let key = (camera.to_string(), width, height);
        let i = match self.views.iter().position(|(k, _)| *k == key) {
            Some(i) => i,
            None => {
                self.views.push((key, SceneRenderer::new(&self.scene, camera, width, height)?));
                self.views.len() - 1
            }
        };
        let f = self.views[i].1.render(&mut self.data)?;
        Ok(CameraImage { height: f.height, width: f.width, pixels: f.rgb })
    }

    /// The current reward stage.
    pub fn reward(&self) -> u8 {
        reward(self.task, &self.ids, &self.data)
    }

    fn observe(&mut self) -> Result<Observation, SimError> {
        let (state, velocity) = robot_state(&self.data);
        let env = object_poses(&self.data);
        let mut images = BTreeMap::new();
        for (name, r) in self.renderers.iter_mut().filter(|_| self.render) {
            let f = r.render(&mut self.data)?;
            images.insert(name.clone(), CameraImage { height: f.height, width: f.width, pixels: f.rgb });
        }
        Ok(Observation { state, velocity: Some(velocity), environment_state: Some(env), images })
    }
}

/// The end-effector twin: mocap bodies welded to the grippers, driven by poses.
#[derive(Debug)]
pub struct EndEffectorTwin {
    task: AlohaTask,
    scene: Scene,
    data: SceneData,
    mocap: [usize; 2],
    ids: ContactIds,
    /// The gripper bodies the welds hold (left, right).
    grippers: [usize; 2],
    /// Each weld's mocap pose in its gripper body's frame (position, orientation), as MuJoCo
    /// takes it from the model's reference configuration when the weld names no pose.
    weld_offset: [([f64; 3], [f64; 4]); 2],
}

/// `a + b`.
pub fn add(a: [f64; 3], b: [f64; 3]) -> [f64; 3] {
    [a[0] + b[0], a[1] + b[1], a[2] + b[2]]
}

/// `a - b`.
pub fn sub(a: [f64; 3], b: [f64; 3]) -> [f64; 3] {
    [a[0] - b[0], a[1] - b[1], a[2] - b[2]]
}

/// The Euclidean length of `a`.
pub fn norm(a: [f64; 3]) -> f64 {
    (a[0] * a[0] + a[1] * a[1] + a[2] * a[2]).sqrt()
}

/// `q` scaled to unit length (a zero quaternion stays finite).
pub fn quat_normalized(q: [f64; 4]) -> [f64; 4] {
    let n = q.iter().map(|x| x * x).sum::<f64>().sqrt().max(1e-12);
    q.map(|x| x / n)
}

/// `v` rotated by the unit quaternion `q` (w, x, y, z).
pub fn quat_rotate(q: [f64; 4], v: [f64; 3]) -> [f64; 3] {
    let [w, x, y, z] = q;
    // t = 2 (q_vec x v); v' = v + w t + q_vec x t
    let t = [2.0 * (y * v[2] - z * v[1]), 2.0 * (z * v[0] - x * v[2]), 2.0 * (x * v[1] - y * v[0])];
    [
        v[0] + w * t[0] + (y * t[2] - z * t[1]),
        v[1] + w * t[1] + (z * t[0] - x * t[2]),
        v[2] + w * t[2] + (x * t[1] - y * t[0]),
    ]
}

/// The conjugate (inverse of a unit quaternion).
pub fn quat_conj(q: [f64; 4]) -> [f64; 4] {
    [q[0], -q[1], -q[2], -q[3]]
}

/// Hamilton product of (w, x, y, z) quaternions.
pub fn quat_mul(a: [f64; 4], b: [f64; 4]) -> [f64; 4] {
    [
        a[0] * b[0] - a[1] * b[1] - a[2] * b[2] - a[3] * b[3],
        a[0] * b[1] + a[1] * b[0] + a[2] * b[3] - a[3] * b[2],
        a[0] * b[2] - a[1] * b[3] + a[2] * b[0] + a[3] * b[1],
        a[0] * b[3] + a[1] * b[2] - a[2] * b[1] + a[3] * b[0],
    ]
}

/// The welds' rotational weight in the mocap twin (see [`EndEffectorTwin::new`]).
pub const WELD_TORQUESCALE: f64 = 5.0;

/// Initial mocap positions (left, right) and the identity orientation.
pub const INIT_MOCAP: [[f64; 3]; 2] = [[-0.31718881, 0.5, 0.29525084], [0.31718881, 0.49999888, 0.29525084]];

/// One arm's end-effector command.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct EeCommand {
    /// Position.
    pub xyz: [f64; 3],
    /// Orientation (w, x, y, z).
    pub quat: [f64; 4],
    /// Gripper, 0 closed .. 1 open.
    pub gripper: f64,
}

impl EndEffectorTwin {
    /// Loads the task's mocap twin.
    ///
    /// MuJoCo 3.0 fixed how weld constraints are regularized (`efc_diagApprox`), which made the
    /// welds of these scenes much softer in rotation than in MuJoCo 2.3.7, the version the
    /// reference experts were written for: the arms then lag their mocap targets against the
    /// joints' friction and miss the cube by a centimetre. Setting the welds' `torquescale` to
    /// [`WELD_TORQUESCALE`] restores the reference's tracking (the finger-to-cube offsets at
    /// grasp time agree with MuJoCo 2.3.7's to about 2 mm; the default of 1 misses by 1-2 cm).
    pub fn new(task: AlohaTask) -> Result<Self, SimError> {
        let path = scene_path(task.ee_scene_file());
        if !path.is_file() {
            return Err(SimError::SceneMissing { path, hint: mimic_core::third_party::FIX_HINT });
        }
        let load_err = |message: String| SimError::SceneLoad { path: path.clone(), message };
        let mut spec = MjSpec::from_xml(&path).map_err(|e| load_err(e.to_string()))?;
        for eq in spec.equality_iter_mut() {
            eq.data_mut()[10] = WELD_TORQUESCALE;
        }
        let model = spec.compile().map_err(|e| load_err(e.to_string()))?;
        let scene = Scene::from_model(model, &path);
        let body_of = |name: &str| {
            scene.id(MjtObjBase::mjOBJ_BODY, name).ok_or_else(|| SimError::SceneLoad {
                path: scene.path().to_path_buf(),
                message: format!("no body named `{name}`"),
            })
        };
        let mocap_of = |name: &str| -> Result<usize, SimError> {
            let m = scene.model().body_mocapid()[body_of(name)?];
            usize::try_from(m).map_err(|_| SimError::SceneLoad {
                path: scene.path().to_path_buf(),
                message: format!("body `{name}` is not a mocap body"),
            })
        };
        let mocap = [mocap_of("mocap_left")?, mocap_of("mocap_right")?];
        let grippers = [body_of("vx300s_left/gripper_link")?, body_of("vx300s_right/gripper_link")?];
        let ids = ContactIds::find(&scene, task)?;
        let mut data = scene.new_data();
        // The reference configuration (qpos0, each mocap where the model puts it): MuJoCo takes
        // the welds' relative poses from it when the model names none, as these scenes do.
        data.reset();
        data.forward();
        let weld_offset = [0, 1].map(|arm| {
            let (pg, qg) = (data.xpos()[grippers[arm]], data.xquat()[grippers[arm]]);
            let (pm, qm) = (data.mocap_pos()[mocap[arm]], data.mocap_quat()[mocap[arm]]);
            let inv = quat_conj(qg);
            (quat_rotate(inv, sub(pm, pg)), quat_mul(inv, qm))
        });
        Ok(Self { task, scene, data, mocap, ids, grippers, weld_offset })
    }

    /// Puts the twin in the joint environment's state, at rest: arm joints and grippers from
    /// `state` (as observed: 6 joints and the normalized gripper per arm), the objects' poses
    /// from `objects`, the gripper controls where the fingers are, and each mocap where its weld
    /// holds the gripper now, so that the welds pull nothing until a command moves them.
    pub fn sync(&mut self, state: &[f32], objects: &[f64]) {
        self.data.reset();
        for arm in 0..2 {
            let (o, c) = (arm * 7, arm * 8);
            for j in 0..6 {
                self.data.qpos_mut()[c + j] = f64::from(state[o + j]);
            }
            let g = unnormalize_gripper(f64::from(state[o + 6]));
            self.data.qpos_mut()[c + 6] = g;
            self.data.qpos_mut()[c + 7] = -g;
            self.data.ctrl_mut()[arm * 2] = g;
            self.data.ctrl_mut()[arm * 2 + 1] = -g;
        }
        self.data.qpos_mut()[16..16 + objects.len()].copy_from_slice(objects);
        self.data.forward();
        for arm in 0..2 {
            let (p, q) = self.ee_pose(arm);
            self.data.mocap_pos_mut()[self.mocap[arm]] = p;
            self.data.mocap_quat_mut()[self.mocap[arm]] = q;
        }
        self.data.forward();
    }

    /// Arm `arm`'s (0 left, 1 right) end-effector pose in the frame the mocap commands use:
    /// where its mocap would sit with the weld satisfied.
    pub fn ee_pose(&self, arm: usize) -> ([f64; 3], [f64; 4]) {
        let (pg, qg) = (self.data.xpos()[self.grippers[arm]], self.data.xquat()[self.grippers[arm]]);
        let (d, qo) = self.weld_offset[arm];
        (add(pg, quat_rotate(qg, d)), quat_mul(qg, qo))
    }

    /// Resets the arms to the start pose, the mocaps to their initial poses, the grippers closed.
    pub fn reset(&mut self, objects: &[f64]) {
        self.data.reset();
        self.data.qpos_mut()[..16].copy_from_slice(&START_ARM_POSE);
        self.data.qpos_mut()[16..16 + objects.len()].copy_from_slice(objects);
        for (arm, &m) in self.mocap.iter().enumerate() {
            self.data.mocap_pos_mut()[m] = INIT_MOCAP[arm];
            self.data.mocap_quat_mut()[m] = [1.0, 0.0, 0.0, 0.0];
        }
        let close = [GRIPPER_CLOSE, -GRIPPER_CLOSE, GRIPPER_CLOSE, -GRIPPER_CLOSE];
        self.data.ctrl_mut()[..4].copy_from_slice(&close);
        self.data.forward();
    }

    /// Robot state (as the joint environment reports it) and the two gripper controls.
    pub fn state(&self) -> (Vec<f32>, [f64; 2]) {
        let (pos, _) = robot_state(&self.data);
        let c = self.data.ctrl();
        (pos, [c[0], c[2]])
    }

    /// The reward stage of the twin's current contacts (how well the plan itself does).
    pub fn reward(&self) -> u8 {
        reward(self.task, &self.ids, &self.data)
    }

    /// The objects' free-joint qpos (the environment state).
    pub fn objects(&self) -> Vec<f64> {
        self.data.qpos()[16..].to_vec()
    }

    /// World position of the named geom's frame.
    pub fn geom_position(&self, name: &str) -> Option<[f64; 3]> {
        let id = self.scene.id(MjtObjBase::mjOBJ_GEOM, name)?;
        Some(self.data.geom_xpos()[id])
    }

    /// World position of the named body.
    pub fn body_position(&self, name: &str) -> Option<[f64; 3]> {
        let id = self.scene.id(MjtObjBase::mjOBJ_BODY, name)?;
        Some(self.data.xpos()[id])
    }

    /// One control step with both arms' commands.
    pub fn step(&mut self, left: &EeCommand, right: &EeCommand) -> Result<(), SimError> {
        for (cmd, &m) in [left, right].into_iter().zip(&self.mocap) {
            self.data.mocap_pos_mut()[m] = cmd.xyz;
            self.data.mocap_quat_mut()[m] = quat_normalized(cmd.quat);
        }
        let (lg, rg) = (unnormalize_gripper(left.gripper), unnormalize_gripper(right.gripper));
        self.data.ctrl_mut()[..4].copy_from_slice(&[lg, -lg, rg, -rg]);
        self.scene.step(&mut self.data, SUBSTEPS)
    }
}
