//! The hot tensor operations of mimic's models, each with two paths of the same semantics,
//! forward and backward:
//!
//! - **fast**: our own burn backend extensions on the `flex` CPU backend (with and without
//!   autodiff), each with a hand-written backward pass: the convolution with a frozen batch norm
//!   folded in ([`conv`]), max pooling ([`pool`]), multi-head attention ([`attention`]),
//!   softmax, layer norm, dropout, linear layers and ReLU ([`fused`]), and AdamW as one in-place
//!   pass per parameter ([`optim`]); their element loops are vectorized for the CPU at hand
//!   ([`simd`]);
//! - **burn**: the same computation in burn's standard tensor ops, which every burn backend
//!   runs (and differentiates): the path on any device that is not flex.
//!
//! Each public operation picks its path from the tensor's device ([`fast_on`]): the fast path on
//! flex, burn's ops elsewhere. `MIMIC_KERNELS=burn` forces burn's ops everywhere (so a whole
//! program can be run through them and compared, on flex itself); `MIMIC_KERNELS=fast` (the
//! default) leaves the choice to the device. The `*_burn` functions of each module are the burn
//! path on its own, for tests and for comparisons.
#![warn(missing_docs)]

pub mod attention;
pub mod conv;
pub mod fused;
pub mod optim;
pub mod pool;
pub mod simd;
#[cfg(test)]
mod fallback_tests;
pub mod testing;

use std::sync::OnceLock;

use burn::backend::DispatchDevice;
use burn::tensor::Device;

/// Which path the operations take.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Kernels {
    /// Our kernels where the device is flex, burn's ops elsewhere (the default).
    Fast,
    /// burn's ops everywhere.
    Burn,
}

impl Kernels {
    /// The name the environment variable takes.
    pub fn name(self) -> &'static str {
        match self {
            Self::Fast => "fast",
            Self::Burn => "burn",
        }
    }
}

/// The environment variable that chooses the kernels.
pub const KERNELS_VAR: &str = "MIMIC_KERNELS";

/// The kernels `MIMIC_KERNELS` asks for (unset or empty: [`Kernels::Fast`]), or an error naming
/// the variable and its value.
pub fn from_env() -> Result<Kernels, String> {
    match std::env::var(KERNELS_VAR) {
        Err(std::env::VarError::NotPresent) => Ok(Kernels::Fast),
        Err(std::env::VarError::NotUnicode(v)) => Err(format!("{KERNELS_VAR}={v:?}: expected `fast` (the default) or `burn`")),
        Ok(v) => match v.trim() {
            "" | "fast" => Ok(Kernels::Fast),
            "burn" => Ok(Kernels::Burn),
            other => Err(format!("{KERNELS_VAR}={other:?}: expected `fast` (the default) or `burn`")),
        },
    }
}

/// The kernels in use, read from `MIMIC_KERNELS` once (a value [`from_env`] rejects counts as
/// the default here; the command-line tool refuses it before any work).
pub fn selected() -> Kernels {
    static SELECTED: OnceLock<Kernels> = OnceLock::new();
    *SELECTED.get_or_init(|| from_env().unwrap_or(Kernels::Fast))
}

/// Whether `device` is burn's flex CPU backend (with or without autodiff).
pub fn is_flex(device: &Device) -> bool {
    matches!(device.clone().inner().as_dispatch(), DispatchDevice::Flex(_))
}

/// Whether an operation on `device` takes the fast path: flex, and not forced to burn's ops.
pub fn fast_on(device: &Device) -> bool {
    selected() == Kernels::Fast && is_flex(device)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn flex_devices_are_recognized_with_and_without_autodiff() {
        assert!(is_flex(&Device::flex()));
        assert!(is_flex(&Device::flex().autodiff()));
        assert_eq!(Kernels::Fast.name(), "fast");
        assert_eq!(Kernels::Burn.name(), "burn");
    }
}
