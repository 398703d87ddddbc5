//! Dense Object Nets learning: the descriptor network, the pixelwise
//! contrastive loss, augmentation and the training loop, in tch.
//!
//! # Design
//! Typed structs and tensors in, typed results out: this crate knows nothing
//! about TOML, the cache or MuJoCo, and reads scene folders only through
//! `don-dataset` (in the pool sampler). A caller (the `train`
//! stage, through [`pool_sampler::PoolSampler`]) supplies a
//! [`pairs::PairSampler`] that turns a [`loss::Comparison`] into a
//! [`pairs::PairSample`] (two RGB images, optional
//! masks, flat pixel indices of matches and non-matches) and a
//! [`train::TrainConfig`]; it gets back per-step [`train::StepRecord`]s and
//! the trained [`network::DenseObjectNet`].
//!
//! * [`network`]: ResNet-34 (or ResNet-18) dilated to output stride 8,
//!   1×1 head to D channels, bilinear upsampling to the input size; or a
//!   small FCN for tests. Parameter names are torchvision's, so a
//!   torchvision checkpoint exported to safetensors loads by name
//!   ([`network::DenseObjectNet::load_pretrained`] reports what loaded).
//! * [`loss`]: equations 1–5 with the authors' masked/background split and
//!   the cross-object loss.
//! * [`augment`]: background domain randomisation, 180° rotation.
//! * [`pairs`]: what a step trains on and who hands it over.
//! * [`pool_sampler`]: pairs from the `sample` stage's pools, images and
//!   masks (scene folders through `don-dataset`), non-matches per step.
//! * [`train`]: the loop, Adam (own implementation so its state can be
//!   checkpointed), step decay, checkpoints and exact resume.
//! * [`outputs`]: what the train stage writes of a finished run.
//! * [`descriptor_image`]: descriptor images and loss curves as PNG.
//! * [`heap`]: freed memory kept in the process (a training step's working
//!   set is not faulted in again every step).
//! * [`image`]: geometry's RGB image (`don_geometry::image::RgbImage`, the one image type;
//!   masks are its `Image<bool>`) as the network's input tensor.
//! * [`synthetic`]: shifted-texture pairs with known matches (tests, bench).
//!
//! # Invariants
//! * Images are row-major, top row first; pixel `(u, v)` (u right, v down)
//!   has flat index `v · width + u` in every index list. Network inputs are
//!   `[N, 3, H, W]` floats in `[0, 1]`; the network normalises them with the
//!   configured mean/std (default the authors'). Outputs are `[N, D, H, W]`,
//!   not normalised.
//! * Augmentation keeps correspondences valid: whatever moves pixels of an
//!   image moves its mask and its indices in every list the same way.
//! * One seeded `ChaCha8Rng` drives every random choice of a run (mixture,
//!   sampler, augmentation); libtorch's generator is seeded from the same
//!   seed before the network is built. A checkpoint holds weights, batch-norm
//!   statistics, Adam's moments, the step count, the generator's position and
//!   the records, written to a temporary folder and renamed, so the latest
//!   checkpoint is always complete and a resumed run replays the same pairs.
//! * A and B of a pair go through the network as one batch of two when they
//!   have the same size (batch-norm statistics in training mode are then
//!   taken over both images; the authors forward them one at a time), and
//!   one at a time otherwise.
//! * Step timing: `seconds_network` is forward + backward (including the
//!   loss's backward, inseparable in autograd) + Adam; `seconds_other` is
//!   the rest of the step: waiting for the pair (drawn and augmented one step
//!   ahead by a loader thread in `Trainer::run`), upload and the loss's
//!   forward. On CUDA the
//!   device is synchronised at each boundary so the split is real.
//! * libtorch's OpenMP threads spin-wait: on a small CPU shared with other
//!   work, `tch::set_num_threads(1)` can be much faster than the default
//!   (measured here while other builds loaded the 2 cores: a tiny network
//!   30× faster, ResNet-34 stride 8 at 240×320 3.6× faster). This crate
//!   leaves the thread count to the caller; its tests use one thread.
//! * Nothing is downloaded. Without a pretrained file the network starts from
//!   seeded random initialisation ([`train::Start::Random`]); logging that is
//!   the caller's job.

pub mod augment;
pub mod descriptor_image;
pub mod fused_loss;
pub mod heap;
pub mod image;
pub mod loss;
pub mod network;
pub mod outputs;
pub mod pairs;
pub mod pool_sampler;
pub mod synthetic;
pub mod train;

pub use loss::{Comparison, Correspondences, LossConfig, LossParts, PixelPairs, contrastive_loss};
pub use network::{
    Backbone, DenseObjectNet, Flops, NetworkConfig, Precision, PretrainedReport, count_flops,
};
pub use pairs::{PairSample, PairSampler};
pub use pool_sampler::{PoolSampler, PoolSamplerConfig};
pub use train::{StepRecord, TrainConfig, Trainer, resolve_device};

/// Tests that touch libtorch take this guard: libtorch's random generator
/// is global to the process, so two tests seeding it and building networks
/// at once would perturb each other (the harness runs tests in parallel
/// threads). It also sets one libtorch thread: its OpenMP threads spin-wait,
/// which makes tiny networks many times slower on a small shared CPU.
#[cfg(test)]
pub(crate) fn test_threads() -> std::sync::MutexGuard<'static, ()> {
    static TORCH: std::sync::Mutex<()> = std::sync::Mutex::new(());
    let guard = TORCH.lock().unwrap_or_else(|e| e.into_inner());
    tch::set_num_threads(1);
    guard
}
