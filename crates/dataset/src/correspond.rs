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
use don_geometry::camera::{Intrinsics, Pose};
use don_geometry::image::{DepthImage, MaskImage};
use rayon::prelude::*;
use std::sync::OnceLock;
use std::sync::atomic::{AtomicUsize, Ordering};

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
        MatchParams {
            attempts: 10_000,
            depth_tolerance_m: 0.003,
            occluder_margin_m: 0.01,
            edge_margin_px: 1,
        }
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

/// A set of pixels, for fast uniform draws: a list, or a whole image,
/// which needs none (its pixel j is pixel j; the list would be 2.4 MB at
/// 640×480, built for every pair and read by every draw).
#[derive(Debug, Clone, Default)]
pub struct PixelSet {
    pixels: Vec<Px>,
    /// Width and height, when the set is a whole image.
    whole: Option<(u32, u32)>,
}

impl PixelSet {
    /// Pixels where `keep(mask value)` holds.
    pub fn from_mask(mask: &MaskImage, keep: impl Fn(u16) -> bool) -> PixelSet {
        let w = mask.width as usize;
        let pixels = mask
            .data
            .iter()
            .enumerate()
            .filter(|(_, m)| keep(**m))
            .map(|(i, _)| Px { index: i as u32, x: (i % w) as u16, y: (i / w) as u16 })
            .collect();
        PixelSet { pixels, whole: None }
    }
    /// Every pixel of a width × height image.
    pub fn whole(width: u32, height: u32) -> PixelSet {
        PixelSet { pixels: Vec::new(), whole: Some((width, height)) }
    }
    pub fn len(&self) -> usize {
        match self.whole {
            Some((w, h)) => (w * h) as usize,
            None => self.pixels.len(),
        }
    }
    pub fn is_empty(&self) -> bool {
        self.len() == 0
    }
    /// The set's pixel `j`, for j in 0..len().
    #[inline]
    pub fn get(&self, j: usize) -> Px {
        match self.whole {
            Some((w, h)) => {
                assert!(j < (w * h) as usize, "pixel {j} of a {w}×{h} image");
                let j = j as u32;
                Px { index: j, x: (j % w) as u16, y: (j / w) as u16 }
            }
            None => self.pixels[j],
        }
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
        let background_list =
            (background_len * 4 < mask.data.len()).then(|| PixelSet::from_mask(mask, |m| m == 0));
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
            return list.get(rng.below(list.len()));
        }
        loop {
            let r = rng.next_u64();
            let x = (((r >> 32) * self.width as u64) >> 32) as u32;
            let y = (((r & 0xffff_ffff) * self.height as u64) >> 32) as u32;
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
const ATTEMPTS_PER_CHUNK: usize = 512;

/// The generator of chunk `i` of a call whose base draw was `base`.
fn chunk_rng(base: u64, i: usize) -> SplitMix64 {
    SplitMix64::new(
        SplitMix64::new(base ^ (i as u64).wrapping_mul(0xD1B5_4A32_D192_ED03)).next_u64(),
    )
}

/// Draw `params.attempts` pixels of A from `from` (with replacement) and keep
/// those that have a match in B. Chunks of attempts run in parallel (claimed
/// by the caller and pool threads); the result is the chunks' matches in
/// chunk order.
pub fn find_matches(
    a: View<'_>,
    b: View<'_>,
    from: &PixelSet,
    params: &MatchParams,
    rng: &mut SplitMix64,
) -> Vec<Match> {
    let base = rng.next_u64();
    if from.is_empty() {
        return Vec::new();
    }
    let chunks = params.attempts.div_ceil(ATTEMPTS_PER_CHUNK);
    let parts = claim_in_parallel(chunks, |i| {
        let n = ATTEMPTS_PER_CHUNK.min(params.attempts - i * ATTEMPTS_PER_CHUNK);
        find_matches_chunk(a, b, from, params, n, &mut chunk_rng(base, i))
    });
    parts.concat()
}

/// `[f(0), …, f(n − 1)]`, computed by the calling thread and whichever pool
/// threads join in. Chunks are claimed one at a time from a shared counter,
/// so a helper that wakes late takes only what is left, and the caller waits
/// at most for the chunks in flight. (With rayon's split-in-halves join, a
/// late helper can steal half the work and leave the caller asleep; the
/// wake-up alone cost about 0.1 ms on the 2-core VM, a third of a search.)
fn claim_in_parallel<T: Send + Sync>(n: usize, f: impl Fn(usize) -> T + Sync) -> Vec<T> {
    let next = AtomicUsize::new(0);
    let slots: Vec<OnceLock<T>> = (0..n).map(|_| OnceLock::new()).collect();
    let work = || {
        loop {
            let i = next.fetch_add(1, Ordering::Relaxed);
            if i >= n {
                break;
            }
            let _ = slots[i].set(f(i));
        }
    };
    rayon::in_place_scope(|s| {
        for _ in 1..rayon::current_num_threads().min(n) {
            s.spawn(|_| work());
        }
        work();
    });
    slots.into_iter().map(|s| s.into_inner().expect("every chunk is claimed once")).collect()
}

/// One chunk: `attempts` draws, sorted by pixel, then three passes over them.
/// The search waits on memory more than on arithmetic, so it is laid out for
/// the caches: reads walk the images nearly in order and are prefetched a
/// few elements ahead.
fn find_matches_chunk(
    a: View<'_>,
    b: View<'_>,
    from: &PixelSet,
    params: &MatchParams,
    attempts: usize,
    rng: &mut SplitMix64,
) -> Vec<Match> {
    // Draw all attempts first and visit them in pixel order: reads of both
    // depth images then walk memory nearly in order instead of jumping
    // across megabytes.
    let draws = bucketed_draws(from.len(), attempts, rng);
    let mut candidates = project_draws(&Projection::new(a, b), a, from, &draws);
    keep_agreeing(&mut candidates, b, params);
    clear_of_edges(&candidates, a, b, params)
}

/// A's pixels lifted, moved into B's camera frame and projected into B, in f32.
struct Projection {
    /// A's camera frame to B's.
    r: nalgebra::Matrix3<f32>,
    t: nalgebra::Vector3<f32>,
    /// A's inverse focal lengths and principal point.
    ifx: f32,
    ify: f32,
    acx: f32,
    acy: f32,
    /// B's focal lengths and principal point.
    bfx: f32,
    bfy: f32,
    bcx: f32,
    bcy: f32,
    /// B's last column and row: a projection below them has a pixel to its right and below.
    ulim: f32,
    vlim: f32,
}

impl Projection {
    fn new(a: View<'_>, b: View<'_>) -> Projection {
        let a_to_b = b.camera_to_world.inverse() * a.camera_to_world;
        let (ka, kb) = (a.k, b.k);
        let (bw, bh) = (b.depth.width as usize, b.depth.height as usize);
        Projection {
            r: a_to_b.rotation.to_rotation_matrix().into_inner().cast::<f32>(),
            t: a_to_b.translation.vector.cast::<f32>(),
            ifx: (1.0 / ka.fx) as f32,
            ify: (1.0 / ka.fy) as f32,
            acx: ka.cx as f32,
            acy: ka.cy as f32,
            bfx: kb.fx as f32,
            bfy: kb.fy as f32,
            bcx: kb.cx as f32,
            bcy: kb.cy as f32,
            ulim: (bw - 1) as f32,
            vlim: (bh - 1) as f32,
        }
    }
}

/// Pass 1: lift each drawn pixel and project it into B; keep those landing
/// inside B with a pixel to the right and below (the four pass 2 reads).
/// Branch-free (every slot written, the count advanced past kept ones):
/// over the whole image, whether a pixel lands in B is a coin flip to the
/// branch predictor.
#[inline]
fn project_draws(p: &Projection, a: View<'_>, from: &PixelSet, draws: &[u32]) -> Vec<Candidate> {
    let r = &p.r;
    let placeholder = Candidate {
        px: Px { index: 0, x: 0, y: 0 },
        z: 0.0,
        fu: 0.0,
        fv: 0.0,
        zb: 0.0,
        u0: 0,
        v0: 0,
    };
    let mut candidates = vec![placeholder; draws.len()];
    let mut kept = 0;
    for (i, &j) in draws.iter().enumerate() {
        if let Some(&ahead) = draws.get(i + 2 * PREFETCH_AHEAD) {
            prefetch(&from.pixels, ahead as usize);
        }
        if let Some(&ahead) = draws.get(i + PREFETCH_AHEAD) {
            prefetch(&a.depth.data, from.get(ahead as usize).index as usize);
        }
        let px = from.get(j as usize);
        let z = a.depth.data[px.index as usize];
        let (u, v) = (px.x as f32, px.y as f32);
        let (x, y) = ((u - p.acx) * p.ifx * z, (v - p.acy) * p.ify * z);
        let xb = r[(0, 0)] * x + r[(0, 1)] * y + r[(0, 2)] * z + p.t.x;
        let yb = r[(1, 0)] * x + r[(1, 1)] * y + r[(1, 2)] * z + p.t.y;
        let zb = r[(2, 0)] * x + r[(2, 1)] * y + r[(2, 2)] * z + p.t.z;
        let iz = 1.0 / zb;
        let (fu, fv) = (p.bfx * xb * iz + p.bcx, p.bfy * yb * iz + p.bcy);
        // 0 ≤ fu < width − 1 and 0 ≤ fv < height − 1 (NaN fails), so the
        // truncations below are floors and in range.
        let inside =
            (z > 0.0) & (zb > 0.0) & (fu >= 0.0) & (fv >= 0.0) & (fu < p.ulim) & (fv < p.vlim);
        let (u0, v0) = if inside { (fu as u16, fv as u16) } else { (0, 0) };
        candidates[kept] = Candidate { px, z, fu, fv, zb, u0, v0 };
        kept += inside as usize;
    }
    candidates.truncate(kept);
    candidates
}

/// Pass 2: test each candidate against the four pixels of B around its
/// projection (prefetched a few candidates ahead), branch-free as pass 1:
/// half fail, at random. Keeps those B agrees with, in place.
#[inline]
fn keep_agreeing(candidates: &mut Vec<Candidate>, b: View<'_>, params: &MatchParams) {
    let bw = b.depth.width as usize;
    let (tol, occluder) = (params.depth_tolerance_m, params.occluder_margin_m);
    let mut kept = 0;
    for i in 0..candidates.len() {
        let c = candidates[i];
        if let Some(ahead) = candidates.get(i + PREFETCH_AHEAD) {
            let i00 = ahead.v0 as usize * bw + ahead.u0 as usize;
            prefetch(&b.depth.data, i00);
            prefetch(&b.depth.data, i00 + bw);
        }
        let (fu, fv, zb) = (c.fu, c.fv, c.zb);
        let i00 = c.v0 as usize * bw + c.u0 as usize;
        // The depth B sees at the exact sub-pixel spot, interpolated from the
        // four surrounding pixels, all of which must have depth and none of
        // which may be an occluder: near a silhouette the nearest pixel can
        // show the background at the right depth while the point itself is
        // hidden by a hair.
        let d = [
            b.depth.data[i00],
            b.depth.data[i00 + 1],
            b.depth.data[i00 + bw],
            b.depth.data[i00 + bw + 1],
        ];
        let nearest = d[0].min(d[1]).min(d[2].min(d[3]));
        let (du, dv) = (fu - c.u0 as f32, fv - c.v0 as f32);
        let seen =
            (d[0] * (1.0 - du) + d[1] * du) * (1.0 - dv) + (d[2] * (1.0 - du) + d[3] * du) * dv;
        let agrees = (nearest > 0.0) & (nearest >= zb - occluder) & ((seen - zb).abs() <= tol);
        // Compacted in place (kept ≤ i, and the prefetch reads ahead of i).
        candidates[kept] = c;
        kept += agrees as usize;
    }
    candidates.truncate(kept);
}

/// Pass 3: stay away from depth edges in B and in A (one to five rows of
/// each image), for the candidates B agrees with; the matches, at B's nearest pixel.
#[inline]
fn clear_of_edges(
    candidates: &[Candidate],
    a: View<'_>,
    b: View<'_>,
    params: &MatchParams,
) -> Vec<Match> {
    let bw = b.depth.width as usize;
    let occluder = params.occluder_margin_m;
    let margin = params.edge_margin_px as i64;
    let mut out = Vec::with_capacity(candidates.len());
    for c in candidates {
        let (u0, v0) = (c.u0 as i64, c.v0 as i64);
        if margin > 1
            && near_edge(
                b.depth,
                u0 - margin + 1,
                v0 - margin + 1,
                u0 + margin,
                v0 + margin,
                c.zb,
                occluder,
            )
        {
            continue;
        }
        let px = c.px;
        if margin > 0
            && near_edge(
                a.depth,
                px.x as i64 - margin,
                px.y as i64 - margin,
                px.x as i64 + margin,
                px.y as i64 + margin,
                c.z,
                occluder,
            )
        {
            continue;
        }
        let (ub, vb) = ((c.fu + 0.5) as usize, (c.fv + 0.5) as usize);
        out.push(Match { a: px.index, b: (vb * bw + ub) as u32 });
    }
    out
}

/// A drawn pixel of A whose projection lands inside B, awaiting B's tests.
#[derive(Clone, Copy)]
struct Candidate {
    px: Px,
    /// Depth in A.
    z: f32,
    /// Sub-pixel position in B and depth in B's frame.
    fu: f32,
    fv: f32,
    zb: f32,
    /// The pixel of B at the floor of (fu, fv).
    u0: u16,
    v0: u16,
}

/// How many draws (pass 1) or candidates (pass 2) ahead reads are prefetched.
const PREFETCH_AHEAD: usize = 16;

/// Ask for the cache line holding `data[i]` (a hint; out of range does nothing).
#[inline(always)]
fn prefetch<T>(data: &[T], i: usize) {
    #[cfg(target_arch = "x86_64")]
    if i < data.len() {
        // SAFETY: a prefetch is a hint that never faults; the pointer is in bounds anyway.
        unsafe {
            std::arch::x86_64::_mm_prefetch(
                data.as_ptr().add(i) as *const i8,
                std::arch::x86_64::_MM_HINT_T0,
            )
        }
    }
    #[cfg(not(target_arch = "x86_64"))]
    let _ = (data, i);
}

/// Whether any pixel of the window (clipped to the image) lacks depth or
/// differs from `z` by more than `jump`. The window's least and greatest
/// depth decide it: the least is ≤ 0, or either is farther than `jump` from
/// `z` (exactly the per-pixel test, as subtraction is monotonic).
#[inline]
fn near_edge(depth: &DepthImage, x0: i64, y0: i64, x1: i64, y1: i64, z: f32, jump: f32) -> bool {
    let (w, h) = (depth.width as i64, depth.height as i64);
    let (xa, xb, ya, yb) = (x0.max(0), x1.min(w - 1), y0.max(0), y1.min(h - 1));
    if xa > xb || ya > yb {
        return false;
    }
    let (lo, hi) = window_min_max(
        &depth.data,
        w as usize,
        xa as usize..=xb as usize,
        ya as usize..=yb as usize,
    );
    lo <= 0.0 || hi - z > jump || z - lo > jump
}

/// Least and greatest value in `rows` × `cols` of a row-major image `w` wide.
#[inline]
fn window_min_max(
    data: &[f32],
    w: usize,
    cols: std::ops::RangeInclusive<usize>,
    rows: std::ops::RangeInclusive<usize>,
) -> (f32, f32) {
    let width = cols.end() + 1 - cols.start();
    #[cfg(target_arch = "x86_64")]
    {
        let (first, last) = (rows.start() * w + cols.start(), rows.end() * w + cols.end());
        // 3 wide: one 4-wide load a row, its fourth value (past the window,
        // so it must be readable) replaced by the first.
        let padded = width == 3 && last + 1 < data.len();
        if (4..=8).contains(&width) || padded {
            assert!(last + usize::from(padded) < data.len());
            let p = data[first..].as_ptr();
            // SAFETY: row r's loads read [r·w + start, r·w + start + max(width, 4)),
            // all ≤ `last` (+ 1 when padded), checked above. The windows of edge
            // margins 1 and 2 get fully unrolled loops.
            return unsafe {
                match rows.end() + 1 - rows.start() {
                    3 => sse::min_max_rows::<3>(p, w, width),
                    4 => sse::min_max_rows::<4>(p, w, width),
                    5 => sse::min_max_rows::<5>(p, w, width),
                    n => sse::min_max_rows_n(p, w, width, n),
                }
            };
        }
    }
    let (mut lo, mut hi) = (f32::INFINITY, f32::NEG_INFINITY);
    for y in rows {
        for &d in &data[y * w + cols.start()..=y * w + cols.end()] {
            lo = lo.min(d);
            hi = hi.max(d);
        }
    }
    (lo, hi)
}

/// Window min and max with SSE2, which every x86-64 has: two 4-wide loads
/// a row, the second ending at the last column (they overlap below 8 wide,
/// which changes no min or max); one, padded, for 3 wide.
#[cfg(target_arch = "x86_64")]
mod sse {
    use std::arch::x86_64::*;

    /// `ROWS` rows of `width` (3 to 8) values from `p`, rows `w` apart.
    /// Safety: every row's `max(width, 4)` values must be readable.
    #[inline(always)]
    pub unsafe fn min_max_rows<const ROWS: usize>(
        p: *const f32,
        w: usize,
        width: usize,
    ) -> (f32, f32) {
        unsafe { min_max_rows_n(p, w, width, ROWS) }
    }

    /// As [`min_max_rows`] with the row count at run time.
    #[inline(always)]
    pub unsafe fn min_max_rows_n(p: *const f32, w: usize, width: usize, rows: usize) -> (f32, f32) {
        unsafe {
            let (mut lo0, mut hi0) = (_mm_set1_ps(f32::INFINITY), _mm_set1_ps(f32::NEG_INFINITY));
            let (mut lo1, mut hi1) = (lo0, hi0);
            for r in 0..rows {
                let row = p.add(r * w);
                let (x, y) = if width == 3 {
                    let x = _mm_loadu_ps(row);
                    // Lanes 0, 1, 2, 0.
                    (_mm_shuffle_ps(x, x, 0b00_10_01_00), x)
                } else {
                    (_mm_loadu_ps(row), _mm_loadu_ps(row.add(width - 4)))
                };
                let y = if width == 3 { x } else { y };
                lo0 = _mm_min_ps(lo0, x);
                hi0 = _mm_max_ps(hi0, x);
                lo1 = _mm_min_ps(lo1, y);
                hi1 = _mm_max_ps(hi1, y);
            }
            let (lo, hi) = (_mm_min_ps(lo0, lo1), _mm_max_ps(hi0, hi1));
            let (lo, hi) =
                (_mm_min_ps(lo, _mm_movehl_ps(lo, lo)), _mm_max_ps(hi, _mm_movehl_ps(hi, hi)));
            let (lo, hi) = (
                _mm_min_ss(lo, _mm_shuffle_ps(lo, lo, 1)),
                _mm_max_ss(hi, _mm_shuffle_ps(hi, hi, 1)),
            );
            (_mm_cvtss_f32(lo), _mm_cvtss_f32(hi))
        }
    }
}

/// Buckets of [`bucketed_draws`], at most: few enough that counting and
/// prefix sums cost little, while a bucket's draws (about 4 of a chunk's
/// 1024) still lie within a few kilobytes of each other.
const BUCKETS: usize = 256;

/// `n` uniform draws from 0..len in nearly ascending order: a counting
/// sort by bucket, each bucket spanning a power of two of `len / BUCKETS` or more.
fn bucketed_draws(len: usize, n: usize, rng: &mut SplitMix64) -> Vec<u32> {
    let shift = len.div_ceil(BUCKETS).max(1).next_power_of_two().ilog2();
    let buckets = (len >> shift) + 1;
    let raw: Vec<u32> = (0..n).map(|_| rng.below(len) as u32).collect();
    let mut start = vec![0u32; buckets + 1];
    for &j in &raw {
        start[(j >> shift) as usize + 1] += 1;
    }
    for b in 0..buckets {
        start[b + 1] += start[b];
    }
    let mut out = vec![0u32; n];
    for &j in &raw {
        let b = (j >> shift) as usize;
        out[start[b] as usize] = j;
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
pub fn sample_non_matches(
    matches: &[Match],
    regions: &Regions,
    params: &NonMatchParams,
    rng: &mut SplitMix64,
) -> NonMatches {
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
        if (on_object && !no_object) || no_background {
            regions.object.get(rng.below(regions.object.len()))
        } else {
            regions.draw_background(rng)
        }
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

#[cfg(test)]
mod tests {
    use super::*;

    /// The edge test by its definition, pixel by pixel.
    fn near_edge_by_pixel(
        depth: &DepthImage,
        x0: i64,
        y0: i64,
        x1: i64,
        y1: i64,
        z: f32,
        jump: f32,
    ) -> bool {
        (y0..=y1).any(|y| {
            (x0..=x1).any(|x| {
                let inside = x >= 0 && y >= 0 && x < depth.width as i64 && y < depth.height as i64;
                inside && {
                    let d = depth.data[(y * depth.width as i64 + x) as usize];
                    d <= 0.0 || (d - z).abs() > jump
                }
            })
        })
    }

    #[test]
    fn edge_test_agrees_with_its_definition_for_every_window_shape() {
        // Depth around 1 m with holes and jumps scattered over a small image,
        // so windows of 1 to 9 pixels a side meet all three cases, at the
        // borders (clipped) and at the last pixel (the padded 3-wide load).
        let (w, h) = (23u32, 17u32);
        let mut depth = DepthImage::new(w, h);
        let mut rng = SplitMix64::new(7);
        for d in depth.data.iter_mut() {
            *d = match rng.below(40) {
                0 => 0.0,
                1 => 1.05,
                2 => 0.95,
                _ => 1.0 + 0.004 * (rng.uniform() as f32 - 0.5),
            };
        }
        let mut checked = [0usize; 2];
        for side_x in 1..=9i64 {
            for side_y in 1..=9i64 {
                for y0 in -3..h as i64 {
                    for x0 in -3..w as i64 {
                        let (x1, y1) = (x0 + side_x - 1, y0 + side_y - 1);
                        let z = 1.0 + 0.001 * ((x0 + y0) % 5) as f32;
                        let want = near_edge_by_pixel(&depth, x0, y0, x1, y1, z, 0.01);
                        assert_eq!(
                            near_edge(&depth, x0, y0, x1, y1, z, 0.01),
                            want,
                            "window ({x0}, {y0})–({x1}, {y1})"
                        );
                        checked[want as usize] += 1;
                    }
                }
            }
        }
        assert!(checked[0] > 1000 && checked[1] > 1000, "both outcomes occur: {checked:?}");
    }
}
