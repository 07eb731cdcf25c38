//! The one place a compute device is chosen. Every other crate takes a `Device` (or tensors
//! living on one) and never names a backend.

use std::fmt;
use std::str::FromStr;

use burn::tensor::Device;

/// A compute backend isorl can run on; only those compiled in (cargo features) are usable.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum BackendChoice {
    /// burn's pure-Rust CPU backend (feature `flex`, the default).
    Flex,
    /// NVIDIA GPU through CUDA (feature `cuda`).
    Cuda,
    /// Any GPU through wgpu (feature `wgpu`).
    Wgpu,
}

impl BackendChoice {
    /// Every backend, compiled in or not.
    pub const ALL: [BackendChoice; 3] = [
        BackendChoice::Flex,
        BackendChoice::Cuda,
        BackendChoice::Wgpu,
    ];

    /// Its name in configs and on the command line.
    pub fn name(self) -> &'static str {
        match self {
            BackendChoice::Flex => "flex",
            BackendChoice::Cuda => "cuda",
            BackendChoice::Wgpu => "wgpu",
        }
    }

    /// Whether this build includes it.
    pub fn compiled(self) -> bool {
        match self {
            BackendChoice::Flex => cfg!(feature = "flex"),
            BackendChoice::Cuda => cfg!(feature = "cuda"),
            BackendChoice::Wgpu => cfg!(feature = "wgpu"),
        }
    }

    /// This backend if it is compiled into this build, else the error that says how to get it.
    pub fn ensure_compiled(self) -> Result<Self, String> {
        if self.compiled() {
            Ok(self)
        } else {
            Err(self.not_compiled())
        }
    }

    fn not_compiled(self) -> String {
        format!(
            "backend '{}' is not compiled into this build; rebuild with `--features {}`",
            self.name(),
            self.name()
        )
    }

    /// The first compiled-in backend, GPUs first.
    pub fn preferred() -> Option<BackendChoice> {
        [
            BackendChoice::Cuda,
            BackendChoice::Wgpu,
            BackendChoice::Flex,
        ]
        .into_iter()
        .find(|b| b.compiled())
    }

    /// The device for this backend, with autodiff on when `autodiff` is set.
    pub fn device(self, autodiff: bool) -> Result<Device, String> {
        let device: Device = match self {
            #[cfg(feature = "flex")]
            BackendChoice::Flex => Device::flex(),
            #[cfg(feature = "cuda")]
            BackendChoice::Cuda => Device::cuda(0),
            #[cfg(feature = "wgpu")]
            BackendChoice::Wgpu => Device::wgpu(Default::default()),
            #[allow(unreachable_patterns)]
            other => return Err(other.not_compiled()),
        };
        Ok(if autodiff { device.autodiff() } else { device })
    }
}

impl FromStr for BackendChoice {
    type Err = String;
    fn from_str(s: &str) -> Result<Self, String> {
        BackendChoice::ALL
            .into_iter()
            .find(|b| b.name().eq_ignore_ascii_case(s))
            .ok_or_else(|| format!("unknown backend '{s}'; expected one of: flex, cuda, wgpu"))
    }
}

impl fmt::Display for BackendChoice {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(self.name())
    }
}
