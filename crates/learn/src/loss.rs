//! Pixelwise contrastive loss, equations 1–5 of the paper, with the
//! masked/background split and the cross-object loss of the authors' code.
//!
//! Descriptor images are `[D, H, W]` tensors (one image each); pixels are
//! flat indices `v · W + u` into that image (the authors' convention).
//! `D(a, b) = ‖f(I_a)(u_a) − f(I_b)(u_b)‖₂`.
//!
//! * eq. 1: `L_matches = (1/N_matches) Σ D²` (0 when there are no matches).
//! * eq. 2: `L_non-matches = (1/N_non-matches) Σ max(0, M − D)²`.
//! * eq. 4/5 (hard-negative scaling): divide instead by
//!   `N_hard = #{M − D > 0}`, guarded to at least 1.
//! * eq. 3: `L = L_matches + L_non-matches`.
//!
//! Within-scene comparisons carry two non-match sets, *masked* (on the
//! object in B, margin `M_masked`) and *background* (margin `M_background`).
//! As in the authors' `get_within_scene_loss`, the default
//! ([`NonMatchCombine::Pooled`]) applies eq. 2/5 to their union, each term
//! with its own margin: `(S_masked + S_background) / (H_masked + H_background)`
//! (or `/ (N_masked + N_background)` without scaling). [`NonMatchCombine::Separate`]
//! normalises each set by its own count and adds the two terms. One
//! corner differs from the authors: without hard-negative scaling they
//! divide the pooled sum by `max(N_masked, 1) + max(N_background, 1)`, this
//! by `max(N_masked + N_background, 1)`, so the two differ (by one) only
//! when one of the sets is empty. The authors' options `match_loss_weight`
//! and `non_match_loss_weight` ([`LossConfig::match_weight`],
//! [`LossConfig::non_match_weight`]) scale the two terms of a within-scene
//! `L`, and their l2-pixel weighting ([`PixelWeighting`]) scales each
//! non-match's hinge term by its pixel distance from the true match; all
//! off (1, 1, none) by default, as in their `training.yaml`. The
//! per-set values in [`LossParts`] are always each set's own normalised
//! value (what the authors log).
//!
//! Different-object comparisons (cross-object loss): every given pixel pair
//! is a non-match, margin `margin_cross_object` (authors: `M_background`),
//! hard-negative scaled when `hard_negative_scaling_cross_object` (authors'
//! `scale_by_hard_negatives_DIFFERENT_OBJECT`, on); no match term.
//!
//! Single-object across-scene comparisons (authors' code, not in the paper):
//! no true matches; the blind pairs (one pixel on each object mask) get the
//! *inverted* hinge `max(0, D − M_masked)²`, normalised like eq. 5 (count of
//! non-zero terms) or eq. 2.

use anyhow::{Result, bail};
use serde::{Deserialize, Serialize};
use tch::{Kind, Tensor};

pub use don_vocab::Comparison;

/// Pixel pairs: `a[i]` in image A goes with `b[i]` in image B (flat
/// indices); or, with `shared_a = k > 0`, `a[i]` goes with each of
/// `b[i·k .. (i+1)·k]` (the non-matches drawn per match: the loss then reads
/// each A descriptor once and broadcasts it).
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
pub struct PixelPairs {
    pub a: Vec<i64>,
    pub b: Vec<i64>,
    #[serde(default)]
    pub shared_a: usize,
}

impl PixelPairs {
    pub fn new(a: Vec<i64>, b: Vec<i64>) -> Self {
        PixelPairs { a, b, shared_a: 0 }
    }
    /// `a[i]` with each of `b[i·k .. (i+1)·k]`.
    pub fn shared(a: Vec<i64>, b: Vec<i64>, k: usize) -> Self {
        PixelPairs { a, b, shared_a: k }
    }
    pub fn len(&self) -> usize {
        self.b.len()
    }
    pub fn is_empty(&self) -> bool {
        self.b.is_empty()
    }
    /// The A pixel of every pair.
    pub fn a_per_pair(&self) -> std::borrow::Cow<'_, [i64]> {
        if self.shared_a == 0 {
            std::borrow::Cow::Borrowed(&self.a)
        } else {
            std::borrow::Cow::Owned(
                self.a.iter().flat_map(|&x| std::iter::repeat_n(x, self.shared_a)).collect(),
            )
        }
    }
    pub(crate) fn check(&self, what: &str, hw_a: i64, hw_b: i64) -> Result<()> {
        let expected_a =
            if self.shared_a == 0 { self.b.len() } else { self.b.len() / self.shared_a };
        if self.a.len() != expected_a || (self.shared_a > 0 && self.b.len() % self.shared_a != 0) {
            bail!(
                "{what}: {} pixels in A for {} in B ({} B pixels per A pixel)",
                self.a.len(),
                self.b.len(),
                self.shared_a.max(1)
            );
        }
        if let Some(i) = self.a.iter().find(|&&i| i < 0 || i >= hw_a) {
            bail!("{what}: pixel index {i} outside image A ({hw_a} pixels)");
        }
        if let Some(i) = self.b.iter().find(|&&i| i < 0 || i >= hw_b) {
            bail!("{what}: pixel index {i} outside image B ({hw_b} pixels)");
        }
        Ok(())
    }
}

/// Everything the loss needs about one image pair besides the descriptors.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
pub struct Correspondences {
    /// True matches (within-scene comparisons).
    pub matches: PixelPairs,
    /// Non-matches whose B pixel is on the object mask (margin `M_masked`).
    pub masked_non_matches: PixelPairs,
    /// Non-matches whose B pixel is off the mask (margin `M_background`).
    pub background_non_matches: PixelPairs,
    /// Pairs for different-object (every pair a non-match) and single-object
    /// across-scene comparisons. Ignored by within-scene comparisons.
    pub blind_non_matches: PixelPairs,
}

impl Correspondences {
    /// Every set, for what moves a pair's pixels (augmentation).
    pub fn sets_mut(&mut self) -> [&mut PixelPairs; 4] {
        [
            &mut self.matches,
            &mut self.masked_non_matches,
            &mut self.background_non_matches,
            &mut self.blind_non_matches,
        ]
    }
}

pub use don_learn_config::{LossConfig, PixelWeighting};
/// How the masked and background non-match terms form `L_non-matches`
/// (a declared word: train's `non_match_combine`), and the loss's options
/// (plain data in `don-learn-config`, which the `train` stage declares from).
pub use don_vocab::NonMatchCombine;

/// The loss of one pair: `total` carries the graph, the rest are values.
#[derive(Debug)]
pub struct LossParts {
    /// Scalar tensor `L = L_matches + L_non-matches`, differentiable.
    pub total: Tensor,
    pub match_loss: f64,
    pub non_match_loss: f64,
    /// Masked set alone, normalised by its own count (hard or all).
    pub masked_non_match_loss: f64,
    /// Background set alone, normalised by its own count.
    pub background_non_match_loss: f64,
    /// Blind set (different-object / across-scene), normalised.
    pub blind_non_match_loss: f64,
    pub num_matches: usize,
    /// Non-matches that entered `L_non-matches`.
    pub num_non_matches: usize,
    /// Of those, how many are inside the margin (non-zero hinge).
    pub num_hard_negatives: usize,
    /// `num_hard_negatives / num_non_matches` (0 when there are none).
    pub hard_negative_rate: f64,
}

/// `[D, H, W]` → `[D, H·W]` (contiguous, so gathers along dim 1 are fast).
fn flat(desc: &Tensor) -> Result<Tensor> {
    let s = desc.size();
    if s.len() != 3 {
        bail!("descriptor image must be [D, H, W], got {s:?}");
    }
    Ok(desc.reshape([s[0], s[1] * s[2]]))
}

/// `[D, N]` descriptors of the pixels `idx`. (64-bit indices: libtorch's CPU
/// `index_select` and its backward are several times slower with 32-bit ones.)
fn gather(flat: &Tensor, idx: &[i64]) -> Tensor {
    let i = Tensor::from_slice(idx).to_device(flat.device());
    flat.index_select(1, &i)
}

/// `[D, N]` differences of descriptors over pairs, as `[D, N/k, k]` when
/// `k = pairs.shared_a > 0` (A's descriptors broadcast, not repeated).
fn differences(fa: &Tensor, fb: &Tensor, pairs: &PixelPairs) -> Tensor {
    if pairs.shared_a == 0 {
        return gather(fa, &pairs.a) - gather(fb, &pairs.b);
    }
    let (d, m, k) = (fa.size()[0], pairs.a.len() as i64, pairs.shared_a as i64);
    gather(fa, &pairs.a).unsqueeze(2) - gather(fb, &pairs.b).view([d, m, k])
}

/// Sum of squared descriptor distances over pairs (eq. 1 numerator).
fn match_sum(fa: &Tensor, fb: &Tensor, pairs: &PixelPairs) -> Tensor {
    differences(fa, fb, pairs).square().sum(fa.kind())
}

/// Per non-match of `pairs` (in B order), `min(‖u − u_b‖₂, max_px) / max_px`
/// where `u` is its B pixel and `u_b` the B pixel of the match its A pixel
/// belongs to ([`PixelWeighting`]); images of width `width_b`.
fn pixel_weights(
    pairs: &PixelPairs,
    matches: &PixelPairs,
    width_b: i64,
    max_px: f64,
) -> Result<Vec<f64>> {
    let match_b: std::collections::HashMap<i64, i64> =
        matches.a_per_pair().iter().copied().zip(matches.b.iter().copied()).collect();
    let uv = |i: i64| ((i % width_b) as f64, (i / width_b) as f64);
    let a = pairs.a_per_pair();
    let mut w = Vec::with_capacity(pairs.len());
    for (ia, &ib) in a.iter().zip(&pairs.b) {
        let Some(&truth) = match_b.get(ia) else {
            bail!("pixel weighting: non-match from A pixel {ia}, which no match starts from")
        };
        let ((u, v), (ut, vt)) = (uv(ib), uv(truth));
        w.push((u - ut).hypot(v - vt).min(max_px) / max_px);
    }
    Ok(w)
}

/// The l2-pixel weights of `pairs` where the config weights the region
/// `on` picks ([`PixelWeighting`]); none otherwise.
pub(crate) fn pixel_weights_if(
    cfg: &LossConfig,
    pairs: &PixelPairs,
    matches: &PixelPairs,
    width_b: i64,
    on: fn(&PixelWeighting) -> bool,
) -> Result<Option<Vec<f64>>> {
    match &cfg.pixel_weighting {
        Some(pw) if on(pw) => Ok(Some(pixel_weights(pairs, matches, width_b, pw.max_distance_px)?)),
        _ => Ok(None),
    }
}

/// Sum of hinge terms and the count of non-zero ones.
struct Hinge {
    sum: Tensor,
    hard: usize,
    n: usize,
}

impl Hinge {
    /// `weights`: one factor per pair (in B order) on its squared hinge.
    fn compute(
        fa: &Tensor,
        fb: &Tensor,
        pairs: &PixelPairs,
        margin: f64,
        invert: bool,
        weights: Option<Vec<f64>>,
    ) -> Hinge {
        if pairs.is_empty() {
            return Hinge { sum: Tensor::zeros([], (fa.kind(), fa.device())), hard: 0, n: 0 };
        }
        // ‖·‖₂ over D as √(Σ x²), floored at 1e-30 before the root: exact for
        // any distance ≥ 1e-15 and a zero (not NaN) gradient at D = 0, like
        // torch's norm; 10× faster than `norm` over the outer dimension.
        let d = differences(fa, fb, pairs)
            .square()
            .sum_dim_intlist([0i64].as_slice(), false, fa.kind())
            .clamp_min(1e-30)
            .sqrt();
        let h = if invert { (d - margin).clamp_min(0.0) } else { (-d + margin).clamp_min(0.0) };
        let hard = h.gt(0.0).sum(Kind::Int64).int64_value(&[]) as usize;
        let sq = h.square();
        let sq = match weights {
            Some(w) => {
                sq * Tensor::from_slice(&w)
                    .to_kind(fa.kind())
                    .to_device(fa.device())
                    .view(h.size().as_slice())
            }
            None => sq,
        };
        Hinge { sum: sq.sum(fa.kind()), hard, n: pairs.len() }
    }

    /// Divisor of eq. 5 (hard-negative count) or eq. 2 (all), at least 1.
    fn divisor(&self, hard_negative_scaling: bool) -> f64 {
        (if hard_negative_scaling { self.hard } else { self.n }).max(1) as f64
    }
}

fn value(t: &Tensor) -> f64 {
    t.double_value(&[])
}

/// The loss of one image pair. `desc_a`, `desc_b`: `[D, H, W]` descriptor
/// images of A and B (they may differ in size).
pub fn contrastive_loss(
    desc_a: &Tensor,
    desc_b: &Tensor,
    corr: &Correspondences,
    comparison: Comparison,
    cfg: &LossConfig,
) -> Result<LossParts> {
    let (fa, fb) = (flat(desc_a)?, flat(desc_b)?);
    let width_b = desc_b.size()[2];
    if fa.size()[0] != fb.size()[0] {
        bail!("descriptor dimensions differ: {:?} vs {:?}", desc_a.size(), desc_b.size());
    }
    let (hw_a, hw_b) = (fa.size()[1], fb.size()[1]);
    corr.matches.check("matches", hw_a, hw_b)?;
    corr.masked_non_matches.check("masked non-matches", hw_a, hw_b)?;
    corr.background_non_matches.check("background non-matches", hw_a, hw_b)?;
    corr.blind_non_matches.check("blind non-matches", hw_a, hw_b)?;
    let zero = || Tensor::zeros([], (fa.kind(), fa.device()));

    if comparison.has_matches() {
        let n_m = corr.matches.len();
        let l_match =
            if n_m == 0 { zero() } else { match_sum(&fa, &fb, &corr.matches) / n_m as f64 };
        let weights = |pairs, on| pixel_weights_if(cfg, pairs, &corr.matches, width_b, on);
        let masked = Hinge::compute(
            &fa,
            &fb,
            &corr.masked_non_matches,
            cfg.margin_masked,
            false,
            weights(&corr.masked_non_matches, |w| w.masked)?,
        );
        let bg = Hinge::compute(
            &fa,
            &fb,
            &corr.background_non_matches,
            cfg.margin_background,
            false,
            weights(&corr.background_non_matches, |w| w.background)?,
        );
        let hn = cfg.hard_negative_scaling;
        let l_non = match cfg.non_match_combine {
            NonMatchCombine::Pooled => {
                let div = if hn { masked.hard + bg.hard } else { masked.n + bg.n }.max(1) as f64;
                (&masked.sum + &bg.sum) / div
            }
            NonMatchCombine::Separate => {
                &masked.sum / masked.divisor(hn) + &bg.sum / bg.divisor(hn)
            }
        };
        let total = &l_match * cfg.match_weight + &l_non * cfg.non_match_weight;
        let (n, hard) = (masked.n + bg.n, masked.hard + bg.hard);
        Ok(LossParts {
            match_loss: value(&l_match),
            non_match_loss: value(&l_non),
            masked_non_match_loss: value(&masked.sum) / masked.divisor(hn),
            background_non_match_loss: value(&bg.sum) / bg.divisor(hn),
            blind_non_match_loss: 0.0,
            num_matches: n_m,
            num_non_matches: n,
            num_hard_negatives: hard,
            hard_negative_rate: if n == 0 { 0.0 } else { hard as f64 / n as f64 },
            total,
        })
    } else {
        let (margin, invert, hn) = blind_hinge(comparison, cfg);
        let blind = Hinge::compute(&fa, &fb, &corr.blind_non_matches, margin, invert, None);
        let l_non = &blind.sum / blind.divisor(hn);
        let v = value(&l_non);
        Ok(LossParts::blind(l_non, v, blind.n, blind.hard))
    }
}

/// A comparison without matches: its margin, whether the hinge is inverted
/// (across scenes: pushed together up to the margin) and whether it is
/// hard-negative scaled.
pub(crate) fn blind_hinge(comparison: Comparison, cfg: &LossConfig) -> (f64, bool, bool) {
    match comparison {
        Comparison::DifferentObject => {
            (cfg.margin_cross_object, false, cfg.hard_negative_scaling_cross_object)
        }
        Comparison::SingleObjectAcrossScene => (cfg.margin_masked, true, cfg.hard_negative_scaling),
        Comparison::SingleObjectWithinScene
        | Comparison::MultiObjectWithinScene
        | Comparison::SyntheticMultiObject => unreachable!("types with matches have matches"),
    }
}

impl LossParts {
    /// The parts of a comparison without matches: its blind set's loss `value`.
    pub(crate) fn blind(total: Tensor, value: f64, n: usize, hard: usize) -> LossParts {
        LossParts {
            match_loss: 0.0,
            non_match_loss: value,
            masked_non_match_loss: 0.0,
            background_non_match_loss: 0.0,
            blind_non_match_loss: value,
            num_matches: 0,
            num_non_matches: n,
            num_hard_negatives: hard,
            hard_negative_rate: if n == 0 { 0.0 } else { hard as f64 / n as f64 },
            total,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Builds a `[D, H, W]` tensor from per-pixel descriptors (row-major
    /// pixels) and returns it with the plain f64 copy.
    fn image(px: &[[f64; 2]], h: i64, w: i64) -> Tensor {
        assert_eq!(px.len() as i64, h * w);
        let flat: Vec<f32> = (0..2).flat_map(|c| px.iter().map(move |p| p[c] as f32)).collect();
        Tensor::from_slice(&flat).view([2, h, w])
    }

    fn dist(p: [f64; 2], q: [f64; 2]) -> f64 {
        ((p[0] - q[0]).powi(2) + (p[1] - q[1]).powi(2)).sqrt()
    }

    // 2×2 images, D = 2. Pixels (flat index: descriptor):
    const A: [[f64; 2]; 4] = [[0.0, 0.0], [1.0, 0.0], [0.0, 1.0], [0.3, 0.4]];
    const B: [[f64; 2]; 4] = [[0.1, 0.0], [1.0, 0.2], [0.2, 0.1], [3.0, 4.0]];

    fn corr() -> Correspondences {
        Correspondences {
            matches: PixelPairs::new(vec![0, 1], vec![0, 1]),
            // D = |A0-B2| = sqrt(.05) ≈ .224 (hard), |A3-B0| = sqrt(.2) ≈ .447 (hard),
            // |A1-B3| = sqrt(4+16) ≈ 4.47 (not hard)
            masked_non_matches: PixelPairs::new(vec![0, 3, 1], vec![2, 0, 3]),
            // margin 0.8: |A2-B1| = sqrt(1+.64) ≈ 1.28 (not hard), |A3-B2| = sqrt(.01+.09) ≈ .316 (hard)
            background_non_matches: PixelPairs::new(vec![2, 3], vec![1, 2]),
            blind_non_matches: PixelPairs::default(),
        }
    }

    fn cfg(hn: bool, combine: NonMatchCombine) -> LossConfig {
        LossConfig {
            margin_masked: 0.5,
            margin_background: 0.8,
            margin_cross_object: 0.6,
            hard_negative_scaling: hn,
            hard_negative_scaling_cross_object: true,
            non_match_combine: combine,
            ..LossConfig::default()
        }
    }

    fn hinge(m: f64, d: f64) -> f64 {
        (m - d).max(0.0).powi(2)
    }

    struct Hand {
        l_match: f64,
        s_masked: f64,
        s_bg: f64,
    }

    fn by_hand() -> Hand {
        let l_match = (dist(A[0], B[0]).powi(2) + dist(A[1], B[1]).powi(2)) / 2.0;
        let s_masked = hinge(0.5, dist(A[0], B[2]))
            + hinge(0.5, dist(A[3], B[0]))
            + hinge(0.5, dist(A[1], B[3]));
        let s_bg = hinge(0.8, dist(A[2], B[1])) + hinge(0.8, dist(A[3], B[2]));
        Hand { l_match, s_masked, s_bg }
    }

    fn close(a: f64, b: f64) {
        assert!((a - b).abs() < 1e-6, "{a} vs {b}");
    }

    #[test]
    fn within_scene_with_hard_negative_scaling_pooled() {
        let (a, b) = (image(&A, 2, 2), image(&B, 2, 2));
        let h = by_hand();
        // match: (0.01 + 0.04) / 2 = 0.025
        close(h.l_match, 0.025);
        let p = contrastive_loss(
            &a,
            &b,
            &corr(),
            Comparison::SingleObjectWithinScene,
            &cfg(true, NonMatchCombine::Pooled),
        )
        .unwrap();
        close(p.match_loss, h.l_match);
        // 3 hard negatives of 5 non-matches.
        assert_eq!((p.num_non_matches, p.num_hard_negatives), (5, 3));
        close(p.hard_negative_rate, 0.6);
        close(p.non_match_loss, (h.s_masked + h.s_bg) / 3.0);
        close(p.masked_non_match_loss, h.s_masked / 2.0);
        close(p.background_non_match_loss, h.s_bg / 1.0);
        close(p.total.double_value(&[]), h.l_match + (h.s_masked + h.s_bg) / 3.0);
    }

    #[test]
    fn loss_weights_and_pixel_weighting_by_hand() {
        let (a, b) = (image(&A, 2, 2), image(&B, 2, 2));
        let c = Correspondences {
            matches: PixelPairs::new(vec![0, 1], vec![0, 1]),
            // A0→B2: B2 = (u 0, v 1), A0's match B0 = (0, 0): 1 px, weight 1/1.2.
            // A1→B2: A1's match B1 = (1, 0): √2 px, clamped to 1.2, weight 1.
            masked_non_matches: PixelPairs::new(vec![0, 1], vec![2, 2]),
            // Not weighted (only the masked set is); A3 starts no match.
            background_non_matches: PixelPairs::new(vec![3], vec![2]),
            blind_non_matches: PixelPairs::default(),
        };
        let mut cfg = LossConfig {
            margin_masked: 1.0,
            margin_background: 0.8,
            match_weight: 2.0,
            non_match_weight: 0.5,
            ..LossConfig::default()
        };
        cfg.pixel_weighting =
            Some(PixelWeighting { masked: true, background: false, max_distance_px: 1.2 });
        let p = contrastive_loss(&a, &b, &c, Comparison::SingleObjectWithinScene, &cfg).unwrap();
        let s_masked = hinge(1.0, dist(A[0], B[2])) / 1.2 + hinge(1.0, dist(A[1], B[2]));
        let s_bg = hinge(0.8, dist(A[3], B[2]));
        // Three hard negatives (0.224, 0.806 < 1; 0.316 < 0.8), counted before weighting.
        assert_eq!(p.num_hard_negatives, 3);
        close(p.match_loss, 0.025);
        close(p.non_match_loss, (s_masked + s_bg) / 3.0);
        close(p.masked_non_match_loss, s_masked / 2.0);
        close(p.total.double_value(&[]), 2.0 * 0.025 + 0.5 * (s_masked + s_bg) / 3.0);
        // Weighting a set whose non-matches start at no match is an error, not a guess.
        cfg.pixel_weighting =
            Some(PixelWeighting { masked: true, background: true, max_distance_px: 50.0 });
        let e =
            contrastive_loss(&a, &b, &c, Comparison::SingleObjectWithinScene, &cfg).unwrap_err();
        assert!(e.to_string().contains("A pixel 3"), "{e}");
    }

    #[test]
    fn a_default_config_saves_as_before_and_old_configs_read_as_defaults() {
        let json = serde_json::to_value(LossConfig::default()).unwrap();
        for key in ["match_weight", "non_match_weight", "pixel_weighting"] {
            assert!(json.get(key).is_none(), "{key} written at its default");
        }
        let old = r#"{"margin_masked":0.5,"margin_background":0.5,"margin_cross_object":0.5,"hard_negative_scaling":true,"hard_negative_scaling_cross_object":true,"non_match_combine":"pooled"}"#;
        assert_eq!(serde_json::from_str::<LossConfig>(old).unwrap(), LossConfig::default());
    }

    #[test]
    fn double_descriptors_are_summed_in_double() {
        let to_f64 = |px: &[[f64; 2]]| {
            Tensor::from_slice(
                &(0..2).flat_map(|c| px.iter().map(move |p| p[c])).collect::<Vec<f64>>(),
            )
            .view([2, 2, 2])
        };
        let p = contrastive_loss(
            &to_f64(&A),
            &to_f64(&B),
            &corr(),
            Comparison::SingleObjectWithinScene,
            &cfg(true, NonMatchCombine::Pooled),
        )
        .unwrap();
        assert_eq!(p.total.kind(), Kind::Double);
        let h = by_hand();
        // In double the sum is exact to double round-off, far below f32's 1e-7.
        assert!(
            (p.total.double_value(&[]) - (h.l_match + (h.s_masked + h.s_bg) / 3.0)).abs() < 1e-12
        );
    }

    #[test]
    fn within_scene_without_hard_negative_scaling() {
        let (a, b) = (image(&A, 2, 2), image(&B, 2, 2));
        let h = by_hand();
        let p = contrastive_loss(
            &a,
            &b,
            &corr(),
            Comparison::SingleObjectWithinScene,
            &cfg(false, NonMatchCombine::Pooled),
        )
        .unwrap();
        close(p.non_match_loss, (h.s_masked + h.s_bg) / 5.0);
        close(p.masked_non_match_loss, h.s_masked / 3.0);
        close(p.background_non_match_loss, h.s_bg / 2.0);
        close(p.total.double_value(&[]), h.l_match + (h.s_masked + h.s_bg) / 5.0);
        close(p.hard_negative_rate, 0.6);
    }

    #[test]
    fn shared_a_side_gives_the_same_loss_and_gradient_as_repeating_it() {
        // Two matches' A pixels 0 and 3, each with the B pixels 2, 1 and 3, 0:
        // hand-computed hinge terms (margin 0.5) of the four pairs.
        let expected = hinge(0.5, dist(A[0], B[2]))
            + hinge(0.5, dist(A[0], B[1]))
            + hinge(0.5, dist(A[3], B[3]))
            + hinge(0.5, dist(A[3], B[0]));
        let run = |masked: PixelPairs| {
            let a = image(&A, 2, 2).set_requires_grad(true);
            let b = image(&B, 2, 2).set_requires_grad(true);
            let c = Correspondences {
                matches: PixelPairs::new(vec![0, 3], vec![0, 2]),
                masked_non_matches: masked,
                ..Default::default()
            };
            let p = contrastive_loss(
                &a,
                &b,
                &c,
                Comparison::SingleObjectWithinScene,
                &cfg(false, NonMatchCombine::Separate),
            )
            .unwrap();
            p.total.backward();
            (p, a.grad(), b.grad())
        };
        let (shared, ga, gb) = run(PixelPairs::shared(vec![0, 3], vec![2, 1, 3, 0], 2));
        let (repeated, ha, hb) = run(PixelPairs::new(vec![0, 0, 3, 3], vec![2, 1, 3, 0]));
        close(shared.masked_non_match_loss, expected / 4.0);
        close(repeated.masked_non_match_loss, expected / 4.0);
        assert_eq!(
            (shared.num_non_matches, shared.num_hard_negatives),
            (repeated.num_non_matches, repeated.num_hard_negatives)
        );
        assert!(
            (ga - ha).abs().max().double_value(&[]) < 1e-6
                && (gb - hb).abs().max().double_value(&[]) < 1e-6,
            "gradients differ"
        );
        // A shared side that does not divide B is refused.
        let a = image(&A, 2, 2);
        let c = Correspondences {
            masked_non_matches: PixelPairs::shared(vec![0, 3], vec![2, 1, 3], 2),
            ..Default::default()
        };
        assert!(
            contrastive_loss(
                &a,
                &a,
                &c,
                Comparison::SingleObjectWithinScene,
                &cfg(false, NonMatchCombine::Separate)
            )
            .is_err()
        );
    }

    #[test]
    fn separate_combination_normalises_each_set() {
        let (a, b) = (image(&A, 2, 2), image(&B, 2, 2));
        let h = by_hand();
        let p = contrastive_loss(
            &a,
            &b,
            &corr(),
            Comparison::MultiObjectWithinScene,
            &cfg(true, NonMatchCombine::Separate),
        )
        .unwrap();
        close(p.non_match_loss, h.s_masked / 2.0 + h.s_bg / 1.0);
        let p = contrastive_loss(
            &a,
            &b,
            &corr(),
            Comparison::SyntheticMultiObject,
            &cfg(false, NonMatchCombine::Separate),
        )
        .unwrap();
        close(p.non_match_loss, h.s_masked / 3.0 + h.s_bg / 2.0);
    }

    #[test]
    fn zero_hard_negatives_gives_zero_non_match_loss_not_nan() {
        let (mut a, b) = (image(&A, 2, 2).set_requires_grad(true), image(&B, 2, 2));
        // Only the far pair A1–B3 (D ≈ 4.47) and A2–B1 (D ≈ 1.28 > 0.8).
        let c = Correspondences {
            matches: PixelPairs::new(vec![2], vec![2]),
            masked_non_matches: PixelPairs::new(vec![1], vec![3]),
            background_non_matches: PixelPairs::new(vec![2], vec![1]),
            blind_non_matches: PixelPairs::default(),
        };
        for combine in [NonMatchCombine::Pooled, NonMatchCombine::Separate] {
            let p = contrastive_loss(
                &a,
                &b,
                &c,
                Comparison::SingleObjectWithinScene,
                &cfg(true, combine),
            )
            .unwrap();
            assert_eq!(p.num_hard_negatives, 0);
            assert_eq!(p.non_match_loss, 0.0);
            close(p.hard_negative_rate, 0.0);
            let m = dist(A[2], B[2]).powi(2); // 0.04 + 0.81
            close(p.match_loss, m);
            close(p.total.double_value(&[]), m);
            a.zero_grad();
            p.total.backward();
            // Only the match term has a gradient: 2·(A2 − B2) / 1 at pixel 2.
            let g = a.grad();
            close(g.double_value(&[0, 1, 0]), 2.0 * (A[2][0] - B[2][0]));
            close(g.double_value(&[1, 1, 0]), 2.0 * (A[2][1] - B[2][1]));
            close(g.abs().sum(Kind::Double).double_value(&[]), 2.0 * (0.2 + 0.9));
        }
        // No matches and no non-matches at all: zero, not NaN.
        let p = contrastive_loss(
            &a,
            &b,
            &Correspondences::default(),
            Comparison::SingleObjectWithinScene,
            &cfg(true, NonMatchCombine::Pooled),
        )
        .unwrap();
        assert_eq!(p.total.double_value(&[]), 0.0);
    }

    #[test]
    fn cross_object_every_pair_is_a_hard_negative_scaled_non_match() {
        let (a, b) = (image(&A, 2, 2), image(&B, 2, 2));
        let blind = PixelPairs::new(vec![0, 0, 3, 2, 1], vec![0, 2, 0, 1, 3]);
        let c = Correspondences {
            blind_non_matches: blind.clone(),
            matches: PixelPairs::new(vec![3], vec![3]),
            ..Default::default()
        };
        let ds: Vec<f64> = blind
            .a
            .iter()
            .zip(&blind.b)
            .map(|(&i, &j)| dist(A[i as usize], B[j as usize]))
            .collect();
        let s: f64 = ds.iter().map(|&d| hinge(0.6, d)).sum();
        let hard = ds.iter().filter(|&&d| 0.6 - d > 0.0).count();
        assert_eq!(hard, 3); // 0.1, 0.224, 0.447 inside 0.6; 1.28, 4.47 outside
        let mut config = cfg(false, NonMatchCombine::Pooled);
        let p = contrastive_loss(&a, &b, &c, Comparison::DifferentObject, &config).unwrap();
        assert_eq!(p.match_loss, 0.0); // matches are ignored for different objects
        assert_eq!((p.num_non_matches, p.num_hard_negatives), (5, 3));
        close(p.non_match_loss, s / 3.0);
        close(p.total.double_value(&[]), s / 3.0);
        config.hard_negative_scaling_cross_object = false;
        let p = contrastive_loss(&a, &b, &c, Comparison::DifferentObject, &config).unwrap();
        close(p.total.double_value(&[]), s / 5.0);
    }

    #[test]
    fn across_scene_uses_the_inverted_hinge() {
        let (a, b) = (image(&A, 2, 2), image(&B, 2, 2));
        let blind = PixelPairs::new(vec![0, 1, 2], vec![0, 3, 1]);
        let c = Correspondences { blind_non_matches: blind.clone(), ..Default::default() };
        let ds: Vec<f64> = blind
            .a
            .iter()
            .zip(&blind.b)
            .map(|(&i, &j)| dist(A[i as usize], B[j as usize]))
            .collect();
        let s: f64 = ds.iter().map(|&d| (d - 0.5).max(0.0).powi(2)).sum();
        let p = contrastive_loss(
            &a,
            &b,
            &c,
            Comparison::SingleObjectAcrossScene,
            &cfg(true, NonMatchCombine::Pooled),
        )
        .unwrap();
        assert_eq!(p.num_hard_negatives, 2);
        close(p.total.double_value(&[]), s / 2.0);
    }

    #[test]
    fn gradient_of_match_term_is_analytic() {
        // d/dA0 of (1/N)·|A0 − B0|² with N = 2 is (A0 − B0).
        let a = image(&A, 2, 2).set_requires_grad(true);
        let b = image(&B, 2, 2);
        let c = Correspondences {
            matches: PixelPairs::new(vec![0, 1], vec![0, 1]),
            ..Default::default()
        };
        let p = contrastive_loss(
            &a,
            &b,
            &c,
            Comparison::SingleObjectWithinScene,
            &LossConfig::default(),
        )
        .unwrap();
        p.total.backward();
        let g = a.grad();
        close(g.double_value(&[0, 0, 0]), A[0][0] - B[0][0]);
        close(g.double_value(&[1, 0, 1]), A[1][1] - B[1][1]);
        assert_eq!(g.double_value(&[0, 1, 1]), 0.0);
    }

    #[test]
    fn identical_non_match_descriptors_give_finite_gradients() {
        // A non-match pair with D = 0 (same pixel of the same image): hinge
        // M², gradient of D undefined at 0 and taken as 0 (as torch's norm).
        let mut a = image(&A, 2, 2).set_requires_grad(true);
        let c = Correspondences {
            masked_non_matches: PixelPairs::new(vec![1, 2], vec![1, 3]),
            ..Default::default()
        };
        let p = contrastive_loss(
            &a,
            &a,
            &c,
            Comparison::SingleObjectWithinScene,
            &cfg(true, NonMatchCombine::Pooled),
        )
        .unwrap();
        // D(A1, A1) = 0 → 0.25; D(A2, A3) = sqrt(.09 + .36) ≈ .671 → 0; one hard negative.
        close(p.total.double_value(&[]), 0.25);
        a.zero_grad();
        p.total.backward();
        let g = a.grad();
        assert_eq!(g.isfinite().all().int64_value(&[]), 1);
        assert_eq!(g.abs().sum(Kind::Double).double_value(&[]), 0.0);
    }

    #[test]
    fn bad_indices_are_errors() {
        let (a, b) = (image(&A, 2, 2), image(&B, 2, 2));
        let c =
            Correspondences { matches: PixelPairs::new(vec![4], vec![0]), ..Default::default() };
        assert!(
            contrastive_loss(
                &a,
                &b,
                &c,
                Comparison::SingleObjectWithinScene,
                &LossConfig::default()
            )
            .is_err()
        );
        let c =
            Correspondences { matches: PixelPairs::new(vec![1, 2], vec![0]), ..Default::default() };
        assert!(
            contrastive_loss(
                &a,
                &b,
                &c,
                Comparison::SingleObjectWithinScene,
                &LossConfig::default()
            )
            .is_err()
        );
    }
}
