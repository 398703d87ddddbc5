//! Rendering depth (and anything derived from the hit point) out of a TSDF
//! volume by ray marching.
//!
//! Each pixel's ray (through the pixel centre) is clipped to the voxel grid
//! and marched: unallocated bricks are skipped whole (exit of the brick's
//! cell along the ray); inside allocated bricks the step is
//! `max(0.8·f, 1 voxel)` where `f` is the trilinearly interpolated distance
//! (a conservative sphere-tracing step, `f` never exceeds the truncation).
//! The first front-facing crossing (`f > 0` then `f ≤ 0`) is bracketed; when
//! the bracketing step was longer than a voxel the march backs up and
//! re-marches that interval one voxel at a time; the crossing is then located
//! by two steps of regula falsi on the trilinear field (sub-voxel
//! interpolation). Back-face crossings (`−` to `+`) are ignored, as are
//! stretches whose 8 trilinear neighbours are not all observed.
//! Rows are rendered in parallel.

use crate::camera::{Intrinsics, Pose};
use crate::image::{DepthImage, Image};
use crate::tsdf::{BLOCK, EMPTY, TsdfVolume};
use nalgebra::Point3;
use rayon::prelude::*;
use serde::{Deserialize, Serialize};

/// Ray-casting parameters.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct RaycastParams {
    /// Depth range searched along the optical axis (metres).
    pub min_depth: f64,
    pub max_depth: f64,
}

impl Default for RaycastParams {
    fn default() -> Self {
        RaycastParams { min_depth: 0.1, max_depth: 3.0 }
    }
}

/// Where a pixel's ray met the reconstructed surface.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Hit {
    /// Depth along the optical axis (metres).
    pub depth: f32,
    /// World position of the hit (metres).
    pub point: Point3<f32>,
    /// Pixel.
    pub u: u32,
    pub v: u32,
}

/// `floor` for values well inside the i32 range (no libm call on baseline x86-64).
#[inline(always)]
pub(crate) fn ffloor(x: f32) -> i32 {
    let i = x as i32;
    if (i as f32) > x { i - 1 } else { i }
}

/// Free-space step as a fraction of the sampled distance. The projective
/// distance over-estimates the Euclidean one, so a step can overshoot a
/// surface; it then lands in the negative band behind it (as deep as the
/// truncation) and the bracket is re-marched voxel by voxel, so accuracy does
/// not depend on this factor, only surfaces thinner than the overshoot can be
/// missed.
const STEP: f32 = 0.9;

/// Ray in voxel-grid units: `g(t) = o + d·t`, `t` = depth along the optical axis.
#[derive(Clone, Copy)]
struct GridRay {
    o: [f32; 3],
    d: [f32; 3],
    /// One voxel of metric length in units of `t`.
    vox_t: f32,
    /// metres of distance → units of `t`.
    m_to_t: f32,
}

/// The state of one ray's march, advanced one sample at a time by
/// [`TsdfVolume::step`] so that several rays can be interleaved (their
/// dependency chains of loads overlap in the CPU; a single ray's march is
/// latency-bound).
#[derive(Clone, Copy)]
struct March {
    r: GridRay,
    inv_d: [f32; 3],
    t: f32,
    t1: f32,
    prev_t: f32,
    /// NaN: no usable previous sample.
    prev_f: f32,
    prev_approx: bool,
    fine: bool,
}

enum Step {
    Continue,
    Hit(f32),
    Miss,
}

impl TsdfVolume {
    /// Clips a ray to the region where trilinear sampling is possible
    /// (g ∈ [0, N−1)) and to `[t_min, t_max]`; `None` if nothing is left.
    fn start(&self, r: GridRay, t_min: f32, t_max: f32) -> Option<March> {
        let n = self.dims_voxels();
        let (mut t0, mut t1) = (t_min, t_max);
        for a in 0..3 {
            let hi = n[a] as f32 - 1.0 - 1e-3;
            if r.d[a].abs() < 1e-12 {
                if r.o[a] < 0.0 || r.o[a] > hi {
                    return None;
                }
            } else {
                let inv = 1.0 / r.d[a];
                let (mut ta, mut tb) = ((0.0 - r.o[a]) * inv, (hi - r.o[a]) * inv);
                if ta > tb {
                    std::mem::swap(&mut ta, &mut tb);
                }
                t0 = t0.max(ta);
                t1 = t1.min(tb);
            }
        }
        if !(t0 < t1) {
            return None;
        }
        Some(March {
            r,
            inv_d: r.d.map(|x| if x.abs() < 1e-12 { f32::INFINITY } else { 1.0 / x }),
            t: t0 + 1e-3 * r.vox_t,
            t1,
            prev_t: 0.0,
            prev_f: f32::NAN,
            prev_approx: false,
            fine: false,
        })
    }

    /// One sample of a march (see the module docs for the stepping rules).
    #[inline(always)]
    fn step(&self, m: &mut March, skip: &[u8]) -> Step {
        let r = &m.r;
        let t = m.t;
        if t > m.t1 {
            return Step::Miss;
        }
        let dims = self.dims_blocks;
        let g = [r.o[0] + r.d[0] * t, r.o[1] + r.d[1] * t, r.o[2] + r.d[2] * t];
        let (ix, iy, iz) = (ffloor(g[0]), ffloor(g[1]), ffloor(g[2]));
        if ix < 0 || iy < 0 || iz < 0 {
            m.t += r.vox_t;
            return Step::Continue;
        }
        let b = [(ix >> 3) as u32, (iy >> 3) as u32, (iz >> 3) as u32];
        if b[0] >= dims[0] || b[1] >= dims[1] || b[2] >= dims[2] {
            m.t += r.vox_t;
            return Step::Continue;
        }
        let cell = self.block_cell(b);
        let slot = self.block_index[cell];
        if slot == EMPTY {
            // The cube of bricks within chessboard distance D−1 is empty:
            // jump to where the ray leaves [8(b−D+1), 8(b+D)).
            let dist = skip[cell] as i64;
            let mut te = f32::INFINITY;
            for a in 0..3 {
                let edge = if r.d[a] > 0.0 { ((b[a] as i64 + dist) * 8) as f32 } else { ((b[a] as i64 - dist + 1) * 8) as f32 };
                let ta = (edge - r.o[a]) * m.inv_d[a];
                if ta.is_finite() {
                    te = te.min(ta);
                }
            }
            m.prev_f = f32::NAN;
            m.fine = false;
            m.t = te.max(t) + 1e-3 * r.vox_t;
            return Step::Continue;
        }
        // Trilinear where all 8 neighbours are observed; otherwise the base
        // voxel's value, good enough to step by and flagged `approx`.
        let (f, approx) = match self.sample_in(slot, [ix, iy, iz], [g[0] - ix as f32, g[1] - iy as f32, g[2] - iz as f32]) {
            Some(f) => (f, false),
            None => {
                let f = self.tsdf[slot as usize][Self::local_index([ix, iy, iz])];
                if f.is_nan() {
                    m.prev_f = f32::NAN;
                    m.t += r.vox_t;
                    return Step::Continue;
                }
                (f, true)
            }
        };
        if m.prev_f > 0.0 && f <= 0.0 {
            let (pt, pf) = (m.prev_t, m.prev_f);
            if !m.fine && (t - pt > 1.01 * r.vox_t || approx || m.prev_approx) {
                // Bracket too wide or too rough: re-march it a voxel at a time.
                m.fine = true;
                m.t = pt + r.vox_t;
                return Step::Continue;
            }
            if approx || m.prev_approx {
                // Edge of the observed region: interpolate what there is
                // rather than leave a hole.
                return Step::Hit(pt + (t - pt) * pf / (pf - f));
            }
            return Step::Hit(self.refine(r, pt, pf, t, f));
        }
        m.prev_t = t;
        m.prev_f = f;
        m.prev_approx = approx;
        m.t += if f > 0.0 && !m.fine { (STEP * f * r.m_to_t).max(r.vox_t) } else { r.vox_t };
        Step::Continue
    }

    /// Marches one ray; returns the depth `t` of the first front-facing surface.
    #[allow(dead_code)]
    fn march(&self, r: GridRay, t_min: f32, t_max: f32) -> Option<f32> {
        let skip = self.skip_field();
        let mut m = self.start(r, t_min, t_max)?;
        loop {
            match self.step(&mut m, skip) {
                Step::Continue => {}
                Step::Hit(t) => return Some(t),
                Step::Miss => return None,
            }
        }
    }

    /// Regula falsi on the trilinear field inside a bracket (fa > 0 ≥ fb).
    fn refine(&self, r: &GridRay, mut ta: f32, mut fa: f32, mut tb: f32, mut fb: f32) -> f32 {
        let mut tc = ta + (tb - ta) * fa / (fa - fb);
        for _ in 0..2 {
            let g = [r.o[0] + r.d[0] * tc, r.o[1] + r.d[1] * tc, r.o[2] + r.d[2] * tc];
            let Some(fc) = self.sample_grid(g) else { break };
            if fc > 0.0 {
                ta = tc;
                fa = fc;
            } else {
                tb = tc;
                fb = fc;
            }
            if fa - fb <= 0.0 {
                break;
            }
            tc = ta + (tb - ta) * fa / (fa - fb);
        }
        tc
    }
}

/// Per pixel, the depth interval in which its ray can meet an allocated
/// brick: every brick's box (grown by a voxel for the trilinear footprint)
/// is projected, and its nearest and farthest corner depths are splatted
/// (min / max) over the pixels of its image rectangle. Rays march only that
/// interval, skipping the free space in front at once and stopping after
/// the last brick; pixels no brick projects onto are misses. A brick reaching
/// behind the near plane may cover any pixel and makes the bounds `[0, ∞)`.
struct DepthBounds {
    width: usize,
    near: Vec<f32>,
    far: Vec<f32>,
}

impl DepthBounds {
    fn new(vol: &TsdfVolume, k: &Intrinsics, camera_to_world: &Pose, min_depth: f64) -> Self {
        let (w, h) = (k.width as usize, k.height as usize);
        let world_to_cam = camera_to_world.inverse();
        let vs = vol.voxel_size();
        let o = vol.origin();
        let bs = vs * BLOCK as f64;
        // (z_near, z_far, u0, u1, v0, v1) per brick in view.
        let rects: Vec<(f32, f32, usize, usize, usize, usize)> = vol
            .block_coords
            .par_iter()
            .filter_map(|bc| {
                let lo = [0, 1, 2].map(|a| o[a] + bc[a] as f64 * bs - vs);
                let hi = [0, 1, 2].map(|a| o[a] + (bc[a] + 1) as f64 * bs + vs);
                let (mut zmin, mut zmax) = (f64::INFINITY, f64::NEG_INFINITY);
                let (mut umin, mut umax, mut vmin, mut vmax) = (f64::INFINITY, f64::NEG_INFINITY, f64::INFINITY, f64::NEG_INFINITY);
                let mut behind = false;
                for c in 0..8 {
                    let p = Point3::new(
                        if c & 1 == 0 { lo[0] } else { hi[0] },
                        if c & 2 == 0 { lo[1] } else { hi[1] },
                        if c & 4 == 0 { lo[2] } else { hi[2] },
                    );
                    let q = world_to_cam * p;
                    zmin = zmin.min(q.z);
                    zmax = zmax.max(q.z);
                    if q.z <= min_depth.max(1e-6) {
                        behind = true;
                        continue;
                    }
                    let (u, v) = (k.fx * q.x / q.z + k.cx, k.fy * q.y / q.z + k.cy);
                    umin = umin.min(u);
                    umax = umax.max(u);
                    vmin = vmin.min(v);
                    vmax = vmax.max(v);
                }
                if zmax <= min_depth {
                    return None;
                }
                if behind {
                    return Some((0.0, f32::INFINITY, 0, w - 1, 0, h - 1));
                }
                if umax < 0.0 || vmax < 0.0 || umin > (w - 1) as f64 || vmin > (h - 1) as f64 {
                    return None;
                }
                let lo_px = |x: f64, n: usize| (x.floor().max(0.0) as usize).min(n - 1);
                let hi_px = |x: f64, n: usize| (x.ceil().max(0.0) as usize).min(n - 1);
                Some((zmin as f32, zmax as f32, lo_px(umin, w), hi_px(umax, w), lo_px(vmin, h), hi_px(vmax, h)))
            })
            .collect();
        let mut near = vec![f32::INFINITY; w * h];
        let mut far = vec![0f32; w * h];
        const BAND: usize = 16;
        near.par_chunks_mut(w * BAND).zip(far.par_chunks_mut(w * BAND)).enumerate().for_each(|(bi, (nb, fb))| {
            let (r0, r1) = (bi * BAND, (bi * BAND + nb.len() / w).min(h));
            for &(zn, zf, u0, u1, v0, v1) in &rects {
                let (a, b) = (v0.max(r0), (v1 + 1).min(r1));
                for v in a..b {
                    let row = (v - r0) * w;
                    for x in &mut nb[row + u0..=row + u1] {
                        *x = x.min(zn);
                    }
                    for x in &mut fb[row + u0..=row + u1] {
                        *x = x.max(zf);
                    }
                }
            }
        });
        DepthBounds { width: w, near, far }
    }

    #[inline]
    fn get(&self, u: usize, v: usize) -> (f32, f32) {
        let i = v * self.width + u;
        (self.near[i], self.far[i])
    }
}

/// Renders an image by casting every pixel's ray into `vol`; `shade` maps a
/// hit to the pixel value, `miss` is the value of pixels whose ray finds no
/// surface.
pub fn render_with<T, F>(vol: &TsdfVolume, k: &Intrinsics, camera_to_world: &Pose, params: &RaycastParams, miss: T, shade: F) -> Image<T>
where
    T: Copy + Send + Sync,
    F: Fn(&Hit) -> T + Sync,
{
    let (w, h) = (k.width as usize, k.height as usize);
    let mut out = Image::filled(k.width, k.height, miss);
    if w == 0 || h == 0 {
        return out;
    }
    let vs = vol.voxel_size();
    let r = camera_to_world.rotation.to_rotation_matrix();
    let r = r.matrix();
    let c = camera_to_world.translation.vector;
    let og = ((c - vol.origin().coords) / vs).map(|x| x as f32);
    let cw = c.map(|x| x as f32);
    let rf = r.map(|x| x as f32);
    let inv_vs = (1.0 / vs) as f32;
    let (tmin, tmax) = (params.min_depth as f32, params.max_depth as f32);
    let (fx, fy, cx, cy) = (k.fx as f32, k.fy as f32, k.cx as f32, k.cy as f32);
    let bounds = DepthBounds::new(vol, k, camera_to_world, params.min_depth);
    let skip = vol.skip_field();
    out.data.par_chunks_mut(w).enumerate().for_each(|(v, row)| {
        let ry = (v as f32 - cy) / fy;
        // Ray of pixel u: world direction (z-scaled camera ray) and its march.
        let make = |u: usize| -> Option<([f32; 3], March)> {
            let (near, far) = bounds.get(u, v);
            let (t_start, t_end) = (near.max(tmin), far.min(tmax));
            if !(t_start < t_end) {
                return None;
            }
            let rx = (u as f32 - cx) / fx;
            let dw = [
                rf[(0, 0)] * rx + rf[(0, 1)] * ry + rf[(0, 2)],
                rf[(1, 0)] * rx + rf[(1, 1)] * ry + rf[(1, 2)],
                rf[(2, 0)] * rx + rf[(2, 1)] * ry + rf[(2, 2)],
            ];
            let len = (rx * rx + ry * ry + 1.0).sqrt();
            let gr = GridRay { o: [og.x, og.y, og.z], d: dw.map(|x| x * inv_vs), vox_t: vs as f32 / len, m_to_t: 1.0 / len };
            vol.start(gr, t_start, t_end).map(|m| (dw, m))
        };
        // LANES rays in flight; a lane that finishes takes the next pixel.
        const LANES: usize = 4;
        let mut next = 0usize;
        let refill = |next: &mut usize| -> Option<(usize, [f32; 3], March)> {
            while *next < w {
                let u = *next;
                *next += 1;
                if let Some((dw, m)) = make(u) {
                    return Some((u, dw, m));
                }
            }
            None
        };
        let mut lanes: [Option<(usize, [f32; 3], March)>; LANES] = [None; LANES];
        for l in lanes.iter_mut() {
            *l = refill(&mut next);
        }
        loop {
            let mut any = false;
            for l in lanes.iter_mut() {
                let Some((u, dw, m)) = l else { continue };
                any = true;
                match vol.step(m, skip) {
                    Step::Continue => continue,
                    Step::Hit(t) => {
                        let hit = Hit {
                            depth: t,
                            point: Point3::new(cw.x + dw[0] * t, cw.y + dw[1] * t, cw.z + dw[2] * t),
                            u: *u as u32,
                            v: v as u32,
                        };
                        row[*u] = shade(&hit);
                    }
                    Step::Miss => {}
                }
                *l = refill(&mut next);
            }
            if !any {
                break;
            }
        }
    });
    out
}

/// Renders depth (metres along the optical axis, 0 where nothing is hit).
pub fn render_depth(vol: &TsdfVolume, k: &Intrinsics, camera_to_world: &Pose, params: &RaycastParams) -> DepthImage {
    render_with(vol, k, camera_to_world, params, 0.0f32, |h| h.depth)
}
