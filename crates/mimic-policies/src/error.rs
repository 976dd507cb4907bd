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
    /// The compute device failed to run or read back a step (on a GPU: memory it could not
    /// allocate, a buffer over the backend's limits).
    #[error("the {device} device failed {during}: {cause} (a smaller batch_size or image_size needs less device memory)")]
    Device {
        /// The device, as configured.
        device: String,
        /// "at training step 12", "in the held-out loss".
        during: String,
        /// The innermost cause the backend reported.
        cause: String,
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
    /// A device failure, keeping the innermost cause of the backend's (often long) report.
    pub fn device(device: impl std::fmt::Debug, during: impl Into<String>, error: impl std::fmt::Display) -> Self {
        let text = error.to_string();
        let cause = text
            .rsplit("Caused by:")
            .next()
            .and_then(|tail| tail.lines().map(str::trim).find(|l| !l.is_empty()))
            .unwrap_or(text.as_str())
            .to_string();
        Self::Device { device: device_name(&format!("{device:?}")), during: during.into(), cause }
    }

    /// A file error.
    pub fn file(path: impl Into<PathBuf>, message: impl std::fmt::Display) -> Self {
        Self::File { path: mimic_core::fsutil::public_path(&path.into()), message: in_words(&message.to_string()) }
    }
}

/// `cpu`, `cuda:N`, `wgpu` or `vulkan` from a device's debug text (burn's devices print their
/// whole nesting: autodiff, the cube runtime, the adapter); that text when none of them.
fn device_name(debug: &str) -> String {
    if let Some(i) = debug.find("Cuda") {
        let index: String = debug[i..].chars().skip_while(|c| !c.is_ascii_digit()).take_while(char::is_ascii_digit).collect();
        return format!("cuda:{}", if index.is_empty() { "0" } else { &index });
    }
    let name = if debug.contains("Vulkan") {
        "vulkan"
    } else if debug.contains("Wgpu") {
        "wgpu"
    } else if debug.contains("Flex") || debug.contains("Cpu") {
        "cpu"
    } else {
        debug
    };
    name.to_string()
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

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_device_failure_keeps_the_innermost_cause() {
        let report = "Error while reading data: Execution(An error happened during execution\nCaused by:\n  Several failures at once\nCaused by:\n  skipped `KernelBinop`\nCaused by:\n  An IO error happened\nCaused by:\n  can't allocate buffer of size: 157286400\nNo backtrace available";
        let wgpu = "Autodiff { device: Cube(Wgpu(WgpuDevice { kind: DefaultDevice, backend: Auto })), checkpointing: Disabled }";
        let e = PoliciesError::device(wgpu, "at training step 3", report).to_string();
        assert!(e.starts_with("the wgpu device failed at training step 3: can't allocate buffer of size: 157286400 ("), "{e}");
        let plain = PoliciesError::device("Cube(Cuda(CudaDevice { index: 1 }))", "in the held-out loss", "out of memory").to_string();
        assert!(plain.starts_with("the cuda:1 device"), "{plain}");
        assert_eq!(device_name("Flex"), "cpu");
        assert!(plain.contains("failed in the held-out loss: out of memory"), "{plain}");
    }
}
