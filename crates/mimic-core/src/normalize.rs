//! Normalization outside the model: per-feature statistics taken from the training episodes,
//! saved beside the weights, applied to observations on the way in and undone on actions on the
//! way out.

use std::collections::BTreeMap;
use std::path::Path;

use serde::{Deserialize, Serialize};

/// The smallest standard deviation a feature is divided by: constant features (a gripper that
/// never moves, a fixed goal) would otherwise blow up (the original ACT uses the same floor).
pub const MIN_STD: f32 = 1e-2;

/// Mean/std scaling of one feature, with its observed range.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct FeatureNorm {
    /// Element-wise mean.
    pub mean: Vec<f32>,
    /// Element-wise scale (a standard deviation, floored at [`MIN_STD`] when computed here).
    pub std: Vec<f32>,
    /// Element-wise minimum seen.
    pub min: Vec<f32>,
    /// Element-wise maximum seen.
    pub max: Vec<f32>,
}

impl FeatureNorm {
    /// Statistics of `rows` vectors of `dim` values stored one after another in `data`.
    pub fn from_rows(dim: usize, data: &[f32]) -> Self {
        let n = if dim == 0 { 0 } else { data.len() / dim };
        let mut mean = vec![0f64; dim];
        let mut min = vec![f32::INFINITY; dim];
        let mut max = vec![f32::NEG_INFINITY; dim];
        for row in data.chunks_exact(dim.max(1)).take(n) {
            for (j, &x) in row.iter().enumerate() {
                mean[j] += f64::from(x);
                min[j] = min[j].min(x);
                max[j] = max[j].max(x);
            }
        }
        for m in &mut mean {
            *m /= n.max(1) as f64;
        }
        let mut var = vec![0f64; dim];
        for row in data.chunks_exact(dim.max(1)).take(n) {
            for (j, &x) in row.iter().enumerate() {
                var[j] += (f64::from(x) - mean[j]).powi(2);
            }
        }
        let std = var.iter().map(|v| ((v / n.max(1) as f64).sqrt() as f32).max(MIN_STD)).collect();
        if n == 0 {
            min = vec![0.0; dim];
            max = vec![0.0; dim];
        }
        Self { mean: mean.into_iter().map(|m| m as f32).collect(), std, min, max }
    }

    /// Feature width.
    pub fn dim(&self) -> usize {
        self.mean.len()
    }

    /// `(x - mean) / std` in place, repeating over consecutive vectors.
    pub fn normalize(&self, x: &mut [f32]) {
        let d = self.dim().max(1);
        for (i, v) in x.iter_mut().enumerate() {
            *v = (*v - self.mean[i % d]) / self.std[i % d];
        }
    }

    /// `x * std + mean` in place, repeating over consecutive vectors.
    pub fn unnormalize(&self, x: &mut [f32]) {
        let d = self.dim().max(1);
        for (i, v) in x.iter_mut().enumerate() {
            *v = *v * self.std[i % d] + self.mean[i % d];
        }
    }

    /// The observed range in normalized units, `(low, high)` per element.
    pub fn normalized_range(&self) -> (Vec<f32>, Vec<f32>) {
        let mut lo = self.min.clone();
        let mut hi = self.max.clone();
        self.normalize(&mut lo);
        self.normalize(&mut hi);
        (lo, hi)
    }
}

/// Normalization of every feature a policy reads or writes, by LeRobot feature key.
#[derive(Debug, Clone, PartialEq, Default, Serialize, Deserialize)]
pub struct Normalizer {
    /// By key (`observation.state`, `observation.environment_state`, `action`).
    pub features: BTreeMap<String, FeatureNorm>,
}

/// Why stats could not be read or written.
#[derive(Debug, thiserror::Error)]
pub enum NormalizerError {
    /// The file could not be read or written.
    #[error("{path}: {source}")]
    Io {
        /// The file.
        path: std::path::PathBuf,
        /// The cause.
        source: std::io::Error,
    },
    /// The file is not a normalizer.
    #[error("{path}: not a mimic stats file: {message}")]
    Format {
        /// The file.
        path: std::path::PathBuf,
        /// The problem.
        message: String,
    },
    /// A key the policy needs is absent.
    #[error("the stats have no `{0}`")]
    Missing(String),
}

impl Normalizer {
    /// The statistics of `key`.
    pub fn get(&self, key: &str) -> Result<&FeatureNorm, NormalizerError> {
        self.features.get(key).ok_or_else(|| NormalizerError::Missing(key.to_string()))
    }

    /// Reads a `stats.json` written by [`Normalizer::save`].
    pub fn load(path: &Path) -> Result<Self, NormalizerError> {
        let text = std::fs::read_to_string(path).map_err(|source| NormalizerError::Io { path: path.to_path_buf(), source })?;
        let n: Self = serde_json::from_str(&text).map_err(|e| NormalizerError::Format { path: path.to_path_buf(), message: e.to_string() })?;
        for (k, f) in &n.features {
            let d = f.mean.len();
            if f.std.len() != d || f.min.len() != d || f.max.len() != d {
                return Err(NormalizerError::Format { path: path.to_path_buf(), message: format!("`{k}` has statistics of different lengths") });
            }
            if f.std.iter().any(|s| !(s.is_finite() && *s > 0.0)) {
                return Err(NormalizerError::Format { path: path.to_path_buf(), message: format!("`{k}` has a std that is not a positive number") });
            }
        }
        Ok(n)
    }

    /// Writes the statistics as JSON to `path`.
    pub fn save(&self, path: &Path) -> Result<(), NormalizerError> {
        let text = serde_json::to_string_pretty(self).map_err(|e| NormalizerError::Format { path: path.to_path_buf(), message: e.to_string() })?;
        std::fs::write(path, text + "\n").map_err(|source| NormalizerError::Io { path: path.to_path_buf(), source })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn normalizes_and_undoes_it() {
        let f = FeatureNorm::from_rows(2, &[0.0, 5.0, 2.0, 5.0, 4.0, 5.0]);
        assert_eq!(f.mean, vec![2.0, 5.0]);
        assert!((f.std[0] - (8.0f32 / 3.0).sqrt()).abs() < 1e-6);
        assert_eq!(f.std[1], MIN_STD, "a constant feature gets the floor");
        assert_eq!((f.min.clone(), f.max.clone()), (vec![0.0, 5.0], vec![4.0, 5.0]));
        let mut x = vec![4.0, 5.0, 0.0, 6.0];
        f.normalize(&mut x);
        assert!((x[0] - 2.0 / f.std[0]).abs() < 1e-6 && x[1] == 0.0 && (x[3] - 100.0).abs() < 1e-3);
        f.unnormalize(&mut x);
        for (a, b) in x.iter().zip([4.0, 5.0, 0.0, 6.0]) {
            assert!((a - b).abs() < 1e-5);
        }
    }

    #[test]
    fn round_trips_through_json_and_rejects_bad_files() {
        let dir = tempfile::tempdir().expect("tempdir");
        let mut n = Normalizer::default();
        n.features.insert("action".into(), FeatureNorm::from_rows(1, &[1.0, 3.0]));
        let p = dir.path().join("stats.json");
        n.save(&p).expect("save");
        assert_eq!(Normalizer::load(&p).expect("load"), n);
        std::fs::write(&p, r#"{"features":{"action":{"mean":[0],"std":[0],"min":[0],"max":[0]}}}"#).expect("write");
        let e = Normalizer::load(&p).expect_err("zero std").to_string();
        assert!(e.contains("stats.json") && e.contains("positive"), "{e}");
        assert!(n.get("observation.state").is_err());
    }
}
