//! The error type of mimic-policies.

use std::path::PathBuf;

/// Why training, loading or acting failed.
#[derive(Debug, thiserror::Error)]
pub enum PoliciesError {
    /// Reading the dataset failed.
    #[error(transparent)]
    Data(#[from] mimic_data::DataError),
    /// The stats file was unusable.
    #[error(transparent)]
    Stats(#[from] mimic_core::normalize::NormalizerError),
    /// A weight or checkpoint file could not be read or written.
    #[error(transparent)]
    Load(#[from] crate::weights::PolicyLoadError),
    /// The config does not fit the data or the policy.
    #[error("{0}")]
    Config(String),
    /// A file could not be read or written.
    #[error("{path}: {message}")]
    File {
        /// The file.
        path: PathBuf,
        /// The problem.
        message: String,
    },
    /// The loss stopped being a finite number.
    #[error("training diverged at step {step}: the loss is {value} (the last good checkpoint is kept{kept})")]
    Diverged {
        /// The step.
        step: u64,
        /// The loss value.
        value: f32,
        /// Where the last checkpoint is, as text.
        kept: String,
    },
}

impl PoliciesError {
    /// A file error.
    pub fn file(path: impl Into<PathBuf>, message: impl std::fmt::Display) -> Self {
        Self::File { path: path.into(), message: message.to_string() }
    }
}

/// Result with [`PoliciesError`].
pub type Result<T> = std::result::Result<T, PoliciesError>;
