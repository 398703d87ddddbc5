//! Background domain randomisation and random 180° rotation (§3.2), and a
//! camera-like photometric jitter (not in the paper).
//!
//! Domain randomisation follows the authors' `domain_randomize_background`:
//! every off-mask pixel is replaced by a random background image, which is
//! with probability ½ a solid colour (each channel `⌊U[0,1)·255⌋`) and
//! otherwise a linear gradient between two such colours, vertical or
//! horizontal with probability ½ each; with probability ½ per-pixel,
//! per-channel noise `⌊U·50⌋ − ⌊U·50⌋` (so within ±49) is added, clamped to
//! `[0, 255]`. On-mask pixels are untouched.
//!
//! A 180° rotation maps pixel `(u, v)` of a W×H image to
//! `(W − 1 − u, H − 1 − v)`, i.e. flat index `i` to `W·H − 1 − i`; images,
//! masks and every pixel index of that image rotate together, so
//! correspondences stay valid. A and B are decided independently.
//!
//! An in-plane rotation by any angle (not in the paper; `rotation_max_deg`)
//! turns an image by `θ ~ U(−max, max)` about its centre, after the 180°
//! flip, and a zoom (not in the paper; `zoom_max`) scales it about its
//! centre by `s = zoom_max^u`, `u ~ U(−1, 1)`, in the same resampling: each
//! pixel `d` of the result shows the nearest source pixel to
//! `c + R(−θ)(d − c)/s`, or nothing (black, off the mask) where that falls
//! outside the image. A source pixel keeps its correspondences at the first
//! result pixel (in raster order) that shows it; a pair whose pixel no
//! result pixel shows (rotated out, or skipped by the nearest-pixel
//! resampling) is dropped, so every kept match still shows its surface
//! point. The parts the camera cannot tell apart by their place in the
//! image must then be told apart by what they look like, and at whatever
//! size a view shows them.
//!
//! Photometric jitter changes a whole image as another day's camera would:
//! exposure `e ~ U(−j, j)` EV and white balance `w_c ~ U(−j/3, j/3)` EV per
//! channel, i.e. every value times `2^(e + w_c)`, rounded and clamped. The
//! simulated days differ in exposure and white balance (`don-sim`'s
//! `variation`), while a within-scene pair shares both, so without it
//! nothing in the loss asks a descriptor to ignore them.

use don_geometry::image::{Image, RgbImage};
use rand::Rng;
use serde::{Deserialize, Serialize};

use crate::loss::PixelPairs;
use crate::pairs::PairSample;

pub use don_learn_config::AugmentConfig;

/// What was applied to one pair.
#[derive(Debug, Clone, Copy, Default, PartialEq, Serialize, Deserialize)]
pub struct Applied {
    pub domain_randomized_a: bool,
    pub domain_randomized_b: bool,
    pub rotated_a: bool,
    pub rotated_b: bool,
    /// The gains `2^(e + w_c)` of A's and B's photometric jitter (1 when off).
    pub gains_a: [f64; 3],
    pub gains_b: [f64; 3],
    /// A's and B's in-plane rotations, degrees (0 when off).
    pub rotation_deg_a: f64,
    pub rotation_deg_b: f64,
    /// A's and B's zoom factors (1 when off).
    pub zoom_a: f64,
    pub zoom_b: f64,
}

fn random_rgb<R: Rng>(rng: &mut R) -> [f64; 3] {
    [0; 3].map(|_| (rng.random::<f64>() * 255.0).floor())
}

/// Replaces the pixels where `mask` is false by a random background.
pub fn domain_randomize_background<R: Rng>(image: &mut RgbImage, mask: &Image<bool>, rng: &mut R) {
    assert_eq!(
        (image.width, image.height),
        (mask.width, mask.height),
        "image and mask sizes differ"
    );
    let (w, h) = (image.width as usize, image.height as usize);
    let c1 = random_rgb(rng);
    let gradient = if rng.random::<f64>() < 0.5 {
        None
    } else {
        let c2 = random_rgb(rng);
        let vertical = rng.random::<f64>() > 0.5;
        Some((c2, vertical))
    };
    let noise = rng.random::<f64>() >= 0.5;
    // linspace(0, 1, n)[k] = k / (n − 1)
    let ramp = |k: usize, n: usize| if n > 1 { k as f64 / (n - 1) as f64 } else { 0.0 };
    for v in 0..h {
        for u in 0..w {
            if mask.data[v * w + u] {
                continue;
            }
            let base = match gradient {
                None => c1,
                Some((c2, vertical)) => {
                    let p = if vertical { ramp(v, h) } else { ramp(u, w) };
                    [0, 1, 2].map(|c| (c2[c] * p + c1[c] * (1.0 - p)).floor())
                }
            };
            let pixel = &mut image.data[v * w + u];
            for (c, &b) in base.iter().enumerate() {
                let mut x = b;
                if noise {
                    x +=
                        (rng.random::<f64>() * 50.0).floor() - (rng.random::<f64>() * 50.0).floor();
                }
                pixel[c] = x.clamp(0.0, 255.0) as u8;
            }
        }
    }
}

/// Draws one image's photometric gains for a largest exposure change of `max_ev` (module docs).
pub fn photometric_gains<R: Rng>(max_ev: f64, rng: &mut R) -> [f64; 3] {
    let exposure = (rng.random::<f64>() * 2.0 - 1.0) * max_ev;
    [0; 3].map(|_| (exposure + (rng.random::<f64>() * 2.0 - 1.0) * max_ev / 3.0).exp2())
}

/// Multiplies every value of channel `c` by `gains[c]`, rounded and clamped to `[0, 255]`.
pub fn apply_gains(image: &mut RgbImage, gains: [f64; 3]) {
    for (i, x) in image.data.as_flattened_mut().iter_mut().enumerate() {
        *x = (*x as f64 * gains[i % 3]).round().clamp(0.0, 255.0) as u8;
    }
}

pub fn rotate_image_180(image: &mut RgbImage) {
    image.data.reverse();
}

pub fn rotate_mask_180(mask: &mut Image<bool>) {
    mask.data.reverse();
}

/// Pixel coordinates `(u, v)` after a 180° rotation of a `width`×`height` image.
pub fn rotate_uv_180(u: usize, v: usize, width: usize, height: usize) -> (usize, usize) {
    (width - 1 - u, height - 1 - v)
}

/// Flat pixel index after a 180° rotation of an image of `num_pixels` pixels.
pub fn rotate_index_180(index: i64, num_pixels: i64) -> i64 {
    num_pixels - 1 - index
}

fn rotate_side(pairs: &mut PixelPairs, side_a: bool, n: i64) {
    let idx = if side_a { &mut pairs.a } else { &mut pairs.b };
    for i in idx.iter_mut() {
        *i = rotate_index_180(*i, n);
    }
}

/// Rotates image A (`side_a`) or B of a pair with its mask and indices.
pub fn rotate_pair_side_180(sample: &mut PairSample, side_a: bool) {
    let (image, mask) = if side_a {
        (&mut sample.image_a, &mut sample.mask_a)
    } else {
        (&mut sample.image_b, &mut sample.mask_b)
    };
    let n = image.len() as i64;
    rotate_image_180(image);
    if let Some(m) = mask {
        rotate_mask_180(m);
    }
    for pairs in sample.correspondences.sets_mut() {
        rotate_side(pairs, side_a, n);
    }
}

/// For each pixel of a `width`×`height` image turned by `angle` radians
/// and scaled by `zoom` about its centre, the source pixel it shows
/// (nearest to the inverse warp), if inside the image.
pub fn warp_sources(width: usize, height: usize, angle: f64, zoom: f64) -> Vec<Option<usize>> {
    let (cu, cv) = ((width as f64 - 1.0) / 2.0, (height as f64 - 1.0) / 2.0);
    let (sin, cos) = angle.sin_cos();
    (0..width * height)
        .map(|d| {
            let (du, dv) = ((d % width) as f64 - cu, (d / width) as f64 - cv);
            // The inverse warp: a rotation by −angle, then 1/zoom (exact at 1,
            // so a rotation alone resamples as it did before zoom existed).
            let su = ((cos * du + sin * dv) / zoom + cu).round();
            let sv = ((-sin * du + cos * dv) / zoom + cv).round();
            let inside = (0.0..width as f64).contains(&su) && (0.0..height as f64).contains(&sv);
            inside.then(|| sv as usize * width + su as usize)
        })
        .collect()
}

/// Moves one side's pixel indices of `pairs` to where `moved_to` says,
/// dropping the pairs whose pixel went nowhere. Shared-A sets stay shared
/// when nothing is dropped, else become one A pixel a pair.
fn move_side(pairs: &mut PixelPairs, side_a: bool, moved_to: &[Option<usize>]) {
    let to = |i: i64| moved_to[i as usize].map(|d| d as i64);
    let side = if side_a { &pairs.a } else { &pairs.b };
    let moved: Vec<Option<i64>> = side.iter().map(|&i| to(i)).collect();
    if moved.iter().all(Option::is_some) {
        let moved = moved.into_iter().flatten().collect();
        *(if side_a { &mut pairs.a } else { &mut pairs.b }) = moved;
        return;
    }
    let k = pairs.shared_a.max(1);
    let (mut a, mut b) = (Vec::new(), Vec::new());
    for (j, &ib) in pairs.b.iter().enumerate() {
        let ia = pairs.a[j / k];
        let (ia, ib) = if side_a { (moved[j / k], Some(ib)) } else { (Some(ia), moved[j]) };
        if let (Some(ia), Some(ib)) = (ia, ib) {
            a.push(ia);
            b.push(ib);
        }
    }
    *pairs = PixelPairs::new(a, b);
}

/// Turns image A (`side_a`) or B of a pair by `angle` radians and scales it
/// by `zoom` about its centre, with its mask and correspondences (module
/// docs).
pub fn warp_pair_side(sample: &mut PairSample, side_a: bool, angle: f64, zoom: f64) {
    let (image, mask) = if side_a {
        (&mut sample.image_a, &mut sample.mask_a)
    } else {
        (&mut sample.image_b, &mut sample.mask_b)
    };
    let (w, h) = (image.width as usize, image.height as usize);
    let sources = warp_sources(w, h, angle, zoom);
    let mut moved_to = vec![None; w * h];
    for (d, s) in sources.iter().enumerate() {
        if let Some(s) = *s
            && moved_to[s].is_none()
        {
            moved_to[s] = Some(d);
        }
    }
    let mut data = vec![[0u8; 3]; w * h];
    for (d, s) in sources.iter().enumerate() {
        if let Some(s) = *s {
            data[d] = image.data[s];
        }
    }
    image.data = data;
    if let Some(m) = mask {
        m.data = sources.iter().map(|s| s.is_some_and(|s| m.data[s])).collect();
    }
    for pairs in sample.correspondences.sets_mut() {
        move_side(pairs, side_a, &moved_to);
    }
}

/// Applies the configured augmentations to a pair, drawing from `rng`.
/// Domain randomisation needs the image's mask; an image without one keeps
/// its background (reported in [`Applied`]).
pub fn augment_pair<R: Rng>(sample: &mut PairSample, cfg: &AugmentConfig, rng: &mut R) -> Applied {
    let mut applied = Applied {
        gains_a: [1.0; 3],
        gains_b: [1.0; 3],
        zoom_a: 1.0,
        zoom_b: 1.0,
        ..Applied::default()
    };
    // The camera first, then the background pasted behind the object.
    if cfg.photometric_jitter_ev > 0.0 {
        applied.gains_a = photometric_gains(cfg.photometric_jitter_ev, rng);
        applied.gains_b = photometric_gains(cfg.photometric_jitter_ev, rng);
        apply_gains(&mut sample.image_a, applied.gains_a);
        apply_gains(&mut sample.image_b, applied.gains_b);
    }
    if cfg.domain_randomize {
        if rng.random::<f64>() < cfg.domain_randomize_probability
            && let Some(m) = &sample.mask_a
        {
            domain_randomize_background(&mut sample.image_a, m, rng);
            applied.domain_randomized_a = true;
        }
        if rng.random::<f64>() < cfg.domain_randomize_probability
            && let Some(m) = &sample.mask_b
        {
            domain_randomize_background(&mut sample.image_b, m, rng);
            applied.domain_randomized_b = true;
        }
    }
    if cfg.rotate_180 {
        if rng.random::<f64>() < cfg.rotate_probability {
            rotate_pair_side_180(sample, true);
            applied.rotated_a = true;
        }
        if rng.random::<f64>() < cfg.rotate_probability {
            rotate_pair_side_180(sample, false);
            applied.rotated_b = true;
        }
    }
    // Rotation's draws first, zoom's after: with zoom off, a rotated pair is
    // drawn and resampled exactly as before zoom existed.
    if cfg.rotation_max_deg > 0.0 {
        let max = cfg.rotation_max_deg;
        applied.rotation_deg_a = (rng.random::<f64>() * 2.0 - 1.0) * max;
        applied.rotation_deg_b = (rng.random::<f64>() * 2.0 - 1.0) * max;
    }
    if cfg.zoom_max > 1.0 {
        applied.zoom_a = cfg.zoom_max.powf(rng.random::<f64>() * 2.0 - 1.0);
        applied.zoom_b = cfg.zoom_max.powf(rng.random::<f64>() * 2.0 - 1.0);
    }
    if cfg.rotation_max_deg > 0.0 || cfg.zoom_max > 1.0 {
        warp_pair_side(sample, true, applied.rotation_deg_a.to_radians(), applied.zoom_a);
        warp_pair_side(sample, false, applied.rotation_deg_b.to_radians(), applied.zoom_b);
    }
    applied
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::loss::Correspondences;
    use rand::SeedableRng;
    use rand_chacha::ChaCha8Rng;

    fn test_image(w: usize, h: usize, seed: u64) -> RgbImage {
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        let bytes: Vec<u8> = (0..w * h * 3).map(|_| rng.random::<u8>()).collect();
        RgbImage::from_rgb_bytes(w as u32, h as u32, &bytes).unwrap()
    }

    /// Pixel `(u, v)` of `im`.
    fn px_at(im: &RgbImage, u: usize, v: usize) -> [u8; 3] {
        im.get(u as u32, v as u32)
    }

    fn disc_mask(w: usize, h: usize) -> Image<bool> {
        let (cx, cy, r) = (w as f64 / 2.0, h as f64 / 2.0, h as f64 / 4.0);
        Image::from_vec(
            w as u32,
            h as u32,
            (0..w * h).map(|i| ((i % w) as f64 - cx).hypot((i / w) as f64 - cy) < r).collect(),
        )
        .unwrap()
    }

    #[test]
    fn rotated_pixel_coordinate_holds_the_same_value() {
        let (w, h) = (7, 5);
        let orig = test_image(w, h, 1);
        let mut rot = orig.clone();
        rotate_image_180(&mut rot);
        for v in 0..h {
            for u in 0..w {
                let (ru, rv) = rotate_uv_180(u, v, w, h);
                assert_eq!(px_at(&orig, u, v), px_at(&rot, ru, rv));
                let i = (v * w + u) as i64;
                assert_eq!(rotate_index_180(i, (w * h) as i64), (rv * w + ru) as i64);
            }
        }
        // Twice is the identity.
        rotate_image_180(&mut rot);
        assert_eq!(rot, orig);
    }

    #[test]
    fn rotating_a_pair_keeps_images_masks_and_indices_together() {
        let (w, h) = (8, 6);
        let (ia, ib) = (test_image(w, h, 2), test_image(w, h, 3));
        let mask = disc_mask(w, h);
        let pairs = PixelPairs::new(vec![0, 9, 20, 47], vec![5, 13, 30, 46]);
        let mut s = PairSample {
            image_a: ia.clone(),
            image_b: ib.clone(),
            mask_a: Some(mask.clone()),
            mask_b: Some(mask.clone()),
            correspondences: Correspondences {
                matches: pairs.clone(),
                masked_non_matches: pairs.clone(),
                background_non_matches: pairs.clone(),
                blind_non_matches: pairs.clone(),
            },
        };
        rotate_pair_side_180(&mut s, false);
        assert_eq!(s.image_a, ia);
        let px = |im: &RgbImage, i: i64| px_at(im, i as usize % w, i as usize / w);
        for set in [&s.correspondences.matches, &s.correspondences.blind_non_matches] {
            for k in 0..pairs.len() {
                assert_eq!(set.a[k], pairs.a[k]);
                assert_eq!(px(&s.image_b, set.b[k]), px(&ib, pairs.b[k]));
                let mb = s.mask_b.as_ref().unwrap();
                assert_eq!(mb.data[set.b[k] as usize], mask.data[pairs.b[k] as usize]);
            }
        }
    }

    /// An image whose pixel i holds i in its 24 bits: the pixel's identity
    /// (which surface point it shows) can be read back after any warp.
    fn identity_image(w: usize, h: usize, offset: u32) -> RgbImage {
        let pixels = (0..(w * h) as u32).map(|i| {
            let [r, g, b, _] = (i + offset).to_le_bytes();
            [r, g, b]
        });
        Image::from_vec(w as u32, h as u32, pixels.collect()).unwrap()
    }

    fn identity_at(im: &RgbImage, i: i64) -> u32 {
        let [r, g, b] = im.data[i as usize];
        u32::from_le_bytes([r, g, b, 0])
    }

    /// Identity images over a disc mask: matches from every `step`-th disc
    /// pixel of A, `k` masked and `k` background non-matches each (shared A
    /// pixels, as the sampler builds them). Returns the pair, the matches' A
    /// and B pixels and the masked non-matches' B pixels.
    fn disc_pair(
        w: usize,
        h: usize,
        step: usize,
        k: usize,
    ) -> (PairSample, Vec<i64>, Vec<i64>, Vec<i64>) {
        let mask = disc_mask(w, h);
        let on: Vec<i64> = (0..(w * h) as i64).filter(|&i| mask.data[i as usize]).collect();
        let off: Vec<i64> = (0..(w * h) as i64).filter(|&i| !mask.data[i as usize]).collect();
        let a: Vec<i64> = on.iter().step_by(step).copied().collect();
        let b: Vec<i64> = a.iter().map(|&x| on[(x as usize * 7) % on.len()]).collect();
        let masked_b: Vec<i64> = (0..a.len() * k).map(|j| on[(j * 5 + 1) % on.len()]).collect();
        let background_b: Vec<i64> = (0..a.len() * k).map(|j| off[(j * 11) % off.len()]).collect();
        let pair = PairSample {
            image_a: identity_image(w, h, 0),
            image_b: identity_image(w, h, 1 << 20),
            mask_a: Some(mask.clone()),
            mask_b: Some(mask),
            correspondences: Correspondences {
                matches: PixelPairs::new(a.clone(), b.clone()),
                masked_non_matches: PixelPairs::shared(a.clone(), masked_b.clone(), k),
                background_non_matches: PixelPairs::shared(a.clone(), background_b, k),
                blind_non_matches: PixelPairs::default(),
            },
        };
        (pair, a, b, masked_b)
    }

    #[test]
    fn augmentation_keeps_every_match_on_its_surface_point_and_every_non_match_on_its_side() {
        // Matches and masked non-matches on the disc, background non-matches
        // off it, shared A pixels as the sampler builds them. After rotation
        // and domain randomisation in every combination, the pixels the loss
        // will read must still show the same points (matches), and the masks
        // must still say on/off the object where the draws said so.
        let (w, h) = (20, 14);
        let (base, a, b, masked_b) = disc_pair(w, h, 3, 2);
        let cfg = AugmentConfig {
            domain_randomize_probability: 0.5,
            rotate_probability: 0.5,
            ..AugmentConfig::default()
        };
        let mut seen = std::collections::BTreeSet::new();
        for seed in 0..64 {
            let mut s = base.clone();
            let applied = augment_pair(&mut s, &cfg, &mut ChaCha8Rng::seed_from_u64(seed));
            seen.insert((
                applied.rotated_a,
                applied.rotated_b,
                applied.domain_randomized_a,
                applied.domain_randomized_b,
            ));
            let c = &s.correspondences;
            for j in 0..a.len() {
                assert_eq!(
                    identity_at(&s.image_a, c.matches.a[j]),
                    a[j] as u32,
                    "seed {seed}: match {j} moved in A"
                );
                assert_eq!(
                    identity_at(&s.image_b, c.matches.b[j]),
                    (b[j] as u32) + (1 << 20),
                    "seed {seed}: match {j} moved in B"
                );
            }
            let (ma, mb) = (s.mask_a.as_ref().unwrap(), s.mask_b.as_ref().unwrap());
            for (set, on_object) in
                [(&c.masked_non_matches, true), (&c.background_non_matches, false)]
            {
                for (&ia, &ib) in set.a_per_pair().iter().zip(&set.b) {
                    assert!(
                        ma.data[ia as usize],
                        "seed {seed}: a non-match's A pixel left the object"
                    );
                    assert_eq!(
                        mb.data[ib as usize], on_object,
                        "seed {seed}: a non-match's B pixel changed side"
                    );
                }
            }
            for (j, &ib) in c.masked_non_matches.b.iter().enumerate() {
                assert_eq!(
                    identity_at(&s.image_b, ib),
                    masked_b[j] as u32 + (1 << 20),
                    "on-object pixels survive randomisation"
                );
            }
        }
        assert_eq!(seen.len(), 16, "every combination of rotations and randomisations was tried");
    }

    #[test]
    fn domain_randomization_changes_only_the_background_and_is_seeded() {
        let (w, h) = (32, 24);
        let orig = test_image(w, h, 4);
        let mask = disc_mask(w, h);
        let mut changed = 0;
        for seed in 0..20 {
            let mut a = orig.clone();
            let mut b = orig.clone();
            domain_randomize_background(&mut a, &mask, &mut ChaCha8Rng::seed_from_u64(seed));
            domain_randomize_background(&mut b, &mask, &mut ChaCha8Rng::seed_from_u64(seed));
            assert_eq!(a, b, "same seed, same result");
            for i in 0..w * h {
                if mask.data[i] {
                    assert_eq!(a.data[i], orig.data[i]);
                } else if a.data[i] != orig.data[i] {
                    changed += 1;
                }
            }
        }
        let off = mask.data.iter().filter(|&&m| !m).count() * 20;
        assert!(changed as f64 > 0.95 * off as f64, "{changed} of {off} background pixels changed");
    }

    #[test]
    fn domain_randomized_background_is_solid_gradient_or_noisy() {
        // Over many seeds, see all three kinds: a single colour, a smooth
        // gradient (neighbours differ by little), and noise (neighbours of a
        // solid colour differing by up to ±49 per channel).
        let (w, h) = (16, 16);
        let mask = Image::filled(w as u32, h as u32, false);
        let (mut solid, mut gradient, mut noisy) = (0, 0, 0);
        for seed in 0..64 {
            let mut im = RgbImage::filled(w as u32, h as u32, [0, 0, 0]);
            domain_randomize_background(&mut im, &mask, &mut ChaCha8Rng::seed_from_u64(seed));
            let distinct: std::collections::BTreeSet<[u8; 3]> = im.data.iter().copied().collect();
            let max_step = (0..h)
                .flat_map(|v| (1..w).map(move |u| (u, v)))
                .map(|(u, v)| {
                    let (p, q) = (px_at(&im, u, v), px_at(&im, u - 1, v));
                    (0..3).map(|c| (p[c] as i32 - q[c] as i32).abs()).max().unwrap()
                })
                .max()
                .unwrap();
            assert!(max_step <= 98);
            if distinct.len() == 1 {
                solid += 1;
            } else if max_step <= 17 {
                gradient += 1;
            } else {
                noisy += 1;
            }
        }
        assert!(solid > 0 && gradient > 0 && noisy > 0, "{solid} {gradient} {noisy}");
    }

    #[test]
    fn photometric_jitter_scales_each_channel_within_its_bounds_and_off_draws_nothing() {
        // Hand-computed: 100 · 2^1 = 200, 100 · 2^−1 = 50, 200 · 2 clamps to 255.
        let mut im = RgbImage::from_vec(2, 1, vec![[100, 100, 200], [100, 100, 100]]).unwrap();
        apply_gains(&mut im, [2.0, 0.5, 2.0]);
        assert_eq!(im.data, vec![[200, 50, 255], [200, 50, 200]]);

        let mut rng = ChaCha8Rng::seed_from_u64(3);
        let j = 0.6;
        let (mut lo, mut hi) = (f64::MAX, f64::MIN);
        for _ in 0..2000 {
            let g = photometric_gains(j, &mut rng);
            for c in 0..3 {
                let ev = g[c].log2();
                assert!(
                    ev.abs() <= j * 4.0 / 3.0 + 1e-12,
                    "{ev} EV is beyond ±{} EV",
                    j * 4.0 / 3.0
                );
                lo = lo.min(ev);
                hi = hi.max(ev);
            }
            // One exposure for all channels: channels differ by the white balance only.
            assert!((g[0].log2() - g[1].log2()).abs() <= 2.0 * j / 3.0 + 1e-12);
        }
        assert!(lo < -0.9 * j && hi > 0.9 * j, "draws span [{lo}, {hi}] EV");

        // Off: no draw, so the rest of the step's randomness is that of a run without it.
        let (w, h) = (8, 6);
        let mut sample = PairSample {
            image_a: test_image(w, h, 1),
            image_b: test_image(w, h, 2),
            mask_a: None,
            mask_b: None,
            correspondences: Correspondences::default(),
        };
        let before = sample.image_a.clone();
        let cfg = AugmentConfig {
            domain_randomize: false,
            rotate_180: false,
            ..AugmentConfig::default()
        };
        let mut rng = ChaCha8Rng::seed_from_u64(9);
        let applied = augment_pair(&mut sample, &cfg, &mut rng);
        assert_eq!(sample.image_a.data, before.data);
        assert_eq!(applied.gains_a, [1.0; 3]);
        assert_eq!(rng.random::<u64>(), ChaCha8Rng::seed_from_u64(9).random::<u64>());
    }

    #[test]
    fn a_quarter_turn_moves_each_pixel_where_the_hand_computation_says() {
        // 5×5 about (2, 2): the forward turn by +90° sends (u, v) to (4 − v, u).
        let (w, h) = (5, 5);
        let sources = warp_sources(w, h, std::f64::consts::FRAC_PI_2, 1.0);
        for (d, s) in sources.iter().enumerate() {
            let (x, y) = (d % w, d / w);
            assert_eq!(*s, Some((4 - x) * w + y), "pixel ({x}, {y}) shows ({y}, {})", 4 - x);
        }
        // No turn: every pixel shows itself.
        let still = warp_sources(7, 4, 0.0, 1.0);
        assert!(still.iter().enumerate().all(|(d, s)| *s == Some(d)));
    }

    #[test]
    fn a_zoom_moves_each_pixel_where_the_hand_computation_says() {
        // 9×9 about (4, 4). Zoom 2: result (u, v) shows source (4 + (u − 4)/2, 4 + (v − 4)/2),
        // rounded half away from zero: (0, 0) shows (2, 2), (6, 4) shows (5, 4), (5, 4) shows
        // (4.5 → 5, 4), (3, 4) shows (3.5 → 4, 4).
        let (w, h) = (9, 9);
        let at = |s: &[Option<usize>], u: usize, v: usize| s[v * w + u].map(|i| (i % w, i / w));
        let zoom_in = warp_sources(w, h, 0.0, 2.0);
        assert_eq!(at(&zoom_in, 0, 0), Some((2, 2)));
        assert_eq!(at(&zoom_in, 6, 4), Some((5, 4)));
        assert_eq!(at(&zoom_in, 5, 4), Some((5, 4)));
        assert_eq!(at(&zoom_in, 3, 4), Some((4, 4)));
        assert_eq!(at(&zoom_in, 8, 8), Some((6, 6)));
        // Zoom ½: (5, 4) shows (6, 4); (6, 4) shows (8, 4); (7, 4) would show (10, 4): outside.
        let zoom_out = warp_sources(w, h, 0.0, 0.5);
        assert_eq!(at(&zoom_out, 5, 4), Some((6, 4)));
        assert_eq!(at(&zoom_out, 6, 4), Some((8, 4)));
        assert_eq!(at(&zoom_out, 7, 4), None);
        assert_eq!(at(&zoom_out, 1, 1), None);
        // A quarter turn and zoom 2 together: result (4, 6) is 2 below the centre, which the
        // inverse turn (by −90°) sends 2 to the right, halved: source (5, 4).
        let both = warp_sources(w, h, std::f64::consts::FRAC_PI_2, 2.0);
        assert_eq!(at(&both, 4, 6), Some((5, 4)));
    }

    #[test]
    fn any_rotation_and_zoom_keep_every_kept_match_on_its_point_and_drop_only_what_left() {
        let (w, h) = (40, 30);
        let (base, a, b, _) = disc_pair(w, h, 1, 3);
        let rotation = AugmentConfig {
            domain_randomize: false,
            rotate_180: false,
            rotation_max_deg: 180.0,
            ..AugmentConfig::default()
        };
        let with_zoom = AugmentConfig { zoom_max: 1.5, ..rotation.clone() };
        for (cfg, seed) in
            [&rotation, &with_zoom].into_iter().flat_map(|c| (0..16).map(move |s| (c, s)))
        {
            let mut s = base.clone();
            let applied = augment_pair(&mut s, cfg, &mut ChaCha8Rng::seed_from_u64(seed));
            assert!(applied.rotation_deg_a.abs() <= 180.0 && applied.rotation_deg_a != 0.0);
            for z in [applied.zoom_a, applied.zoom_b] {
                assert!((1.0 / cfg.zoom_max..=cfg.zoom_max).contains(&z), "zoom {z}");
                assert_eq!(z == 1.0, cfg.zoom_max == 1.0, "zoom {z} drawn only when on");
            }
            let c = &s.correspondences;
            // The disc (radius h/4 about the centre, 1.5 times that zoomed in) never leaves
            // the image, so only the nearest-pixel resampling's skipped pixels drop: at zoom
            // s < 1 a side keeps about s² of its pixels.
            let kept = [applied.zoom_a, applied.zoom_b]
                .iter()
                .map(|z| z.min(1.0).powi(2))
                .product::<f64>();
            assert!(
                c.matches.len() as f64 > 0.5 * kept * a.len() as f64,
                "seed {seed}, zoom {:.2}/{:.2}: {} of {} matches kept",
                applied.zoom_a,
                applied.zoom_b,
                c.matches.len(),
                a.len()
            );
            for (&ia, &ib) in c.matches.a_per_pair().iter().zip(&c.matches.b) {
                let (pa, pb) = (identity_at(&s.image_a, ia) as i64, identity_at(&s.image_b, ib));
                let j = a.iter().position(|&x| x == pa).expect("A shows a matched point");
                assert_eq!(pb, b[j] as u32 + (1 << 20), "seed {seed}: a match's B moved off");
            }
            let (ma, mb) = (s.mask_a.as_ref().unwrap(), s.mask_b.as_ref().unwrap());
            for (set, on_object) in
                [(&c.masked_non_matches, true), (&c.background_non_matches, false)]
            {
                assert!(!set.is_empty());
                for (&ia, &ib) in set.a_per_pair().iter().zip(&set.b) {
                    assert!(ma.data[ia as usize], "seed {seed}: A left the object");
                    assert_eq!(mb.data[ib as usize], on_object, "seed {seed}: B changed side");
                }
            }
            // Pixels from outside the image are off the mask and black.
            let outside = warp_sources(w, h, applied.rotation_deg_b.to_radians(), applied.zoom_b);
            for (d, src) in outside.iter().enumerate() {
                if src.is_none() {
                    assert!(!mb.data[d]);
                    assert_eq!(s.image_b.data[d], [0, 0, 0]);
                }
            }
        }
    }

    #[test]
    fn rotation_and_zoom_off_leave_the_config_as_models_before_them_stored_it() {
        let json = serde_json::to_string(&AugmentConfig::default()).unwrap();
        assert!(!json.contains("rotation_max_deg") && !json.contains("zoom_max"), "{json}");
        let rotated = AugmentConfig { rotation_max_deg: 30.0, ..AugmentConfig::default() };
        assert!(!serde_json::to_string(&rotated).unwrap().contains("zoom_max"));
        for on in [rotated.clone(), AugmentConfig { zoom_max: 1.5, ..rotated }] {
            let back: AugmentConfig =
                serde_json::from_str(&serde_json::to_string(&on).unwrap()).unwrap();
            assert_eq!(back, on);
        }
        let old: AugmentConfig = serde_json::from_str(&json).unwrap();
        assert_eq!((old.rotation_max_deg, old.zoom_max), (0.0, 1.0));
    }
}
