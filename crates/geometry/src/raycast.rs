//! Rendering depth (and anything derived from the hit point) out of a TSDF
//! volume by ray marching.
//!
//! Per image, every pixel's ray gets a depth interval from boxes around the
//! *surface cells* (cells, the cubes between 8 neighbouring voxels, with an
//! observed non-positive corner and a positive or unobserved one: the only
//! places where a march can first see `f ≤ 0`). The volume keeps one tight
//! box per 4³-cell sub-block holding such cells; each box, grown by 0.05
//! voxel, is projected to its image rectangle, and for the pixels there the
//! exact interval of the pixel's ray through the box (slab test) is merged
//! in (min of entries, max of exits). A ray meeting no box is a miss; others
//! start just in front of the nearest surface cell on their ray (typically
//! within a voxel or two of the crossing), and end a truncation plus a voxel
//! past the last box's exit (one step from inside a box can land that far
//! behind it and must still close the bracket). Within its interval a ray
//! (through the pixel centre, parameterised by depth along the optical axis)
//! is marched:
//! * unallocated bricks are jumped over using a chessboard distance field on
//!   the brick grid (the whole empty cube around the brick is skipped);
//! * in allocated bricks the distance `f` is interpolated trilinearly and the
//!   step is `max(0.9·f, 1 voxel)` (`f` is at most the truncation); where a
//!   trilinear neighbour is unobserved the base voxel's value is used to step
//!   (flagged approximate), and fully unobserved voxels are stepped over two
//!   voxels at a time;
//! * the first front-facing crossing (`f > 0` then `f ≤ 0`) is bracketed; if
//!   the bracket is wider than a voxel or approximate, the march backs up and
//!   re-marches it a voxel at a time; the crossing is then located by linear
//!   interpolation plus one regula-falsi step on the trilinear field
//!   (sub-voxel accuracy). An approximate bracket that cannot be refined is
//!   interpolated as is (no hole at the edge of the observed region).
//!   Back-face crossings (`−` to `+`) are ignored.
//!
//! Rows are rendered in parallel (rayon); within a row four rays are marched
//! interleaved, one sample each in turn, so that their chains of dependent
//! loads overlap (a single ray's march is latency-bound).

use crate::camera::{Intrinsics, Pose};
use crate::image::{DepthImage, Image};
use crate::tsdf::{BLOCK, BLOCK_VOXELS, EMPTY, TsdfVolume, UNOBSERVED, ffloor};
use nalgebra::Point3;
use rayon::prelude::*;
use serde::{Deserialize, Serialize};

/// Ray-casting parameters.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct RaycastParams {
    /// Depth range searched along the optical axis (metres).
    pub min_depth: f64,
    pub max_depth: f64,
    /// Longest free-space step inside allocated bricks (voxels). The
    /// projective distance near silhouettes is close to +truncation right
    /// next to the surface (views that saw past the rim), so a step of
    /// `0.9·f` can jump over an object's rim on a grazing ray. 2 voxels
    /// (the default) took the p95 near depth edges on the quickstart's
    /// scans from 13.6 to 8.5 mm (1 voxel: 8.4 mm).
    pub max_step_voxels: f32,
}

impl Default for RaycastParams {
    fn default() -> Self {
        RaycastParams { min_depth: 0.1, max_depth: 3.0, max_step_voxels: 2.0 }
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

/// Min and max base voxel (inclusive) of a set of cells: the box from voxel
/// position `lo` to `hi + 1`.
pub(crate) type CellBox = ([i32; 3], [i32; 3]);
/// Edge (in cells) of the sub-blocks a brick's surface cells are boxed in.
pub(crate) const SURFACE_SUB: usize = 4;

/// The acceleration structures of the ray caster, built from a volume on the
/// first ray cast after it changed and cached in it (`TsdfVolume::skip`,
/// `TsdfVolume::surface`).
impl TsdfVolume {
    /// Per sub-block of [`SURFACE_SUB`]³ cells (a cell is the cube between 8
    /// neighbouring voxels, named by its min corner) with at least one
    /// *surface cell*, the bounding box of those cells. A surface cell has an
    /// observed non-positive corner and a positive or unobserved one. Every
    /// point where the ray caster can first see `f ≤ 0` lies in a surface
    /// cell: the trilinear value is a convex combination of the corners, the
    /// rough value at the edge of the observed region is the base corner's,
    /// and a cell with all corners observed and non-positive can only be
    /// entered through a surface cell (they share the entry face's corners).
    pub(crate) fn surface_cell_boxes(&self) -> &[CellBox] {
        self.surface.get_or_init(|| {
            const SUB: usize = SURFACE_SUB;
            const PER: usize = BLOCK / SUB;
            let per_brick: Vec<Vec<CellBox>> = (0..self.tsdf.len())
                .into_par_iter()
                .map(|slot| {
                    let bc = self.block_coords[slot];
                    let base = bc.map(|c| (c as usize * BLOCK) as i32);
                    let t = &self.tsdf[slot];
                    let mut boxes = [([i32::MAX; 3], [i32::MIN; 3]); PER * PER * PER];
                    for i in 0..BLOCK_VOXELS {
                        let l = [i & 7, (i >> 3) & 7, i >> 6];
                        let q: [i16; 8] = if l[0] < 7 && l[1] < 7 && l[2] < 7 {
                            [
                                t[i],
                                t[i + 1],
                                t[i + 8],
                                t[i + 9],
                                t[i + 64],
                                t[i + 65],
                                t[i + 72],
                                t[i + 73],
                            ]
                        } else {
                            std::array::from_fn(|n| {
                                let w = [0, 1, 2]
                                    .map(|a| base[a] + l[a] as i32 + ((n >> a) & 1) as i32);
                                self.slot_of_voxel(w).map_or(UNOBSERVED, |s| {
                                    self.tsdf[s as usize][Self::local_index(w)]
                                })
                            })
                        };
                        let inside = q.iter().any(|&c| c <= 0 && c != UNOBSERVED);
                        let outside = q.iter().any(|&c| c > 0 || c == UNOBSERVED);
                        if inside && outside {
                            let b =
                                &mut boxes[l[0] / SUB + PER * (l[1] / SUB + PER * (l[2] / SUB))];
                            for a in 0..3 {
                                let v = base[a] + l[a] as i32;
                                b.0[a] = b.0[a].min(v);
                                b.1[a] = b.1[a].max(v);
                            }
                        }
                    }
                    boxes.into_iter().filter(|b| b.0[0] <= b.1[0]).collect()
                })
                .collect();
            per_brick.concat()
        })
    }

    /// The brick-level chessboard distance field used for empty-space skipping.
    pub(crate) fn skip_field(&self) -> &[u8] {
        self.skip.get_or_init(|| {
            let [nx, ny, nz] = self.dims_blocks.map(|d| d as i64);
            let mut d: Vec<u8> =
                self.block_index.iter().map(|&s| if s == EMPTY { 255 } else { 0 }).collect();
            let idx = |x: i64, y: i64, z: i64| (x + nx * (y + ny * z)) as usize;
            // Two raster passes (forward, then backward) over the neighbours
            // already visited in that pass: exact for the chessboard metric.
            for pass in 0..2 {
                for i in 0..(nx * ny * nz) {
                    let i = if pass == 0 { i } else { nx * ny * nz - 1 - i };
                    let (x, y, z) = (i % nx, (i / nx) % ny, i / (nx * ny));
                    let mut best = d[i as usize];
                    if best == 0 {
                        continue;
                    }
                    for dz in -1..=1i64 {
                        for dy in -1..=1i64 {
                            for dx in -1..=1i64 {
                                let key = dz * 9 + dy * 3 + dx;
                                if (pass == 0 && key >= 0) || (pass == 1 && key <= 0) {
                                    continue;
                                }
                                let (qx, qy, qz) = (x + dx, y + dy, z + dz);
                                if qx < 0 || qy < 0 || qz < 0 || qx >= nx || qy >= ny || qz >= nz {
                                    continue;
                                }
                                best = best.min(d[idx(qx, qy, qz)].saturating_add(1));
                            }
                        }
                    }
                    d[i as usize] = best;
                }
            }
            d
        })
    }
}

/// Free-space step as a fraction of the sampled distance. The projective
/// distance over-estimates the Euclidean one, so a step can overshoot a
/// surface; it then lands in the negative band behind it (as deep as the
/// truncation) and the bracket is re-marched voxel by voxel, so accuracy does
/// not depend on this factor, only surfaces thinner than the overshoot can be
/// missed.
const STEP: f32 = 0.9;

/// Regula-falsi iterations after the linear interpolation of a ≤ 1-voxel
/// bracket (the trilinear field is nearly linear there; one halves the
/// remaining error of curved surfaces, more buy nothing measurable).
const REFINE: usize = 1;

/// Surface-cell boxes are grown by this many voxels for [`DepthBounds`].
const GROW: f64 = 0.05;

/// Ray in voxel-grid units: `g(t) = o + d·t`, `t` = depth along the optical axis.
#[derive(Clone, Copy)]
struct GridRay {
    o: [f32; 3],
    d: [f32; 3],
    /// One voxel of metric length in units of `t`.
    vox_t: f32,
    /// metres of distance → units of `t`.
    m_to_t: f32,
    /// Longest free-space step, in units of `t`.
    max_step_t: f32,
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
    #[inline(always)]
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
                let edge = if r.d[a] > 0.0 {
                    ((b[a] as i64 + dist) * 8) as f32
                } else {
                    ((b[a] as i64 - dist + 1) * 8) as f32
                };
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
        let (f, approx) = match self.sample_in(
            slot,
            [ix, iy, iz],
            [g[0] - ix as f32, g[1] - iy as f32, g[2] - iz as f32],
        ) {
            Some(f) => (f, false),
            None => {
                let Some(f) = self.tsdf_at(slot as usize, Self::local_index([ix, iy, iz])) else {
                    // Unobserved: no surface can be found here, and an observed
                    // surface is preceded by at least `trunc` of observed free
                    // space, so two voxels at a time are safe.
                    m.prev_f = f32::NAN;
                    m.t += 2.0 * r.vox_t;
                    return Step::Continue;
                };
                (f, true)
            }
        };
        if m.prev_f > 0.0 && f <= 0.0 {
            let (pt, pf) = (m.prev_t, m.prev_f);
            if !m.fine && (t - pt > 2.01 * r.vox_t || approx || m.prev_approx) {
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
            let wide = t - pt > 1.01 * r.vox_t;
            return Step::Hit(self.refine(r, pt, pf, t, f, if wide { 2 } else { REFINE }));
        }
        m.prev_t = t;
        m.prev_f = f;
        m.prev_approx = approx;
        m.t += if f > 0.0 && !m.fine {
            (STEP * f * r.m_to_t).min(r.max_step_t).max(r.vox_t)
        } else {
            r.vox_t
        };
        Step::Continue
    }

    /// Regula falsi on the trilinear field inside a bracket (fa > 0 ≥ fb).
    #[inline(always)]
    fn refine(
        &self,
        r: &GridRay,
        mut ta: f32,
        mut fa: f32,
        mut tb: f32,
        mut fb: f32,
        iterations: usize,
    ) -> f32 {
        let mut tc = ta + (tb - ta) * fa / (fa - fb);
        for _ in 0..iterations {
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

/// Per pixel, the depth interval of its ray through the union of a set of
/// boxes (normally the volume's surface-cell boxes, see the module docs):
/// every box is projected to its image rectangle, and for the pixels there
/// the exact interval of the pixel's ray through the box (slab test) is
/// merged in (min of entries, max of exits). A box reaching behind the
/// camera is tested against every pixel.
struct DepthBounds {
    width: usize,
    near: Vec<f32>,
    far: Vec<f32>,
}

impl DepthBounds {
    /// Bounds from `boxes` (voxel-grid cell boxes) grown by `grow` voxels.
    fn new(
        vol: &TsdfVolume,
        boxes: &[CellBox],
        grow: f64,
        k: &Intrinsics,
        camera_to_world: &Pose,
        min_depth: f64,
    ) -> Self {
        let (w, h) = (k.width as usize, k.height as usize);
        let world_to_cam = camera_to_world.inverse();
        let vs = vol.voxel_size();
        let o = vol.origin();
        // (box lo, box hi, u0, u1, v0, v1) per surface-cell box in view;
        // `None` bounds (a box reaching behind the camera) cover the whole image.
        let rects: Vec<BoxRect> = boxes
            .par_iter()
            .filter_map(|&(cl, ch)| {
                let lo = [0, 1, 2].map(|a| o[a] + (cl[a] as f64 - grow) * vs);
                let hi = [0, 1, 2].map(|a| o[a] + (ch[a] as f64 + 1.0 + grow) * vs);
                let (lo32, hi32) = (lo.map(|x| x as f32), hi.map(|x| x as f32));
                let mut zmax = f64::NEG_INFINITY;
                let (mut umin, mut umax, mut vmin, mut vmax) =
                    (f64::INFINITY, f64::NEG_INFINITY, f64::INFINITY, f64::NEG_INFINITY);
                let mut behind = false;
                for c in 0..8 {
                    let p = Point3::new(
                        if c & 1 == 0 { lo[0] } else { hi[0] },
                        if c & 2 == 0 { lo[1] } else { hi[1] },
                        if c & 4 == 0 { lo[2] } else { hi[2] },
                    );
                    let q = world_to_cam * p;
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
                    return Some((lo32, hi32, 0, w - 1, 0, h - 1));
                }
                if umax < 0.0 || vmax < 0.0 || umin > (w - 1) as f64 || vmin > (h - 1) as f64 {
                    return None;
                }
                let lo_px = |x: f64, n: usize| (x.floor().max(0.0) as usize).min(n - 1);
                let hi_px = |x: f64, n: usize| (x.ceil().max(0.0) as usize).min(n - 1);
                Some((lo32, hi32, lo_px(umin, w), hi_px(umax, w), lo_px(vmin, h), hi_px(vmax, h)))
            })
            .collect();
        // Per pixel: the union of its ray's exact intervals through the boxes (slab test).
        let rot = camera_to_world.rotation.to_rotation_matrix();
        let rf = rot.matrix().map(|x| x as f32);
        let c = camera_to_world.translation.vector.map(|x| x as f32);
        let (fx, fy, cx, cy) = (k.fx as f32, k.fy as f32, k.cx as f32, k.cy as f32);
        let mut near = vec![f32::INFINITY; w * h];
        let mut far = vec![0f32; w * h];
        const BAND: usize = 16;
        let band_ctx = BandCtx { rects: &rects, w, h, rf, c: [c.x, c.y, c.z], k: [fx, fy, cx, cy] };
        #[cfg(target_arch = "x86_64")]
        let fast = std::arch::is_x86_feature_detected!("avx2")
            && std::arch::is_x86_feature_detected!("fma");
        near.par_chunks_mut(w * BAND).zip(far.par_chunks_mut(w * BAND)).enumerate().for_each(
            |(bi, (nb, fb))| {
                #[cfg(target_arch = "x86_64")]
                if fast {
                    // SAFETY: the CPU supports AVX2 and FMA (checked above).
                    unsafe { bounds_band_avx2(&band_ctx, bi * BAND, nb, fb) };
                    return;
                }
                bounds_band(&band_ctx, bi * BAND, nb, fb);
            },
        );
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
pub fn render_with<T, F>(
    vol: &TsdfVolume,
    k: &Intrinsics,
    camera_to_world: &Pose,
    params: &RaycastParams,
    miss: T,
    shade: F,
) -> Image<T>
where
    T: Copy + Send + Sync,
    F: Fn(&Hit) -> T + Sync,
{
    // Grown by a hair so that a ray's first sample, just before the boxes,
    // lies outside every surface cell.
    let bounds = Some((vol.surface_cell_boxes(), GROW));
    render_impl(Rendering { vol, k, camera_to_world, params }, miss, shade, bounds)
}

/// What one rendering casts its rays into, from where, and how.
#[derive(Clone, Copy)]
struct Rendering<'a> {
    vol: &'a TsdfVolume,
    k: &'a Intrinsics,
    camera_to_world: &'a Pose,
    params: &'a RaycastParams,
}

/// [`render_with`] with depth bounds from the given cell boxes and growth
/// (voxels); `None` marches every ray over all of `[min_depth, max_depth]`.
fn render_impl<T, F>(
    rendering: Rendering<'_>,
    miss: T,
    shade: F,
    bounds: Option<(&[CellBox], f64)>,
) -> Image<T>
where
    T: Copy + Send + Sync,
    F: Fn(&Hit) -> T + Sync,
{
    let Rendering { vol, k, camera_to_world, params } = rendering;
    let (w, h) = (k.width as usize, k.height as usize);
    let mut out = Image::filled(k.width, k.height, miss);
    if w == 0 || h == 0 {
        return out;
    }
    let vs = vol.voxel_size();
    let r = camera_to_world.rotation.to_rotation_matrix();
    let c = camera_to_world.translation.vector;
    let og = ((c - vol.origin().coords) / vs).map(|x| x as f32);
    let ctx = RowCtx {
        vol,
        bounds: bounds.map(|(boxes, grow)| {
            DepthBounds::new(vol, boxes, grow, k, camera_to_world, params.min_depth)
        }),
        margin: (vol.truncation() + vs) as f32,
        skip: vol.skip_field(),
        rf: r.matrix().map(|x| x as f32),
        og: [og.x, og.y, og.z],
        cw: c.map(|x| x as f32).into(),
        inv_vs: (1.0 / vs) as f32,
        vs: vs as f32,
        tmin: params.min_depth as f32,
        tmax: params.max_depth as f32,
        max_step: params.max_step_voxels,
        k: [k.fx as f32, k.fy as f32, k.cx as f32, k.cy as f32],
    };
    #[cfg(target_arch = "x86_64")]
    let fast =
        std::arch::is_x86_feature_detected!("avx2") && std::arch::is_x86_feature_detected!("fma");
    out.data.par_chunks_mut(w).enumerate().for_each(|(v, row)| {
        #[cfg(target_arch = "x86_64")]
        if fast {
            // SAFETY: the CPU supports AVX2 and FMA (checked above).
            unsafe { render_row_avx2(&ctx, v, row, &shade) };
            return;
        }
        render_row(&ctx, v, row, &shade);
    });
    out
}

/// What every row of one rendering shares.
struct RowCtx<'a> {
    vol: &'a TsdfVolume,
    /// `None`: march all of `[tmin, tmax]`.
    bounds: Option<DepthBounds>,
    /// Metres marched past a ray's last surface-cell box: one step from
    /// inside it can land that far behind (into non-positive cells beyond
    /// the box) and must still close the bracket.
    margin: f32,
    skip: &'a [u8],
    rf: nalgebra::Matrix3<f32>,
    og: [f32; 3],
    cw: [f32; 3],
    inv_vs: f32,
    vs: f32,
    tmin: f32,
    tmax: f32,
    /// Longest free-space step (voxels).
    max_step: f32,
    /// fx, fy, cx, cy
    k: [f32; 4],
}

/// [`render_row`] compiled for AVX2 + FMA (chosen at run time; the crate is
/// otherwise built for baseline x86-64, where `floor` is a libm call and
/// there is no fused multiply-add).
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2,fma")]
fn render_row_avx2<T: Copy, F: Fn(&Hit) -> T>(ctx: &RowCtx, v: usize, row: &mut [T], shade: &F) {
    render_row(ctx, v, row, shade)
}

#[inline(always)]
fn render_row<T: Copy, F: Fn(&Hit) -> T>(ctx: &RowCtx, v: usize, row: &mut [T], shade: &F) {
    let vol = ctx.vol;
    let w = row.len();
    let [fx, fy, cx, cy] = ctx.k;
    let rf = &ctx.rf;
    let ry = (v as f32 - cy) / fy;
    // Ray of pixel u: world direction (z-scaled camera ray) and its march.
    let make = |u: usize| -> Option<([f32; 3], March)> {
        let rx = (u as f32 - cx) / fx;
        let len = (rx * rx + ry * ry + 1.0).sqrt();
        let (t_start, t_end) = match &ctx.bounds {
            Some(b) => {
                let (near, far) = b.get(u, v);
                if !(near <= far) {
                    return None;
                }
                (near.max(ctx.tmin), (far + ctx.margin / len).min(ctx.tmax))
            }
            None => (ctx.tmin, ctx.tmax),
        };
        if !(t_start < t_end) {
            return None;
        }
        let dw = [
            rf[(0, 0)] * rx + rf[(0, 1)] * ry + rf[(0, 2)],
            rf[(1, 0)] * rx + rf[(1, 1)] * ry + rf[(1, 2)],
            rf[(2, 0)] * rx + rf[(2, 1)] * ry + rf[(2, 2)],
        ];
        let gr = GridRay {
            o: ctx.og,
            d: dw.map(|x| x * ctx.inv_vs),
            vox_t: ctx.vs / len,
            m_to_t: 1.0 / len,
            max_step_t: ctx.max_step * ctx.vs / len,
        };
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
    let cw = ctx.cw;
    loop {
        let mut any = false;
        for l in lanes.iter_mut() {
            let Some((u, dw, m)) = l else { continue };
            any = true;
            match vol.step(m, ctx.skip) {
                Step::Continue => continue,
                Step::Hit(t) => {
                    let hit = Hit {
                        depth: t,
                        point: Point3::new(cw[0] + dw[0] * t, cw[1] + dw[1] * t, cw[2] + dw[2] * t),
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
}

/// Renders depth (metres along the optical axis, 0 where nothing is hit).
pub fn render_depth(
    vol: &TsdfVolume,
    k: &Intrinsics,
    camera_to_world: &Pose,
    params: &RaycastParams,
) -> DepthImage {
    render_with(vol, k, camera_to_world, params, 0.0f32, |h| h.depth)
}

/// A grown surface-brick box (world min, max) and its image rectangle
/// (u0, u1, v0, v1, inclusive).
type BoxRect = ([f32; 3], [f32; 3], usize, usize, usize, usize);

/// Inputs of one band of [`DepthBounds`] rows.
struct BandCtx<'a> {
    rects: &'a [BoxRect],
    w: usize,
    h: usize,
    rf: nalgebra::Matrix3<f32>,
    c: [f32; 3],
    /// fx, fy, cx, cy
    k: [f32; 4],
}

#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2,fma")]
fn bounds_band_avx2(ctx: &BandCtx, r0: usize, nb: &mut [f32], fb: &mut [f32]) {
    bounds_band(ctx, r0, nb, fb)
}

/// Merges every box's ray intervals into the rows `r0..` held by `nb`/`fb`.
#[inline(always)]
fn bounds_band(ctx: &BandCtx, r0: usize, nb: &mut [f32], fb: &mut [f32]) {
    let (w, h, rf) = (ctx.w, ctx.h, &ctx.rf);
    let [fx, fy, cx, cy] = ctx.k;
    let c = nalgebra::Vector3::from(ctx.c);
    let rects = ctx.rects;
    let r1 = (r0 + nb.len() / w).min(h);
    // Inverse world direction of each pixel's (z-scaled) ray in this band,
    // structure-of-arrays so the slab loop below vectorises. A zero
    // component gets ±1e30 instead of ∞ (no 0·∞ NaNs).
    let n = (r1 - r0) * w;
    let mut inv = [vec![0f32; n], vec![0f32; n], vec![0f32; n]];
    for v in r0..r1 {
        let ry = (v as f32 - cy) / fy;
        for u in 0..w {
            let rx = (u as f32 - cx) / fx;
            for (a, ia) in inv.iter_mut().enumerate() {
                let d = rf[(a, 0)] * rx + rf[(a, 1)] * ry + rf[(a, 2)];
                ia[(v - r0) * w + u] = if d.abs() < 1e-30 { 1e30f32.copysign(d) } else { 1.0 / d };
            }
        }
    }
    #[inline(always)]
    fn mn(a: f32, b: f32) -> f32 {
        if a < b { a } else { b }
    }
    #[inline(always)]
    fn mx(a: f32, b: f32) -> f32 {
        if a > b { a } else { b }
    }
    for &(lo, hi, u0, u1, v0, v1) in rects {
        let (a, b) = (v0.max(r0), (v1 + 1).min(r1));
        let dl = [lo[0] - c.x, lo[1] - c.y, lo[2] - c.z];
        let dh = [hi[0] - c.x, hi[1] - c.y, hi[2] - c.z];
        for v in a..b {
            let row = (v - r0) * w;
            let (ix, iy, iz) = (
                &inv[0][row + u0..=row + u1],
                &inv[1][row + u0..=row + u1],
                &inv[2][row + u0..=row + u1],
            );
            let nr = &mut nb[row + u0..=row + u1];
            let fr = &mut fb[row + u0..=row + u1];
            for j in 0..nr.len() {
                let (xa, xb) = (dl[0] * ix[j], dh[0] * ix[j]);
                let (ya, yb) = (dl[1] * iy[j], dh[1] * iy[j]);
                let (za, zb) = (dl[2] * iz[j], dh[2] * iz[j]);
                let t0 = mx(mx(mn(xa, xb), mn(ya, yb)), mx(mn(za, zb), 0.0));
                let t1 = mn(mn(mx(xa, xb), mx(ya, yb)), mx(za, zb));
                let hit = t0 <= t1;
                nr[j] = if hit { mn(nr[j], t0) } else { nr[j] };
                fr[j] = if hit { mx(fr[j], t1) } else { fr[j] };
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::image::{depth_from_u16, depth_to_u16};
    use crate::synthetic::{DepthNoise, SyntheticScene, orbit_poses};
    use crate::tsdf::{Aabb, BLOCK, TsdfParams, UNOBSERVED};

    /// Hit/miss disagreements and depth differences of two renderings, and
    /// how many of the disagreeing pixels each is nearer the truth on.
    #[derive(Debug, Default)]
    struct Diff {
        hits: usize,
        only_a: usize,
        only_b: usize,
        over_10um: usize,
        over_1mm: usize,
        a_nearer_truth: usize,
        b_nearer_truth: usize,
    }

    fn compare(a: &DepthImage, b: &DepthImage, truth: &DepthImage, d: &mut Diff) {
        for ((&x, &y), &t) in a.data.iter().zip(&b.data).zip(&truth.data) {
            d.only_a += (x > 0.0 && y == 0.0) as usize;
            d.only_b += (x == 0.0 && y > 0.0) as usize;
            if x > 0.0 && y > 0.0 {
                d.hits += 1;
                let e = (x - y).abs();
                d.over_10um += (e > 1e-5) as usize;
                d.over_1mm += (e > 1e-3) as usize;
                if e > 1e-3 && t > 0.0 {
                    d.a_nearer_truth += ((x - t).abs() < (y - t).abs()) as usize;
                    d.b_nearer_truth += ((y - t).abs() < (x - t).abs()) as usize;
                }
            }
        }
    }

    /// The surface-cell bounds only skip space where no surface can be met:
    /// on seen and novel views of the analytic scene they find the same
    /// surfaces as the previous, brick-level bounds (every brick holding a
    /// non-positive voxel, grown by a voxel). The march depends a little on
    /// where it starts (bracket widths, hence the regula-falsi residual, and
    /// at grazing silhouettes whether a sliver of surface is stepped over),
    /// so the check is statistical: the two disagree on hit/miss and by more
    /// than 1 mm on about as few pixels as the brick bounds and the full,
    /// unbounded march do (~0.1–0.2 % and ~0.5 %), and not to the truth's
    /// disadvantage.
    #[test]
    fn surface_cell_bounds_match_brick_bounds_and_the_full_march() {
        let scene = SyntheticScene::tabletop();
        let k = Intrinsics::carmine_640x480().scaled(320, 240);
        let poses = orbit_poses(24, Point3::new(0.0, 0.0, 0.05), (0.4, 0.8), (20.0, 80.0), 11);
        let mut vol = TsdfVolume::new(
            Aabb::new([-0.45, -0.35, -0.05], [0.45, 0.35, 0.3]),
            TsdfParams::default(),
        )
        .unwrap();
        for (i, p) in poses.iter().enumerate().step_by(2) {
            let (gt, _) = scene.render(&k, p);
            let noisy = depth_from_u16(
                &depth_to_u16(&DepthNoise::default().apply(&gt, i as u64), 0.001),
                0.001,
            );
            vol.integrate(&noisy, &k, p).unwrap();
        }
        let bricks: Vec<CellBox> = vol
            .allocated()
            .filter(|&(slot, _)| vol.tsdf[slot].iter().any(|&t| t <= 0 && t != UNOBSERVED))
            .map(|(_, bc)| {
                let lo = bc.map(|c| (c as usize * BLOCK) as i32);
                (lo, lo.map(|x| x + BLOCK as i32 - 1))
            })
            .collect();
        let rp = RaycastParams::default();
        let (mut vs_bricks, mut vs_full) = (Diff::default(), Diff::default());
        // Odd poses were not integrated (novel views).
        for p in &poses {
            let (truth, _) = scene.render(&k, p);
            let cells = render_depth(&vol, &k, p, &rp);
            let rendering = Rendering { vol: &vol, k: &k, camera_to_world: p, params: &rp };
            let brick = render_impl(rendering, 0.0f32, |h| h.depth, Some((&bricks, 1.0)));
            let full = render_impl(rendering, 0.0f32, |h| h.depth, None);
            compare(&cells, &brick, &truth, &mut vs_bricks);
            compare(&cells, &full, &truth, &mut vs_full);
        }
        eprintln!(
            "surface cells vs bricks: {vs_bricks:?}\nsurface cells vs full march: {vs_full:?}"
        );
        for d in [&vs_bricks, &vs_full] {
            assert!(d.hits > 24 * 320 * 240 / 2, "{d:?}");
            assert!(
                d.only_b * 250 < d.hits && d.only_a * 250 < d.hits,
                "hit/miss disagreements {d:?}"
            );
            assert!(d.over_1mm * 100 < d.hits, "depth disagreements {d:?}");
            assert!(d.a_nearer_truth * 3 > d.b_nearer_truth * 2, "worse on disagreements {d:?}");
        }
    }
}
