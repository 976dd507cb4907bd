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
    // Without the driver's library CUDA would panic on a thread of its own at first use: say
    // so before touching it.
    if matches!(name, DeviceName::Cuda(_)) && find_library("libcuda.so.1").is_none() {
        bail!(
            "device `{}` cannot be opened: no NVIDIA driver here (libcuda.so.1 is in none of {}; install the NVIDIA driver, or use --device cpu)",
            name.name(),
            library_dirs().iter().map(|d| d.display().to_string()).collect::<Vec<_>>().join(", ")
        );
    }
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

/// Where the dynamic loader looks for a library: `LD_LIBRARY_PATH`, then the usual system
/// folders (the ones NVIDIA's driver installs into among them).
fn library_dirs() -> Vec<std::path::PathBuf> {
    let mut dirs: Vec<std::path::PathBuf> = std::env::var_os("LD_LIBRARY_PATH").map(|p| std::env::split_paths(&p).collect()).unwrap_or_default();
    for d in ["/usr/lib/x86_64-linux-gnu", "/usr/lib64", "/usr/lib", "/lib/x86_64-linux-gnu", "/usr/local/cuda/lib64", "/usr/local/nvidia/lib64", "/usr/lib/wsl/lib"] {
        dirs.push(d.into());
    }
    // And the folders the loader's configuration adds (where driver packages register theirs).
    let mut confs: Vec<std::path::PathBuf> = std::fs::read_dir("/etc/ld.so.conf.d").into_iter().flatten().flatten().map(|e| e.path()).collect();
    confs.sort();
    for conf in confs {
        for line in std::fs::read_to_string(conf).unwrap_or_default().lines().map(str::trim) {
            if line.starts_with('/') && !dirs.iter().any(|d| d.as_os_str() == line) {
                dirs.push(line.into());
            }
        }
    }
    dirs
}

/// The first folder of [`library_dirs`] that holds `name`.
fn find_library(name: &str) -> Option<std::path::PathBuf> {
    library_dirs().into_iter().map(|d| d.join(name)).find(|p| p.exists())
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

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_library_is_found_on_the_loader_path_or_not_at_all() {
        // The C library is on every Linux machine; a made-up one on none.
        assert!(find_library("libc.so.6").is_some());
        assert!(find_library("libmimic-no-such-library.so.1").is_none());
    }

    /// A machine without the NVIDIA driver: a clear error naming the device and libcuda.so.1
    /// (in a build without the backend: which feature to build with).
    #[test]
    fn cuda_without_a_driver_is_a_clear_error() {
        if find_library("libcuda.so.1").is_some() {
            eprintln!("this machine has an NVIDIA driver: the missing-driver error is not what it gives");
            return;
        }
        let e = format!("{:#}", open(DeviceName::Cuda(0)).expect_err("no driver"));
        if cfg!(feature = "cuda") {
            assert!(e.contains("device `cuda`") && e.contains("no NVIDIA driver") && e.contains("libcuda.so.1"), "{e}");
        } else {
            assert!(e.contains("built without the `cuda` backend"), "{e}");
        }
        assert!(!e.contains("panicked"), "{e}");
    }
}

/// Every device kind, whether it opens here and why not (for `mimic doctor`).
pub fn survey() -> Vec<(String, Result<(), String>)> {
    [DeviceName::Cpu, DeviceName::Cuda(0), DeviceName::Wgpu, DeviceName::Vulkan]
        .into_iter()
        .map(|d| (d.name(), open(d).map(|_| ()).map_err(|e| format!("{e:#}"))))
        .collect()
}
