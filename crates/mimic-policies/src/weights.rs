//! Reading and writing named f32 tensors in safetensors files, with errors that name the file
//! and the tensor.

use std::collections::{BTreeMap, HashMap};
use std::path::{Path, PathBuf};

use safetensors::{Dtype, SafeTensors};

/// Why weights, a config or stats could not be loaded or saved.
#[derive(Debug, thiserror::Error)]
pub enum PolicyLoadError {
    /// The file could not be read or written.
    #[error("{path}: {source}")]
    Io {
        /// The file.
        path: PathBuf,
        /// The cause.
        source: std::io::Error,
    },
    /// The file is not a valid safetensors or JSON file.
    #[error("{path}: {reason}")]
    Format {
        /// The file.
        path: PathBuf,
        /// What is wrong.
        reason: String,
    },
    /// A tensor the model needs is not in the file.
    #[error("{path}: missing tensor `{key}`")]
    MissingKey {
        /// The file.
        path: PathBuf,
        /// The tensor's name.
        key: String,
    },
    /// A tensor has a shape the model does not.
    #[error("{path}: tensor `{key}` has shape {got:?}, the model expects {expected:?}")]
    Shape {
        /// The file.
        path: PathBuf,
        /// The tensor's name.
        key: String,
        /// Its shape in the file.
        got: Vec<usize>,
        /// The model's shape.
        expected: Vec<usize>,
    },
    /// A tensor is not stored as f32.
    #[error("{path}: tensor `{key}` is {dtype}, only F32 is supported")]
    DType {
        /// The file.
        path: PathBuf,
        /// The tensor's name.
        key: String,
        /// Its dtype.
        dtype: String,
    },
    /// A config value is missing, of the wrong type or unsupported.
    #[error("{path}: `{key}`: {reason}")]
    Config {
        /// The file.
        path: PathBuf,
        /// The config key.
        key: String,
        /// What is wrong.
        reason: String,
    },
}

impl PolicyLoadError {
    /// An I/O error on `path`.
    pub fn io(path: &Path, source: std::io::Error) -> Self {
        Self::Io { path: path.to_path_buf(), source }
    }
}

struct RawTensor {
    dtype: Dtype,
    shape: Vec<usize>,
    bytes: Vec<u8>,
}

/// A safetensors file held in memory, its tensors by name.
pub struct TensorFile {
    path: PathBuf,
    tensors: HashMap<String, RawTensor>,
    metadata: HashMap<String, String>,
}

impl std::fmt::Debug for TensorFile {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("TensorFile").field("path", &self.path).field("tensors", &self.tensors.len()).finish()
    }
}

impl TensorFile {
    /// Reads `path`.
    pub fn open(path: &Path) -> Result<Self, PolicyLoadError> {
        let bytes = std::fs::read(path).map_err(|e| PolicyLoadError::io(path, e))?;
        Self::from_bytes(path, &bytes)
    }

    /// Parses safetensors `bytes`; `path` names them in errors.
    pub fn from_bytes(path: &Path, bytes: &[u8]) -> Result<Self, PolicyLoadError> {
        let format = |e: safetensors::SafeTensorError| PolicyLoadError::Format {
            path: path.to_path_buf(),
            reason: format!("not a safetensors file: {e}"),
        };
        let (_, meta) = SafeTensors::read_metadata(bytes).map_err(format)?;
        let st = SafeTensors::deserialize(bytes).map_err(format)?;
        let tensors = st
            .tensors()
            .into_iter()
            .map(|(name, view)| {
                (name, RawTensor { dtype: view.dtype(), shape: view.shape().to_vec(), bytes: view.data().to_vec() })
            })
            .collect();
        Ok(Self { path: path.to_path_buf(), tensors, metadata: meta.metadata().clone().unwrap_or_default() })
    }

    /// The file's path.
    pub fn path(&self) -> &Path {
        &self.path
    }

    /// The `__metadata__` strings.
    pub fn metadata(&self) -> &HashMap<String, String> {
        &self.metadata
    }

    /// Whether the file holds `key`.
    pub fn contains(&self, key: &str) -> bool {
        self.tensors.contains_key(key)
    }

    /// Every tensor name, sorted.
    pub fn keys(&self) -> Vec<&str> {
        let mut k: Vec<&str> = self.tensors.keys().map(String::as_str).collect();
        k.sort_unstable();
        k
    }

    /// The shape of `key`, if present.
    pub fn shape(&self, key: &str) -> Option<&[usize]> {
        self.tensors.get(key).map(|t| t.shape.as_slice())
    }

    /// Tensor `key` as f32 with its shape.
    pub fn get(&self, key: &str) -> Result<(Vec<f32>, Vec<usize>), PolicyLoadError> {
        let t = self
            .tensors
            .get(key)
            .ok_or_else(|| PolicyLoadError::MissingKey { path: self.path.clone(), key: key.to_string() })?;
        let data = match t.dtype {
            Dtype::F32 => t.bytes.chunks_exact(4).map(|b| f32::from_le_bytes([b[0], b[1], b[2], b[3]])).collect(),
            Dtype::F64 => t
                .bytes
                .chunks_exact(8)
                .map(|b| f64::from_le_bytes([b[0], b[1], b[2], b[3], b[4], b[5], b[6], b[7]]) as f32)
                .collect(),
            Dtype::U8 | Dtype::BOOL => t.bytes.iter().map(|&b| f32::from(b)).collect(),
            other => {
                return Err(PolicyLoadError::DType { path: self.path.clone(), key: key.to_string(), dtype: format!("{other:?}") });
            }
        };
        Ok((data, t.shape.clone()))
    }

    /// Tensor `key` as f32, checked to have shape `expected`.
    pub fn get_shaped(&self, key: &str, expected: &[usize]) -> Result<Vec<f32>, PolicyLoadError> {
        let (data, shape) = self.get(key)?;
        if shape != expected {
            return Err(PolicyLoadError::Shape { path: self.path.clone(), key: key.to_string(), got: shape, expected: expected.to_vec() });
        }
        Ok(data)
    }
}

/// Named f32 tensors to write: name -> (shape, values).
pub type TensorMap = BTreeMap<String, (Vec<usize>, Vec<f32>)>;

/// Writes `tensors` as an f32 safetensors file (atomically: a temporary file, then a rename).
pub fn write_safetensors(path: &Path, tensors: &TensorMap, metadata: Option<HashMap<String, String>>) -> Result<(), PolicyLoadError> {
    let bytes: Vec<(&str, Vec<u8>, &[usize])> = tensors
        .iter()
        .map(|(k, (shape, v))| (k.as_str(), v.iter().flat_map(|x| x.to_le_bytes()).collect(), shape.as_slice()))
        .collect();
    let views = bytes
        .iter()
        .map(|(k, b, shape)| {
            safetensors::tensor::TensorView::new(Dtype::F32, shape.to_vec(), b).map(|v| (*k, v)).map_err(|e| {
                PolicyLoadError::Format { path: path.to_path_buf(), reason: format!("tensor `{k}`: {e}") }
            })
        })
        .collect::<Result<Vec<_>, _>>()?;
    let out = safetensors::tensor::serialize(views, metadata)
        .map_err(|e| PolicyLoadError::Format { path: path.to_path_buf(), reason: e.to_string() })?;
    write_atomic(path, &out)
}

/// Writes `bytes` to `path` through a temporary file in the same directory and a rename.
pub fn write_atomic(path: &Path, bytes: &[u8]) -> Result<(), PolicyLoadError> {
    mimic_core::fsutil::write_file(path, bytes).map_err(|e| PolicyLoadError::io(path, e))
}
