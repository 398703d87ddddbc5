//! Pixel matches between two frames through depth and poses, and
//! non-matches for each match (paper §3.1, Fig. 1c–f).
//!
//! A pixel u_a with depth z_a is lifted to the camera frame of A, moved to
//! B's frame by `world_to_b · a_to_world`, and projected into B. It is a
//! match if it lands inside B where B's depth, interpolated at the exact
//! sub-pixel spot, agrees with the reprojected depth within the tolerance
//! (3 mm, as the authors), and none of the four pixels around it is an
//! occluder (1 cm in front): a surface in front means it is hidden in B; no
//! depth means it cannot be confirmed. The match is the nearest pixel. The
//! authors' code truncates the coordinate, reads one pixel and accepts any
//! surface behind; that lets matches land on another surface.

use crate::rng::SplitMix64;
use rayon::prelude::*;
use don_geometry::camera::{Intrinsics, Pose};
use don_geometry::image::{DepthImage, MaskImage};

/// One frame as the search sees it.
#[derive(Clone, Copy)]
pub struct View<'a> {
    pub k: &'a Intrinsics,
    pub camera_to_world: &'a Pose,
    /// Metres, 0 = no depth. For training: depth rendered from the reconstruction.
    pub depth: &'a DepthImage,
}

#[derive(Debug, Clone, Copy)]
pub struct MatchParams {
    /// Pixels of A tried (the authors: 10 000).
    pub attempts: usize,
    /// Largest |depth_B − reprojected depth| of a match, metres.
    pub depth_tolerance_m: f32,
    /// A pixel around the reprojection this much in front of the point marks
    /// it as possibly occluded, metres.
    pub occluder_margin_m: f32,
    /// Stay this many pixels away from depth edges: no pixel within it (in A
    /// around u_a; in B around the reprojection) may lack depth or jump by
    /// more than `occluder_margin_m`. Reconstructed depth is least reliable at
    /// silhouettes, where a sub-pixel error moves a match onto another surface.
    /// 0: only the four pixels interpolated in B are checked.
    pub edge_margin_px: u32,
}

impl Default for MatchParams {
    fn default() -> Self {
        MatchParams { attempts: 10_000, depth_tolerance_m: 0.003, occluder_margin_m: 0.01, edge_margin_px: 1 }
    }
}

/// A pixel of A and the pixel of B showing the same surface point.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Match {
    pub a: u32,
    pub b: u32,
}

/// One pixel: its row-major index and coordinates, packed for one cache line read.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Px {
    pub index: u32,
    pub x: u16,
    pub y: u16,
}

/// A set of pixels, for fast uniform draws.
#[derive(Debug, Clone, Default)]
pub struct PixelSet {
    pub pixels: Vec<Px>,
}

impl PixelSet {
    /// Pixels where `keep(mask value)` holds.
    pub fn from_mask(mask: &MaskImage, keep: impl Fn(u16) -> bool) -> PixelSet {
        let w = mask.width as usize;
        let pixels = mask.data.iter().enumerate().filter(|(_, m)| keep(**m)).map(|(i, _)| Px { index: i as u32, x: (i % w) as u16, y: (i / w) as u16 }).collect();
        PixelSet { pixels }
    }
    /// Every pixel of a width × height image.
    pub fn whole(width: u32, height: u32) -> PixelSet {
        let pixels = (0..height).flat_map(|y| (0..width).map(move |x| Px { index: y * width + x, x: x as u16, y: y as u16 })).collect();
        PixelSet { pixels }
    }
    pub fn len(&self) -> usize {
        self.pixels.len()
    }
    pub fn is_empty(&self) -> bool {
        self.pixels.is_empty()
    }
}

/// Where non-matches are drawn in B: the object (mask B > 0) and the rest.
/// The background is drawn by rejection against a bit mask (38 KB at
/// 640×480, cache-resident) when it is most of the image, from a list otherwise.
#[derive(Debug, Clone)]
pub struct Regions {
    pub width: u32,
    pub height: u32,
    pub object: PixelSet,
    object_bits: Vec<u64>,
    background_list: Option<PixelSet>,
}

impl Regions {
    pub fn from_mask(mask: &MaskImage) -> Regions {
        let object = PixelSet::from_mask(mask, |m| m > 0);
        let mut object_bits = vec![0u64; mask.data.len().div_ceil(64)];
        for p in &object.pixels {
            object_bits[p.index as usize / 64] |= 1 << (p.index % 64);
        }
        let background_len = mask.data.len() - object.len();
        let background_list = (background_len * 4 < mask.data.len()).then(|| PixelSet::from_mask(mask, |m| m == 0));
        Regions { width: mask.width, height: mask.height, object, object_bits, background_list }
    }
    fn is_object(&self, index: u32) -> bool {
        self.object_bits[index as usize / 64] >> (index % 64) & 1 == 1
    }
    fn background_is_empty(&self) -> bool {
        self.object.len() == (self.width * self.height) as usize
    }
    #[inline]
    fn draw_background(&self, rng: &mut SplitMix64) -> Px {
        if let Some(list) = &self.background_list {
            return list.pixels[rng.below(list.len())];
        }
        loop {
            let r = rng.next_u64();
            let x = ((r >> 32) * self.width as u64 >> 32) as u32;
            let y = ((r & 0xffff_ffff) * self.height as u64 >> 32) as u32;
            let index = y * self.width + x;
            if !self.is_object(index) {
                return Px { index, x: x as u16, y: y as u16 };
            }
        }
    }
}

/// Attempts per parallel chunk of [`find_matches`]: each chunk draws from
/// its own stream (derived from one draw of the caller's generator and the
/// chunk's number), so the matches do not depend on the thread count.
const ATTEMPTS_PER_CHUNK: usize = 2048;

/// The generator of chunk `i` of a call whose base draw was `base`.
fn chunk_rng(base: u64, i: usize) -> SplitMix64 {
    SplitMix64::new(SplitMix64::new(base ^ (i as u64).wrapping_mul(0xD1B5_4A32_D192_ED03)).next_u64())
}

/// Draw `params.attempts` pixels of A from `from` (with replacement) and keep
/// those that have a match in B. Chunks of attempts run in parallel (rayon);
/// the result is the chunks' matches in chunk order.
pub fn find_matches(a: View<'_>, b: View<'_>, from: &PixelSet, params: &MatchParams, rng: &mut SplitMix64) -> Vec<Match> {
    let base = rng.next_u64();
    if from.is_empty() {
        return Vec::new();
    }
    let chunks = params.attempts.div_ceil(ATTEMPTS_PER_CHUNK);
    let parts: Vec<Vec<Match>> = (0..chunks)
        .into_par_iter()
        .map(|i| {
            let n = ATTEMPTS_PER_CHUNK.min(params.attempts - i * ATTEMPTS_PER_CHUNK);
            find_matches_chunk(a, b, from, params, n, &mut chunk_rng(base, i))
        })
        .collect();
    parts.concat()
}

fn find_matches_chunk(a: View<'_>, b: View<'_>, from: &PixelSet, params: &MatchParams, attempts: usize, rng: &mut SplitMix64) -> Vec<Match> {
    let mut out = Vec::with_capacity(attempts / 2 + 1);
    let a_to_b = b.camera_to_world.inverse() * a.camera_to_world;
    let r = a_to_b.rotation.to_rotation_matrix().into_inner().cast::<f32>();
    let t = a_to_b.translation.vector.cast::<f32>();
    let (ka, kb) = (a.k, b.k);
    let (ifx, ify, acx, acy) = ((1.0 / ka.fx) as f32, (1.0 / ka.fy) as f32, ka.cx as f32, ka.cy as f32);
    let (bfx, bfy, bcx, bcy) = (kb.fx as f32, kb.fy as f32, kb.cx as f32, kb.cy as f32);
    let (bw, bh) = (kb.width as i64, kb.height as i64);
    let tol = params.depth_tolerance_m;
    let occluder = params.occluder_margin_m;
    let margin = params.edge_margin_px as i64;
    // Draw all attempts first and visit them in pixel order (a counting sort
    // by 1024-pixel bucket): reads of both depth images then walk memory
    // nearly in order instead of jumping across megabytes.
    let draws = bucketed_draws(from.len(), attempts, rng);
    for j in draws {
        let px = from.pixels[j as usize];
        let idx = px.index;
        let z = a.depth.data[idx as usize];
        if z <= 0.0 {
            continue;
        }
        let (u, v) = (px.x as f32, px.y as f32);
        let (x, y) = ((u - acx) * ifx * z, (v - acy) * ify * z);
        let xb = r[(0, 0)] * x + r[(0, 1)] * y + r[(0, 2)] * z + t.x;
        let yb = r[(1, 0)] * x + r[(1, 1)] * y + r[(1, 2)] * z + t.y;
        let zb = r[(2, 0)] * x + r[(2, 1)] * y + r[(2, 2)] * z + t.z;
        if zb <= 0.0 {
            continue;
        }
        let iz = 1.0 / zb;
        let (fu, fv) = (bfx * xb * iz + bcx, bfy * yb * iz + bcy);
        // Non-negative, so truncation is floor (`floor` is a libm call on
        // baseline x86-64, dearer than the rest of the projection).
        if !(fu >= 0.0 && fv >= 0.0) {
            continue;
        }
        let (u0, v0) = (fu as i64, fv as i64);
        if u0 + 1 >= bw || v0 + 1 >= bh {
            continue;
        }
        // The depth B sees at the exact sub-pixel spot, interpolated from the
        // four surrounding pixels, all of which must have depth and none of
        // which may be an occluder: near a silhouette the nearest pixel can
        // show the background at the right depth while the point itself is
        // hidden by a hair.
        let i00 = (v0 * bw + u0) as usize;
        let d = [b.depth.data[i00], b.depth.data[i00 + 1], b.depth.data[i00 + bw as usize], b.depth.data[i00 + bw as usize + 1]];
        if d.iter().any(|&x| x <= 0.0 || x < zb - occluder) {
            continue;
        }
        if margin > 1 && near_edge(b.depth, u0 - margin + 1, v0 - margin + 1, u0 + margin, v0 + margin, zb, occluder) {
            continue;
        }
        let (du, dv) = (fu - u0 as f32, fv - v0 as f32);
        let seen = (d[0] * (1.0 - du) + d[1] * du) * (1.0 - dv) + (d[2] * (1.0 - du) + d[3] * du) * dv;
        if (seen - zb).abs() > tol {
            continue;
        }
        // Last, as it is the dearest test and most candidates fail earlier ones.
        if margin > 0 && near_edge(a.depth, px.x as i64 - margin, px.y as i64 - margin, px.x as i64 + margin, px.y as i64 + margin, z, occluder) {
            continue;
        }
        let (ub, vb) = ((fu + 0.5) as i64, (fv + 0.5) as i64);
        let bi = (vb * bw + ub) as usize;
        out.push(Match { a: idx, b: bi as u32 });
    }
    out
}

/// Whether any pixel of the window (clipped to the image) lacks depth or differs from `z` by more than `jump`.
#[inline]
fn near_edge(depth: &DepthImage, x0: i64, y0: i64, x1: i64, y1: i64, z: f32, jump: f32) -> bool {
    let (w, h) = (depth.width as i64, depth.height as i64);
    for y in y0.max(0)..=y1.min(h - 1) {
        let row = &depth.data[(y * w) as usize..((y + 1) * w) as usize];
        for &d in &row[x0.max(0) as usize..=x1.min(w - 1) as usize] {
            if d <= 0.0 || (d - z).abs() > jump {
                return true;
            }
        }
    }
    false
}

/// `n` uniform draws from 0..len, ordered by bucket of 1024.
fn bucketed_draws(len: usize, n: usize, rng: &mut SplitMix64) -> Vec<u32> {
    let buckets = len.div_ceil(1024);
    let raw: Vec<u32> = (0..n).map(|_| rng.below(len) as u32).collect();
    let mut start = vec![0usize; buckets + 1];
    for &j in &raw {
        start[(j >> 10) as usize + 1] += 1;
    }
    for b in 0..buckets {
        start[b + 1] += start[b];
    }
    let mut out = vec![0u32; n];
    for &j in &raw {
        let b = (j >> 10) as usize;
        out[start[b]] = j;
        start[b] += 1;
    }
    out
}

#[derive(Debug, Clone, Copy)]
pub struct NonMatchParams {
    /// Non-matches per match (the authors: 150).
    pub per_match: usize,
    /// Share of them drawn on the object (mask B); the rest on the background.
    pub on_object: f64,
    /// No non-match closer than this to the true match, pixels.
    pub min_distance_px: f32,
}

impl Default for NonMatchParams {
    fn default() -> Self {
        NonMatchParams { per_match: 150, on_object: 0.5, min_distance_px: 5.0 }
    }
}

/// Non-matches as pixel pairs (a pixel of A, a pixel of B), grouped by where in B they were drawn.
#[derive(Debug, Clone, Default)]
pub struct NonMatches {
    /// Drawn on the object of B (mask B > 0).
    pub object: NonMatchSet,
    /// Drawn elsewhere in B.
    pub background: NonMatchSet,
}

/// One region's non-matches: `b[i]` goes with the A pixel of its match.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct NonMatchSet {
    /// Pixels of B.
    pub b: Vec<u32>,
    /// `None` when every match got exactly `per_match` non-matches, in match
    /// order: `b[i]` goes with `matches[i / per_match].a` (the loss then
    /// reads each match's descriptor once). Otherwise the A pixel of each.
    pub a: Option<Vec<u32>>,
    pub per_match: usize,
}

impl NonMatchSet {
    pub fn len(&self) -> usize {
        self.b.len()
    }
    pub fn is_empty(&self) -> bool {
        self.b.is_empty()
    }
    /// The A pixel of every non-match.
    pub fn a_pixels(&self, matches: &[Match]) -> Vec<u32> {
        match &self.a {
            Some(a) => a.clone(),
            None => matches.iter().flat_map(|m| std::iter::repeat_n(m.a, self.per_match)).collect(),
        }
    }
}

impl NonMatches {
    pub fn len(&self) -> usize {
        self.object.len() + self.background.len()
    }
    pub fn is_empty(&self) -> bool {
        self.len() == 0
    }
}

/// Matches per parallel chunk of [`sample_non_matches`] (own stream each, as
/// in [`find_matches`]).
const MATCHES_PER_CHUNK: usize = 256;

/// For each match, `per_match` pixels of B that are not its match: drawn
/// uniformly from the object and the background of `regions` (an empty one
/// falls back to the other), at least `min_distance_px` from the true match
/// (redrawn otherwise). Chunks of matches run in parallel (rayon), each
/// writing its own stretch of the output.
pub fn sample_non_matches(matches: &[Match], regions: &Regions, params: &NonMatchParams, rng: &mut SplitMix64) -> NonMatches {
    let base = rng.next_u64();
    let n_obj = ((params.per_match as f64) * params.on_object).round() as usize;
    let n_bg = params.per_match - n_obj;
    let (no_object, no_background) = (regions.object.is_empty(), regions.background_is_empty());
    if no_object && no_background {
        return NonMatches::default();
    }
    let d2 = params.min_distance_px * params.min_distance_px;
    let w = regions.width;
    let draw = |on_object: bool, rng: &mut SplitMix64| -> Px {
        if (on_object && !no_object) || no_background { regions.object.pixels[rng.below(regions.object.len())] } else { regions.draw_background(rng) }
    };
    // Every match gets a slot of `count` pixels per region; a slot's unused
    // tail (a region entirely near the match, after a few redraws) holds
    // NONE and is squeezed out below.
    const NONE: u32 = u32::MAX;
    let fill = |on_object: bool, count: usize, out: &mut [u32]| {
        out.par_chunks_mut(MATCHES_PER_CHUNK * count.max(1)).enumerate().for_each(|(ci, chunk)| {
            let mut rng = chunk_rng(base ^ u64::from(on_object), ci);
            let ms = &matches[ci * MATCHES_PER_CHUNK..];
            for (m, slot) in ms.iter().zip(chunk.chunks_mut(count)) {
                let (mx, my) = ((m.b % w) as f32, (m.b / w) as f32);
                let mut k = 0;
                for _ in 0..count {
                    for _ in 0..8 {
                        let p = draw(on_object, &mut rng);
                        let (dx, dy) = (p.x as f32 - mx, p.y as f32 - my);
                        if dx * dx + dy * dy >= d2 {
                            slot[k] = p.index;
                            k += 1;
                            break;
                        }
                    }
                }
                slot[k..].fill(NONE);
            }
        });
    };
    let set = |on_object: bool, count: usize| -> NonMatchSet {
        let mut b = vec![0u32; matches.len() * count];
        fill(on_object, count, &mut b);
        if !b.contains(&NONE) {
            return NonMatchSet { b, a: None, per_match: count };
        }
        let a = matches.iter().flat_map(|m| std::iter::repeat_n(m.a, count));
        let (a, b) = a.zip(b).filter(|(_, b)| *b != NONE).unzip();
        NonMatchSet { b, a: Some(a), per_match: count }
    };
    NonMatches { object: set(true, n_obj), background: set(false, n_bg) }
}
