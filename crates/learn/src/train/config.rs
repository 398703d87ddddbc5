//! What a training run is: the network, loss, augmentation, mixture,
//! optimiser and schedule, and the device they run on.

use std::path::PathBuf;

use anyhow::{Result, bail};
use rand::Rng;
use serde::{Deserialize, Serialize};
use tch::Device;

use crate::augment::AugmentConfig;
use crate::loss::{Comparison, LossConfig};
use crate::network::{NetworkConfig, Precision};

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

#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct MixtureEntry {
    pub comparison: Comparison,
    /// Relative probability (need not sum to 1 over the mixture).
    pub weight: f64,
}

/// Adam with L2 weight decay and step decay of the learning rate.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct OptimizerConfig {
    pub learning_rate: f64,
    pub weight_decay: f64,
    /// Multiply the learning rate by `lr_decay_gamma` every this many steps
    /// (0: never).
    pub lr_decay_every: u64,
    pub lr_decay_gamma: f64,
    pub beta1: f64,
    pub beta2: f64,
    pub eps: f64,
}

impl Default for OptimizerConfig {
    /// The paper's: lr 1e-4, weight decay 1e-4, ×0.9 every 250 steps.
    fn default() -> Self {
        OptimizerConfig {
            learning_rate: 1e-4,
            weight_decay: 1e-4,
            lr_decay_every: 250,
            lr_decay_gamma: 0.9,
            beta1: 0.9,
            beta2: 0.999,
            eps: 1e-8,
        }
    }
}

impl OptimizerConfig {
    /// Learning rate used for the step with 0-based index `step`.
    pub fn learning_rate_at(&self, step: u64) -> f64 {
        if self.lr_decay_every == 0 {
            return self.learning_rate;
        }
        self.learning_rate * self.lr_decay_gamma.powi((step / self.lr_decay_every) as i32)
    }
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct TrainConfig {
    pub network: NetworkConfig,
    pub loss: LossConfig,
    pub augment: AugmentConfig,
    pub mixture: Vec<MixtureEntry>,
    pub optimizer: OptimizerConfig,
    /// Total optimizer steps (the paper: 3500).
    pub steps: u64,
    pub seed: u64,
    pub device: don_vocab::Device,
    /// Write a checkpoint after every this many steps and after the last
    /// one (0: only after the last one; nothing without a directory).
    pub checkpoint_every: u64,
    /// Local safetensors file with torchvision names; `None`: random
    /// initialisation.
    pub pretrained: Option<PathBuf>,
    /// Image pairs per optimizer step, all of the step's comparison type,
    /// each drawn and augmented in turn; the loss is their mean. (Left out
    /// of config.json at 1, and `precision` at float32, so configurations
    /// from before them read and write the same.)
    #[serde(default = "one", skip_serializing_if = "is_one")]
    pub pairs_per_step: u64,
    #[serde(default = "float32", skip_serializing_if = "is_float32")]
    pub precision: Precision,
    /// Activations laid out channels-last (NHWC) in the network.
    #[serde(default, skip_serializing_if = "std::ops::Not::not")]
    pub channels_last: bool,
    /// The loss computed by [`crate::fused_loss`] (one pass in Rust, the
    /// same value and gradient up to rounding) instead of libtorch's ops.
    #[serde(default, skip_serializing_if = "std::ops::Not::not")]
    pub fused_loss: bool,
}

fn one() -> u64 {
    1
}

fn is_one(n: &u64) -> bool {
    *n == 1
}

fn float32() -> Precision {
    Precision::Float32
}

fn is_float32(p: &Precision) -> bool {
    *p == Precision::Float32
}

impl TrainConfig {
    /// The paper's settings (standard-SO, single object within scene).
    pub fn paper(network: NetworkConfig) -> Self {
        TrainConfig {
            network,
            loss: LossConfig::default(),
            augment: AugmentConfig::default(),
            mixture: vec![MixtureEntry {
                comparison: Comparison::SingleObjectWithinScene,
                weight: 1.0,
            }],
            optimizer: OptimizerConfig::default(),
            steps: 3500,
            seed: 0,
            device: don_vocab::Device::Auto,
            checkpoint_every: 250,
            pretrained: None,
            pairs_per_step: 1,
            precision: Precision::Float32,
            channels_last: false,
            fused_loss: false,
        }
    }

    pub fn validate(&self) -> Result<()> {
        self.network.validate()?;
        if self.pairs_per_step == 0 {
            bail!("pairs_per_step must be at least 1");
        }
        if self.mixture.is_empty() {
            bail!("the comparison mixture is empty");
        }
        if self.mixture.iter().any(|m| !(m.weight.is_finite() && m.weight >= 0.0)) {
            bail!("mixture weights must be finite and non-negative");
        }
        if self.mixture.iter().map(|m| m.weight).sum::<f64>() <= 0.0 {
            bail!("mixture weights sum to zero");
        }
        let o = &self.optimizer;
        if !(o.learning_rate > 0.0 && o.weight_decay >= 0.0 && o.lr_decay_gamma > 0.0) {
            bail!("optimizer: need learning_rate > 0, weight_decay ≥ 0, lr_decay_gamma > 0");
        }
        Ok(())
    }

    /// The parts that must agree for a checkpoint to be resumed (all but
    /// `steps`, `checkpoint_every` and `device`).
    pub(super) fn resume_key(&self) -> serde_json::Value {
        let mut c = self.clone();
        c.steps = 0;
        c.checkpoint_every = 0;
        c.device = don_vocab::Device::Auto;
        serde_json::to_value(c).expect("config serialises")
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
