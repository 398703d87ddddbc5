//! What a training run is (the types are `don-learn-config`'s, plain data
//! the `train` stage declares its defaults from), and the two things about it
//! that need libtorch or a generator: the device and the drawn comparison.

use anyhow::{Result, bail};
use rand::Rng;
use tch::Device;

pub use don_learn_config::{MixtureEntry, OptimizerConfig, TrainConfig};

use crate::loss::Comparison;

/// The libtorch device a declared [`Device`](don_vocab::Device) names:
/// `auto` is CUDA device 0 when `tch::Cuda::is_available()`, else the CPU;
/// `cuda` without a CUDA device is an error.
pub fn resolve_device(choice: don_vocab::Device) -> Result<Device> {
    match choice {
        don_vocab::Device::Auto => Ok(Device::cuda_if_available()),
        don_vocab::Device::Cpu => Ok(Device::Cpu),
        don_vocab::Device::Cuda if tch::Cuda::is_available() => Ok(Device::Cuda(0)),
        don_vocab::Device::Cuda => bail!("device = cuda, but libtorch finds no CUDA device"),
    }
}

/// Draws a comparison type with probability proportional to its weight.
pub fn draw_comparison<R: Rng>(mixture: &[MixtureEntry], rng: &mut R) -> Comparison {
    let total: f64 = mixture.iter().map(|m| m.weight).sum();
    let mut x = rng.random::<f64>() * total;
    for m in mixture {
        if x < m.weight {
            return m.comparison;
        }
        x -= m.weight;
    }
    mixture.iter().rev().find(|m| m.weight > 0.0).map(|m| m.comparison).expect("validated mixture")
}
