//! A whole training run: network, loss, augmentation, the comparison
//! mixture, optimiser and schedule, and the device (`don_learn::Trainer`
//! runs it).

use std::path::PathBuf;

use anyhow::{Result, bail};
use don_vocab::{Comparison, Precision};
use serde::{Deserialize, Serialize};

use crate::{AugmentConfig, LossConfig, NetworkConfig, OptimizerConfig};

#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct MixtureEntry {
    pub comparison: Comparison,
    /// Relative probability (need not sum to 1 over the mixture).
    pub weight: f64,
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
    /// A model of the same network written by a training (`model.safetensors`) whose weights
    /// start this run (a pretraining); every tensor must load. Left out of config.json: what it
    /// was is the stage's input, keyed by its digest, and its path is the cache's.
    #[serde(skip)]
    pub init_weights: Option<PathBuf>,
    /// Image pairs per optimizer step, all of the step's comparison type,
    /// each drawn and augmented in turn; the loss is their mean. (Left out
    /// of config.json at 1, and `precision` at float32, so configurations
    /// from before them read and write the same.)
    #[serde(default = "one", skip_serializing_if = "is_one")]
    pub pairs_per_step: u64,
    /// Copies of the network that train a step's pairs apart and at once,
    /// `pairs_per_step / replicas` pairs each on its own thread, their
    /// gradients summed before the one Adam step; batch-norm statistics are
    /// then each copy's own pairs', and the running ones their mean. 1: one
    /// network (left out of config.json at 1).
    #[serde(default = "one", skip_serializing_if = "is_one")]
    pub replicas: u64,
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
    /// The paper's 3500 steps.
    pub const PAPER_STEPS: u64 = 3500;
    /// Steps between checkpoints.
    pub const CHECKPOINT_EVERY: u64 = 250;
    /// The paper's one image pair a step.
    pub const PAIRS_PER_STEP: u64 = 1;
    /// One network.
    pub const REPLICAS: u64 = 1;
    /// float32, activations NCHW, libtorch's own loss: how every model before
    /// the CPU's bf16 units were used was trained.
    pub const PRECISION: Precision = Precision::Float32;
    pub const CHANNELS_LAST: bool = false;
    pub const FUSED_LOSS: bool = false;

    /// The paper's settings (standard-SO, single object within scene).
    pub fn paper(network: NetworkConfig) -> Self {
        TrainConfig {
            network,
            loss: LossConfig::DEFAULT,
            augment: AugmentConfig::DEFAULT,
            mixture: vec![MixtureEntry {
                comparison: Comparison::SingleObjectWithinScene,
                weight: 1.0,
            }],
            optimizer: OptimizerConfig::DEFAULT,
            steps: Self::PAPER_STEPS,
            seed: 0,
            device: don_vocab::Device::Auto,
            checkpoint_every: Self::CHECKPOINT_EVERY,
            pretrained: None,
            init_weights: None,
            pairs_per_step: Self::PAIRS_PER_STEP,
            replicas: Self::REPLICAS,
            precision: Self::PRECISION,
            channels_last: Self::CHANNELS_LAST,
            fused_loss: Self::FUSED_LOSS,
        }
    }

    pub fn validate(&self) -> Result<()> {
        self.network.validate()?;
        if self.pairs_per_step == 0 {
            bail!("pairs_per_step must be at least 1");
        }
        if self.replicas == 0 || !self.pairs_per_step.is_multiple_of(self.replicas) {
            bail!(
                "replicas ({}) must divide pairs_per_step ({}): each copy trains as many pairs",
                self.replicas,
                self.pairs_per_step
            );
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
    pub fn resume_key(&self) -> serde_json::Value {
        let mut c = self.clone();
        c.steps = 0;
        c.checkpoint_every = 0;
        c.device = don_vocab::Device::Auto;
        serde_json::to_value(c).expect("config serialises")
    }
}
