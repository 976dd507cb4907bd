//! Reading what every checkpoint folder holds besides the weights.

use std::path::Path;

use mimic_core::normalize::Normalizer;
use serde_json::Value;

use crate::data::Features;
use crate::error::{PoliciesError, Result};
use crate::trainer::POLICY_META;

/// The policy description of a checkpoint (`policy.json`).
pub fn read_meta(dir: &Path) -> Result<Value> {
    let path = dir.join(POLICY_META);
    let text = std::fs::read_to_string(&path).map_err(|e| PoliciesError::file(&path, e))?;
    serde_json::from_str(&text).map_err(|e| PoliciesError::file(&path, format!("not JSON: {e}")))
}

/// The normalizer and features of a checkpoint.
pub fn read_common(dir: &Path) -> Result<(Normalizer, Features)> {
    let norm = Normalizer::load(&dir.join("stats.json"))?;
    let meta = read_meta(dir)?;
    let features: Features = serde_json::from_value(meta["features"].clone())
        .map_err(|e| PoliciesError::file(dir.join(POLICY_META), format!("bad `features`: {e}")))?;
    Ok((norm, features))
}
