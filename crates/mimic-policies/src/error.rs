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
    /// A checkpoint could not be written (a full disk, a lost mount): what was being written,
    /// why, what is intact and how to go on.
    #[error("cannot write {what} of run {}: {reason}; {intact}", run.display())]
    CheckpointWrite {
        /// "checkpoint step 800", "the best checkpoint (step 800)".
        what: String,
        /// The run folder.
        run: PathBuf,
        /// The file and the reason, in words.
        reason: String,
        /// What is intact and how to go on.
        intact: String,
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
        Self::File { path: mimic_core::fsutil::public_path(&path.into()), message: in_words(&message.to_string()) }
    }
}

/// An I/O error's text without the `(os error N)` tail and with a lower-case first letter, as
/// the rest of a message reads ("no space left on device").
fn in_words(message: &str) -> String {
    let mut text = message.to_string();
    if let Some(i) = text.rfind(" (os error ") {
        if text.ends_with(')') {
            text.truncate(i);
            let mut chars = text.chars();
            if let Some(c) = chars.next() {
                text = c.to_lowercase().chain(chars).collect();
            }
        }
    }
    text
}

/// Result with [`PoliciesError`].
pub type Result<T> = std::result::Result<T, PoliciesError>;
