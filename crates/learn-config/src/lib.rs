//! What a training run is, as plain data: the network's shape, the loss's
//! options, augmentation, the optimiser, the sampler's counts and the
//! schedule. `don-learn` computes with these types (and re-exports them where
//! they were); the `train` stage, compiled into the orchestrator too, reads
//! its params' defaults from them. So this crate links no libtorch, and each
//! default is stated once, here, as a `const` the stage's declaration names.
//!
//! # Invariants
//! * A type's `DEFAULT` (or [`NetworkConfig::paper`], [`TrainConfig::paper`])
//!   is the paper's or the authors' value unless its doc says otherwise;
//!   `Default` returns the same.
//! * The serialised form is `config.json` of every trained model: a field
//!   added later is left out of it at its old behaviour's value, so the bytes
//!   of configurations from before it stay as they were.

pub mod augment;
pub mod loss;
pub mod network;
pub mod optimizer;
pub mod run;
pub mod sampler;

pub use augment::AugmentConfig;
pub use loss::{LossConfig, PixelWeighting};
pub use network::{AUTHORS_MEAN, AUTHORS_STD, Backbone, NetworkConfig};
pub use optimizer::OptimizerConfig;
pub use run::{MixtureEntry, TrainConfig};
pub use sampler::PoolSamplerConfig;
