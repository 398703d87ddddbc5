//! What the trainer trains on: one pair of images with its masks and
//! correspondences ([`PairSample`]), handed over by a [`PairSampler`] (the
//! train stage's [`crate::pool_sampler::PoolSampler`], the tests'
//! [`crate::synthetic::ShiftedTextureSampler`]).

use anyhow::Result;
use don_geometry::image::{Image, RgbImage};
use rand_chacha::ChaCha8Rng;

use crate::loss::{Comparison, Correspondences};

/// One training pair as a sampler hands it over.
#[derive(Debug, Clone, PartialEq)]
pub struct PairSample {
    pub image_a: RgbImage,
    pub image_b: RgbImage,
    /// Object masks, needed for background domain randomisation; `None`
    /// leaves that image's background as it is.
    pub mask_a: Option<Image<bool>>,
    pub mask_b: Option<Image<bool>>,
    /// Flat pixel indices into `image_a` / `image_b`.
    pub correspondences: Correspondences,
}

/// Source of training pairs. The trainer draws the comparison type and
/// passes its generator, so a sampler that draws only from `rng` makes the
/// run reproducible and exactly resumable.
pub trait PairSampler {
    fn sample(&mut self, comparison: Comparison, rng: &mut ChaCha8Rng) -> Result<PairSample>;
}
