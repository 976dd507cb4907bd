//! Normalization statistics: `meta/stats.json`, and a recompute from the data.

use std::collections::BTreeMap;
use std::path::Path;

use serde_json::Value;

use crate::error::{DataError, Result};

/// Statistics of one feature, flattened in the feature's element order.
#[derive(Debug, Clone, PartialEq)]
pub struct FeatureStats {
    /// Element-wise minimum.
    pub min: Vec<f64>,
    /// Element-wise maximum.
    pub max: Vec<f64>,
    /// Element-wise mean.
    pub mean: Vec<f64>,
    /// Element-wise population standard deviation.
    pub std: Vec<f64>,
    /// Number of values each statistic is over, when recorded.
    pub count: Option<u64>,
}

/// Statistics by feature key.
#[derive(Debug, Clone, PartialEq, Default)]
pub struct Stats {
    /// Per feature.
    pub features: BTreeMap<String, FeatureStats>,
}

fn flatten(v: &Value, out: &mut Vec<f64>) -> bool {
    match v {
        Value::Number(n) => n.as_f64().map(|x| out.push(x)).is_some(),
        Value::Bool(b) => {
            out.push(if *b { 1.0 } else { 0.0 });
            true
        }
        Value::Array(a) => a.iter().all(|x| flatten(x, out)),
        _ => false,
    }
}

impl Stats {
    /// Reads `meta/stats.json` under `root`; without it (v2.1 keeps only per-episode stats),
    /// aggregates `meta/episodes_stats.jsonl`; `None` when neither exists.
    pub fn load(root: &Path) -> Result<Option<Self>> {
        let path = root.join("meta/stats.json");
        let text = match std::fs::read_to_string(&path) {
            Ok(t) => t,
            Err(e) if e.kind() == std::io::ErrorKind::NotFound => {
                let per_episode = root.join("meta/episodes_stats.jsonl");
                if !per_episode.is_file() {
                    return Ok(None);
                }
                let mut parts = Vec::new();
                for (i, row) in crate::meta::read_jsonl(&per_episode)?.into_iter().enumerate() {
                    let stats = row.get("stats").ok_or_else(|| {
                        DataError::json(&per_episode, format!("line {}: missing `stats`", i + 1))
                    })?;
                    parts.push(Self::from_json(stats, &per_episode)?);
                }
                return Ok(Some(Self::aggregate(&parts)));
            }
            Err(e) => return Err(DataError::io(&path, e)),
        };
        let v: Value = serde_json::from_str(&text)
            .map_err(|e| DataError::json(&path, format!("not valid JSON: {e}")))?;
        Self::from_json(&v, &path).map(Some)
    }

    /// Combines per-episode statistics: count-weighted mean, pooled population variance.
    pub fn aggregate(parts: &[Stats]) -> Self {
        let mut features = BTreeMap::new();
        let keys: std::collections::BTreeSet<&String> = parts.iter().flat_map(|p| p.features.keys()).collect();
        for key in keys {
            let items: Vec<&FeatureStats> = parts.iter().filter_map(|p| p.features.get(key)).collect();
            let w = items[0].mean.len();
            if items.iter().any(|f| f.mean.len() != w) {
                continue;
            }
            let n: Vec<f64> = items.iter().map(|f| f.count.unwrap_or(1) as f64).collect();
            let total: f64 = n.iter().sum();
            let mut agg = FeatureStats {
                min: vec![f64::INFINITY; w],
                max: vec![f64::NEG_INFINITY; w],
                mean: vec![0.0; w],
                std: vec![0.0; w],
                count: Some(total as u64),
            };
            for (f, &ni) in items.iter().zip(&n) {
                for j in 0..w {
                    agg.min[j] = agg.min[j].min(f.min[j]);
                    agg.max[j] = agg.max[j].max(f.max[j]);
                    agg.mean[j] += ni * f.mean[j] / total;
                }
            }
            for (f, &ni) in items.iter().zip(&n) {
                for j in 0..w {
                    let d = f.mean[j] - agg.mean[j];
                    agg.std[j] += ni * (f.std[j] * f.std[j] + d * d) / total;
                }
            }
            agg.std.iter_mut().for_each(|v| *v = v.sqrt());
            features.insert(key.clone(), agg);
        }
        Self { features }
    }

    fn from_json(v: &Value, path: &Path) -> Result<Self> {
        let obj = v.as_object().ok_or_else(|| DataError::json(path, "expected an object"))?;
        let mut features = BTreeMap::new();
        for (key, s) in obj {
            let get = |stat: &str| -> Result<Vec<f64>> {
                let mut out = Vec::new();
                match s.get(stat) {
                    Some(x) if flatten(x, &mut out) => Ok(out),
                    _ => Err(DataError::json(path, format!("{key}.{stat}: missing or not numeric"))),
                }
            };
            let count = s.get("count").and_then(|c| {
                let mut out = Vec::new();
                flatten(c, &mut out).then(|| out.first().map(|x| *x as u64)).flatten()
            });
            let fs = FeatureStats { min: get("min")?, max: get("max")?, mean: get("mean")?, std: get("std")?, count };
            let n = fs.mean.len();
            if fs.min.len() != n || fs.max.len() != n || fs.std.len() != n {
                return Err(DataError::json(path, format!("{key}: min/max/mean/std have different lengths")));
            }
            features.insert(key.clone(), fs);
        }
        Ok(Self { features })
    }

    /// Statistics of `(width, row-major values)` columns, as LeRobot computes them (population
    /// std). Accumulates in f64.
    pub fn compute<'a>(columns: impl IntoIterator<Item = (&'a str, usize, &'a [f32])>) -> Self {
        let mut features = BTreeMap::new();
        for (key, w, v) in columns {
            let n = if w == 0 { 0 } else { v.len() / w };
            let mut min = vec![f64::INFINITY; w];
            let mut max = vec![f64::NEG_INFINITY; w];
            let mut sum = vec![0.0f64; w];
            for row in v.chunks_exact(w.max(1)) {
                for (j, &x) in row.iter().enumerate() {
                    let x = f64::from(x);
                    min[j] = min[j].min(x);
                    max[j] = max[j].max(x);
                    sum[j] += x;
                }
            }
            let mean: Vec<f64> = sum.iter().map(|s| s / n.max(1) as f64).collect();
            let mut var = vec![0.0f64; w];
            for row in v.chunks_exact(w.max(1)) {
                for (j, &x) in row.iter().enumerate() {
                    let d = f64::from(x) - mean[j];
                    var[j] += d * d;
                }
            }
            let std = var.iter().map(|s| (s / n.max(1) as f64).sqrt()).collect();
            features.insert(key.to_string(), FeatureStats { min, max, mean, std, count: Some(n as u64) });
        }
        Self { features }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn compute_matches_direct_formulas() {
        let v = [1.0f32, 10.0, 3.0, 20.0, 5.0, 60.0];
        let s = Stats::compute([("a", 2usize, &v[..])]);
        let a = &s.features["a"];
        assert_eq!(a.min, vec![1.0, 10.0]);
        assert_eq!(a.max, vec![5.0, 60.0]);
        assert_eq!(a.mean, vec![3.0, 30.0]);
        let std0 = ((4.0 + 0.0 + 4.0) / 3.0f64).sqrt();
        let std1 = ((400.0 + 100.0 + 900.0) / 3.0f64).sqrt();
        assert!((a.std[0] - std0).abs() < 1e-12 && (a.std[1] - std1).abs() < 1e-12);
        assert_eq!(a.count, Some(3));
    }

    #[test]
    fn aggregating_parts_equals_computing_the_whole() {
        let v = [1.0f32, 4.0, -2.0, 8.0, 0.5, 3.0, 7.0];
        let whole = Stats::compute([("x", 1usize, &v[..])]);
        let parts = [Stats::compute([("x", 1, &v[..3])]), Stats::compute([("x", 1, &v[3..])])];
        let agg = Stats::aggregate(&parts);
        let (a, b) = (&agg.features["x"], &whole.features["x"]);
        assert_eq!(a.min, b.min);
        assert_eq!(a.max, b.max);
        assert_eq!(a.count, b.count);
        assert!((a.mean[0] - b.mean[0]).abs() < 1e-12);
        assert!((a.std[0] - b.std[0]).abs() < 1e-12);
    }
}
