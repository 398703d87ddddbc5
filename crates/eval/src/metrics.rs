//! Per-match correspondence metrics and their summary.

use rayon::prelude::*;
use serde::{Deserialize, Serialize};

/// A dense descriptor image: `dim` floats per pixel, row-major, pixel-major.
#[derive(Debug, Clone, PartialEq)]
pub struct Descriptors {
    pub width: u32,
    pub height: u32,
    pub dim: usize,
    pub data: Vec<f32>,
}

impl Descriptors {
    pub fn new(width: u32, height: u32, dim: usize, data: Vec<f32>) -> Descriptors {
        assert_eq!(data.len(), width as usize * height as usize * dim, "descriptor buffer size");
        Descriptors { width, height, dim, data }
    }
    #[inline]
    pub fn at(&self, pixel: u32) -> &[f32] {
        let i = pixel as usize * self.dim;
        &self.data[i..i + self.dim]
    }
}

#[inline]
fn dist2(a: &[f32], b: &[f32]) -> f32 {
    a.iter().zip(b).map(|(x, y)| (x - y) * (x - y)).sum()
}

/// What evaluation knows about image B besides its descriptors.
pub struct FrameB<'a> {
    pub descriptors: &'a Descriptors,
    /// Object mask of B (true on the object), for the `_masked` metrics.
    pub mask: &'a [bool],
    /// Camera-frame 3D point of each pixel of B (None without depth), for 3D errors.
    pub points: &'a (dyn Fn(u32) -> Option<[f64; 3]> + Sync),
    /// Salts the tie-break of the best match (see [`evaluate_match`]): the caller's per-pair
    /// number, so descriptors without information pick a different pixel in each pair.
    pub tie_salt: u64,
}

/// The best match of a query: over the whole image, and on B's mask (None: empty mask).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct BestMatch {
    pub image: u32,
    pub object: Option<u32>,
}

/// One row of the per-match CSV (the authors' column names).
#[derive(Debug, Clone, Serialize, Deserialize, PartialEq)]
pub struct MatchRow {
    pub pixel_match_error_l2: f64,
    pub pixel_match_error_l1: f64,
    pub norm_diff_descriptor: f64,
    pub norm_diff_descriptor_ground_truth: f64,
    /// Metres between the 3D points at û_b and u_b (NaN where B has no depth at û_b).
    pub norm_diff_pred_3d: f64,
    pub fraction_pixels_closer_than_ground_truth: f64,
    pub pixel_match_error_l2_masked: f64,
    pub pixel_match_error_l1_masked: f64,
    pub norm_diff_descriptor_masked: f64,
    pub norm_diff_pred_3d_masked: f64,
    pub fraction_pixels_closer_than_ground_truth_masked: f64,
}

pub const CSV_COLUMNS: &[&str] = &[
    "pixel_match_error_l2",
    "pixel_match_error_l1",
    "norm_diff_descriptor",
    "norm_diff_descriptor_ground_truth",
    "norm_diff_pred_3d",
    "fraction_pixels_closer_than_ground_truth",
    "pixel_match_error_l2_masked",
    "pixel_match_error_l1_masked",
    "norm_diff_descriptor_masked",
    "norm_diff_pred_3d_masked",
    "fraction_pixels_closer_than_ground_truth_masked",
];

impl MatchRow {
    pub fn values(&self) -> [f64; 11] {
        [
            self.pixel_match_error_l2,
            self.pixel_match_error_l1,
            self.norm_diff_descriptor,
            self.norm_diff_descriptor_ground_truth,
            self.norm_diff_pred_3d,
            self.fraction_pixels_closer_than_ground_truth,
            self.pixel_match_error_l2_masked,
            self.pixel_match_error_l1_masked,
            self.norm_diff_descriptor_masked,
            self.norm_diff_pred_3d_masked,
            self.fraction_pixels_closer_than_ground_truth_masked,
        ]
    }
}

/// (l2, l1) pixel distance between pixels `p` and `b` of an image `width` wide.
fn offset(width: u32, p: u32, b: u32) -> (f64, f64) {
    let (dx, dy) =
        ((p % width) as f64 - (b % width) as f64, (p / width) as f64 - (b / width) as f64);
    (dx.hypot(dy), dx.abs() + dy.abs())
}

/// Metres between the 3D points of pixels `p` and `b` of B (NaN where either has no depth).
pub fn distance_3d(fb: &FrameB<'_>, p: u32, b: u32) -> f64 {
    match ((fb.points)(p), (fb.points)(b)) {
        (Some(x), Some(y)) => distance_m(x, y),
        _ => f64::NAN,
    }
}

/// Metres between two points.
pub fn distance_m(x: [f64; 3], y: [f64; 3]) -> f64 {
    ((x[0] - y[0]).powi(2) + (x[1] - y[1]).powi(2) + (x[2] - y[2]).powi(2)).sqrt()
}

/// Evaluate the true match (pixel `a` of A, pixel `b` of B).
///
/// Ties (pixels at exactly the same descriptor distance, which only degenerate descriptors
/// give) are not decided by pixel order: the best match is the tied pixel with the smallest
/// hash of (salt, a, pixel), a pseudo-random pick among them, and a tie with the truth counts
/// half towards the fraction of pixels closer (the truth's mid-rank). Otherwise constant
/// descriptors would score the top-left pixel every time and a fraction closer of 0, the
/// oracle's; this way they score as chance does.
pub fn evaluate_match(da: &Descriptors, a: u32, fb: &FrameB<'_>, b: u32) -> MatchRow {
    evaluate_match_at(da, a, fb, b).0
}

/// [`evaluate_match`] and the pixels it picked.
pub fn evaluate_match_at(
    da: &Descriptors,
    a: u32,
    fb: &FrameB<'_>,
    b: u32,
) -> (MatchRow, BestMatch) {
    let d = fb.descriptors;
    let query = da.at(a);
    let truth = dist2(query, d.at(b));
    let n = d.width * d.height;
    let salt = don_geometry::rng::mix_seed(fb.tie_salt, a as u64);
    let tie = |p: u32| don_geometry::rng::mix_seed(salt, p as u64);
    // One pass: best overall, best on mask, and the counts (in halves) of closer pixels.
    let (mut best, mut best_d, mut best_t) = (0u32, f32::INFINITY, u64::MAX);
    let (mut best_m, mut best_md, mut best_mt) = (u32::MAX, f32::INFINITY, u64::MAX);
    let (mut closer, mut closer_m, mut on_mask) = (0u64, 0u64, 0u64);
    for p in 0..n {
        let x = dist2(query, d.at(p));
        let t = if x == best_d || x == best_md { tie(p) } else { u64::MAX };
        if x < best_d || (x == best_d && t < best_t) {
            (best_d, best, best_t) = (x, p, if x < best_d { tie(p) } else { t });
        }
        let half = if x < truth {
            2
        } else if x == truth && p != b {
            1
        } else {
            0
        };
        closer += half;
        if fb.mask[p as usize] {
            on_mask += 1;
            if x < best_md || (x == best_md && t < best_mt) {
                (best_md, best_m, best_mt) = (x, p, if x < best_md { tie(p) } else { t });
            }
            closer_m += half;
        }
    }
    let l2 = |p: u32| offset(d.width, p, b).0;
    let l1 = |p: u32| offset(d.width, p, b).1;
    let d3 = |p: u32| distance_3d(fb, p, b);
    let has_mask = best_m != u32::MAX;
    let row = MatchRow {
        pixel_match_error_l2: l2(best),
        pixel_match_error_l1: l1(best),
        norm_diff_descriptor: (best_d as f64).sqrt(),
        norm_diff_descriptor_ground_truth: (truth as f64).sqrt(),
        norm_diff_pred_3d: d3(best),
        fraction_pixels_closer_than_ground_truth: closer as f64 / (2 * n as u64) as f64,
        pixel_match_error_l2_masked: if has_mask { l2(best_m) } else { f64::NAN },
        pixel_match_error_l1_masked: if has_mask { l1(best_m) } else { f64::NAN },
        norm_diff_descriptor_masked: if has_mask { (best_md as f64).sqrt() } else { f64::NAN },
        norm_diff_pred_3d_masked: if has_mask { d3(best_m) } else { f64::NAN },
        fraction_pixels_closer_than_ground_truth_masked: if on_mask > 0 {
            closer_m as f64 / (2 * on_mask) as f64
        } else {
            f64::NAN
        },
    };
    (row, BestMatch { image: best, object: has_mask.then_some(best_m) })
}

/// The best match of `query` among `candidates` (pixels of B), ties broken as in
/// [`evaluate_match`] by the hash of (`salt`, `a`, pixel); None when there are no candidates.
pub fn best_among(
    query: &[f32],
    d: &Descriptors,
    candidates: &[u32],
    salt: u64,
    a: u32,
) -> Option<u32> {
    let salt = don_geometry::rng::mix_seed(salt, a as u64);
    let key = |p: u32| (dist2(query, d.at(p)), don_geometry::rng::mix_seed(salt, p as u64));
    candidates
        .iter()
        .copied()
        .map(|p| (key(p), p))
        .min_by(|(x, _), (y, _)| x.0.total_cmp(&y.0).then(x.1.cmp(&y.1)))
        .map(|(_, p)| p)
}

/// What chance scores on the true match (pixel `a` of A, pixel `b` of B):
/// the row of a "best match" drawn uniformly at random, over the whole image
/// for the unmasked columns and over B's mask (`on_mask`, its pixels) for the
/// `_masked` ones; the same pixel, error, descriptor-distance and 3D-error
/// formulas as [`evaluate_match`].
///
/// The fraction of pixels closer than the truth does not depend on the pick:
/// its chance value is that of uninformative descriptors, under which the
/// truth's rank among the n candidate pixels is uniform, so the fraction is
/// k / n with k drawn uniformly from 0..n (n = this row's image or mask
/// size), uniform on [0, 1) up to 1/n. `below(n)` draws uniformly from 0..n.
///
/// Returns the row and the pixels it picked.
pub fn chance_match_at(
    da: &Descriptors,
    a: u32,
    fb: &FrameB<'_>,
    b: u32,
    on_mask: &[u32],
    below: &mut dyn FnMut(usize) -> usize,
) -> (MatchRow, BestMatch) {
    let d = fb.descriptors;
    let n = (d.width * d.height) as usize;
    let query = da.at(a);
    let desc = |p: u32| (dist2(query, d.at(p)) as f64).sqrt();
    let r = below(n) as u32;
    let rank = below(n);
    let (l2, l1) = offset(d.width, r, b);
    let mut row = MatchRow {
        pixel_match_error_l2: l2,
        pixel_match_error_l1: l1,
        norm_diff_descriptor: desc(r),
        norm_diff_descriptor_ground_truth: desc(b),
        norm_diff_pred_3d: distance_3d(fb, r, b),
        fraction_pixels_closer_than_ground_truth: rank as f64 / n as f64,
        pixel_match_error_l2_masked: f64::NAN,
        pixel_match_error_l1_masked: f64::NAN,
        norm_diff_descriptor_masked: f64::NAN,
        norm_diff_pred_3d_masked: f64::NAN,
        fraction_pixels_closer_than_ground_truth_masked: f64::NAN,
    };
    let mut picked = BestMatch { image: r, object: None };
    if !on_mask.is_empty() {
        let rm = on_mask[below(on_mask.len())];
        let rank_m = below(on_mask.len());
        (row.pixel_match_error_l2_masked, row.pixel_match_error_l1_masked) = offset(d.width, rm, b);
        row.norm_diff_descriptor_masked = desc(rm);
        row.norm_diff_pred_3d_masked = distance_3d(fb, rm, b);
        row.fraction_pixels_closer_than_ground_truth_masked = rank_m as f64 / on_mask.len() as f64;
        picked.object = Some(rm);
    }
    (row, picked)
}

/// Evaluate many matches of one pair in parallel.
pub fn evaluate_pair(da: &Descriptors, fb: &FrameB<'_>, matches: &[(u32, u32)]) -> Vec<MatchRow> {
    matches.par_iter().map(|&(a, b)| evaluate_match(da, a, fb, b)).collect()
}

/// CSV text: a header with [`CSV_COLUMNS`] (after any `extra` columns) and one row per match.
pub fn to_csv(rows: &[(Vec<String>, MatchRow)], extra: &[&str]) -> String {
    let mut s = extra.iter().chain(CSV_COLUMNS).copied().collect::<Vec<_>>().join(",");
    s.push('\n');
    for (ex, r) in rows {
        let mut cells: Vec<String> = ex.clone();
        cells.extend(
            r.values().iter().map(|v| if v.is_nan() { String::new() } else { format!("{v}") }),
        );
        s.push_str(&cells.join(","));
        s.push('\n');
    }
    s
}

/// Normalised-pixel-error thresholds reported in summaries (13%: the paper's headline).
pub const THRESHOLDS: &[f64] = &[0.01, 0.02, 0.05, 0.10, 0.13, 0.20, 0.30];

#[derive(Debug, Clone, Serialize, Deserialize, PartialEq)]
pub struct Summary {
    pub matches: usize,
    pub image_diagonal_px: f64,
    pub median_pixel_match_error_l2: f64,
    pub median_pixel_match_error_l2_masked: f64,
    pub median_norm_diff_pred_3d: f64,
    pub median_norm_diff_descriptor: f64,
    pub median_fraction_pixels_closer_than_ground_truth: f64,
    pub median_fraction_pixels_closer_than_ground_truth_masked: f64,
    /// (threshold, fraction of matches with l2 / diagonal below it)
    pub fraction_below_normalised_error: Vec<(f64, f64)>,
    pub fraction_below_normalised_error_masked: Vec<(f64, f64)>,
    /// ∫₀ᵀ (1 − CDF(e)) de / T of the 3D error (lower is better), T = `area_limit_m`.
    pub area_above_3d_error_cdf: f64,
    /// The same for the best match on the mask.
    pub area_above_3d_error_cdf_masked: f64,
    pub area_limit_m: f64,
}

/// Median of the finite values (NaN if none).
pub fn median(values: impl IntoIterator<Item = f64>) -> f64 {
    let mut v: Vec<f64> = values.into_iter().filter(|x| x.is_finite()).collect();
    if v.is_empty() {
        return f64::NAN;
    }
    v.sort_by(f64::total_cmp);
    let n = v.len();
    if n % 2 == 1 { v[n / 2] } else { (v[n / 2 - 1] + v[n / 2]) / 2.0 }
}

/// Fraction of values below `t` (NaN counts as not below).
pub fn fraction_below(values: &[f64], t: f64) -> f64 {
    if values.is_empty() {
        return f64::NAN;
    }
    values.iter().filter(|x| **x < t).count() as f64 / values.len() as f64
}

/// Normalised area above the empirical CDF on [0, limit]: the mean of
/// min(e, limit) / limit, with missing values counted as `limit`.
pub fn area_above_cdf(values: &[f64], limit: f64) -> f64 {
    if values.is_empty() {
        return f64::NAN;
    }
    values.iter().map(|e| if e.is_finite() { e.min(limit) / limit } else { 1.0 }).sum::<f64>()
        / values.len() as f64
}

pub fn summarize(rows: &[MatchRow], width: u32, height: u32, area_limit_m: f64) -> Summary {
    let diag = (width as f64).hypot(height as f64);
    let col = |f: fn(&MatchRow) -> f64| rows.iter().map(f).collect::<Vec<f64>>();
    let norm: Vec<f64> = col(|r| r.pixel_match_error_l2).iter().map(|e| e / diag).collect();
    let norm_m: Vec<f64> =
        col(|r| r.pixel_match_error_l2_masked).iter().map(|e| e / diag).collect();
    Summary {
        matches: rows.len(),
        image_diagonal_px: diag,
        median_pixel_match_error_l2: median(col(|r| r.pixel_match_error_l2)),
        median_pixel_match_error_l2_masked: median(col(|r| r.pixel_match_error_l2_masked)),
        median_norm_diff_pred_3d: median(col(|r| r.norm_diff_pred_3d)),
        median_norm_diff_descriptor: median(col(|r| r.norm_diff_descriptor)),
        median_fraction_pixels_closer_than_ground_truth: median(col(|r| {
            r.fraction_pixels_closer_than_ground_truth
        })),
        median_fraction_pixels_closer_than_ground_truth_masked: median(col(|r| {
            r.fraction_pixels_closer_than_ground_truth_masked
        })),
        fraction_below_normalised_error: THRESHOLDS
            .iter()
            .map(|&t| (t, fraction_below(&norm, t)))
            .collect(),
        fraction_below_normalised_error_masked: THRESHOLDS
            .iter()
            .map(|&t| (t, fraction_below(&norm_m, t)))
            .collect(),
        area_above_3d_error_cdf: area_above_cdf(&col(|r| r.norm_diff_pred_3d), area_limit_m),
        area_above_3d_error_cdf_masked: area_above_cdf(
            &col(|r| r.norm_diff_pred_3d_masked),
            area_limit_m,
        ),
        area_limit_m,
    }
}

/// Points (x, y) of the empirical CDF of the finite values, for plotting.
pub fn cdf(values: &[f64]) -> Vec<(f64, f64)> {
    let mut v: Vec<f64> = values.iter().copied().filter(|x| x.is_finite()).collect();
    v.sort_by(f64::total_cmp);
    let n = values.len().max(1) as f64;
    v.iter().enumerate().map(|(i, x)| (*x, (i + 1) as f64 / n)).collect()
}
