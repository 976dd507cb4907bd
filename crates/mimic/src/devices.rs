//! Opening the compute device a run or command asks for (`run.device`, `--device`): `cpu` is
//! burn's flex backend, always built; `cuda`/`cuda:N`, `wgpu` and `vulkan` are burn's CubeCL
//! backends, built with the cargo features of the same names. A device is opened by running a
//! small computation on it, so a missing driver is an error naming the device here, not a panic
//! inside the first training step.

use anyhow::{Context, bail};
use burn::tensor::{Device, Tensor, TensorData};
use mimic_core::config::Device as DeviceName;

/// The burn device for `name`, or why this build cannot make it.
fn device_of(name: DeviceName) -> anyhow::Result<Device> {
    Ok(match name {
        DeviceName::Cpu => Device::flex(),
        #[cfg(feature = "cuda")]
        DeviceName::Cuda(i) => Device::cuda(i),
        #[cfg(feature = "wgpu")]
        DeviceName::Wgpu => Device::wgpu(burn::tensor::DeviceKind::DefaultDevice),
        #[cfg(feature = "vulkan")]
        DeviceName::Vulkan => Device::vulkan(burn::tensor::DeviceKind::DefaultDevice),
        #[allow(unreachable_patterns)]
        other => {
            let feature = match other {
                DeviceName::Cuda(_) => "cuda",
                DeviceName::Vulkan => "vulkan",
                _ => "wgpu",
            };
            bail!("device `{}`: this mimic was built without the `{feature}` backend (rebuild with `cargo build -p mimic-cli --features {feature}`)", other.name())
        }
    })
}

/// Opens `name`: builds the device and runs `x + 1` on it, reading the result back.
pub fn open(name: DeviceName) -> anyhow::Result<Device> {
    let device = device_of(name)?;
    let probe = mimic_core::panic_guard::catch(|| {
        let x = Tensor::<1>::from_data(TensorData::from([1.0f32, 2.0]), &device);
        x.add_scalar(1.0).into_data().try_to_vec::<f32>().unwrap_or_default()
    });
    match probe {
        Ok(v) if v == [2.0, 3.0] => Ok(device),
        Ok(v) => bail!("device `{}` computed 1 + [1, 2] as {v:?}", name.name()),
        Err(why) => Err(anyhow::anyhow!("{why}")).with_context(|| format!("device `{}` cannot be opened", name.name())),
    }
}

/// Opens `name` and makes it the device of every model in this process.
pub fn select(name: DeviceName) -> anyhow::Result<()> {
    let device = open(name)?;
    if name != DeviceName::Cpu {
        tracing::info!("models run on `{}`", name.name());
    }
    mimic_policies::use_device(device);
    Ok(())
}

/// Parses a `--device` argument.
pub fn parse_arg(s: &str) -> Result<DeviceName, String> {
    DeviceName::parse(s)
}

/// Every device kind, whether it opens here and why not (for `mimic doctor`).
pub fn survey() -> Vec<(String, Result<(), String>)> {
    [DeviceName::Cpu, DeviceName::Cuda(0), DeviceName::Wgpu, DeviceName::Vulkan]
        .into_iter()
        .map(|d| (d.name(), open(d).map(|_| ()).map_err(|e| format!("{e:#}"))))
        .collect()
}
