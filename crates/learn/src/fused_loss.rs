//! The pixelwise contrastive loss of [`crate::loss`] in one pass over the
//! pixel pairs, in plain Rust, with its gradient written out: the same
//! value and the same gradient up to float rounding (the value summed in
//! f64, the gradient in f32 as libtorch's), handed to libtorch as a
//! surrogate whose gradient is that one.
//!
//! Why: a within-scene pair has about 5 000 matches and 750 000
//! non-matches. libtorch computes them as a chain of whole-array
//! operations (gather, subtract, square, sum, root, clamp, square, sum),
//! each a pass over arrays of 750 000 × D floats, and their backward
//! scatters them back; on a CPU that is as long as the network's forward
//! and backward passes together. Here each pair is read once: the two
//! descriptor images (a few hundred KB) stay in cache, and the gradient
//! is accumulated in place (per set of pairs at scale 1, scaled once the
//! hard-negative counts that divide it are known).

use anyhow::{Result, bail};
use tch::{Kind, Tensor};

use crate::loss::{
    Comparison, Correspondences, LossConfig, LossParts, NonMatchCombine, PixelPairs,
};

/// A descriptor image's values, pixel-major (`[H, W, D]`: a pixel's D
/// values side by side, one cache line for the paper's D = 3), and its
/// `[D, H, W]` size.
pub struct DescriptorValues {
    pub values: Vec<f32>,
    pub size: [usize; 3],
}

impl DescriptorValues {
    pub fn of(desc: &Tensor) -> Result<DescriptorValues> {
        let s = desc.size();
        let [d, h, w] = s.as_slice() else {
            bail!("descriptor image must be [D, H, W], got {s:?}")
        };
        let flat = desc
            .detach()
            .to_kind(Kind::Float)
            .to_device(tch::Device::Cpu)
            .permute([1, 2, 0])
            .contiguous()
            .view([-1]);
        Ok(DescriptorValues {
            values: Vec::<f32>::try_from(&flat)?,
            size: [*d as usize, *h as usize, *w as usize],
        })
    }
}

/// Sums over one set of pairs: Σ terms, the count of non-zero hinge terms.
#[derive(Default, Clone, Copy)]
struct SetSum {
    sum: f64,
    hard: usize,
    n: usize,
}

/// Which term a set of pairs contributes.
#[derive(Clone, Copy)]
enum Term {
    /// ‖f_a − f_b‖² (eq. 1).
    Match,
    /// max(0, M − ‖f_a − f_b‖)² (eq. 2), or max(0, ‖·‖ − M)² when `inverted`.
    Hinge { margin: f64, inverted: bool },
}

/// The A pixel of pair `i`.
fn a_of(pairs: &PixelPairs, i: usize) -> usize {
    (if pairs.shared_a == 0 { pairs.a[i] } else { pairs.a[i / pairs.shared_a] }) as usize
}

/// Gradient buffers of both images, pixel-major as [`DescriptorValues`].
struct Grads {
    a: Vec<f32>,
    b: Vec<f32>,
}

impl Grads {
    fn zeros(a: &[f32], b: &[f32]) -> Grads {
        Grads { a: vec![0.0; a.len()], b: vec![0.0; b.len()] }
    }
    fn clear(&mut self) {
        self.a.fill(0.0);
        self.b.fill(0.0);
    }
    /// `self *= s`.
    fn scale(&mut self, s: f64) {
        let s = s as f32;
        self.a.iter_mut().chain(self.b.iter_mut()).for_each(|x| *x *= s);
    }
    /// `self += s · other`.
    fn add_scaled(&mut self, other: &Grads, s: f64) {
        let s = s as f32;
        for (x, y) in self.a.iter_mut().zip(&other.a).chain(self.b.iter_mut().zip(&other.b)) {
            *x += s * y;
        }
    }
}

/// Both descriptor images' values (pixel-major, as [`DescriptorValues`]) and their dimension:
/// what every set of pairs is read from.
#[derive(Clone, Copy)]
struct Images<'a> {
    a: &'a [f32],
    b: &'a [f32],
    d: usize,
}

impl Images<'_> {
    /// Visits every pair of `pairs`: its term (times `weight`), and, when
    /// `grads` are given, adds `scale` × the term's gradient to them.
    fn visit(
        self,
        pairs: &PixelPairs,
        term: Term,
        weights: Option<&[f64]>,
        grads: Option<(&mut Grads, f64)>,
    ) -> SetSum {
        let (a, b) = (self.a, self.b);
        // The descriptor dimension as a constant where it is a common one: the
        // inner loops unroll (D = 3 is the paper's).
        match self.d {
            3 => visit_with(a, b, &mut [0f64; 3], pairs, term, weights, grads),
            8 => visit_with(a, b, &mut [0f64; 8], pairs, term, weights, grads),
            16 => visit_with(a, b, &mut [0f64; 16], pairs, term, weights, grads),
            d => visit_with(a, b, &mut vec![0f64; d], pairs, term, weights, grads),
        }
    }

    /// Visits one set and adds its gradient at scale 1 into `grads`.
    fn visit_into(
        self,
        pairs: &PixelPairs,
        term: Term,
        weights: Option<&[f64]>,
        grads: &mut Grads,
    ) -> SetSum {
        self.visit(pairs, term, weights, Some((grads, 1.0)))
    }
}

#[inline(always)]
fn visit_with(
    a: &[f32],
    b: &[f32],
    diff: &mut [f64],
    pairs: &PixelPairs,
    term: Term,
    weights: Option<&[f64]>,
    mut grads: Option<(&mut Grads, f64)>,
) -> SetSum {
    let mut out = SetSum { n: pairs.len(), ..SetSum::default() };
    let d = diff.len();
    for (i, &pb) in pairs.b.iter().enumerate() {
        let (pa, pb) = (a_of(pairs, i) * d, pb as usize * d);
        let (fa, fb) = (&a[pa..pa + d], &b[pb..pb + d]);
        let mut sq = 0.0;
        for ((x, &ya), &yb) in diff.iter_mut().zip(fa).zip(fb) {
            *x = ya as f64 - yb as f64;
            sq += *x * *x;
        }
        let w = weights.map_or(1.0, |w| w[i]);
        // d term / d diff, as a multiple of diff.
        let factor = match term {
            Term::Match => {
                out.sum += sq;
                2.0
            }
            Term::Hinge { margin, inverted } => {
                // As the libtorch loss: the root of Σx² floored at 1e-30.
                let dist = sq.max(1e-30).sqrt();
                let h = if inverted { dist - margin } else { margin - dist };
                if h <= 0.0 {
                    continue;
                }
                out.hard += 1;
                out.sum += w * h * h;
                // d(h²)/d diff = 2h · dh/d dist · diff / dist.
                let sign = if inverted { 1.0 } else { -1.0 };
                if sq > 1e-30 { w * 2.0 * h * sign / dist } else { 0.0 }
            }
        };
        if let Some((grads, s)) = grads.as_mut() {
            let g = *s * factor;
            for ((ga, gb), x) in
                grads.a[pa..pa + d].iter_mut().zip(&mut grads.b[pb..pb + d]).zip(diff.iter())
            {
                *ga += (g * x) as f32;
                *gb -= (g * x) as f32;
            }
        }
    }
    out
}

/// The loss's parts, its value and its gradient with respect to both
/// descriptor images, from their values alone (no libtorch: it runs on any thread).
pub struct FusedLoss {
    /// `total` is a placeholder until [`FusedLoss::into_parts`].
    pub parts: LossParts,
    pub value: f64,
    pub grad_a: Vec<f32>,
    pub grad_b: Vec<f32>,
}

impl FusedLoss {
    /// The parts with `total` a scalar whose value is the loss and whose
    /// gradient with respect to `desc_a` and `desc_b` is this one's: Σ f·g
    /// over both images, shifted by its own value.
    pub fn into_parts(self, desc_a: &Tensor, desc_b: &Tensor) -> LossParts {
        // The buffers are pixel-major, [H, W, D]: seen as [D, H, W].
        let grad = |g: &[f32], like: &Tensor| {
            let s = like.size();
            Tensor::from_slice(g)
                .view([s[1], s[2], s[0]])
                .permute([2, 0, 1])
                .to_device(like.device())
        };
        let s = (desc_a * grad(&self.grad_a, desc_a)).sum(Kind::Float)
            + (desc_b * grad(&self.grad_b, desc_b)).sum(Kind::Float);
        let mut parts = self.parts;
        parts.total = &s - s.detach() + self.value;
        parts
    }
}

/// [`crate::loss::contrastive_loss`], computed in one pass per set of pairs.
pub fn contrastive_loss_fused(
    desc_a: &Tensor,
    desc_b: &Tensor,
    corr: &Correspondences,
    comparison: Comparison,
    cfg: &LossConfig,
) -> Result<LossParts> {
    let loss = fused_loss(
        &DescriptorValues::of(desc_a)?,
        &DescriptorValues::of(desc_b)?,
        corr,
        comparison,
        cfg,
    )?;
    Ok(loss.into_parts(desc_a, desc_b))
}

/// The losses of several pairs at once, one per rayon thread: `(d_a, d_b, correspondences)` each.
pub fn contrastive_losses_fused(
    pairs: &[(&Tensor, &Tensor, &Correspondences)],
    comparison: Comparison,
    cfg: &LossConfig,
) -> Result<Vec<LossParts>> {
    use rayon::prelude::*;
    let values = pairs
        .iter()
        .map(|(a, b, corr)| Ok((DescriptorValues::of(a)?, DescriptorValues::of(b)?, *corr)))
        .collect::<Result<Vec<_>>>()?;
    let losses = values
        .par_iter()
        .map(|(a, b, corr)| fused_loss(a, b, corr, comparison, cfg))
        .collect::<Result<Vec<_>>>()?;
    Ok(losses.into_iter().zip(pairs).map(|(l, (a, b, _))| l.into_parts(a, b)).collect())
}

/// The loss of one pair from its descriptor images' values.
pub fn fused_loss(
    desc_a: &DescriptorValues,
    desc_b: &DescriptorValues,
    corr: &Correspondences,
    comparison: Comparison,
    cfg: &LossConfig,
) -> Result<FusedLoss> {
    let (a, b) = (desc_a.values.as_slice(), desc_b.values.as_slice());
    let mut grads = Grads::zeros(a, b);
    let d = desc_a.size[0];
    if desc_b.size[0] != d {
        bail!("descriptor dimensions differ: {:?} vs {:?}", desc_a.size, desc_b.size);
    }
    let images = Images { a, b, d };
    let (hw_a, hw_b) =
        ((desc_a.size[1] * desc_a.size[2]) as i64, (desc_b.size[1] * desc_b.size[2]) as i64);
    corr.matches.check("matches", hw_a, hw_b)?;
    corr.masked_non_matches.check("masked non-matches", hw_a, hw_b)?;
    corr.background_non_matches.check("background non-matches", hw_a, hw_b)?;
    corr.blind_non_matches.check("blind non-matches", hw_a, hw_b)?;
    let width_b = desc_b.size[2] as i64;
    let hn = cfg.hard_negative_scaling;
    let divisor = |s: &SetSum, scaled: bool| (if scaled { s.hard } else { s.n }).max(1) as f64;

    // Divisors depend on the hard-negative counts: a set's gradient is
    // gathered at scale 1 and scaled once they are known.
    let (parts, value) = if comparison.has_matches() {
        let weights =
            |pairs, on| crate::loss::pixel_weights_if(cfg, pairs, &corr.matches, width_b, on);
        let w_masked = weights(&corr.masked_non_matches, |w| w.masked)?;
        let w_bg = weights(&corr.background_non_matches, |w| w.background)?;
        let n_m = corr.matches.len();
        let masked_term = Term::Hinge { margin: cfg.margin_masked, inverted: false };
        let bg_term = Term::Hinge { margin: cfg.margin_background, inverted: false };
        let visit_bg = |g: &mut Grads| {
            images.visit_into(&corr.background_non_matches, bg_term, w_bg.as_deref(), g)
        };
        let match_scale = (n_m > 0).then(|| (&mut grads, cfg.match_weight / n_m as f64));
        let m = images.visit(&corr.matches, Term::Match, None, match_scale);
        let mut g_non = Grads::zeros(a, b);
        let masked = images.visit_into(
            &corr.masked_non_matches,
            masked_term,
            w_masked.as_deref(),
            &mut g_non,
        );
        let (bg, l_non) = match cfg.non_match_combine {
            // One divisor for both sets: one buffer.
            NonMatchCombine::Pooled => {
                let bg = visit_bg(&mut g_non);
                let div = if hn { masked.hard + bg.hard } else { masked.n + bg.n }.max(1) as f64;
                grads.add_scaled(&g_non, cfg.non_match_weight / div);
                (bg, (masked.sum + bg.sum) / div)
            }
            NonMatchCombine::Separate => {
                let dm = divisor(&masked, hn);
                grads.add_scaled(&g_non, cfg.non_match_weight / dm);
                g_non.clear();
                let bg = visit_bg(&mut g_non);
                let db = divisor(&bg, hn);
                grads.add_scaled(&g_non, cfg.non_match_weight / db);
                (bg, masked.sum / dm + bg.sum / db)
            }
        };
        let l_match = if n_m == 0 { 0.0 } else { m.sum / n_m as f64 };
        let (n, hard) = (masked.n + bg.n, masked.hard + bg.hard);
        let parts = LossParts {
            total: Tensor::new(),
            match_loss: l_match,
            non_match_loss: l_non,
            masked_non_match_loss: masked.sum / divisor(&masked, hn),
            background_non_match_loss: bg.sum / divisor(&bg, hn),
            blind_non_match_loss: 0.0,
            num_matches: n_m,
            num_non_matches: n,
            num_hard_negatives: hard,
            hard_negative_rate: if n == 0 { 0.0 } else { hard as f64 / n as f64 },
        };
        (parts, cfg.match_weight * l_match + cfg.non_match_weight * l_non)
    } else {
        let (margin, inverted, scaled) = crate::loss::blind_hinge(comparison, cfg);
        let blind_term = Term::Hinge { margin, inverted };
        let blind = images.visit_into(&corr.blind_non_matches, blind_term, None, &mut grads);
        let div = divisor(&blind, scaled);
        grads.scale(1.0 / div);
        let v = blind.sum / div;
        (LossParts::blind(Tensor::new(), v, blind.n, blind.hard), v)
    };
    Ok(FusedLoss { parts, value, grad_a: grads.a, grad_b: grads.b })
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::loss::{PixelWeighting, contrastive_loss};
    use rand::{Rng, SeedableRng};
    use rand_chacha::ChaCha8Rng;

    /// Random pairs on a 12×16 image: 20 matches, each with 6 masked and 6
    /// background non-matches (A shared), and 50 blind pairs.
    fn correspondences(rng: &mut ChaCha8Rng) -> Correspondences {
        let px = |rng: &mut ChaCha8Rng| rng.random_range(0..192i64);
        let a: Vec<i64> = (0..20).map(|_| px(rng)).collect();
        let matches = PixelPairs::new(a.clone(), (0..20).map(|_| px(rng)).collect());
        let masked = PixelPairs::shared(a.clone(), (0..120).map(|_| px(rng)).collect(), 6);
        let background = PixelPairs::shared(a, (0..120).map(|_| px(rng)).collect(), 6);
        let blind =
            PixelPairs::new((0..50).map(|_| px(rng)).collect(), (0..50).map(|_| px(rng)).collect());
        Correspondences {
            matches,
            masked_non_matches: masked,
            background_non_matches: background,
            blind_non_matches: blind,
        }
    }

    fn grads(desc_a: &Tensor, desc_b: &Tensor, total: &Tensor) -> (Tensor, Tensor) {
        let g = Tensor::run_backward(&[total], &[desc_a, desc_b], false, false);
        (g[0].shallow_clone(), g[1].shallow_clone())
    }

    #[test]
    fn fused_loss_has_the_libtorch_losss_value_and_gradient() {
        let _torch = crate::test_threads();
        let mut rng = ChaCha8Rng::seed_from_u64(4);
        let configs = {
            let base = LossConfig::default();
            let mut no_hn = base.clone();
            no_hn.hard_negative_scaling = false;
            no_hn.hard_negative_scaling_cross_object = false;
            let mut separate = base.clone();
            separate.non_match_combine = NonMatchCombine::Separate;
            separate.margin_background = 0.8;
            let mut weighted = base.clone();
            weighted.match_weight = 0.7;
            weighted.non_match_weight = 1.9;
            weighted.pixel_weighting =
                Some(PixelWeighting { masked: true, background: false, max_distance_px: 5.0 });
            [base, no_hn, separate, weighted]
        };
        let comparisons = [
            Comparison::SingleObjectWithinScene,
            Comparison::DifferentObject,
            Comparison::SingleObjectAcrossScene,
        ];
        let mut checked = 0;
        for cfg in &configs {
            for &comparison in &comparisons {
                // Descriptors spread about the margin, so some non-matches are hard and some not.
                let da = (Tensor::randn([3, 12, 16], (Kind::Float, tch::Device::Cpu)) * 0.3)
                    .set_requires_grad(true);
                let db = (Tensor::randn([3, 12, 16], (Kind::Float, tch::Device::Cpu)) * 0.3)
                    .set_requires_grad(true);
                let corr = correspondences(&mut rng);
                let want = contrastive_loss(&da, &db, &corr, comparison, cfg).unwrap();
                let got = contrastive_loss_fused(&da, &db, &corr, comparison, cfg).unwrap();
                let (v_want, v_got) = (want.total.double_value(&[]), got.total.double_value(&[]));
                assert!(
                    (v_want - v_got).abs() <= 1e-5 * v_want.abs().max(1e-3),
                    "{comparison:?} {cfg:?}: {v_want} against {v_got}"
                );
                assert_eq!(want.num_hard_negatives, got.num_hard_negatives);
                assert!(
                    want.num_hard_negatives > 0 && want.num_hard_negatives < want.num_non_matches,
                    "the case tests both sides of the hinge"
                );
                for (x, y) in [
                    (want.match_loss, got.match_loss),
                    (want.masked_non_match_loss, got.masked_non_match_loss),
                    (want.background_non_match_loss, got.background_non_match_loss),
                    (want.blind_non_match_loss, got.blind_non_match_loss),
                ] {
                    assert!(
                        (x - y).abs() <= 1e-5 * x.abs().max(1e-3),
                        "{comparison:?}: part {x} against {y}"
                    );
                }
                let (wa, wb) = grads(&da, &db, &want.total);
                let (ga, gb) = grads(&da, &db, &got.total);
                let scale = wa.abs().max().double_value(&[]).max(wb.abs().max().double_value(&[]));
                assert!(scale > 0.0);
                let err = (&wa - &ga)
                    .abs()
                    .max()
                    .double_value(&[])
                    .max((&wb - &gb).abs().max().double_value(&[]));
                assert!(
                    err <= 1e-5 * scale,
                    "{comparison:?} {cfg:?}: gradients differ by {err} (largest {scale})"
                );
                checked += 1;
            }
        }
        assert_eq!(checked, 12);
    }
}
