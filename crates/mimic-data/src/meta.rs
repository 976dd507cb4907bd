//! Dataset metadata: `meta/info.json`, the episode and task tables, and path templates.

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

use serde_json::Value;

use crate::error::{DataError, Result};

/// LeRobot's on-disk layout generations.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum CodebaseVersion {
    /// One parquet and one mp4 per episode; stats in `meta/stats.json` only.
    V20,
    /// As v2.0, with per-episode stats in `meta/episodes_stats.jsonl`.
    V21,
    /// Many episodes per file; episode and task tables in parquet.
    V30,
}

impl CodebaseVersion {
    /// As written in info.json.
    pub fn as_str(self) -> &'static str {
        match self {
            Self::V20 => "v2.0",
            Self::V21 => "v2.1",
            Self::V30 => "v3.0",
        }
    }

    /// One file per episode (v2.x)?
    pub fn per_episode_files(self) -> bool {
        matches!(self, Self::V20 | Self::V21)
    }
}

/// A feature's storage type.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Dtype {
    /// 32-bit float.
    Float32,
    /// 64-bit float.
    Float64,
    /// 64-bit integer.
    Int64,
    /// 32-bit integer.
    Int32,
    /// Boolean.
    Bool,
    /// UTF-8 string.
    String,
    /// Frames in mp4 files, not in parquet.
    Video,
    /// PNG bytes in a parquet struct `{bytes, path}`.
    Image,
}

impl Dtype {
    fn parse(s: &str) -> Option<Self> {
        Some(match s {
            "float32" => Self::Float32,
            "float64" => Self::Float64,
            "int64" => Self::Int64,
            "int32" => Self::Int32,
            "bool" => Self::Bool,
            "string" => Self::String,
            "video" => Self::Video,
            "image" => Self::Image,
            _ => return None,
        })
    }

    /// As written in info.json.
    pub fn as_str(self) -> &'static str {
        match self {
            Self::Float32 => "float32",
            Self::Float64 => "float64",
            Self::Int64 => "int64",
            Self::Int32 => "int32",
            Self::Bool => "bool",
            Self::String => "string",
            Self::Video => "video",
            Self::Image => "image",
        }
    }

    /// Camera features (video or image).
    pub fn is_visual(self) -> bool {
        matches!(self, Self::Video | Self::Image)
    }
}

/// One entry of `features` in info.json.
#[derive(Debug, Clone, PartialEq)]
pub struct Feature {
    /// Column or camera key, e.g. `observation.state`.
    pub key: String,
    /// Storage type.
    pub dtype: Dtype,
    /// Shape (`[14]`, or `[height, width, 3]` for cameras).
    pub shape: Vec<usize>,
    /// `names` as written (kept for writing back).
    pub names: Value,
    /// `info` as written (video codec, pixel format...), if any.
    pub info: Option<Value>,
}

impl Feature {
    /// Number of scalars per row (product of the shape).
    pub fn width(&self) -> usize {
        self.shape.iter().product()
    }

    /// The video codec named in `info` (`video.codec`), if any.
    pub fn video_codec(&self) -> Option<&str> {
        self.info.as_ref()?.get("video.codec")?.as_str()
    }
}

/// The most numbers one row of a vector feature may hold. A stated bound, far above any robot's
/// state or action (ALOHA's are 14); a shape past it is refused before it sizes anything.
pub const MAX_FEATURE_WIDTH: usize = 1 << 16;
/// The largest camera height or width.
pub const MAX_IMAGE_SIDE: usize = 8192;
/// The most frames or episodes a dataset may declare (row locations are kept as 32-bit numbers).
pub const MAX_ROWS: usize = u32::MAX as usize;

/// Columns every LeRobot data file has besides the features users define.
pub const DEFAULT_COLUMNS: [&str; 5] =
    ["timestamp", "frame_index", "episode_index", "index", "task_index"];

/// `meta/info.json`.
#[derive(Debug, Clone, PartialEq)]
pub struct Info {
    /// Layout generation.
    pub version: CodebaseVersion,
    /// e.g. `aloha`.
    pub robot_type: Option<String>,
    /// Frames per second.
    pub fps: u32,
    /// Episodes.
    pub total_episodes: usize,
    /// Frames (rows).
    pub total_frames: usize,
    /// Distinct tasks.
    pub total_tasks: usize,
    /// Files per chunk folder.
    pub chunks_size: usize,
    /// Template of data file paths.
    pub data_path: String,
    /// Template of video file paths (absent without video features).
    pub video_path: Option<String>,
    /// Features in file order.
    pub features: Vec<Feature>,
    /// The whole JSON object, for keys this reader does not interpret.
    pub raw: Value,
}

impl Info {
    /// Reads and checks `meta/info.json` under `root`.
    pub fn load(root: &Path) -> Result<Self> {
        let path = root.join("meta").join("info.json");
        let text = std::fs::read_to_string(&path).map_err(|e| {
            if e.kind() == std::io::ErrorKind::NotFound {
                DataError::Missing {
                    path: path.clone(),
                    what: "every LeRobot dataset has meta/info.json; is this a dataset root?"
                        .into(),
                }
            } else {
                DataError::io(&path, e)
            }
        })?;
        let raw: Value = serde_json::from_str(&text)
            .map_err(|e| DataError::json(&path, format!("not valid JSON: {e}")))?;
        Self::from_json(raw, &path)
    }

    /// Interprets an info.json object; `path` names it in errors.
    pub fn from_json(raw: Value, path: &Path) -> Result<Self> {
        let obj = raw
            .as_object()
            .ok_or_else(|| DataError::json(path, "expected a JSON object"))?;
        let field = |k: &str| {
            obj.get(k)
                .ok_or_else(|| DataError::json(path, format!("missing key `{k}`")))
        };
        let uint = |k: &str| -> Result<usize> {
            field(k)?
                .as_u64()
                .map(|v| v as usize)
                .ok_or_else(|| DataError::json(path, format!("`{k}` must be a non-negative integer")))
        };
        let string = |k: &str| -> Result<String> {
            field(k)?
                .as_str()
                .map(str::to_string)
                .ok_or_else(|| DataError::json(path, format!("`{k}` must be a string")))
        };
        let version_str = string("codebase_version")?;
        let version = match version_str.as_str() {
            "v2.0" => CodebaseVersion::V20,
            "v2.1" => CodebaseVersion::V21,
            "v3.0" => CodebaseVersion::V30,
            _ => {
                return Err(DataError::UnsupportedVersion {
                    path: path.to_path_buf(),
                    version: version_str,
                });
            }
        };
        let fps = uint("fps")?;
        if fps == 0 || fps > 10_000 {
            return Err(DataError::json(path, format!("`fps` must be in 1..=10000 (got {fps})")));
        }
        let features_obj = field("features")?
            .as_object()
            .ok_or_else(|| DataError::json(path, "`features` must be an object"))?;
        let mut features = Vec::with_capacity(features_obj.len());
        for (key, spec) in features_obj {
            let dtype_str = spec.get("dtype").and_then(Value::as_str).ok_or_else(|| {
                DataError::json(path, format!("features.{key}: missing string `dtype`"))
            })?;
            let dtype = Dtype::parse(dtype_str).ok_or_else(|| {
                DataError::json(path, format!("features.{key}: unknown dtype `{dtype_str}`"))
            })?;
            let shape = spec
                .get("shape")
                .and_then(Value::as_array)
                .and_then(|a| a.iter().map(|v| v.as_u64().map(|x| x as usize)).collect::<Option<Vec<_>>>())
                .ok_or_else(|| {
                    DataError::json(path, format!("features.{key}: `shape` must be a list of integers"))
                })?;
            if dtype.is_visual() && (shape.len() != 3 || !shape.contains(&3)) {
                return Err(DataError::json(
                    path,
                    format!("features.{key}: a camera's shape must be [height, width, 3] (got {shape:?})"),
                ));
            }
            check_shape(path, key, dtype, &shape)?;
            if dtype == Dtype::Video && (key.contains(['/', '\\']) || key == "." || key == "..") {
                // The key is a folder name in video paths (`{video_key}`): it must be one.
                return Err(DataError::json(path, format!("features.{key}: a camera key cannot hold a path separator or be `.`/`..`")));
            }
            features.push(Feature {
                key: key.clone(),
                dtype,
                shape,
                names: spec.get("names").cloned().unwrap_or(Value::Null),
                info: spec.get("info").cloned(),
            });
        }
        for col in DEFAULT_COLUMNS {
            if !features.iter().any(|f| f.key == col) {
                return Err(DataError::json(path, format!("features: missing the default column `{col}`")));
            }
        }
        let video_path = match obj.get("video_path") {
            None | Some(Value::Null) => None,
            Some(Value::String(s)) => Some(s.clone()),
            Some(_) => return Err(DataError::json(path, "`video_path` must be a string or null")),
        };
        let bounded = |k: &str| -> Result<usize> {
            let v = uint(k)?;
            if v > MAX_ROWS {
                return Err(DataError::json(path, format!("`{k}` is {v}, above the largest supported {MAX_ROWS}")));
            }
            Ok(v)
        };
        let info = Info {
            version,
            robot_type: obj.get("robot_type").and_then(Value::as_str).map(str::to_string),
            fps: fps as u32,
            total_episodes: bounded("total_episodes")?,
            total_frames: bounded("total_frames")?,
            total_tasks: bounded("total_tasks")?,
            chunks_size: uint("chunks_size")?.max(1),
            data_path: string("data_path")?,
            video_path,
            features,
            raw,
        };
        if info.cameras().any(|f| f.dtype == Dtype::Video) && info.video_path.is_none() {
            return Err(DataError::json(path, "video features are declared but `video_path` is null"));
        }
        Ok(info)
    }

    /// The feature named `key`.
    pub fn feature(&self, key: &str) -> Option<&Feature> {
        self.features.iter().find(|f| f.key == key)
    }

    /// Camera features (video or image), in file order.
    pub fn cameras(&self) -> impl Iterator<Item = &Feature> {
        self.features.iter().filter(|f| f.dtype.is_visual())
    }

    /// Numeric features stored in parquet besides the default columns (state, action, done...).
    pub fn vector_features(&self) -> impl Iterator<Item = &Feature> {
        self.features.iter().filter(|f| {
            !f.dtype.is_visual()
                && f.dtype != Dtype::String
                && !DEFAULT_COLUMNS.contains(&f.key.as_str())
        })
    }
}

/// Refuses a feature shape that no real dataset has before it sizes a buffer: an empty dimension,
/// a camera side past [`MAX_IMAGE_SIDE`], a vector wider than [`MAX_FEATURE_WIDTH`].
fn check_shape(path: &Path, key: &str, dtype: Dtype, shape: &[usize]) -> Result<()> {
    let bad = |why: String| Err(DataError::json(path, format!("features.{key}.shape: {shape:?}: {why}")));
    if shape.contains(&0) {
        return bad("a dimension of 0".into());
    }
    if dtype.is_visual() {
        if let Some(side) = shape.iter().find(|s| **s > MAX_IMAGE_SIDE) {
            return bad(format!("a side of {side}, above the largest supported {MAX_IMAGE_SIDE}"));
        }
        return Ok(());
    }
    let width = shape.iter().try_fold(1usize, |acc, s| acc.checked_mul(*s));
    match width {
        Some(w) if w <= MAX_FEATURE_WIDTH => Ok(()),
        _ => bad(format!("more than the largest supported {MAX_FEATURE_WIDTH} values per row")),
    }
}

/// A path that a dataset's metadata names, relative to the dataset root: refused when it is
/// absolute or climbs out with `..`. `key` names the template or column it came from.
pub fn relative_inside(info_path: &Path, key: &str, rel: &str) -> Result<PathBuf> {
    use std::path::Component;
    let p = Path::new(rel);
    let escapes = p.components().any(|c| !matches!(c, Component::Normal(_) | Component::CurDir));
    if escapes || rel.is_empty() {
        return Err(DataError::json(
            info_path,
            format!("`{key}`: `{rel}` is not a path inside the dataset (absolute paths and `..` are refused)"),
        ));
    }
    Ok(p.to_path_buf())
}

/// Fills a Python-style path template (`{name}` and `{name:03d}`) with integer and string values.
pub fn fill_template(template: &str, ints: &[(&str, usize)], strs: &[(&str, &str)]) -> Option<String> {
    let mut out = String::with_capacity(template.len() + 16);
    let mut rest = template;
    while let Some(start) = rest.find('{') {
        out.push_str(&rest[..start]);
        let end = rest[start..].find('}')? + start;
        let spec = &rest[start + 1..end];
        let (name, fmt) = spec.split_once(':').unwrap_or((spec, ""));
        if let Some((_, v)) = ints.iter().find(|(n, _)| *n == name) {
            let width: usize = fmt
                .strip_prefix('0')
                .and_then(|f| f.strip_suffix('d'))
                .and_then(|w| w.parse().ok())
                .unwrap_or(0);
            if width > 64 {
                // No path has such a field; a width this large only makes a huge string.
                return None;
            }
            out.push_str(&format!("{v:0width$}"));
        } else if let Some((_, v)) = strs.iter().find(|(n, _)| *n == name) {
            out.push_str(v);
        } else {
            return None;
        }
        rest = &rest[end + 1..];
    }
    out.push_str(rest);
    Some(out)
}

/// Where one episode's camera frames are.
#[derive(Debug, Clone, PartialEq)]
pub struct VideoSpan {
    /// mp4 path relative to the dataset root.
    pub file: PathBuf,
    /// Time in the mp4 of the episode's frame 0, in seconds.
    pub from_timestamp: f64,
}

/// One episode's entry in the episode table.
#[derive(Debug, Clone, PartialEq)]
pub struct Episode {
    /// `episode_index`.
    pub index: usize,
    /// Frames.
    pub length: usize,
    /// Task strings.
    pub tasks: Vec<String>,
    /// Global row range `[from, to)`.
    pub from: usize,
    /// End of the global row range (exclusive).
    pub to: usize,
    /// Data parquet file, relative to the root.
    pub data_file: PathBuf,
    /// Per camera key, where the frames are.
    pub videos: BTreeMap<String, VideoSpan>,
}

/// Reads a JSON-lines file into objects, naming the line of any error.
pub(crate) fn read_jsonl(path: &Path) -> Result<Vec<serde_json::Map<String, Value>>> {
    let text = std::fs::read_to_string(path).map_err(|e| {
        if e.kind() == std::io::ErrorKind::NotFound {
            DataError::Missing {
                path: path.to_path_buf(),
                what: "a v2.x dataset lists its episodes and tasks in JSON lines".into(),
            }
        } else {
            DataError::io(path, e)
        }
    })?;
    let mut rows = Vec::new();
    for (i, line) in text.lines().enumerate() {
        if line.trim().is_empty() {
            continue;
        }
        let v: Value = serde_json::from_str(line)
            .map_err(|e| DataError::json(path, format!("line {}: not valid JSON: {e}", i + 1)))?;
        match v {
            Value::Object(m) => rows.push(m),
            _ => return Err(DataError::json(path, format!("line {}: expected a JSON object", i + 1))),
        }
    }
    Ok(rows)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn templates_fill_like_python_format() {
        let t = "videos/{video_key}/chunk-{chunk_index:03d}/file-{file_index:03d}.mp4";
        assert_eq!(
            fill_template(t, &[("chunk_index", 2), ("file_index", 17)], &[("video_key", "cam")]),
            Some("videos/cam/chunk-002/file-017.mp4".to_string())
        );
        let t = "data/chunk-{episode_chunk:03d}/episode_{episode_index:06d}.parquet";
        assert_eq!(
            fill_template(t, &[("episode_chunk", 0), ("episode_index", 42)], &[]),
            Some("data/chunk-000/episode_000042.parquet".to_string())
        );
        assert_eq!(fill_template("{unknown}.x", &[], &[]), None);
        assert_eq!(fill_template("{a}", &[("a", 5)], &[]), Some("5".into()));
        // A width past any real template (found by the fuzzer: it overflowed the formatter).
        assert_eq!(fill_template("{a:099999999999d}", &[("a", 5)], &[]), None);
    }
}
