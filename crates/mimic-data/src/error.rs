//! The error type of the dataset crate: every variant names the file it concerns.

use std::path::PathBuf;

/// Why a dataset could not be read or written.
#[derive(Debug, thiserror::Error)]
pub enum DataError {
    /// A file could not be opened, read or written.
    #[error("{}: {}", path.display(), mimic_core::text::io_reason(cause))]
    Io {
        /// The file (the destination's name, never a temporary one).
        path: PathBuf,
        /// The I/O error (its reason is in the message).
        cause: std::io::Error,
    },
    /// A file that the dataset's metadata implies is not there.
    #[error("{path}: missing ({what})")]
    Missing {
        /// The expected file.
        path: PathBuf,
        /// Why it is expected.
        what: String,
    },
    /// A JSON or JSON-lines file is malformed or lacks a field.
    #[error("{path}: {message}")]
    Json {
        /// The file.
        path: PathBuf,
        /// What is wrong, with line numbers for JSON lines.
        message: String,
    },
    /// `codebase_version` is not one this reader knows.
    #[error("{path}: unsupported codebase_version `{version}` (mimic reads v2.0, v2.1 and v3.0)")]
    UnsupportedVersion {
        /// The info.json file.
        path: PathBuf,
        /// The version found.
        version: String,
    },
    /// A parquet file is unreadable (truncated, corrupt, unknown compression).
    #[error("{path}: cannot read parquet: {message}")]
    Parquet {
        /// The file.
        path: PathBuf,
        /// The parquet reader's message.
        message: String,
    },
    /// The data disagree with the metadata (a missing column, a wrong shape, a wrong count).
    #[error("{path}: {message}")]
    Inconsistent {
        /// The file.
        path: PathBuf,
        /// What disagrees.
        message: String,
    },
    /// A video could not be opened or decoded.
    #[error("{path}: {message}")]
    Video {
        /// The video file.
        path: PathBuf,
        /// What failed.
        message: String,
    },
    /// A request outside the dataset (an index past the end, an unknown camera).
    #[error("{0}")]
    OutOfRange(String),
}

impl DataError {
    pub(crate) fn io(path: impl Into<PathBuf>, source: std::io::Error) -> Self {
        Self::Io {
            path: mimic_core::fsutil::public_path(&path.into()),
            cause: source,
        }
    }

    pub(crate) fn inconsistent(path: impl Into<PathBuf>, message: impl Into<String>) -> Self {
        Self::Inconsistent {
            path: mimic_core::fsutil::public_path(&path.into()),
            message: message.into(),
        }
    }

    pub(crate) fn json(path: impl Into<PathBuf>, message: impl Into<String>) -> Self {
        Self::Json {
            path: path.into(),
            message: message.into(),
        }
    }
}

/// Result with [`DataError`].
pub type Result<T, E = DataError> = std::result::Result<T, E>;
