//! Experiment configs: TOML files with `[run]`, `[dataset]`, `[policy]`, `[train]` and `[eval]`.
//!
//! A file is read in three stages: the TOML text is parsed into a table, `--set key.path=value`
//! overrides are applied to that table, and the table is deserialized into the raw types of
//! [`raw`] (unknown keys rejected, defaults filled) and then validated into the checked
//! [`Experiment`]. Every failure is a [`ConfigError`] that names the file (or the override), the
//! key path and the reason.

pub mod limits;
pub mod raw;
mod validate;

use std::path::{Path, PathBuf};

pub use validate::{
    ActPolicy, DmpPolicy, PrompPolicy, Activation, AdamW, BcHead, BcPolicy, IbcInference, IbcPolicy, LangevinSchedule, Dataset, Device, EpisodeSplit, Eval, Experiment, ImageSize,
    Optimizer, PolicyConfig, RegressionLoss, Run, Schedule, Train,
};

use raw::RawExperiment;

/// Why a config could not be used.
#[derive(Debug, thiserror::Error)]
pub enum ConfigError {
    /// The file could not be read.
    #[error("{file}: cannot read: {source}")]
    Read {
        /// The config file.
        file: PathBuf,
        /// The I/O error.
        source: std::io::Error,
    },
    /// The file is not valid TOML.
    #[error("{file}: not valid TOML: {message}")]
    Syntax {
        /// The config file.
        file: String,
        /// The parser's message, with line and column.
        message: String,
    },
    /// A `--set` argument is malformed or cannot be applied.
    #[error("--set {arg}: {reason}")]
    Override {
        /// The argument as given.
        arg: String,
        /// What is wrong with it.
        reason: String,
    },
    /// A key is unknown, has the wrong type, or an invalid value.
    #[error("{origin}: {key}: {reason}")]
    Invalid {
        /// The file, or `--set key=value` when the key came from an override.
        origin: String,
        /// Dotted key path, e.g. `train.optimizer.lr`.
        key: String,
        /// What is wrong.
        reason: String,
    },
}

/// Reads, overrides and validates the config file at `path`.
pub fn load(path: &Path, overrides: &[String]) -> Result<Experiment, ConfigError> {
    let text = std::fs::read_to_string(path).map_err(|source| ConfigError::Read {
        file: path.to_path_buf(),
        source,
    })?;
    parse(&text, &path.display().to_string(), overrides)
}

/// Parses config text; `origin` names it in errors (usually the file path).
pub fn parse(text: &str, origin: &str, overrides: &[String]) -> Result<Experiment, ConfigError> {
    let mut table: toml::Table = text.parse().map_err(|e: toml::de::Error| ConfigError::Syntax {
        file: origin.to_string(),
        message: e.to_string().trim_end().to_string(),
    })?;
    let mut overridden = Vec::new();
    for arg in overrides {
        overridden.push((apply_override(&mut table, arg)?, arg.clone()));
    }
    fill_default_tags(&mut table);
    let origin_of = |key: &str| -> String {
        overridden
            .iter()
            .rev()
            .find(|(k, _)| key == k || key.starts_with(&format!("{k}.")))
            .map(|(_, arg)| format!("--set {arg}"))
            .unwrap_or_else(|| origin.to_string())
    };
    let raw: RawExperiment = serde_path_to_error::deserialize(toml::Value::Table(table.clone()))
        .map_err(|e| {
            let (key, reason) = diagnose_tagged(&table, &e.path().to_string())
                .unwrap_or_else(|| describe_serde_error(&e));
            ConfigError::Invalid {
                origin: origin_of(&key),
                key,
                reason,
            }
        })?;
    validate::validate(raw).map_err(|(key, reason)| ConfigError::Invalid {
        origin: origin_of(&key),
        key,
        reason,
    })
}

/// Keys a resumed run may change: the run's length and the cadence of logging, held-out
/// evaluation and checkpoints, none of which changes what a step computes.
pub const RESUMABLE_KEYS: &[&str] = &["train.steps", "train.log_every", "train.eval_every", "train.checkpoint_every", "train.keep_last", "train.tensorboard", "run.device"];

/// One key whose resolved value differs between two configs.
#[derive(Debug, Clone, PartialEq)]
pub struct ConfigDifference {
    /// Dotted key path, e.g. `train.optimizer.lr`.
    pub key: String,
    /// The value in the first config (`None`: absent there).
    pub before: Option<toml::Value>,
    /// The value in the second.
    pub after: Option<toml::Value>,
}

impl std::fmt::Display for ConfigDifference {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        let show = |v: &Option<toml::Value>| v.as_ref().map_or_else(|| "(absent)".to_string(), |v| v.to_string());
        write!(f, "{} ({} -> {})", self.key, show(&self.before), show(&self.after))
    }
}

/// The keys whose resolved values differ between `a` and `b`, in key order. Tables are compared
/// key by key; arrays (e.g. `train.lr_groups`) as whole values.
pub fn differences(a: &Experiment, b: &Experiment) -> Vec<ConfigDifference> {
    fn leaves(prefix: &str, v: &toml::Value, out: &mut std::collections::BTreeMap<String, toml::Value>) {
        match v {
            toml::Value::Table(t) => {
                for (k, v) in t {
                    let key = if prefix.is_empty() { k.clone() } else { format!("{prefix}.{k}") };
                    leaves(&key, v, out);
                }
            }
            other => {
                out.insert(prefix.to_string(), other.clone());
            }
        }
    }
    let flat = |e: &Experiment| {
        let mut out = std::collections::BTreeMap::new();
        // A resolved config is plain data: it always serializes.
        if let Ok(v) = toml::Value::try_from(e.resolved()) {
            leaves("", &v, &mut out);
        }
        out
    };
    let (fa, fb) = (flat(a), flat(b));
    let keys: std::collections::BTreeSet<&String> = fa.keys().chain(fb.keys()).collect();
    keys.into_iter()
        .filter(|k| fa.get(*k) != fb.get(*k))
        .map(|k| ConfigDifference { key: k.clone(), before: fa.get(k).cloned(), after: fb.get(k).cloned() })
        .collect()
}

/// serde reads a `type`-tagged table through a buffer and loses the path inside it. When an
/// error points at such a table, deserialize the chosen variant alone to find the exact key.
fn diagnose_tagged(table: &toml::Table, path: &str) -> Option<(String, String)> {
    use raw::*;
    let mut node = table;
    let mut last = None;
    for part in path.split('.') {
        last = node.get(part);
        node = last?.as_table()?;
    }
    let mut inner = last?.as_table()?.clone();
    let tag = inner.remove("type")?;
    let tag = tag.as_str()?;
    fn locate<T: serde::de::DeserializeOwned>(path: &str, t: toml::Table) -> Option<(String, String)> {
        let e = serde_path_to_error::deserialize::<_, T>(toml::Value::Table(t)).err()?;
        let (key, reason) = describe_serde_error(&e);
        let key = if key == "(top level)" { path.to_string() } else { format!("{path}.{key}") };
        Some((key, reason))
    }
    match (path, tag) {
        ("policy", "bc") => locate::<RawBcPolicy>(path, inner),
        ("policy", "ibc") => locate::<RawIbcPolicy>(path, inner),
        ("policy", "act") => locate::<RawActPolicy>(path, inner),
        ("policy", "promp") => locate::<RawPrompPolicy>(path, inner),
        ("policy", "dmp") => locate::<RawDmpPolicy>(path, inner),
        ("train.optimizer", "adamw") => locate::<RawAdamW>(path, inner),
        ("train.schedule", "constant") => locate::<RawConstantSchedule>(path, inner),
        ("train.schedule", "warmup_cosine") => locate::<RawWarmupCosine>(path, inner),
        _ => None,
    }
}

/// Splits a serde error into the key path it concerns and a reason.
fn describe_serde_error(e: &serde_path_to_error::Error<toml::de::Error>) -> (String, String) {
    let path = e.path().to_string();
    let message = e.inner().message().trim_end().to_string();
    // For an unknown key, serde's path stops at the table; name the key itself.
    if let Some(rest) = message.strip_prefix("unknown field `") {
        if let Some((field, expected)) = rest.split_once('`') {
            let key = join_key(&path, field);
            let expected = expected.trim_start_matches(", ").trim();
            return (key, format!("unknown key ({expected})"));
        }
    }
    if let Some(rest) = message.strip_prefix("missing field `") {
        if let Some((field, _)) = rest.split_once('`') {
            if field == "type" {
                return (path_or_root(&path), "missing `type`, which names the variant".into());
            }
            return (join_key(&path, field), "required key is missing".into());
        }
    }
    (path_or_root(&path), message)
}

fn join_key(path: &str, field: &str) -> String {
    if path.is_empty() || path == "." {
        field.to_string()
    } else if path == field || path.ends_with(&format!(".{field}")) {
        path.to_string()
    } else {
        format!("{path}.{field}")
    }
}

fn path_or_root(path: &str) -> String {
    if path.is_empty() || path == "." {
        "(top level)".into()
    } else {
        path.to_string()
    }
}

/// Tables whose `type` may be left out, with the variant it then names.
const DEFAULT_TAGS: &[(&str, &str, &str)] =
    &[("train", "optimizer", "adamw"), ("train", "schedule", "constant")];

fn fill_default_tags(table: &mut toml::Table) {
    for (section, sub, tag) in DEFAULT_TAGS {
        if let Some(toml::Value::Table(t)) =
            table.get_mut(*section).and_then(|s| s.as_table_mut()).and_then(|s| s.get_mut(*sub))
        {
            t.entry("type").or_insert_with(|| toml::Value::String(tag.to_string()));
        }
    }
}

/// Applies `a.b.c=value` to `table`; the value is read as a TOML value (number, bool, array,
/// quoted string...) and, failing that, taken as a bare string. Returns the key path.
fn apply_override(table: &mut toml::Table, arg: &str) -> Result<String, ConfigError> {
    let fail = |reason: &str| ConfigError::Override {
        arg: arg.to_string(),
        reason: reason.to_string(),
    };
    let (key, value) = arg
        .split_once('=')
        .ok_or_else(|| fail("expected section.key=value"))?;
    let key = key.trim();
    let parts: Vec<&str> = key.split('.').collect();
    if parts.len() < 2 || parts.iter().any(|p| p.is_empty()) {
        return Err(fail("the key must be a dotted path like train.steps"));
    }
    let value = parse_override_value(value.trim());
    let mut node = table;
    for part in &parts[..parts.len() - 1] {
        let entry = node
            .entry(part.to_string())
            .or_insert_with(|| toml::Value::Table(toml::Table::new()));
        node = match entry {
            toml::Value::Table(t) => t,
            _ => return Err(fail(&format!("`{part}` is a value, not a section"))),
        };
    }
    let leaf = parts[parts.len() - 1];
    if matches!(node.get(leaf), Some(toml::Value::Table(_))) {
        return Err(fail(&format!("`{key}` is a section; set one of its keys instead")));
    }
    node.insert(leaf.to_string(), value);
    Ok(key.to_string())
}

fn parse_override_value(text: &str) -> toml::Value {
    format!("v = {text}")
        .parse::<toml::Table>()
        .ok()
        .and_then(|mut t| t.remove("v"))
        .unwrap_or_else(|| toml::Value::String(text.to_string()))
}

#[cfg(test)]
mod tests;
