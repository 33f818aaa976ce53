//! The learner's device, chosen once at the binary and passed down to every model.
//!
//! `flex` (burn's pure-Rust CPU backend) is always compiled in and is the default. GPU backends
//! exist only when `trainer` is built with the cargo features `wgpu` or `cuda`; asking for one
//! that is not compiled in is bad input, not a panic.

use burn::prelude::Device;
use serde::{Deserialize, Serialize};

/// Which burn backend runs the learner.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum DeviceKind {
    /// burn's `flex` CPU backend (default).
    #[default]
    Flex,
    /// Any graphics API through wgpu (cargo feature `wgpu`).
    Wgpu,
    /// NVIDIA CUDA, device 0 (cargo feature `cuda`).
    Cuda,
}

impl std::str::FromStr for DeviceKind {
    type Err = String;

    fn from_str(s: &str) -> Result<Self, Self::Err> {
        match s {
            "flex" => Ok(Self::Flex),
            "wgpu" => Ok(Self::Wgpu),
            "cuda" => Ok(Self::Cuda),
            other => Err(format!("unknown device `{other}` (flex, wgpu, cuda)")),
        }
    }
}

/// The plain (non-autodiff) device of `kind`, or an error naming the missing cargo feature.
pub fn plain_device(kind: DeviceKind) -> Result<Device, String> {
    match kind {
        DeviceKind::Flex => Ok(Device::flex()),
        #[cfg(feature = "wgpu")]
        DeviceKind::Wgpu => Ok(Device::wgpu(Default::default())),
        #[cfg(not(feature = "wgpu"))]
        DeviceKind::Wgpu => Err("device `wgpu` needs trainer built with `--features wgpu`".into()),
        #[cfg(feature = "cuda")]
        DeviceKind::Cuda => Ok(Device::cuda(0)),
        #[cfg(not(feature = "cuda"))]
        DeviceKind::Cuda => Err("device `cuda` needs trainer built with `--features cuda`".into()),
    }
}

/// The autodiff device the learner trains on. Parameters are initialised from the learner's own
/// seeded RNG (see `models`), so no burn-side random state is used; the device is still seeded
/// so that any burn-side randomness added later stays reproducible.
pub fn training_device(kind: DeviceKind, seed: u64) -> Result<Device, String> {
    let device = plain_device(kind)?;
    device.seed(seed);
    Ok(device.autodiff())
}
