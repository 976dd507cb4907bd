//! From loader batches to tensors: normalization applied, the policy's inputs assembled.

use burn::tensor::{Device, Tensor, TensorData};
use mimic_core::normalize::{FeatureNorm, Normalizer};
use mimic_data::{Batch, LeRobotDataset};

use crate::error::{PoliciesError, Result};

/// Feature keys in LeRobot's naming.
pub const STATE: &str = "observation.state";
/// Object poses.
pub const ENV_STATE: &str = "observation.environment_state";
/// Actions.
pub const ACTION: &str = "action";

/// What a low-dimensional policy reads and writes.
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct Features {
    /// Robot state width.
    pub state_dim: usize,
    /// Environment state width (0 when not used).
    pub env_dim: usize,
    /// Action width.
    pub action_dim: usize,
    /// Actions per query.
    pub chunk: usize,
    /// Camera keys the policy reads (`observation.images.<name>`), in order.
    #[serde(default)]
    pub cameras: Vec<String>,
    /// `[height, width]` of the camera frames the policy reads.
    #[serde(default)]
    pub image_size: Option<[usize; 2]>,
}

impl Features {
    /// Width of the flat observation vector (state, then environment state).
    pub fn obs_dim(&self) -> usize {
        self.state_dim + self.env_dim
    }
}

/// Computes the normalizer from the training rows of `ds` (held-out rows never enter it).
pub fn fit_normalizer(ds: &LeRobotDataset, train_rows: &[usize], use_env: bool) -> Result<Normalizer> {
    let frames = ds.frames();
    let mut n = Normalizer::default();
    let mut keys = vec![STATE, ACTION];
    if use_env {
        keys.push(ENV_STATE);
    }
    for key in keys {
        let (w, v) = frames.vectors.get(key).ok_or_else(|| {
            PoliciesError::Config(format!(
                "{}: the dataset has no `{key}`{}",
                ds.root().display(),
                if key == ENV_STATE { " (set policy.use_environment_state=false, or record with `mimic record`)" } else { "" }
            ))
        })?;
        let mut data = Vec::with_capacity(train_rows.len() * w);
        for &r in train_rows {
            data.extend_from_slice(&v[r * w..(r + 1) * w]);
        }
        n.features.insert(key.to_string(), FeatureNorm::from_rows(*w, &data));
    }
    Ok(n)
}

/// The features a policy over `ds` sees.
pub fn features(norm: &Normalizer, use_env: bool, chunk: usize) -> Result<Features> {
    Ok(Features {
        state_dim: norm.get(STATE)?.dim(),
        env_dim: if use_env { norm.get(ENV_STATE)?.dim() } else { 0 },
        action_dim: norm.get(ACTION)?.dim(),
        chunk,
        cameras: Vec::new(),
        image_size: None,
    })
}

/// A batch on a device, normalized.
#[derive(Debug, Clone)]
pub struct TensorBatch {
    /// Observations `[B, obs_dim]` (state, then environment state).
    pub obs: Tensor<2>,
    /// Action chunks `[B, K, A]`.
    pub actions: Tensor<3>,
    /// 1 where the chunk ran past the episode's end, `[B, K]`.
    pub is_pad: Tensor<2>,
    /// Robot state alone `[B, S]`.
    pub state: Tensor<2>,
    /// Environment state alone `[B, E]`, when the policy reads it.
    pub env_state: Option<Tensor<2>>,
    /// Camera frames `[B, 3, H, W]` in [0, 1], in [`Features::cameras`] order.
    pub images: Vec<Tensor<4>>,
    /// Samples.
    pub len: usize,
}

/// Normalizes the flat observation of one sample (or many, back to back).
pub fn observation_vector(norm: &Normalizer, f: &Features, state: &[f32], env: Option<&[f32]>) -> Result<Vec<f32>> {
    if state.len() != f.state_dim {
        return Err(PoliciesError::Config(format!("the policy expects a state of {} values, got {}", f.state_dim, state.len())));
    }
    let mut s = state.to_vec();
    norm.get(STATE)?.normalize(&mut s);
    if f.env_dim > 0 {
        let e = env.ok_or_else(|| PoliciesError::Config("the policy needs the environment state (object poses), which the observation lacks".into()))?;
        if e.len() != f.env_dim {
            return Err(PoliciesError::Config(format!("the policy expects an environment state of {} values, got {}", f.env_dim, e.len())));
        }
        let mut e = e.to_vec();
        norm.get(ENV_STATE)?.normalize(&mut e);
        s.extend(e);
    }
    Ok(s)
}

/// Turns a loader batch into normalized tensors on `device`.
pub fn to_tensors(batch: &Batch, norm: &Normalizer, f: &Features, device: &Device) -> Result<TensorBatch> {
    let b = batch.len();
    let get = |key: &str| {
        batch.observation.get(key).ok_or_else(|| PoliciesError::Config(format!("the batch has no `{key}`")))
    };
    let (sw, state) = get(STATE)?;
    let mut obs = Vec::with_capacity(b * f.obs_dim());
    let env = if f.env_dim > 0 { Some(get(ENV_STATE)?) } else { None };
    for i in 0..b {
        let e = env.map(|(ew, e)| &e[i * ew..(i + 1) * ew]);
        obs.extend(observation_vector(norm, f, &state[i * sw..(i + 1) * sw], e)?);
    }
    if batch.action_dim != f.action_dim || batch.chunk != f.chunk {
        return Err(PoliciesError::Config(format!(
            "the batch holds chunks of {} actions of {} values; the policy wants {} of {}",
            batch.chunk, batch.action_dim, f.chunk, f.action_dim
        )));
    }
    let mut actions = batch.action.clone();
    norm.get(ACTION)?.normalize(&mut actions);
    let pad: Vec<f32> = batch.action_is_pad.iter().map(|&p| if p { 1.0 } else { 0.0 }).collect();
    let mut images = Vec::with_capacity(f.cameras.len());
    for cam in &f.cameras {
        let (h, w, v) = batch.images.get(cam).ok_or_else(|| PoliciesError::Config(format!("the batch has no camera `{cam}`")))?;
        images.push(Tensor::from_data(TensorData::new(v.clone(), [b, 3, *h as usize, *w as usize]), device));
    }
    let split = |x: &[f32]| -> (Vec<f32>, Vec<f32>) {
        let (mut s, mut e) = (Vec::with_capacity(b * f.state_dim), Vec::with_capacity(b * f.env_dim));
        for row in x.chunks(f.obs_dim().max(1)) {
            s.extend_from_slice(&row[..f.state_dim]);
            e.extend_from_slice(&row[f.state_dim..]);
        }
        (s, e)
    };
    let (s_only, e_only) = split(&obs);
    Ok(TensorBatch {
        state: Tensor::from_data(TensorData::new(s_only, [b, f.state_dim]), device),
        env_state: (f.env_dim > 0).then(|| Tensor::from_data(TensorData::new(e_only, [b, f.env_dim]), device)),
        images,
        obs: Tensor::from_data(TensorData::new(obs, [b, f.obs_dim()]), device),
        actions: Tensor::from_data(TensorData::new(actions, [b, f.chunk, f.action_dim]), device),
        is_pad: Tensor::from_data(TensorData::new(pad, [b, f.chunk]), device),
        len: b,
    })
}

/// The values of a float tensor.
pub fn values<const D: usize>(t: Tensor<D>) -> Vec<f32> {
    t.into_data().try_to_vec::<f32>().unwrap_or_default()
}
