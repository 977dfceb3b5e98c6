//! Which device the network runs on: the global `--device cpu|cuda|auto` flag, chosen once at
//! start (as `--precision` is), so every command and library entry point uses the same one.
use anyhow::{bail, Result};
use std::sync::OnceLock;
use tch::Device;

/// `--device`: `auto` takes the first CUDA device where libtorch sees one, else the CPU.
#[derive(Clone, Copy, Debug, PartialEq, Eq, clap::ValueEnum)]
pub enum DeviceChoice {
    Auto,
    Cpu,
    Cuda,
}

static SELECTED: OnceLock<Device> = OnceLock::new();

/// The device `choice` names on this machine; `cuda` without a CUDA device is an error.
pub fn resolve(choice: DeviceChoice) -> Result<Device> {
    Ok(match choice {
        DeviceChoice::Auto => Device::cuda_if_available(),
        DeviceChoice::Cpu => Device::Cpu,
        DeviceChoice::Cuda if tch::Cuda::is_available() => Device::Cuda(0),
        DeviceChoice::Cuda => bail!("--device cuda: libtorch sees no CUDA device here (use --device cpu or auto)"),
    })
}

/// Fixes the device for this process (the CLI does it once, at start); later calls keep the first.
pub fn select(device: Device) {
    let _ = SELECTED.set(device);
}

/// The selected device (`auto`'s choice when none was selected, as in tests and library use).
pub fn selected() -> Device {
    *SELECTED.get_or_init(Device::cuda_if_available)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn cpu_is_always_available_and_cuda_is_refused_without_one() {
        assert_eq!(resolve(DeviceChoice::Cpu).unwrap(), Device::Cpu);
        assert_eq!(resolve(DeviceChoice::Auto).unwrap(), Device::cuda_if_available());
        match resolve(DeviceChoice::Cuda) {
            Ok(d) => assert!(tch::Cuda::is_available() && d == Device::Cuda(0)),
            Err(e) => assert!(!tch::Cuda::is_available() && e.to_string().contains("--device cuda"), "{e}"),
        }
    }
}
