//! Synthetic pairs with known correspondences, for tests and benchmarks:
//! each "object" is a smooth random colour texture with an elliptical mask
//! fixed in texture coordinates; an image is a crop of it at a random
//! offset, so a pixel `(u, v)` of A is the pixel `(u + ox_a − ox_b,
//! v + oy_a − oy_b)` of B. No real-data meaning; the real sampler is the
//! pipeline's `sample` stage.

use anyhow::{Result, bail};
use don_geometry::image::{Image, RgbImage};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

use crate::loss::{Comparison, Correspondences, PixelPairs};
use crate::pairs::{PairSample, PairSampler};

struct Texture {
    w: usize,
    rgb: Vec<[u8; 3]>,
    mask: Vec<bool>,
}

impl Texture {
    /// Bilinear interpolation of a coarse grid of random colours (cell
    /// `cell` pixels), mask an ellipse around the centre.
    fn random(w: usize, h: usize, cell: usize, rng: &mut ChaCha8Rng) -> Texture {
        let (gw, gh) = (w / cell + 2, h / cell + 2);
        let grid: Vec<[f64; 3]> =
            (0..gw * gh).map(|_| [0; 3].map(|_| rng.random::<f64>() * 255.0)).collect();
        let mut rgb = Vec::with_capacity(w * h);
        let mut mask = Vec::with_capacity(w * h);
        for y in 0..h {
            for x in 0..w {
                let (fx, fy) = (x as f64 / cell as f64, y as f64 / cell as f64);
                let (ix, iy) = (fx.floor() as usize, fy.floor() as usize);
                let (tx, ty) = (fx - ix as f64, fy - iy as f64);
                let g = |i: usize, j: usize| grid[j * gw + i];
                rgb.push([0, 1, 2].map(|c| {
                    let top = g(ix, iy)[c] * (1.0 - tx) + g(ix + 1, iy)[c] * tx;
                    let bot = g(ix, iy + 1)[c] * (1.0 - tx) + g(ix + 1, iy + 1)[c] * tx;
                    (top * (1.0 - ty) + bot * ty).round() as u8
                }));
                let (ex, ey) = (
                    (x as f64 - w as f64 / 2.0) / (w as f64 / 3.0),
                    (y as f64 - h as f64 / 2.0) / (h as f64 / 3.0),
                );
                mask.push(ex * ex + ey * ey < 1.0);
            }
        }
        Texture { w, rgb, mask }
    }

    fn crop(&self, ox: usize, oy: usize, w: usize, h: usize) -> (RgbImage, Image<bool>) {
        let mut rgb = Vec::with_capacity(w * h);
        let mut mask = Vec::with_capacity(w * h);
        for y in 0..h {
            let row = (oy + y) * self.w + ox;
            rgb.extend_from_slice(&self.rgb[row..row + w]);
            mask.extend_from_slice(&self.mask[row..row + w]);
        }
        let (w, h) = (w as u32, h as u32);
        (Image { width: w, height: h, data: rgb }, Image { width: w, height: h, data: mask })
    }
}

/// Pairs of shifted crops of a few random textures.
pub struct ShiftedTextureSampler {
    width: usize,
    height: usize,
    max_shift: usize,
    textures: Vec<Texture>,
    match_attempts: usize,
    non_matches_per_match: usize,
    /// Masked non-matches closer than this (pixels) to the true match are redrawn.
    exclusion_radius: f64,
}

fn on_off(mask: &Image<bool>) -> (Vec<i64>, Vec<i64>) {
    let (mut on, mut off) = (Vec::new(), Vec::new());
    for (i, &m) in mask.data.iter().enumerate() {
        if m { on.push(i as i64) } else { off.push(i as i64) }
    }
    (on, off)
}

impl ShiftedTextureSampler {
    /// `num_textures` objects for `width`×`height` images, shifts up to
    /// `width / 8` pixels; defaults: 1000 match attempts, 150 non-matches
    /// per match (half masked, half background).
    pub fn new(width: usize, height: usize, num_textures: usize, seed: u64) -> Self {
        let max_shift = (width / 8).max(1);
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        let cell = (width / 12).max(3);
        let textures = (0..num_textures.max(1))
            .map(|_| Texture::random(width + 2 * max_shift, height + 2 * max_shift, cell, &mut rng))
            .collect();
        ShiftedTextureSampler {
            width,
            height,
            max_shift,
            textures,
            match_attempts: 1000,
            non_matches_per_match: 150,
            exclusion_radius: 3.0,
        }
    }

    pub fn with_counts(mut self, match_attempts: usize, non_matches_per_match: usize) -> Self {
        self.match_attempts = match_attempts;
        self.non_matches_per_match = non_matches_per_match;
        self
    }

    fn random_offset(&self, rng: &mut ChaCha8Rng) -> (usize, usize) {
        (rng.random_range(0..=2 * self.max_shift), rng.random_range(0..=2 * self.max_shift))
    }

    fn pick(v: &[i64], rng: &mut ChaCha8Rng) -> i64 {
        v[rng.random_range(0..v.len())]
    }
}

impl PairSampler for ShiftedTextureSampler {
    fn sample(&mut self, comparison: Comparison, rng: &mut ChaCha8Rng) -> Result<PairSample> {
        let (w, h) = (self.width, self.height);
        let ka = rng.random_range(0..self.textures.len());
        let kb = match comparison {
            Comparison::DifferentObject => {
                if self.textures.len() < 2 {
                    bail!("different-object pairs need at least two textures");
                }
                (ka + rng.random_range(1..self.textures.len())) % self.textures.len()
            }
            _ => ka,
        };
        let (oa, ob) = (self.random_offset(rng), self.random_offset(rng));
        let (image_a, mask_a) = self.textures[ka].crop(oa.0, oa.1, w, h);
        let (image_b, mask_b) = self.textures[kb].crop(ob.0, ob.1, w, h);
        let (on_a, _) = on_off(&mask_a);
        let (on_b, off_b) = on_off(&mask_b);
        if on_a.is_empty() || on_b.is_empty() {
            bail!("empty mask");
        }
        let mut c = Correspondences::default();
        if comparison.has_matches() {
            let (dx, dy) = (oa.0 as i64 - ob.0 as i64, oa.1 as i64 - ob.1 as i64);
            let half = self.non_matches_per_match / 2;
            for _ in 0..self.match_attempts {
                let ia = Self::pick(&on_a, rng);
                let (u, v) = (ia % w as i64 + dx, ia / w as i64 + dy);
                if u < 0 || v < 0 || u >= w as i64 || v >= h as i64 {
                    continue;
                }
                let ib = v * w as i64 + u;
                c.matches.a.push(ia);
                c.matches.b.push(ib);
                for _ in 0..half {
                    let mut j = Self::pick(&on_b, rng);
                    for _ in 0..10 {
                        let (ju, jv) = ((j % w as i64 - u) as f64, (j / w as i64 - v) as f64);
                        if ju.hypot(jv) >= self.exclusion_radius {
                            break;
                        }
                        j = Self::pick(&on_b, rng);
                    }
                    c.masked_non_matches.b.push(j);
                }
                if !off_b.is_empty() {
                    for _ in 0..self.non_matches_per_match - half {
                        c.background_non_matches.b.push(Self::pick(&off_b, rng));
                    }
                }
            }
            // Every match has the same number of each: A is implied, as `train`'s sampler does.
            for set in [&mut c.masked_non_matches, &mut c.background_non_matches] {
                if !set.b.is_empty() {
                    let k = set.b.len() / c.matches.a.len();
                    *set = PixelPairs::shared(c.matches.a.clone(), std::mem::take(&mut set.b), k);
                }
            }
        } else {
            let n = self.match_attempts * self.non_matches_per_match.max(1) / 2;
            c.blind_non_matches = PixelPairs::new(
                (0..n).map(|_| Self::pick(&on_a, rng)).collect(),
                (0..n).map(|_| Self::pick(&on_b, rng)).collect(),
            );
        }
        Ok(PairSample {
            image_a,
            image_b,
            mask_a: Some(mask_a),
            mask_b: Some(mask_b),
            correspondences: c,
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn matches_point_at_the_same_texture_pixel() {
        let mut s = ShiftedTextureSampler::new(40, 30, 2, 3).with_counts(200, 4);
        let mut rng = ChaCha8Rng::seed_from_u64(1);
        let p = s.sample(Comparison::SingleObjectWithinScene, &mut rng).unwrap();
        let c = &p.correspondences;
        assert!(c.matches.len() > 50);
        assert_eq!(c.masked_non_matches.len(), 2 * c.matches.len());
        assert_eq!(c.background_non_matches.len(), 2 * c.matches.len());
        let px = |im: &RgbImage, i: i64| im.data[i as usize];
        for (&a, &b) in c.matches.a.iter().zip(&c.matches.b) {
            assert_eq!(px(&p.image_a, a), px(&p.image_b, b));
            assert!(
                p.mask_a.as_ref().unwrap().data[a as usize]
                    && p.mask_b.as_ref().unwrap().data[b as usize]
            );
        }
        for &b in &c.background_non_matches.b {
            assert!(!p.mask_b.as_ref().unwrap().data[b as usize]);
        }
        let d = s.sample(Comparison::DifferentObject, &mut rng).unwrap();
        assert!(
            d.correspondences.matches.is_empty() && !d.correspondences.blind_non_matches.is_empty()
        );
    }
}
