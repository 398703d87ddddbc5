//! The train stage's pairs: drawn from the `sample` stage's pools
//! (`don_dataset::pools`), with images from the scans and object masks from
//! the `mask` stage. Non-matches are drawn here, per step, from mask B.
//!
//! It reads only `scenes/NNNNNN/images/` of the scans and
//! `scenes/NNNNNN/image_masks/` of the masks, never a `gt/` folder.

use std::path::PathBuf;

use anyhow::Result;
use don_dataset::correspond::{
    Match, NonMatchParams, NonMatchSet, PixelSet, Regions, sample_non_matches,
};
use don_dataset::layering::{layer_masks, paste};
use don_dataset::pools::{Pools, match_file, read_matches, read_pools};
use don_dataset::rng::SplitMix64;
use don_dataset::scene::{Scene, names, read_mask, read_rgb_png};
use don_geometry::image::{Image, MaskImage, RgbImage};
use rand::RngCore;
use rand_chacha::ChaCha8Rng;

use crate::loss::{Comparison, Correspondences, PixelPairs};
use crate::pairs::{PairSample, PairSampler};

pub use don_learn_config::PoolSamplerConfig;

/// Draws training pairs from the pools.
pub struct PoolSampler {
    pools: Pools,
    /// The `sample` stage's artifact (pools.json, matches/).
    pool_dir: PathBuf,
    /// The scans (`scenes/NNNNNN/images/`).
    scans: PathBuf,
    /// The `mask` stage's artifact (`scenes/NNNNNN/image_masks/`).
    masks: PathBuf,
    cfg: PoolSamplerConfig,
}

impl PoolSampler {
    pub fn new(
        pool_dir: PathBuf,
        scans: PathBuf,
        masks: PathBuf,
        cfg: PoolSamplerConfig,
    ) -> Result<PoolSampler> {
        Ok(PoolSampler { pools: read_pools(&pool_dir)?, pool_dir, scans, masks, cfg })
    }
    pub fn pools(&self) -> &Pools {
        &self.pools
    }
    /// Frames of scene `scene` of the scans.
    pub fn frames(&self, scene: u64) -> Result<usize> {
        Ok(Scene::open(self.scans.join(names::scene_dir(scene)))?.frames())
    }
    /// Frame `frame` of scene `scene` of the scans.
    pub fn rgb(&self, scene: u64, frame: usize) -> Result<RgbImage> {
        self.scan_rgb(scene, frame)
    }
    /// The object mask of frame `frame` of scene `scene` (any object id).
    pub fn mask(&self, scene: u64, frame: usize) -> Result<Image<bool>> {
        Ok(object_mask(&self.scan_mask(scene, frame)?))
    }
    fn scan_rgb(&self, scene: u64, frame: usize) -> Result<RgbImage> {
        read_rgb_png(&self.scans.join(names::scene_dir(scene)).join(names::rgb(frame)))
    }
    fn scan_mask(&self, scene: u64, frame: usize) -> Result<MaskImage> {
        read_mask(&self.masks.join(names::scene_dir(scene)), frame)
    }
}

/// Where any object is.
fn object_mask(m: &MaskImage) -> Image<bool> {
    m.map(|x| x > 0)
}

fn pixel_pairs(a: Vec<u32>, b: Vec<u32>) -> PixelPairs {
    PixelPairs::new(a.into_iter().map(i64::from).collect(), b.into_iter().map(i64::from).collect())
}

impl PairSampler for PoolSampler {
    fn sample(&mut self, comparison: Comparison, rng: &mut ChaCha8Rng) -> Result<PairSample> {
        let pool = self
            .pools
            .pools
            .get(&comparison)
            .ok_or_else(|| anyhow::anyhow!("the sample stage built no pool of {comparison}"))?;
        anyhow::ensure!(!pool.is_empty(), "the pool of {comparison} is empty");
        let mut r = SplitMix64::new(rng.next_u64());
        // Pairs without matches are skipped for types with matches (a few tries).
        let mut idx = r.below(pool.len());
        let masks = |i: usize| -> Result<_> {
            Ok((
                self.scan_mask(pool[i].scene_a, pool[i].frame_a)?,
                self.scan_mask(pool[i].scene_b, pool[i].frame_b)?,
            ))
        };
        let (mut ma, mut mb) = if comparison.has_matches() {
            for _ in 0..32 {
                if pool[idx].matches > 0 {
                    break;
                }
                idx = r.below(pool.len());
            }
            masks(idx)?
        } else {
            // Across scenes or objects the non-matches lie on both masks: a
            // frame that shows no object (empty mask) is redrawn (a few tries).
            let mut tries = 0;
            loop {
                let (ma, mb) = masks(idx)?;
                if tries == 32 || (ma.data.iter().any(|&m| m > 0) && mb.data.iter().any(|&m| m > 0))
                {
                    break (ma, mb);
                }
                tries += 1;
                idx = r.below(pool.len());
            }
        };
        let pair = &pool[idx];
        let (mut ia, mut ib) = (
            self.scan_rgb(pair.scene_a, pair.frame_a)?,
            self.scan_rgb(pair.scene_b, pair.frame_b)?,
        );
        if let Some(o) = &pair.overlay {
            // Synthetic multi-object: the overlay's object pasted on top; the match file is of the layered images.
            let (oa, ob) =
                (self.scan_mask(o.scene, o.frame_a)?, self.scan_mask(o.scene, o.frame_b)?);
            paste(&mut ia.data, &self.scan_rgb(o.scene, o.frame_a)?.data, &oa);
            paste(&mut ib.data, &self.scan_rgb(o.scene, o.frame_b)?.data, &ob);
            (ma, mb) = (layer_masks(&ma, &oa), layer_masks(&mb, &ob));
        }
        let mut corr = Correspondences::default();
        if comparison.has_matches() {
            let mut matches: Vec<Match> =
                read_matches(&self.pool_dir.join(match_file(comparison, idx)))?;
            // A seeded partial shuffle keeps at most max_matches.
            let keep = self.cfg.max_matches.min(matches.len());
            for i in 0..keep {
                let j = i + r.below(matches.len() - i);
                matches.swap(i, j);
            }
            matches.truncate(keep);
            let regions = Regions::from_mask(&mb);
            let nm = sample_non_matches(
                &matches,
                &regions,
                &NonMatchParams {
                    per_match: self.cfg.non_matches_per_match,
                    ..NonMatchParams::default()
                },
                &mut r,
            );
            // Non-matches drawn per match keep A implied (the loss broadcasts it).
            let non_matches = |set: NonMatchSet| -> PixelPairs {
                let b: Vec<i64> = set.b.iter().map(|&x| i64::from(x)).collect();
                match set.a {
                    None => PixelPairs::shared(
                        matches.iter().map(|m| i64::from(m.a)).collect(),
                        b,
                        set.per_match,
                    ),
                    Some(a) => PixelPairs::new(a.into_iter().map(i64::from).collect(), b),
                }
            };
            corr.masked_non_matches = non_matches(nm.object);
            corr.background_non_matches = non_matches(nm.background);
            corr.matches = pixel_pairs(
                matches.iter().map(|m| m.a).collect(),
                matches.iter().map(|m| m.b).collect(),
            );
        } else {
            // Across scenes or objects: pixel pairs between the two masks, every one a non-match.
            let (sa, sb) =
                (PixelSet::from_mask(&ma, |m| m > 0), PixelSet::from_mask(&mb, |m| m > 0));
            anyhow::ensure!(
                !sa.is_empty() && !sb.is_empty(),
                "32 draws of {comparison} pairs all had a frame with an empty mask (no object in view)"
            );
            let n = self.cfg.blind_non_matches;
            let a = (0..n).map(|_| sa.get(r.below(sa.len())).index).collect();
            let b = (0..n).map(|_| sb.get(r.below(sb.len())).index).collect();
            corr.blind_non_matches = pixel_pairs(a, b);
        }
        Ok(PairSample {
            image_a: ia,
            image_b: ib,
            mask_a: Some(object_mask(&ma)),
            mask_b: Some(object_mask(&mb)),
            correspondences: corr,
        })
    }
}
