//! Reading and writing named f32 tensors in safetensors files, with errors that name the file
//! and the tensor.

use std::collections::{BTreeMap, BTreeSet, HashMap};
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
    /// A size a config gives is not the one its weights file holds.
    #[error("{origin}: `{key}` is {value}, but {weights} holds {holds}")]
    SizeMismatch {
        /// The config file the size was read from.
        origin: PathBuf,
        /// Its key there.
        key: String,
        /// The size the config gives.
        value: usize,
        /// The weights file.
        weights: PathBuf,
        /// What the weights file holds instead, in words.
        holds: String,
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

/// The largest safetensors header read, in bytes (the safetensors crate's own bound).
const MAX_HEADER_BYTES: u64 = 100_000_000;

/// The header of a safetensors file: every tensor's name and shape, read without the tensors'
/// data (the header alone, at most [`MAX_HEADER_BYTES`]) and checked as the safetensors crate
/// checks a whole file: the tensors' byte ranges follow each other, each is as long as its shape
/// and dtype make it, and together they fill the file. So every shape it reports is backed by
/// the file's bytes, and a model sized from these shapes is no bigger than the file.
#[derive(Debug, Clone)]
pub struct TensorHeader {
    path: PathBuf,
    shapes: BTreeMap<String, Vec<usize>>,
}

impl TensorHeader {
    /// Reads the header of the safetensors file at `path`.
    pub fn open(path: &Path) -> Result<Self, PolicyLoadError> {
        use std::io::Read;
        let format = |reason: String| PolicyLoadError::Format { path: path.to_path_buf(), reason: format!("not a safetensors file: {reason}") };
        let mut file = std::fs::File::open(path).map_err(|e| PolicyLoadError::io(path, e))?;
        let len = file.metadata().map_err(|e| PolicyLoadError::io(path, e))?.len();
        let mut n = [0u8; 8];
        file.read_exact(&mut n).map_err(|_| format(format!("{len} bytes, shorter than the 8-byte header length")))?;
        let n = u64::from_le_bytes(n);
        if n > MAX_HEADER_BYTES || n > len - 8 {
            return Err(format(format!("it gives a header of {n} bytes, in a file of {len} bytes")));
        }
        let mut header = vec![0u8; n as usize];
        file.read_exact(&mut header).map_err(|e| PolicyLoadError::io(path, e))?;
        let text = std::str::from_utf8(&header).map_err(|_| format("the header is not UTF-8".into()))?;
        let meta: safetensors::tensor::Metadata = serde_json::from_str(text).map_err(|e| format(e.to_string()))?;
        let data = len - 8 - n;
        if meta.data_len() as u64 != data {
            return Err(format(format!("the header describes {} bytes of tensors, the file holds {data}", meta.data_len())));
        }
        let shapes = meta.tensors().into_iter().map(|(name, info)| (name, info.shape.clone())).collect();
        Ok(Self { path: path.to_path_buf(), shapes })
    }

    /// The file's path.
    pub fn path(&self) -> &Path {
        &self.path
    }

    /// The shape of `key`, if the file holds it.
    pub fn shape(&self, key: &str) -> Option<&[usize]> {
        self.shapes.get(key).map(Vec::as_slice)
    }

    /// Every tensor name, sorted.
    pub fn keys(&self) -> impl Iterator<Item = &str> {
        self.shapes.keys().map(String::as_str)
    }

    /// How many layers the file holds under `prefix`: the distinct `i` of its `{prefix}.{i}.*`
    /// tensors.
    pub fn layers(&self, prefix: &str) -> usize {
        let start = format!("{prefix}.");
        let indices: BTreeSet<&str> = self
            .shapes
            .keys()
            .filter_map(|k| k.strip_prefix(&start)?.split('.').next().filter(|i| i.parse::<usize>().is_ok()))
            .collect();
        indices.len()
    }

    /// Checks every size against what the file holds: the first that differs is a
    /// [`PolicyLoadError::SizeMismatch`] naming the config file, key and value and this file, a
    /// tensor the check needs and the file lacks a [`PolicyLoadError::MissingKey`].
    pub fn check(&self, checks: &[SizeCheck]) -> Result<(), PolicyLoadError> {
        for c in checks {
            let holds = match &c.holds {
                Holds::Axis { tensor, axis } => {
                    let shape = self.shape(tensor).ok_or_else(|| PolicyLoadError::MissingKey { path: self.path.clone(), key: tensor.clone() })?;
                    match shape.get(*axis) {
                        Some(&found) if found == c.value => continue,
                        Some(&found) => format!("tensor `{tensor}` of shape {shape:?} ({found} along axis {axis})"),
                        None => format!("tensor `{tensor}` of shape {shape:?} (no axis {axis})"),
                    }
                }
                Holds::Layers { prefix } => match self.layers(prefix) {
                    found if found == c.value => continue,
                    found => format!("{found} layer{} `{prefix}.N`", if found == 1 { "" } else { "s" }),
                },
            };
            return Err(PolicyLoadError::SizeMismatch { origin: c.origin.clone(), key: c.key.clone(), value: c.value, weights: self.path.clone(), holds });
        }
        Ok(())
    }
}

impl TensorHeader {
    /// Checks that the file holds every tensor of `shapes` (burn module paths, as
    /// [`lazy_shapes`] gives them) with that shape.
    pub fn check_shapes(&self, shapes: &[(String, Vec<usize>)]) -> Result<(), PolicyLoadError> {
        for (key, expected) in shapes {
            match self.shape(key) {
                None => return Err(PolicyLoadError::MissingKey { path: self.path.clone(), key: key.clone() }),
                Some(got) if got != expected.as_slice() => {
                    return Err(PolicyLoadError::Shape { path: self.path.clone(), key: key.clone(), got: got.to_vec(), expected: expected.clone() });
                }
                Some(_) => {}
            }
        }
        Ok(())
    }
}

/// Every float parameter of `model` by its module path (as burn's safetensors store names it)
/// with its shape, read without initializing any parameter (`lazy_shape`).
pub fn lazy_shapes<M: burn::module::Module>(model: &M) -> Vec<(String, Vec<usize>)> {
    use burn::module::{ModuleVisitor, Param};
    use burn::tensor::Tensor;
    struct Shapes {
        path: Vec<String>,
        out: Vec<(String, Vec<usize>)>,
    }
    impl ModuleVisitor for Shapes {
        fn enter_module(&mut self, name: &str, _container: &str) {
            self.path.push(name.to_string());
        }
        fn exit_module(&mut self, _name: &str, _container: &str) {
            self.path.pop();
        }
        fn visit_float<const D: usize>(&mut self, param: &Param<Tensor<D>>) {
            self.out.push((self.path.join("."), param.lazy_shape().to_vec()));
        }
    }
    let mut v = Shapes { path: Vec::new(), out: Vec::new() };
    model.visit(&mut v);
    v.out
}

/// Where a weights file shows a size.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum Holds {
    /// The size of `tensor` along `axis`.
    Axis {
        /// The tensor's name.
        tensor: String,
        /// The axis.
        axis: usize,
    },
    /// The number of layers `{prefix}.N.*`.
    Layers {
        /// The layers' common prefix, e.g. `model.encoder.layers`.
        prefix: String,
    },
}

/// A size a config gives (`key` = `value` in `origin`), and where its weights file shows it.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct SizeCheck {
    /// The config file.
    pub origin: PathBuf,
    /// The key there.
    pub key: String,
    /// The size it gives.
    pub value: usize,
    /// Where the weights file shows it.
    pub holds: Holds,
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

#[cfg(test)]
mod tests {
    use super::*;

    fn file_with_header(dir: &Path, header: &str, data: usize) -> PathBuf {
        let path = dir.join("model.safetensors");
        let mut bytes = (header.len() as u64).to_le_bytes().to_vec();
        bytes.extend_from_slice(header.as_bytes());
        bytes.resize(bytes.len() + data, 0);
        std::fs::write(&path, bytes).expect("write");
        path
    }

    /// A header's shapes are believed only when the file's bytes back them.
    #[test]
    fn header_shapes_must_be_backed_by_the_file() {
        let dir = tempfile::tempdir().expect("tempdir");
        let mut t = TensorMap::new();
        t.insert("a.weight".into(), (vec![2, 3], vec![0.0; 6]));
        t.insert("b.0.x".into(), (vec![1], vec![0.0]));
        t.insert("b.1.x".into(), (vec![1], vec![0.0]));
        let path = dir.path().join("ok.safetensors");
        write_safetensors(&path, &t, None).expect("write");
        let h = TensorHeader::open(&path).expect("header");
        assert_eq!(h.shape("a.weight"), Some(&[2, 3][..]));
        assert_eq!(h.layers("b"), 2);
        let check = |value, axis| SizeCheck { origin: "c.json".into(), key: "width".into(), value, holds: Holds::Axis { tensor: "a.weight".into(), axis } };
        assert!(h.check(&[check(3, 1)]).is_ok());
        let e = h.check(&[check(4, 1)]).unwrap_err().to_string();
        assert_eq!(e, format!("c.json: `width` is 4, but {} holds tensor `a.weight` of shape [2, 3] (3 along axis 1)", path.display()));

        // 2^20 x 2^22 f32 values claimed, none present: an error, nothing allocated for them.
        let huge = r#"{"w":{"dtype":"F32","shape":[1048576,4194304],"data_offsets":[0,17592186044416]}}"#;
        let e = TensorHeader::open(&file_with_header(dir.path(), huge, 16)).unwrap_err().to_string();
        assert!(e.contains("not a safetensors file") && e.contains("17592186044416"), "{e}");
        // A shape its byte range does not fit.
        let lying = r#"{"w":{"dtype":"F32","shape":[1048576,4194304],"data_offsets":[0,16]}}"#;
        let e = TensorHeader::open(&file_with_header(dir.path(), lying, 16)).unwrap_err().to_string();
        assert!(e.contains("not a safetensors file"), "{e}");
        // A header length past the file's end.
        let path = dir.path().join("short.safetensors");
        std::fs::write(&path, u64::MAX.to_le_bytes()).expect("write");
        let e = TensorHeader::open(&path).unwrap_err().to_string();
        assert!(e.contains("a header of 18446744073709551615 bytes, in a file of 8 bytes"), "{e}");
    }
}
