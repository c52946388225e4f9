//! Where a learned model's tensors live. The CPU backend (burn's `flex`) is always built and is
//! what every test and figure here uses; a GPU through wgpu (Vulkan, Metal, DX12) is the `wgpu`
//! cargo feature, off by default so the CPU-only build stays small.

use burn::tensor::Device;
use serde::{Deserialize, Serialize};
use thiserror::Error;

/// A tensor backend.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum Backend {
    /// burn's pure-Rust CPU backend (`flex`).
    #[default]
    Cpu,
    /// The default wgpu adapter (needs the `wgpu` feature).
    Wgpu,
}

/// A backend this build cannot give.
#[derive(Debug, Error, PartialEq, Eq)]
#[error(
    "this build has no wgpu backend: rebuild with `cargo build --release --features torl-experiments/wgpu`"
)]
pub struct NotBuilt;

impl Backend {
    /// The device of this backend.
    pub fn device(self) -> Result<Device, NotBuilt> {
        match self {
            Backend::Cpu => Ok(Device::flex()),
            Backend::Wgpu => wgpu_device(),
        }
    }
}

#[cfg(feature = "wgpu")]
fn wgpu_device() -> Result<Device, NotBuilt> {
    Ok(Device::wgpu(Default::default()))
}

#[cfg(not(feature = "wgpu"))]
fn wgpu_device() -> Result<Device, NotBuilt> {
    Err(NotBuilt)
}

#[cfg(test)]
#[allow(clippy::unwrap_used)]
mod tests {
    use super::*;

    #[test]
    fn the_cpu_is_always_there_and_a_missing_gpu_backend_says_how_to_build_it() {
        assert!(Backend::Cpu.device().is_ok());
        if cfg!(not(feature = "wgpu")) {
            let e = Backend::Wgpu.device().unwrap_err().to_string();
            assert!(e.contains("--features"), "{e}");
        }
    }
}
