//! Adam with L2 weight decay and step decay of the learning rate
//! (`don_learn::train::adam` steps it).

use serde::{Deserialize, Serialize};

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

impl OptimizerConfig {
    /// The paper's: lr 1e-4, weight decay 1e-4, ×0.9 every 250 steps.
    pub const DEFAULT: OptimizerConfig = OptimizerConfig {
        learning_rate: 1e-4,
        weight_decay: 1e-4,
        lr_decay_every: 250,
        lr_decay_gamma: 0.9,
        beta1: 0.9,
        beta2: 0.999,
        eps: 1e-8,
    };

    /// Learning rate used for the step with 0-based index `step`.
    pub fn learning_rate_at(&self, step: u64) -> f64 {
        if self.lr_decay_every == 0 {
            return self.learning_rate;
        }
        self.learning_rate * self.lr_decay_gamma.powi((step / self.lr_decay_every) as i32)
    }
}

impl Default for OptimizerConfig {
    fn default() -> Self {
        OptimizerConfig::DEFAULT
    }
}
