//! `mimic._native`: the Rust half of the `mimic` Python package (`python/mimic`).
//!
//! - [`AlohaWorkers`]: ALOHA simulations, each on its own thread (its physics, its renderers),
//!   stepped together with the GIL released and read out into caller-owned NumPy arrays. The
//!   gymnasium envs of `mimic.envs` (one simulation) and `mimic.vector` (several) sit on it.
//! - [`Dataset`]: a LeRobot dataset (v2.0/v2.1/v3.0) read as LeRobot's `LeRobotDataset` reads it,
//!   `delta_timestamps` included, batches decoded on Rust threads.
//! - [`Policy`]: a trained or imported mimic checkpoint acting on observations.
//! - [`job`]: the application library's jobs (`mimic.train`, `mimic.record`,
//!   `mimic.eval_offline`, `mimic.eval_sim`): a spec as JSON in, the report as JSON out, progress
//!   to a Python callback, Ctrl-C stopping a training run at its next step; errors raise
//!   [`MimicError`] with the text the command line prints.

use std::collections::BTreeMap;
use std::path::PathBuf;
use std::sync::mpsc;
use std::sync::{Arc, Mutex};
use std::thread::JoinHandle;

use mimic_core::policy::{CameraImage, Observation};
use mimic_data::dataset::{LeRobotDataset, VideoCache};
use mimic_sim::aloha::{AlohaEnv, AlohaTask};
use mimic_sim::RenderQuality;
use numpy::{PyArray1, PyArray2, PyArrayMethods, PyReadonlyArray1, PyReadonlyArray2, PyReadonlyArray3, PyReadwriteArray1, PyReadwriteArray2, PyReadwriteArray4, PyUntypedArrayMethods};
use pyo3::exceptions::{PyRuntimeError, PyValueError};
use pyo3::prelude::*;
use pyo3::types::PyDict;

pyo3::create_exception!(_native, MimicError, PyValueError, "A mimic job refused its input or failed; the message names the file, the key and the reason.");

fn value_err(e: impl std::fmt::Display) -> PyErr {
    PyValueError::new_err(e.to_string())
}

fn runtime_err(e: impl std::fmt::Display) -> PyErr {
    PyRuntimeError::new_err(e.to_string())
}

// ------------------------------------------------------------------------------------ simulation

enum Command {
    Reset(u64),
    Step(Vec<f32>),
    View { camera: String, width: u32, height: u32 },
}

struct Reply {
    state: Vec<f32>,
    environment_state: Vec<f32>,
    pixels: Option<Vec<u8>>,
    reward: u8,
}

struct Worker {
    commands: Option<mpsc::Sender<Command>>,
    replies: Mutex<mpsc::Receiver<Result<Reply, String>>>,
    thread: Option<JoinHandle<()>>,
}

/// What one simulation thread runs: it owns its environment (EGL contexts stay on the thread
/// that made them) and answers each command with one reply.
fn serve(env: &mut AlohaEnv, camera: Option<&str>, commands: &mpsc::Receiver<Command>, replies: &mpsc::Sender<Result<Reply, String>>) {
    let pixels_of = |obs: &mut Observation| camera.and_then(|c| obs.images.remove(c)).map(|img| img.pixels);
    while let Ok(cmd) = commands.recv() {
        let reply = match cmd {
            Command::Reset(seed) => env.reset(seed).map(|mut obs| Reply {
                pixels: pixels_of(&mut obs),
                state: obs.state,
                environment_state: obs.environment_state.unwrap_or_default(),
                reward: 0,
            }),
            Command::Step(action) => env.step(&action).map(|mut step| Reply {
                pixels: pixels_of(&mut step.obs),
                state: step.obs.state,
                environment_state: step.obs.environment_state.unwrap_or_default(),
                reward: step.reward,
            }),
            Command::View { camera, width, height } => env.render_view(&camera, width, height).map(|img| Reply {
                state: Vec::new(),
                environment_state: Vec::new(),
                pixels: Some(img.pixels),
                reward: env.reward(),
            }),
        };
        if replies.send(reply.map_err(|e| e.to_string())).is_err() {
            return;
        }
    }
}

/// `n` ALOHA simulations of one task, each on its own thread. `camera` (or none) is rendered at
/// `width` x `height` into every observation.
#[pyclass(module = "mimic._native")]
struct AlohaWorkers {
    workers: Vec<Worker>,
    task: AlohaTask,
    camera: Option<String>,
    width: u32,
    height: u32,
}

/// Ends worker threads: every channel is closed first, so all threads stop at once, then each is
/// joined.
fn stop_threads<'a, C: 'a>(workers: impl Iterator<Item = (&'a mut Option<C>, &'a mut Option<JoinHandle<()>>)>) {
    let mut threads = Vec::new();
    for (channel, thread) in workers {
        drop(channel.take());
        threads.extend(thread.take());
    }
    for t in threads {
        let _ = t.join();
    }
}

impl Drop for AlohaWorkers {
    fn drop(&mut self) {
        stop_threads(self.workers.iter_mut().map(|w| (&mut w.commands, &mut w.thread)));
    }
}

impl AlohaWorkers {
    fn exchange(&self, commands: Vec<Command>) -> Result<Vec<Reply>, String> {
        for (w, cmd) in self.workers.iter().zip(commands) {
            let tx = w.commands.as_ref().ok_or("the simulations were closed")?;
            tx.send(cmd).map_err(|_| "a simulation thread ended".to_string())?;
        }
        let mut out = Vec::with_capacity(self.workers.len());
        let mut first_err = None;
        for (i, w) in self.workers.iter().enumerate() {
            let rx = w.replies.lock().unwrap_or_else(std::sync::PoisonError::into_inner);
            match rx.recv() {
                Ok(Ok(r)) => out.push(r),
                Ok(Err(e)) => {
                    first_err.get_or_insert(format!("env {i}: {e}"));
                }
                Err(_) => {
                    first_err.get_or_insert(format!("env {i}: the simulation thread ended"));
                }
            }
        }
        match first_err {
            Some(e) => Err(e),
            None => Ok(out),
        }
    }
}

#[pymethods]
impl AlohaWorkers {
    #[new]
    #[pyo3(signature = (task, n, camera, width, height, render_quality))]
    fn new(py: Python<'_>, task: &str, n: usize, camera: Option<String>, width: u32, height: u32, render_quality: &str) -> PyResult<Self> {
        let t = AlohaTask::parse(task).ok_or_else(|| value_err(format!("unknown task `{task}` (transfer_cube, insertion)")))?;
        let quality = RenderQuality::parse(render_quality)
            .ok_or_else(|| value_err(format!("unknown render_quality `{render_quality}` (reference, fast, draft)")))?;
        if n == 0 {
            return Err(value_err("at least one environment is needed"));
        }
        if camera.is_some() && (width == 0 || height == 0) {
            return Err(value_err(format!("image size {width}x{height}: both must be positive")));
        }
        let mut workers = Vec::with_capacity(n);
        let mut ready = Vec::with_capacity(n);
        for _ in 0..n {
            let (cmd_tx, cmd_rx) = mpsc::channel::<Command>();
            let (rep_tx, rep_rx) = mpsc::channel::<Result<Reply, String>>();
            let (ready_tx, ready_rx) = mpsc::channel::<Result<(), String>>();
            let cam = camera.clone();
            let thread = std::thread::Builder::new()
                .name("mimic-sim".into())
                .spawn(move || {
                    let cams: Vec<&str> = cam.iter().map(String::as_str).collect();
                    let mut env = match AlohaEnv::with_quality(t, &cams, width, height, quality) {
                        Ok(mut env) => {
                            // The gymnasium wrappers (TimeLimit, the vector env) end episodes.
                            env.set_max_steps(usize::MAX);
                            let _ = ready_tx.send(Ok(()));
                            env
                        }
                        Err(e) => {
                            let _ = ready_tx.send(Err(e.to_string()));
                            return;
                        }
                    };
                    serve(&mut env, cam.as_deref(), &cmd_rx, &rep_tx);
                })
                .map_err(runtime_err)?;
            workers.push(Worker { commands: Some(cmd_tx), replies: Mutex::new(rep_rx), thread: Some(thread) });
            ready.push(ready_rx);
        }
        let me = Self { workers, task: t, camera, width, height };
        let started: Result<(), String> = py.detach(move || {
            for rx in ready {
                rx.recv().map_err(|_| "a simulation thread ended while starting".to_string())??;
            }
            Ok(())
        });
        started.map_err(runtime_err)?;
        Ok(me)
    }

    /// Simulations.
    #[getter]
    fn num_envs(&self) -> usize {
        self.workers.len()
    }

    /// Length of the environment state (object poses): 7 for the cube, 14 for peg and socket.
    #[getter]
    fn environment_state_dim(&self) -> usize {
        self.task.object_dof()
    }

    /// Resets (`resets[i]` is a seed) or steps (`None`: with `actions[i]`) every simulation, in
    /// parallel with the GIL released, and writes each one's observation into row `i` of the
    /// given arrays (`pixels` when a camera renders). Returns the reward stages.
    #[pyo3(signature = (resets, actions, agent_pos, environment_state, reward, pixels=None))]
    fn run(
        &self,
        py: Python<'_>,
        resets: Vec<Option<u64>>,
        actions: PyReadonlyArray2<'_, f32>,
        mut agent_pos: PyReadwriteArray2<'_, f64>,
        mut environment_state: PyReadwriteArray2<'_, f64>,
        mut reward: PyReadwriteArray1<'_, f64>,
        pixels: Option<PyReadwriteArray4<'_, u8>>,
    ) -> PyResult<()> {
        let n = self.workers.len();
        let env_dim = self.task.object_dof();
        if resets.len() != n || actions.shape() != [n, 14] {
            return Err(value_err(format!("expected {n} resets and actions of shape ({n}, 14), got {} and {:?}", resets.len(), actions.shape())));
        }
        if agent_pos.shape() != [n, 14] || environment_state.shape() != [n, env_dim] || reward.shape() != [n] {
            return Err(value_err("output arrays have the wrong shape"));
        }
        let frame = (self.height * self.width * 3) as usize;
        let mut pixels = pixels;
        if let Some(p) = &pixels {
            if self.camera.is_none() || p.shape() != [n, self.height as usize, self.width as usize, 3] {
                return Err(value_err("pixels array has the wrong shape (or no camera renders)"));
            }
        }
        let acts = actions.as_slice().map_err(value_err)?;
        let commands: Vec<Command> = resets
            .iter()
            .enumerate()
            .map(|(i, r)| match r {
                Some(seed) => Command::Reset(*seed),
                None => Command::Step(acts[i * 14..(i + 1) * 14].to_vec()),
            })
            .collect();
        let pos = agent_pos.as_slice_mut().map_err(value_err)?;
        let env = environment_state.as_slice_mut().map_err(value_err)?;
        let rew = reward.as_slice_mut().map_err(value_err)?;
        let mut px = match pixels.as_mut() {
            Some(p) => Some(p.as_slice_mut().map_err(value_err)?),
            None => None,
        };
        py.detach(|| -> Result<(), String> {
            let replies = self.exchange(commands)?;
            for (i, r) in replies.into_iter().enumerate() {
                for (d, s) in pos[i * 14..(i + 1) * 14].iter_mut().zip(&r.state) {
                    *d = f64::from(*s);
                }
                for (d, s) in env[i * env_dim..(i + 1) * env_dim].iter_mut().zip(&r.environment_state) {
                    *d = f64::from(*s);
                }
                rew[i] = f64::from(r.reward);
                if let (Some(px), Some(src)) = (px.as_deref_mut(), r.pixels.as_ref()) {
                    px[i * frame..(i + 1) * frame].copy_from_slice(src);
                }
            }
            Ok(())
        })
        .map_err(runtime_err)
    }

    /// Renders `camera` of simulation `index` at `width` x `height` (a viewer's frame).
    fn view<'py>(&self, py: Python<'py>, index: usize, camera: &str, width: u32, height: u32) -> PyResult<Bound<'py, PyAny>> {
        let w = self.workers.get(index).ok_or_else(|| value_err(format!("no env {index}")))?;
        let cam = camera.to_string();
        let reply = py.detach(|| -> Result<Reply, String> {
            w.commands
                .as_ref()
                .ok_or("the simulations were closed")?
                .send(Command::View { camera: cam, width, height })
                .map_err(|_| "the simulation thread ended".to_string())?;
            let rx = w.replies.lock().unwrap_or_else(std::sync::PoisonError::into_inner);
            rx.recv().map_err(|_| "the simulation thread ended".to_string())?
        });
        let pixels = reply.map_err(runtime_err)?.pixels.unwrap_or_default();
        Ok(PyArray1::from_vec(py, pixels).reshape([height as usize, width as usize, 3])?.into_any())
    }

    /// Stops the simulation threads (also done when the object is collected).
    fn close(&mut self, py: Python<'_>) {
        py.detach(|| stop_threads(self.workers.iter_mut().map(|w| (&mut w.commands, &mut w.thread))));
    }
}

/// The object poses episode `seed` starts from (the environment state at reset).
#[pyfunction]
fn sample_objects(task: &str, seed: u64) -> PyResult<Vec<f64>> {
    let t = AlohaTask::parse(task).ok_or_else(|| value_err(format!("unknown task `{task}`")))?;
    Ok(t.sample_objects(seed))
}

// ---------------------------------------------------------------------------------------- loader

/// A LeRobot dataset opened for reading, with frame offsets per key (LeRobot's
/// `delta_timestamps` times the fps) and an optional image size `(height, width)`.
#[pyclass(module = "mimic._native")]
struct Dataset {
    reader: Arc<Reader>,
    workers: Vec<DecodeWorker>,
}

/// What the decoding threads share.
struct Reader {
    ds: LeRobotDataset,
    deltas: BTreeMap<String, Vec<i64>>,
    size: Option<(u32, u32)>,
}

/// A decoding thread: it keeps its open video files (FFmpeg's decoders stay on one thread)
/// between batches.
struct DecodeWorker {
    rows: Option<mpsc::Sender<Vec<usize>>>,
    values: Mutex<mpsc::Receiver<Result<Vec<RowValues>, String>>>,
    thread: Option<JoinHandle<()>>,
}

impl Drop for Dataset {
    fn drop(&mut self) {
        stop_threads(self.workers.iter_mut().map(|w| (&mut w.rows, &mut w.thread)));
    }
}

/// One row's values: numbers per key (flattened), pad flags per key with offsets, images per
/// camera (offsets x CHW floats in [0, 1], converted on the decoding thread).
struct RowValues {
    numbers: BTreeMap<String, Vec<f32>>,
    pads: BTreeMap<String, Vec<bool>>,
    images: BTreeMap<String, Vec<f32>>,
    index: [i64; 4],
    timestamp: f32,
    task: String,
}

impl Reader {
    fn offsets(&self, key: &str) -> Option<&[i64]> {
        self.deltas.get(key).map(Vec::as_slice)
    }

    fn row(&self, row: usize, cache: &mut VideoCache) -> Result<RowValues, String> {
        let ds = &self.ds;
        let ep = ds.episode_of(row).ok_or_else(|| format!("index {row} is past the last frame ({} frames)", ds.len()))?;
        let (from, to) = (ep.from as i64, ep.to as i64);
        let at = |d: i64| -> (usize, bool) {
            let r = row as i64 + d;
            (r.clamp(from, to - 1) as usize, r < from || r >= to)
        };
        let frames = ds.frames();
        let mut numbers = BTreeMap::new();
        let mut pads = BTreeMap::new();
        for (key, (w, v)) in &frames.vectors {
            match self.offsets(key) {
                Some(offs) => {
                    let mut vals = Vec::with_capacity(offs.len() * w);
                    let mut pad = Vec::with_capacity(offs.len());
                    for &d in offs {
                        let (r, p) = at(d);
                        vals.extend_from_slice(&v[r * w..(r + 1) * w]);
                        pad.push(p);
                    }
                    numbers.insert(key.clone(), vals);
                    pads.insert(key.clone(), pad);
                }
                None => {
                    numbers.insert(key.clone(), v[row * w..(row + 1) * w].to_vec());
                }
            }
        }
        let mut images = BTreeMap::new();
        let cameras: Vec<String> = ds.info().cameras().map(|c| c.key.clone()).collect();
        for cam in cameras {
            let (rows, pad): (Vec<usize>, Vec<bool>) = match self.offsets(&cam) {
                Some(offs) => offs.iter().map(|&d| at(d)).unzip(),
                None => (vec![row], Vec::new()),
            };
            let size = self.size.map(|(h, w)| (w, h));
            let imgs = ds.decode_frames_with(&cam, &rows, size, cache).map_err(|e| e.to_string())?;
            // HWC bytes -> CHW floats in [0, 1], as LeRobot's reader returns them.
            let mut chw = Vec::new();
            for img in imgs {
                let plane = img.pixels.len() / 3;
                let base = chw.len();
                chw.resize(base + 3 * plane, 0.0f32);
                let dst = &mut chw[base..];
                for (p, px) in img.pixels.chunks_exact(3).enumerate() {
                    dst[p] = f32::from(px[0]) / 255.0;
                    dst[plane + p] = f32::from(px[1]) / 255.0;
                    dst[2 * plane + p] = f32::from(px[2]) / 255.0;
                }
            }
            if self.offsets(&cam).is_some() {
                pads.insert(cam.clone(), pad);
            }
            images.insert(cam, chw);
        }
        Ok(RowValues {
            numbers,
            pads,
            images,
            index: [row as i64, ep.index as i64, frames.frame_index[row], frames.task_index[row]],
            timestamp: frames.timestamp[row],
            task: ds.tasks().get(frames.task_index[row] as usize).cloned().unwrap_or_default(),
        })
    }

    fn image_hw(&self, cam: &str) -> (usize, usize) {
        match self.size {
            Some((h, w)) => (h as usize, w as usize),
            None => {
                let f = self.ds.info().feature(cam).expect("a camera of this dataset");
                (f.shape[0], f.shape[1])
            }
        }
    }
}

#[pymethods]
impl Dataset {
    #[new]
    #[pyo3(signature = (root, delta_timestamps, image_size=None, workers=2, tolerance_s=1e-4))]
    fn new(
        py: Python<'_>,
        root: PathBuf,
        delta_timestamps: BTreeMap<String, Vec<f64>>,
        image_size: Option<(u32, u32)>,
        workers: usize,
        tolerance_s: f64,
    ) -> PyResult<Self> {
        let ds = py.detach(|| LeRobotDataset::open(&root)).map_err(value_err)?;
        let fps = f64::from(ds.info().fps);
        let mut delta_frames = BTreeMap::new();
        for (key, times) in delta_timestamps {
            let known = ds.frames().vectors.contains_key(&key) || ds.info().cameras().any(|c| c.key == key);
            if !known {
                return Err(value_err(format!("{}: delta_timestamps names `{key}`, which the dataset does not have", root.display())));
            }
            let mut frames = Vec::with_capacity(times.len());
            for t in times {
                let f = (t * fps).round();
                if !t.is_finite() || (f / fps - t).abs() > tolerance_s {
                    return Err(value_err(format!(
                        "{}: delta_timestamps[`{key}`] has {t} s, which is not a frame time at {fps} fps (within {tolerance_s} s)",
                        root.display()
                    )));
                }
                frames.push(f as i64);
            }
            delta_frames.insert(key, frames);
        }
        if let Some((h, w)) = image_size {
            if h == 0 || w == 0 {
                return Err(value_err(format!("image_size ({h}, {w}): both must be positive")));
            }
        }
        let reader = Arc::new(Reader { ds, deltas: delta_frames, size: image_size });
        let mut pool = Vec::new();
        for _ in 0..workers.max(1) {
            let (rows_tx, rows_rx) = mpsc::channel::<Vec<usize>>();
            let (values_tx, values_rx) = mpsc::channel::<Result<Vec<RowValues>, String>>();
            let r = reader.clone();
            let thread = std::thread::Builder::new()
                .name("mimic-decode".into())
                .spawn(move || {
                    let mut cache = VideoCache::default();
                    while let Ok(rows) = rows_rx.recv() {
                        let out = rows.iter().map(|&row| r.row(row, &mut cache)).collect();
                        if values_tx.send(out).is_err() {
                            return;
                        }
                    }
                })
                .map_err(runtime_err)?;
            pool.push(DecodeWorker { rows: Some(rows_tx), values: Mutex::new(values_rx), thread: Some(thread) });
        }
        Ok(Self { reader, workers: pool })
    }

    fn __len__(&self) -> usize {
        self.reader.ds.len()
    }

    /// Frames per second.
    #[getter]
    fn fps(&self) -> u32 {
        self.reader.ds.info().fps
    }

    /// Camera keys.
    #[getter]
    fn cameras(&self) -> Vec<String> {
        self.reader.ds.info().cameras().map(|c| c.key.clone()).collect()
    }

    /// Episodes as (index, first row, end row).
    #[getter]
    fn episodes(&self) -> Vec<(usize, usize, usize)> {
        self.reader.ds.episodes().iter().map(|e| (e.index, e.from, e.to)).collect()
    }

    /// Numeric features and their widths.
    #[getter]
    fn vector_keys(&self) -> Vec<(String, usize)> {
        self.reader.ds.frames().vectors.iter().map(|(k, (w, _))| (k.clone(), *w)).collect()
    }

    /// The rows `rows` as one batch (a leading axis of `len(rows)`): numbers as float32, pad
    /// flags as `KEY_is_pad`, images as float32 CHW in [0, 1] (with offsets: T x C x H x W),
    /// decoded by the dataset's worker threads with the GIL released.
    fn batch<'py>(&self, py: Python<'py>, rows: Vec<usize>) -> PyResult<Bound<'py, PyDict>> {
        let n = rows.len();
        let per = n.div_ceil(self.workers.len()).max(1);
        let values: Result<(Vec<RowValues>, BTreeMap<String, Vec<f32>>), String> = py.detach(|| {
            let chunks: Vec<&[usize]> = rows.chunks(per).collect();
            for (chunk, w) in chunks.iter().zip(&self.workers) {
                w.rows.as_ref().ok_or("the dataset was closed")?.send(chunk.to_vec()).map_err(|_| "a decoding thread ended".to_string())?;
            }
            let mut out = Vec::with_capacity(n);
            for (_, w) in chunks.iter().zip(&self.workers) {
                let rx = w.values.lock().unwrap_or_else(std::sync::PoisonError::into_inner);
                out.extend(rx.recv().map_err(|_| "a decoding thread ended".to_string())??);
            }
            // The batch's images as one array per camera, still without the GIL.
            let mut images = BTreeMap::new();
            let cams: Vec<String> = out.first().map(|v| v.images.keys().cloned().collect()).unwrap_or_default();
            for cam in cams {
                let mut all = Vec::with_capacity(out.iter().map(|v| v.images[&cam].len()).sum());
                for v in &mut out {
                    all.extend_from_slice(&v.images.remove(&cam).unwrap_or_default());
                }
                images.insert(cam, all);
            }
            Ok((out, images))
        });
        let r = &*self.reader;
        let (values, images) = values.map_err(|e| value_err(format!("{}: {e}", r.ds.root().display())))?;
        let d = PyDict::new(py);
        if values.is_empty() {
            return Ok(d);
        }
        let first = &values[0];
        for (key, v) in &first.numbers {
            let w = v.len();
            let mut all = Vec::with_capacity(n * w);
            for v in &values {
                all.extend_from_slice(&v.numbers[key]);
            }
            let width = r.ds.frames().vectors[key].0;
            let arr = PyArray1::from_vec(py, all);
            let shaped = match r.offsets(key) {
                Some(offs) => arr.reshape(vec![n, offs.len(), width])?,
                None => arr.reshape(vec![n, width])?,
            };
            d.set_item(key, shaped)?;
        }
        for key in first.pads.keys() {
            let k = first.pads[key].len();
            let flags: Vec<bool> = values.iter().flat_map(|r| r.pads[key].iter().copied()).collect();
            d.set_item(format!("{key}_is_pad"), PyArray1::from_vec(py, flags).reshape([n, k])?)?;
        }
        for (cam, all) in images {
            let (h, w) = r.image_hw(&cam);
            let arr = PyArray1::from_vec(py, all);
            let shaped = match r.offsets(&cam) {
                Some(offs) => arr.reshape(vec![n, offs.len(), 3, h, w])?,
                None => arr.reshape(vec![n, 3, h, w])?,
            };
            d.set_item(cam, shaped)?;
        }
        let idx = |j: usize| values.iter().map(|r| r.index[j]).collect::<Vec<i64>>();
        d.set_item("index", PyArray1::from_vec(py, idx(0)))?;
        d.set_item("episode_index", PyArray1::from_vec(py, idx(1)))?;
        d.set_item("frame_index", PyArray1::from_vec(py, idx(2)))?;
        d.set_item("task_index", PyArray1::from_vec(py, idx(3)))?;
        d.set_item("timestamp", PyArray1::from_vec(py, values.iter().map(|r| r.timestamp).collect::<Vec<f32>>()))?;
        d.set_item("task", values.iter().map(|r| r.task.clone()).collect::<Vec<String>>())?;
        Ok(d)
    }
}

// -------------------------------------------------------------------------------------- policies

/// A mimic checkpoint (trained, or imported from LeRobot) acting on observations.
#[pyclass(module = "mimic._native")]
struct Policy {
    inner: Mutex<Box<dyn mimic_core::policy::Policy>>,
}

fn observation(state: &[f64], environment_state: Option<&[f64]>, images: BTreeMap<String, PyReadonlyArray3<'_, u8>>) -> PyResult<Observation> {
    let mut imgs = BTreeMap::new();
    for (name, arr) in images {
        let shape = arr.shape().to_vec();
        if shape.len() != 3 || shape[2] != 3 {
            return Err(value_err(format!("image `{name}` has shape {shape:?}; expected (height, width, 3) uint8")));
        }
        let pixels = arr.as_slice().map(<[u8]>::to_vec).or_else(|_| Ok::<_, PyErr>(arr.as_array().iter().copied().collect()))?;
        imgs.insert(name, CameraImage { height: shape[0] as u32, width: shape[1] as u32, pixels });
    }
    Ok(Observation {
        state: state.iter().map(|&x| x as f32).collect(),
        velocity: None,
        environment_state: environment_state.map(|e| e.iter().map(|&x| x as f32).collect()),
        images: imgs,
    })
}

#[pymethods]
impl Policy {
    #[new]
    #[pyo3(signature = (checkpoint, overrides=Vec::new()))]
    fn new(py: Python<'_>, checkpoint: PathBuf, overrides: Vec<String>) -> PyResult<Self> {
        let p = py.detach(|| mimic::load_policy(&checkpoint, &overrides)).map_err(|e| MimicError::new_err(mimic::error_chain(&e)))?;
        Ok(Self { inner: Mutex::new(p) })
    }

    /// The policy's name in reports.
    #[getter]
    fn name(&self) -> String {
        self.inner.lock().unwrap_or_else(std::sync::PoisonError::into_inner).name()
    }

    /// Forget the episode in progress.
    fn reset(&self) {
        self.inner.lock().unwrap_or_else(std::sync::PoisonError::into_inner).reset();
    }

    /// The action for this step (float32, 14 for ALOHA).
    #[pyo3(signature = (state, images, environment_state=None))]
    fn act<'py>(
        &self,
        py: Python<'py>,
        state: PyReadonlyArray1<'py, f64>,
        images: BTreeMap<String, PyReadonlyArray3<'py, u8>>,
        environment_state: Option<PyReadonlyArray1<'py, f64>>,
    ) -> PyResult<Bound<'py, PyArray1<f32>>> {
        let env = environment_state.as_ref().map(|e| e.as_slice().map(<[f64]>::to_vec)).transpose().map_err(value_err)?;
        let obs = observation(state.as_slice().map_err(value_err)?, env.as_deref(), images)?;
        let a = py
            .detach(|| self.inner.lock().unwrap_or_else(std::sync::PoisonError::into_inner).act(&obs))
            .map_err(runtime_err)?;
        Ok(PyArray1::from_vec(py, a))
    }

    /// The whole predicted chunk (chunk x action) for policies that predict chunks, else None;
    /// the policy's queue and ensembler are left untouched.
    #[pyo3(signature = (state, images, environment_state=None))]
    fn chunk<'py>(
        &self,
        py: Python<'py>,
        state: PyReadonlyArray1<'py, f64>,
        images: BTreeMap<String, PyReadonlyArray3<'py, u8>>,
        environment_state: Option<PyReadonlyArray1<'py, f64>>,
    ) -> PyResult<Option<Bound<'py, PyArray2<f32>>>> {
        let env = environment_state.as_ref().map(|e| e.as_slice().map(<[f64]>::to_vec)).transpose().map_err(value_err)?;
        let obs = observation(state.as_slice().map_err(value_err)?, env.as_deref(), images)?;
        let c = py
            .detach(|| self.inner.lock().unwrap_or_else(std::sync::PoisonError::into_inner).chunk(&obs))
            .map_err(runtime_err)?;
        match c {
            None => Ok(None),
            Some(rows) => {
                let k = rows.len();
                let w = rows.first().map_or(0, Vec::len);
                let flat: Vec<f32> = rows.into_iter().flatten().collect();
                Ok(Some(PyArray1::from_vec(py, flat).reshape([k, w])?))
            }
        }
    }
}

// --------------------------------------------------------------------------- the jobs

/// A job's progress, handed to the Python callable `callback(kind, text, done, total)`: kind
/// `message` (text), `begin` (text = what, total), `set` (done, text = note) or `end`.
struct PyProgress(Py<PyAny>);

impl PyProgress {
    fn call(&self, kind: &str, text: &str, done: u64, total: u64) {
        Python::attach(|py| {
            if let Err(e) = self.0.call1(py, (kind, text, done, total)) {
                e.print(py);
            }
        });
    }
}

impl mimic::Progress for PyProgress {
    fn message(&self, text: &str) {
        self.call("message", text, 0, 0);
    }
    fn begin(&self, what: &str, len: u64) {
        self.call("begin", what, 0, len);
    }
    fn set(&self, done: u64, note: &str) {
        self.call("set", note, done, 0);
    }
    fn end(&self) {
        self.call("end", "", 0, 0);
    }
}

fn run_job(kind: &str, spec: &str, ctx: &mimic::Ctx<'_>) -> anyhow::Result<String> {
    use anyhow::Context;
    let what = match kind {
        "train" => "training",
        "dagger" => "DAgger",
        "record" => "recording",
        "eval_offline" => "offline evaluation",
        "import_lerobot_act" => "import",
        "export_lerobot_act" => "export",
        "report" => "report",
        _ => "evaluation",
    };
    let bad = || format!("the {what} settings");
    Ok(match kind {
        "train" => serde_json::to_string(&mimic::train(&serde_json::from_str(spec).with_context(bad)?, ctx)?)?,
        "record" => serde_json::to_string(&mimic::record(&serde_json::from_str(spec).with_context(bad)?, ctx)?)?,
        "dagger" => serde_json::to_string(&mimic::dagger(&serde_json::from_str(spec).with_context(bad)?, ctx)?)?,
        "eval_offline" => {
            let r = mimic::eval_offline(&serde_json::from_str(spec).with_context(bad)?)?;
            let mut v = serde_json::to_value(&r)?;
            v["plot"] = serde_json::json!(r.plot);
            v.to_string()
        }
        "eval_sim" => serde_json::to_string(&mimic::eval_sim(&serde_json::from_str(spec).with_context(bad)?, ctx)?)?,
        "eval_all_checkpoints" => serde_json::to_string(&mimic::eval_all_checkpoints(&serde_json::from_str(spec).with_context(bad)?, ctx, |_, _, _| {})?.map(|c| c.curve))?,
        "report" => serde_json::to_string(&mimic::report(&serde_json::from_str(spec).with_context(bad)?)?)?,
        "import_lerobot_act" | "export_lerobot_act" => {
            #[derive(serde::Deserialize)]
            #[serde(deny_unknown_fields)]
            struct Folders {
                source: PathBuf,
                out: PathBuf,
                #[serde(default = "yes")]
                resize: bool,
            }
            fn yes() -> bool {
                true
            }
            let f: Folders = serde_json::from_str(spec).with_context(bad)?;
            if kind == "import_lerobot_act" {
                serde_json::to_string(&mimic::lerobot::import_lerobot_act(&f.source, &f.out)?)?
            } else {
                serde_json::to_string(&mimic::lerobot::export_lerobot_act(&f.source, &f.out, f.resize)?)?
            }
        }
        other => anyhow::bail!("unknown job `{other}`"),
    })
}

/// Runs the job `kind` (`train`, `record`, `eval_offline`, `eval_sim`) on `spec` (its settings
/// as JSON) on a thread of its own, the GIL released, and returns the report as JSON. Ctrl-C
/// (a pending KeyboardInterrupt) asks the job to stop: a training run saves a checkpoint at
/// its next step, then KeyboardInterrupt is raised.
#[pyfunction]
#[pyo3(signature = (kind, spec, progress=None, threads=None))]
fn job(py: Python<'_>, kind: String, spec: String, progress: Option<Py<PyAny>>, threads: Option<usize>) -> PyResult<String> {
    if threads == Some(0) {
        return Err(MimicError::new_err("threads must be at least 1"));
    }
    let pool = match threads {
        Some(n) => Some(rayon::ThreadPoolBuilder::new().num_threads(n).build().map_err(|e| MimicError::new_err(format!("cannot set up {n} worker threads: {e}")))?),
        None => None,
    };
    let sink: Box<dyn mimic::Progress + Send> = match progress {
        Some(cb) => Box::new(PyProgress(cb)),
        None => Box::new(mimic::Silent),
    };
    let interrupt = Arc::new(std::sync::atomic::AtomicBool::new(false));
    let flag = interrupt.clone();
    let (tx, rx) = mpsc::channel();
    // Behind a lock only so that the wait can leave the GIL (the closure must be shareable).
    let rx = Mutex::new(rx);
    let worker = std::thread::spawn(move || {
        let mut ctx = mimic::Ctx::new(sink.as_ref());
        ctx.interrupt = flag;
        let run = || run_job(&kind, &spec, &ctx).map_err(|e| mimic::error_chain(&e));
        let _ = tx.send(match &pool {
            Some(pool) => pool.install(run),
            None => run(),
        });
    });
    let mut stopped: Option<PyErr> = None;
    let result = loop {
        match py.detach(|| rx.lock().unwrap_or_else(std::sync::PoisonError::into_inner).recv_timeout(std::time::Duration::from_millis(100))) {
            Ok(r) => break r,
            Err(mpsc::RecvTimeoutError::Disconnected) => break Err("the job's thread ended without a report".to_string()),
            Err(mpsc::RecvTimeoutError::Timeout) => {
                if stopped.is_none() {
                    if let Err(e) = py.check_signals() {
                        interrupt.store(true, std::sync::atomic::Ordering::SeqCst);
                        stopped = Some(e);
                    }
                }
            }
        }
    };
    let _ = py.detach(|| worker.join());
    if let Some(e) = stopped {
        return Err(e);
    }
    result.map_err(MimicError::new_err)
}

/// The run folder a training spec (JSON) writes, without training.
#[pyfunction]
fn run_dir(spec: String) -> PyResult<PathBuf> {
    let spec: mimic::TrainSpec = serde_json::from_str(&spec).map_err(|e| MimicError::new_err(format!("the training settings: {e}")))?;
    mimic::train::run_dir(&spec).map_err(|e| MimicError::new_err(mimic::error_chain(&e)))
}

#[pymodule]
fn _native(m: &Bound<'_, PyModule>) -> PyResult<()> {
    m.add_class::<AlohaWorkers>()?;
    m.add_class::<Dataset>()?;
    m.add_class::<Policy>()?;
    m.add_function(wrap_pyfunction!(sample_objects, m)?)?;
    m.add_function(wrap_pyfunction!(job, m)?)?;
    m.add_function(wrap_pyfunction!(run_dir, m)?)?;
    m.add("MimicError", m.py().get_type::<MimicError>())?;
    m.add("MUJOCO_VERSION", mimic_sim::mujoco_version())?;
    m.add("__version__", env!("CARGO_PKG_VERSION"))?;
    Ok(())
}
