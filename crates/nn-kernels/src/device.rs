//! Where a learner runs: this crate's CPU kernels, or candle's composed ops on a CUDA GPU.

use std::fmt;
use std::str::FromStr;

use serde::{Deserialize, Deserializer, Serialize, Serializer};

/// The device a learner (IQL, a reward model) trains on.
///
/// `cpu` runs the fused kernels of this crate; `cuda:N` runs candle's own ops, composed,
/// on CUDA device `N` (a build with the `cuda` feature). Written and parsed as `cpu`,
/// `cuda` (device 0) or `cuda:N`.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Default)]
pub enum ComputeDevice {
    /// The CPU (the default; every kept result was computed so).
    #[default]
    Cpu,
    /// CUDA device `N`.
    Cuda(usize),
}

impl ComputeDevice {
    /// Whether it is the default, the CPU (configs omit the field then, so files written
    /// before the setting existed read the same: `skip_serializing_if = "ComputeDevice::is_cpu"`).
    pub fn is_cpu(&self) -> bool {
        *self == ComputeDevice::Cpu
    }

    /// Why `precision` cannot run here, if it cannot: bf16 is a CPU kernel path.
    pub fn precision_problem(&self, precision: crate::Precision) -> Option<String> {
        (!self.is_cpu() && !precision.is_fp32())
            .then(|| format!("bf16 is a CPU kernel path; on device {self} use fp32"))
    }

    /// The candle device, or an error saying why it cannot be had (a build without the
    /// `cuda` feature, no such GPU, no driver).
    #[cfg(feature = "candle")]
    pub fn candle(&self) -> Result<candle_core::Device, String> {
        match *self {
            ComputeDevice::Cpu => Ok(candle_core::Device::Cpu),
            ComputeDevice::Cuda(n) => {
                if !candle_core::utils::cuda_is_available() {
                    return Err(format!(
                        "device {self}: this build has no CUDA support (build with `--features cuda`; \
                         scripts/cuda-env.sh sets up nvcc and the CUDA libraries)"
                    ));
                }
                candle_core::Device::new_cuda(n).map_err(|e| format!("device {self}: {e}"))
            }
        }
    }
}

impl fmt::Display for ComputeDevice {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            ComputeDevice::Cpu => f.write_str("cpu"),
            ComputeDevice::Cuda(n) => write!(f, "cuda:{n}"),
        }
    }
}

/// A device name that is not `cpu`, `cuda` or `cuda:N`.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct DeviceNameError(String);

impl fmt::Display for DeviceNameError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(
            f,
            "unknown device `{}`: expected `cpu`, `cuda` or `cuda:N` (N a GPU index)",
            self.0
        )
    }
}

impl std::error::Error for DeviceNameError {}

impl FromStr for ComputeDevice {
    type Err = DeviceNameError;

    fn from_str(s: &str) -> Result<Self, Self::Err> {
        match s {
            "cpu" => Ok(ComputeDevice::Cpu),
            "cuda" => Ok(ComputeDevice::Cuda(0)),
            _ => s
                .strip_prefix("cuda:")
                .and_then(|n| n.parse().ok())
                .map(ComputeDevice::Cuda)
                .ok_or_else(|| DeviceNameError(s.to_string())),
        }
    }
}

impl Serialize for ComputeDevice {
    fn serialize<S: Serializer>(&self, s: S) -> Result<S::Ok, S::Error> {
        s.collect_str(self)
    }
}

impl<'de> Deserialize<'de> for ComputeDevice {
    fn deserialize<D: Deserializer<'de>>(d: D) -> Result<Self, D::Error> {
        let s = String::deserialize(d)?;
        s.parse().map_err(serde::de::Error::custom)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn names_round_trip_and_bad_names_say_what_is_expected() {
        for (name, device) in [
            ("cpu", ComputeDevice::Cpu),
            ("cuda:0", ComputeDevice::Cuda(0)),
            ("cuda:3", ComputeDevice::Cuda(3)),
        ] {
            assert_eq!(name.parse::<ComputeDevice>().unwrap(), device);
            assert_eq!(device.to_string(), name);
        }
        assert_eq!(
            "cuda".parse::<ComputeDevice>().unwrap(),
            ComputeDevice::Cuda(0)
        );
        for bad in ["gpu", "cuda:", "cuda:x", "CPU", "cuda:-1"] {
            let e = bad.parse::<ComputeDevice>().unwrap_err().to_string();
            assert!(e.contains(bad) && e.contains("cuda:N"), "{e}");
        }
    }

    #[cfg(feature = "candle")]
    #[test]
    fn the_cpu_is_always_there_and_cuda_without_the_feature_says_how_to_get_it() {
        assert!(ComputeDevice::Cpu.candle().unwrap().is_cpu());
        if !candle_core::utils::cuda_is_available() {
            let e = ComputeDevice::Cuda(0).candle().unwrap_err();
            assert!(e.contains("cuda:0") && e.contains("--features cuda"), "{e}");
        }
    }
}
