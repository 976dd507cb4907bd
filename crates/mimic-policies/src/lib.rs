//! burn models of mimic and the training loop that serves them.
//!
//! The devices every model runs on: tensors carry their backend in their device in burn 0.22, so
//! models take a `&Device`; mimic's default build has exactly one backend, `flex` (pure Rust,
//! threaded with rayon, SIMD kernels). The training loop ([`trainer`]) serves every policy:
//! explicit BC ([`bc`]), implicit BC ([`ibc`]) and ACT ([`act`]: the model, LeRobot weight
//! import/export, the closed-loop policy); [`weights`] has the weight-file helpers.
//!
//! The hot operations are our own burn backend extensions on flex, each with a hand-written
//! backward pass: the convolution ([`conv`]), max pooling ([`pool`]), softmax, layer norm, dropout and linear layers
//! ([`fused`]), and AdamW as one in-place pass per parameter ([`optim`]).
#![warn(missing_docs)]

pub mod augment;
pub mod bc;
// The hot operations live in mimic-kernels; these paths stay for the models' code.
pub use mimic_kernels::{attention, conv, fused, optim, pool, simd};
pub mod checkpoint;
pub mod data;
pub mod error;
pub mod ibc;
pub mod nn;
pub mod plot;
pub mod shard;
pub mod trainer;

pub use error::{PoliciesError, Result};

use burn::tensor::Device;

pub mod act;
pub mod weights;

pub use weights::PolicyLoadError;

/// Runs `f` on a worker thread of the rayon pool (in place when already on one), so that the
/// parallel passes inside it fork and join between the workers. Called from another thread,
/// each pass is handed to the pool and waited for on its own: a thread wake-up per pass in both
/// directions, which on this project's 2-core VM made ACT's single-observation inference at
/// 32x32 about a fifth slower. `f` may wait on threads outside the pool (the training loop
/// waits on its loader's), never on work that needs the pool: that could wait forever.
pub fn on_pool<R: Send>(f: impl FnOnce() -> R + Send) -> R {
    rayon::scope(|_| f())
}

static DEVICE: std::sync::OnceLock<Device> = std::sync::OnceLock::new();

/// Makes `device` the one every model of this process runs on (the command-line tool opens it
/// from `run.device` or `--device`). Only the first call counts: false after that.
pub fn use_device(device: Device) -> bool {
    DEVICE.set(device).is_ok()
}

/// The device inference runs on: the one [`use_device`] chose, else burn's `flex` CPU backend.
pub fn inference_device() -> Device {
    DEVICE.get().cloned().unwrap_or_else(Device::flex)
}

/// A model made by `make` on the CPU (flex with autodiff, its generator seeded with `seed`),
/// every parameter initialized there in module order, then moved to the training device: the
/// same initial weights on every device (each device's own generator draws other numbers).
pub fn init_on_cpu<M: burn::module::Module>(seed: u64, make: impl FnOnce(&Device) -> M) -> M {
    let cpu = Device::flex().autodiff();
    cpu.seed(seed);
    let model = make(&cpu);
    trainer::materialize(&model);
    let target = training_device();
    // `fork`, not `to_device`: the moved parameters are leaves of their own graph on the device.
    if mimic_kernels::is_flex(&target) { model } else { model.fork(&target) }
}

/// [`init_on_cpu`] for a model sized by files (a config, a checkpoint's `policy.json`): before
/// any parameter is drawn, the parameters' (lazy) shapes are counted, and a model of more than
/// [`mimic_core::config::limits::MAX_PARAMETERS`] weights is an error instead of an allocation;
/// with `weights` (resuming from that file), every parameter's shape must also be the one the
/// file's header holds, an error naming the tensor otherwise. Eager buffers a model's `make`
/// builds are its config's to bound (as [`act::ActConfig::check`] does).
pub fn try_init_on_cpu<M: burn::module::Module>(seed: u64, weights: Option<&std::path::Path>, make: impl FnOnce(&Device) -> M) -> Result<M> {
    let cpu = Device::flex().autodiff();
    cpu.seed(seed);
    let model = make(&cpu);
    let shapes = weights::lazy_shapes(&model);
    let total = shapes.iter().try_fold(0u64, |n, (_, s)| n.checked_add(s.iter().try_fold(1u64, |p, &d| p.checked_mul(d as u64))?));
    mimic_core::config::limits::parameters_at_most(total).map_err(|r| PoliciesError::Config(format!("the model is too large: {r}")))?;
    if let Some(path) = weights {
        weights::TensorHeader::open(path)?.check_shapes(&shapes)?;
    }
    trainer::materialize(&model);
    let target = training_device();
    Ok(if mimic_kernels::is_flex(&target) { model } else { model.fork(&target) })
}

/// The generator dropout and other training draws come from: the device's own on flex, the
/// CPU's elsewhere (seeded by the training loop on every step), so that they are the same draws
/// on every device.
pub fn draw_device(device: &Device) -> Device {
    if mimic_kernels::is_flex(device) { device.clone() } else { Device::flex() }
}

/// The device training runs on: [`inference_device`] with reverse-mode autodiff.
pub fn training_device() -> Device {
    inference_device().autodiff()
}

#[cfg(test)]
mod tests {
    use super::*;
    use burn::tensor::{Tensor, TensorData};

    #[test]
    fn training_device_computes_gradients() {
        let device = training_device();
        let x = Tensor::<1>::from_data(TensorData::from([1.0f32, -2.0, 3.0]), &device)
            .require_grad();
        let loss = (x.clone() * x.clone()).sum();
        let grads = loss.backward();
        let g = x.grad(&grads).expect("x requires grad");
        let g: Vec<f32> = g.into_data().try_to_vec::<f32>().expect("f32 data");
        assert_eq!(g, vec![2.0, -4.0, 6.0], "d(sum x^2)/dx = 2x");
    }

    #[test]
    fn inference_device_multiplies_matrices() {
        let device = inference_device();
        let a = Tensor::<2>::from_data(TensorData::from([[1.0f32, 2.0], [3.0, 4.0]]), &device);
        let b = Tensor::<2>::from_data(TensorData::from([[5.0f32], [6.0]]), &device);
        let c: Vec<f32> = a.matmul(b).into_data().try_to_vec::<f32>().expect("f32 data");
        assert_eq!(c, vec![17.0, 39.0]);
    }
}
