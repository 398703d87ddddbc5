//! Truncated signed distance fusion (Curless & Levoy 1996, as in KinectFusion).
//!
//! # Layout
//! The volume covers a declared axis-aligned workspace box. Voxel `(i, j, k)`
//! (all ≥ 0) sits at the *grid point* `origin + voxel_size·(i, j, k)`, with
//! `origin` the box's min corner, so trilinear interpolation and marching
//! cubes work directly on voxel values. Voxels are stored in bricks of
//! 8×8×8 ([`BLOCK`]) allocated on demand: a dense `u32` index over the
//! brick grid (4 bytes per 3.2 cm brick at 4 mm voxels, 128 KiB for 1 m³)
//! points into a list of bricks, so lookup is O(1) without hashing and only
//! bricks near observed surfaces cost memory: 3 KiB per brick (an `i16`
//! distance code in units of truncation/32767 and an `f32` weight per voxel).
//!
//! # Values
//! Each voxel holds the weighted mean of projective signed distances
//! `d(u) − z` (metres, positive in front of the surface, clamped to
//! `[−trunc, +trunc]`) over the frames that saw it, and the sum of weights.
//! An unobserved voxel has weight 0 and the distance code `UNOBSERVED`
//! (every accessor returns `None` for it). Samples more than `trunc` behind
//! the measured surface are not integrated (occluded space); samples behind
//! the surface can be down-weighted (see [`TsdfParams::behind_falloff`]).
//!
//! # Integration of one frame
//! 1. Allocation: for every `alloc_stride`-th pixel in both directions with
//!    a valid depth `d`, the bricks along its ray from `d − trunc` to
//!    `d + trunc` are marked (sampled at ≤ ½ brick steps) and allocated.
//!    Marking is parallel over rows, deduplicated with per-brick atomic
//!    stamps; new bricks are appended in sorted order so the volume is
//!    deterministic.
//! 2. Update: every voxel of every marked brick is projected into the image
//!    (nearest pixel) and updated; parallel over bricks (each brick is owned
//!    by one task, so updates are deterministic and lock-free). With AVX2 the
//!    eight voxels of a brick row go through together (projection, masked
//!    depth gather, fusion, masked stores), bit-identical to the scalar path.
//!
//! Before both, depth outside `[min_depth, max_depth]` and the far side of
//! occluding edges ([`TsdfParams::edge_jump`]) are masked out (into a buffer
//! the volume keeps between frames).
//!
//! # For the ray caster
//! After a change, the first ray cast builds (and the volume caches) the
//! brick-level skip distance field and, per 4³-cell sub-block, the bounding
//! box of its *surface cells*, from which it starts each ray just in front
//! of the surface; `raycast` builds them (`TsdfVolume::surface_cell_boxes`,
//! `TsdfVolume::skip_field`), the volume only holds them and drops them when
//! it changes, so this module does not depend on `raycast`.

use crate::camera::{Intrinsics, Pose};
use crate::error::{GeometryError, Result};
use crate::image::DepthImage;
use nalgebra::{Point3, Vector3};
use rayon::prelude::*;
use serde::{Deserialize, Serialize};
use std::io::{Read, Write};
use std::path::Path;
use std::sync::OnceLock;
use std::sync::atomic::{AtomicU32, Ordering};

/// Edge length of a brick, in voxels.
pub const BLOCK: usize = 8;
/// Voxels per brick.
pub const BLOCK_VOXELS: usize = BLOCK * BLOCK * BLOCK;
pub(crate) const EMPTY: u32 = u32::MAX;

/// An axis-aligned box in world coordinates (metres).
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct Aabb {
    pub min: [f64; 3],
    pub max: [f64; 3],
}

impl Aabb {
    pub fn new(min: [f64; 3], max: [f64; 3]) -> Self {
        Aabb { min, max }
    }

    pub fn contains(&self, p: &Point3<f64>) -> bool {
        (0..3).all(|a| p[a] >= self.min[a] && p[a] <= self.max[a])
    }

    pub fn extent(&self) -> [f64; 3] {
        [self.max[0] - self.min[0], self.max[1] - self.min[1], self.max[2] - self.min[2]]
    }
}

/// Fusion parameters.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct TsdfParams {
    /// Voxel edge (metres), within [`TsdfParams::VOXEL_SIZE_RANGE`]. 3 mm is
    /// about 1.4 px at the scans' 0.6 m and 320×240; on the quickstart's
    /// scans 4 mm (about 2 px) with a 2 cm truncation left mask IoU median
    /// 0.954 (65% of frames ≥ 0.95), 3 mm with 1.5 cm 0.962 (92%) and the
    /// p95 of rendered depth within 2 px of depth edges 8.5 → 5.1 mm.
    pub voxel_size: f64,
    /// Truncation distance (metres), within [`TsdfParams::TRUNCATION_RANGE`]
    /// and at least a voxel (2 or more is sensible). 5 voxels by default: at
    /// 3 mm, 2 cm left mask IoU median 0.957 (76% of frames ≥ 0.95), 1.2 cm
    /// 0.962 (96%) but an edge-band p95 of 7.1 mm (1.5 cm: 5.0).
    pub truncation: f64,
    /// Depth readings outside `[min_depth, max_depth]` are ignored. 1.4 m by
    /// default: the rig's sensor range (a Carmine 1.09 reads 0.35–1.4 m, as
    /// the simulator's sensor does), which `fuse` declares.
    pub min_depth: f64,
    pub max_depth: f64,
    /// Weights saturate here (a running average that can follow slow change);
    /// `f32::INFINITY` for a plain mean.
    pub max_weight: f32,
    /// Pixel stride of the brick-allocation pass (1 = every pixel). A brick
    /// spans ~21 px at 0.6 m with 3 mm voxels, so 2–4 loses nothing visible.
    pub alloc_stride: u32,
    /// Down-weight samples behind the measured surface (Bylow et al. 2013):
    /// weight 1 down to `behind_full_weight` voxels behind, then falling
    /// linearly to 0 at −truncation. Curbs the bulging of the projective
    /// distance at edges seen from behind. `false`: weight 1 everywhere (plain
    /// Curless & Levoy).
    pub behind_falloff: bool,
    pub behind_full_weight: f64,
    /// A pixel whose 4-neighbour is nearer by more than this (metres) is on
    /// the far side of an occluding edge and is not integrated: with
    /// nearest-pixel projection it would stamp `+trunc` onto voxels just
    /// inside the occluder's silhouette and erode objects. `f64::INFINITY`
    /// disables the filter.
    pub edge_jump: f64,
    /// ... and so is a pixel with such a nearer pixel up to this many pixels
    /// away along its row or column (1: the 4-neighbours only). The
    /// sensor's edges wobble by about a pixel (block matching), which puts
    /// background readings that far inside an object's true silhouette,
    /// and their free-space samples, at full weight, outweigh the
    /// down-weighted ones behind the surface. 2 (the default): on the
    /// quickstart's scans p95 near depth edges 13.6 → 7.0 mm, mask IoU
    /// median 0.942 → 0.952; 3 fattens objects (IoU 0.926).
    pub edge_margin_px: u32,
}

impl TsdfParams {
    /// The defaults, which `fuse` declares as its own.
    pub const DEFAULT: TsdfParams = TsdfParams {
        voxel_size: 0.003,
        truncation: 0.015,
        min_depth: 0.1,
        max_depth: 1.4,
        max_weight: f32::INFINITY,
        alloc_stride: 2,
        behind_falloff: true,
        behind_full_weight: 1.0,
        edge_jump: 0.02,
        edge_margin_px: 2,
    };
    /// Voxel edges a declaration may ask for, metres: below 1 mm a tabletop's volume outgrows
    /// memory, above 5 cm an object is a few voxels.
    pub const VOXEL_SIZE_RANGE: [f64; 2] = [0.001, 0.05];
    /// Truncation distances a declaration may ask for, metres.
    pub const TRUNCATION_RANGE: [f64; 2] = [0.002, 0.2];

    /// What [`TsdfVolume::new`] refuses of these params, in words (the ranges
    /// above are what a declaration may ask for; a library caller may go past them).
    pub fn check(&self) -> std::result::Result<(), String> {
        if !(self.voxel_size > 0.0) {
            return Err(format!("need voxel_size > 0 (got {})", self.voxel_size));
        }
        if !(self.truncation >= self.voxel_size) {
            return Err(format!(
                "need truncation ≥ voxel_size: at least one voxel (got {}, {})",
                self.truncation, self.voxel_size
            ));
        }
        if self.alloc_stride == 0 || !(self.max_depth > self.min_depth) || !(self.max_weight >= 1.0)
        {
            return Err("need alloc_stride ≥ 1, max_depth > min_depth, max_weight ≥ 1".into());
        }
        Ok(())
    }
}

impl Default for TsdfParams {
    fn default() -> Self {
        Self::DEFAULT
    }
}

/// What one call to [`TsdfVolume::integrate`] did.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
pub struct IntegrateStats {
    /// Bricks visited (touched by this frame's truncation band).
    pub blocks_touched: usize,
    /// Bricks newly allocated by this frame.
    pub blocks_allocated: usize,
    /// Voxels whose value changed (projected onto a valid depth, not occluded).
    pub voxels_updated: u64,
}

/// Everything about a volume but its voxels (for reports and sidecar files).
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct TsdfMeta {
    pub params: TsdfParams,
    /// World position of voxel (0,0,0).
    pub origin: [f64; 3],
    /// The declared box (its low corner is `origin`).
    pub workspace: Aabb,
    /// Brick grid size.
    pub dims_blocks: [u32; 3],
    pub blocks_allocated: usize,
    pub frames_integrated: u64,
    /// Bytes held by bricks and the brick index.
    pub memory_bytes: usize,
}

/// Weights of one 8×8×8 brick; voxel `(x, y, z)` local is at index `x + 8y + 64z`.
pub(crate) type BrickF32 = [f32; BLOCK_VOXELS];
/// Distances of one brick, quantised to `i16` in units of `truncation / 32767`
/// (0.6 µm at 2 cm): half the bytes the ray caster streams, so a frame's
/// working set stays in L2; [`UNOBSERVED`] marks weight 0.
pub(crate) type BrickI16 = [i16; BLOCK_VOXELS];
/// The distance code of an unobserved voxel.
pub(crate) const UNOBSERVED: i16 = i16::MIN;

/// `floor` for values well inside the i32 range (no libm call on baseline x86-64).
#[inline(always)]
pub(crate) fn ffloor(x: f32) -> i32 {
    let i = x as i32;
    if (i as f32) > x { i - 1 } else { i }
}

/// A brick-sparse TSDF volume over a workspace box. See the module docs.
pub struct TsdfVolume {
    pub(crate) params: TsdfParams,
    pub(crate) origin: Point3<f64>,
    /// The declared box; the voxel grid covers it rounded up to whole bricks.
    workspace: Aabb,
    pub(crate) dims_blocks: [u32; 3],
    /// Dense over the brick grid: slot of the brick in `tsdf`/`weight`, or `EMPTY`.
    pub(crate) block_index: Vec<u32>,
    /// Per allocated brick (slot): distance codes (`UNOBSERVED` = weight 0) and weights,
    /// in two contiguous arrays so the ray caster streams only distances.
    pub(crate) tsdf: Vec<BrickI16>,
    pub(crate) weight: Vec<BrickF32>,
    /// Metres per distance code, and codes per metre.
    pub(crate) q_scale: f32,
    q_inv: f32,
    /// Brick-grid coordinates of each allocated brick.
    pub(crate) block_coords: Vec<[u32; 3]>,
    frames_integrated: u64,
    stamps: Vec<AtomicU32>,
    stamp: u32,
    /// The ray caster's acceleration structures (`crate::raycast`), kept
    /// with the volume so every ray cast between two integrations shares
    /// them: the brick skip field, reset when bricks are allocated, and the
    /// surface-cell boxes, reset by every integration.
    pub(crate) skip: OnceLock<Vec<u8>>,
    pub(crate) surface: OnceLock<Vec<([i32; 3], [i32; 3])>>,
    /// The last frame's range- and edge-filtered depth (a buffer reused by
    /// [`Self::integrate`]).
    filtered_depth: Vec<f32>,
}

impl TsdfVolume {
    /// An empty volume covering `workspace` (rounded up to whole bricks).
    pub fn new(workspace: Aabb, params: TsdfParams) -> Result<Self> {
        params.check().map_err(GeometryError::InvalidParam)?;
        let vs = params.voxel_size;
        let ext = workspace.extent();
        if ext.iter().any(|e| !(*e > 0.0)) {
            return Err(GeometryError::InvalidParam(format!("empty workspace {workspace:?}")));
        }
        let bs = vs * BLOCK as f64;
        let dims = [0, 1, 2].map(|a| ((ext[a] / vs + 1.0) / BLOCK as f64).ceil().max(1.0) as u32);
        let total = dims.iter().map(|&d| d as u64).product::<u64>();
        if total > 1 << 28 || dims.iter().any(|&d| d as u64 * BLOCK as u64 >= 1 << 20) {
            return Err(GeometryError::InvalidParam(format!(
                "workspace of {dims:?} bricks of {bs} m is too large"
            )));
        }
        Ok(Self::with_grid(workspace, dims, params))
    }

    fn with_grid(workspace: Aabb, dims: [u32; 3], params: TsdfParams) -> Self {
        let origin = Point3::from(workspace.min);
        let n = dims.iter().map(|&d| d as usize).product::<usize>();
        TsdfVolume {
            params,
            origin,
            workspace,
            dims_blocks: dims,
            block_index: vec![EMPTY; n],
            tsdf: Vec::new(),
            weight: Vec::new(),
            q_scale: (params.truncation / 32767.0) as f32,
            q_inv: (32767.0 / params.truncation) as f32,
            block_coords: Vec::new(),
            frames_integrated: 0,
            stamps: (0..n).map(|_| AtomicU32::new(0)).collect(),
            stamp: 0,
            skip: OnceLock::new(),
            surface: OnceLock::new(),
            filtered_depth: Vec::new(),
        }
    }

    pub fn params(&self) -> &TsdfParams {
        &self.params
    }

    pub fn voxel_size(&self) -> f64 {
        self.params.voxel_size
    }

    pub fn truncation(&self) -> f64 {
        self.params.truncation
    }

    /// World position of voxel (0,0,0).
    pub fn origin(&self) -> Point3<f64> {
        self.origin
    }

    pub fn dims_blocks(&self) -> [u32; 3] {
        self.dims_blocks
    }

    /// Voxel grid size (`8 ×` brick grid).
    pub fn dims_voxels(&self) -> [u32; 3] {
        self.dims_blocks.map(|d| d * BLOCK as u32)
    }

    /// The declared workspace box (voxels reach up to a brick beyond its
    /// high corner: [`Self::bounds`]).
    pub fn workspace(&self) -> Aabb {
        self.workspace
    }

    /// The box covered by voxel positions.
    pub fn bounds(&self) -> Aabb {
        let d = self.dims_voxels();
        let vs = self.params.voxel_size;
        let o = self.origin;
        Aabb::new([o.x, o.y, o.z], [0, 1, 2].map(|a| o[a] + (d[a] - 1) as f64 * vs))
    }

    pub fn blocks_allocated(&self) -> usize {
        self.tsdf.len()
    }

    pub fn frames_integrated(&self) -> u64 {
        self.frames_integrated
    }

    /// Bytes held by bricks, their coordinates and the brick index.
    pub fn memory_bytes(&self) -> usize {
        self.tsdf.len()
            * (std::mem::size_of::<BrickF32>() + std::mem::size_of::<BrickI16>() + 12 + 8)
            + self.block_index.len() * (4 + 4)
    }

    pub fn meta(&self) -> TsdfMeta {
        TsdfMeta {
            params: self.params,
            origin: [self.origin.x, self.origin.y, self.origin.z],
            workspace: self.workspace,
            dims_blocks: self.dims_blocks,
            blocks_allocated: self.tsdf.len(),
            frames_integrated: self.frames_integrated,
            memory_bytes: self.memory_bytes(),
        }
    }

    /// World position of a voxel.
    pub fn voxel_position(&self, v: [i32; 3]) -> Point3<f64> {
        let vs = self.params.voxel_size;
        Point3::new(
            self.origin.x + v[0] as f64 * vs,
            self.origin.y + v[1] as f64 * vs,
            self.origin.z + v[2] as f64 * vs,
        )
    }

    #[inline]
    pub(crate) fn block_cell(&self, b: [u32; 3]) -> usize {
        b[0] as usize
            + self.dims_blocks[0] as usize
                * (b[1] as usize + self.dims_blocks[1] as usize * b[2] as usize)
    }

    /// Slot of the brick holding voxel `v`, if allocated.
    #[inline]
    pub(crate) fn slot_of_voxel(&self, v: [i32; 3]) -> Option<u32> {
        if v[0] < 0 || v[1] < 0 || v[2] < 0 {
            return None;
        }
        let b = [(v[0] >> 3) as u32, (v[1] >> 3) as u32, (v[2] >> 3) as u32];
        if b[0] >= self.dims_blocks[0] || b[1] >= self.dims_blocks[1] || b[2] >= self.dims_blocks[2]
        {
            return None;
        }
        let s = self.block_index[self.block_cell(b)];
        (s != EMPTY).then_some(s)
    }

    #[inline]
    pub(crate) fn local_index(v: [i32; 3]) -> usize {
        (v[0] & 7) as usize | ((v[1] & 7) as usize) << 3 | ((v[2] & 7) as usize) << 6
    }

    /// Signed distance (metres) of voxel `v`; `None` if unallocated or unobserved.
    #[inline]
    pub fn voxel_tsdf(&self, v: [i32; 3]) -> Option<f32> {
        let s = self.slot_of_voxel(v)?;
        self.decode(self.tsdf[s as usize][Self::local_index(v)])
    }

    /// Metres of a distance code (`None`: unobserved).
    #[inline(always)]
    pub(crate) fn decode(&self, q: i16) -> Option<f32> {
        (q != UNOBSERVED).then_some(q as f32 * self.q_scale)
    }

    /// Distance of local voxel `i` of brick `slot` (`None`: unobserved).
    #[inline]
    pub(crate) fn tsdf_at(&self, slot: usize, i: usize) -> Option<f32> {
        self.decode(self.tsdf[slot][i])
    }

    /// Accumulated weight of voxel `v` (0 if unallocated or unobserved).
    pub fn voxel_weight(&self, v: [i32; 3]) -> f32 {
        self.slot_of_voxel(v).map_or(0.0, |s| self.weight[s as usize][Self::local_index(v)])
    }

    /// Trilinear interpolation of the distance at a point given in voxel
    /// units relative to `origin` (`(p − origin)/voxel_size`). `None` unless
    /// all 8 surrounding voxels are observed.
    #[inline(always)]
    pub(crate) fn sample_grid(&self, g: [f32; 3]) -> Option<f32> {
        let (x, y, z) = (ffloor(g[0]), ffloor(g[1]), ffloor(g[2]));
        let s = self.slot_of_voxel([x, y, z])?;
        self.sample_in(s, [x, y, z], [g[0] - x as f32, g[1] - y as f32, g[2] - z as f32])
    }

    /// [`Self::sample_grid`] when the caller already knows the base voxel
    /// `v = floor(g)`, its brick `slot` and the fractional part `a`.
    #[inline(always)]
    pub(crate) fn sample_in(&self, slot: u32, v: [i32; 3], a: [f32; 3]) -> Option<f32> {
        let q: [i16; 8] = if (v[0] & 7) < 7 && (v[1] & 7) < 7 && (v[2] & 7) < 7 {
            let t = &self.tsdf[slot as usize];
            let i = Self::local_index(v);
            [t[i], t[i + 1], t[i + 8], t[i + 9], t[i + 64], t[i + 65], t[i + 72], t[i + 73]]
        } else {
            self.corners_across_bricks(slot, v)?
        };
        if q.contains(&UNOBSERVED) {
            return None;
        }
        let c = q.map(|x| x as f32);
        let c00 = c[0] + (c[1] - c[0]) * a[0];
        let c10 = c[2] + (c[3] - c[2]) * a[0];
        let c01 = c[4] + (c[5] - c[4]) * a[0];
        let c11 = c[6] + (c[7] - c[6]) * a[0];
        let c0 = c00 + (c10 - c00) * a[1];
        let c1 = c01 + (c11 - c01) * a[1];
        Some((c0 + (c1 - c0) * a[2]) * self.q_scale)
    }

    /// Distance codes of the 8 corners of the cell at voxel `v` (in brick
    /// `slot`) that reaches into neighbouring bricks; `None` if one of those
    /// is unallocated. Looks up only the bricks the cell reaches (usually one
    /// more, a third of all samples of a march land here).
    #[inline(always)]
    fn corners_across_bricks(&self, slot: u32, v: [i32; 3]) -> Option<[i16; 8]> {
        let l = v.map(|x| (x & 7) as usize);
        let b = v.map(|x| (x >> 3) as u32);
        // slots[k]: the brick at offset (k & 1, k >> 1 & 1, k >> 2 & 1).
        let mut slots = [slot; 8];
        for (k, sk) in slots.iter_mut().enumerate().skip(1) {
            let d = [k & 1, (k >> 1) & 1, (k >> 2) & 1];
            if (0..3).any(|a| d[a] == 1 && l[a] != 7) {
                continue;
            }
            let nb = [b[0] + d[0] as u32, b[1] + d[1] as u32, b[2] + d[2] as u32];
            if (0..3).any(|a| nb[a] >= self.dims_blocks[a]) {
                return None;
            }
            let s = self.block_index[self.block_cell(nb)];
            if s == EMPTY {
                return None;
            }
            *sk = s;
        }
        Some(std::array::from_fn(|n| {
            let w = [l[0] + (n & 1), l[1] + ((n >> 1) & 1), l[2] + ((n >> 2) & 1)];
            let k = (w[0] >> 3) | (w[1] >> 3) << 1 | (w[2] >> 3) << 2;
            self.tsdf[slots[k] as usize][(w[0] & 7) | (w[1] & 7) << 3 | (w[2] & 7) << 6]
        }))
    }

    /// Trilinear distance at a world point (`None` where not fully observed).
    pub fn sample(&self, p: &Point3<f64>) -> Option<f32> {
        let vs = self.params.voxel_size;
        let g = (p - self.origin) / vs;
        if g.iter().any(|x| *x < 0.0) {
            return None;
        }
        self.sample_grid([g.x as f32, g.y as f32, g.z as f32])
    }

    /// Gradient of the trilinear distance by central differences (half a
    /// voxel either side); `None` where not observed.
    pub fn gradient(&self, p: &Point3<f64>) -> Option<Vector3<f64>> {
        let h = 0.5 * self.params.voxel_size;
        let mut g = Vector3::zeros();
        for a in 0..3 {
            let mut p1 = *p;
            let mut p0 = *p;
            p1[a] += h;
            p0[a] -= h;
            g[a] = (self.sample(&p1)? as f64 - self.sample(&p0)? as f64) / (2.0 * h);
        }
        Some(g)
    }

    /// Fuses one depth image taken from `camera_to_world` with intrinsics `k`.
    pub fn integrate(
        &mut self,
        depth: &DepthImage,
        k: &Intrinsics,
        camera_to_world: &Pose,
    ) -> Result<IntegrateStats> {
        self.integrate_impl(depth, k, camera_to_world, true)
    }

    /// [`Self::integrate`]; `simd: false` forces the scalar voxel update
    /// (tests check that both give the same bits). Three steps: filter the
    /// depth, allocate the bricks the truncation band touches, update them.
    fn integrate_impl(
        &mut self,
        depth: &DepthImage,
        k: &Intrinsics,
        camera_to_world: &Pose,
        simd: bool,
    ) -> Result<IntegrateStats> {
        k.check_size(depth.width, depth.height)?;
        let p = self.params;
        // Depth range and occluding-edge filter, into a buffer kept between frames.
        let mut filtered = std::mem::take(&mut self.filtered_depth);
        filter_depth(
            depth,
            p.min_depth as f32,
            p.max_depth as f32,
            p.edge_jump as f32,
            p.edge_margin_px,
            &mut filtered,
        );
        let size = [depth.width as usize, depth.height as usize];
        let (touched_slots, newly) = self.allocate(&filtered, size, k, camera_to_world);
        let updated = self.update(&filtered, size, k, camera_to_world, &touched_slots, simd);
        self.filtered_depth = filtered;
        self.frames_integrated += 1;
        if newly > 0 {
            self.skip = OnceLock::new();
        }
        self.surface = OnceLock::new();
        Ok(IntegrateStats {
            blocks_touched: touched_slots.len(),
            blocks_allocated: newly,
            voxels_updated: updated,
        })
    }

    /// Allocates every brick that a pixel's truncation band (`d ± trunc`
    /// along its ray) passes through; returns the slots of all bricks it
    /// touches, in brick-grid order, and how many were new.
    fn allocate(
        &mut self,
        depth: &[f32],
        [w, h]: [usize; 2],
        k: &Intrinsics,
        camera_to_world: &Pose,
    ) -> (Vec<u32>, usize) {
        let p = self.params;
        self.stamp = self.stamp.wrapping_add(1);
        if self.stamp == 0 {
            for s in &self.stamps {
                s.store(0, Ordering::Relaxed);
            }
            self.stamp = 1;
        }
        let stamp = self.stamp;
        let stride = p.alloc_stride as usize;
        let rot = camera_to_world.rotation.to_rotation_matrix();
        let r = rot.matrix();
        let t = camera_to_world.translation.vector;
        let vs = p.voxel_size;
        let inv_bs = 1.0 / (vs * BLOCK as f64);
        // world → brick-grid coordinates: g = (x − origin)/bs + ½/8 (voxel centre rounding)
        let half = 0.5 / BLOCK as f64;
        let trunc = p.truncation;
        let dims = self.dims_blocks;
        let origin = self.origin;
        let stamps = &self.stamps;
        let (kfx, kfy, kcx, kcy) = (k.fx as f32, k.fy as f32, k.cx as f32, k.cy as f32);
        let rm: [[f32; 3]; 3] = [0, 1, 2].map(|i| [0, 1, 2].map(|j| r[(i, j)] as f32));
        let inv_bs_f = inv_bs as f32;
        let trunc_f32 = trunc as f32;
        let g0: [f32; 3] = [0, 1, 2].map(|a| ((t[a] - origin[a]) * inv_bs + half) as f32);
        let marked: Vec<u32> = (0..h)
            .into_par_iter()
            .step_by(stride)
            .fold(Vec::new, |mut out, v| {
                let mut last = usize::MAX;
                let yn = (v as f32 - kcy) / kfy;
                for u in (0..w).step_by(stride) {
                    let d = depth[v * w + u];
                    if d == 0.0 {
                        continue;
                    }
                    // Along the pixel's ray from d − trunc to d + trunc, in
                    // brick-grid units: g(z) = g0 + rg·z.
                    let xn = (u as f32 - kcx) / kfx;
                    let rg =
                        [0, 1, 2].map(|a| (rm[a][0] * xn + rm[a][1] * yn + rm[a][2]) * inv_bs_f);
                    let len = 2.0 * trunc_f32 * (xn * xn + yn * yn + 1.0).sqrt();
                    let n = (len * 2.0 * inv_bs_f).ceil() as usize + 1;
                    let z0 = d - trunc_f32;
                    let dz = 2.0 * trunc_f32 / (n - 1) as f32;
                    for s in 0..n {
                        let z = z0 + dz * s as f32;
                        if z <= 0.0 {
                            continue;
                        }
                        let (gx, gy, gz) =
                            (g0[0] + rg[0] * z, g0[1] + rg[1] * z, g0[2] + rg[2] * z);
                        if gx < 0.0 || gy < 0.0 || gz < 0.0 {
                            continue;
                        }
                        let b = [gx as u32, gy as u32, gz as u32];
                        if b[0] >= dims[0] || b[1] >= dims[1] || b[2] >= dims[2] {
                            continue;
                        }
                        let cell = b[0] as usize
                            + dims[0] as usize * (b[1] as usize + dims[1] as usize * b[2] as usize);
                        if cell == last {
                            continue;
                        }
                        last = cell;
                        let st = &stamps[cell];
                        if st.load(Ordering::Relaxed) != stamp
                            && st.swap(stamp, Ordering::Relaxed) != stamp
                        {
                            out.push(cell as u32);
                        }
                    }
                }
                out
            })
            .reduce(Vec::new, |mut a, mut b| {
                a.append(&mut b);
                a
            });
        let mut marked = marked;
        marked.sort_unstable();
        let mut touched_slots = Vec::with_capacity(marked.len());
        let mut newly = 0;
        for &cell in &marked {
            let cell = cell as usize;
            let mut s = self.block_index[cell];
            if s == EMPTY {
                s = self.tsdf.len() as u32;
                self.tsdf.push([UNOBSERVED; BLOCK_VOXELS]);
                self.weight.push([0.0; BLOCK_VOXELS]);
                let nx = dims[0] as usize;
                let ny = dims[1] as usize;
                self.block_coords.push([
                    (cell % nx) as u32,
                    ((cell / nx) % ny) as u32,
                    (cell / (nx * ny)) as u32,
                ]);
                self.block_index[cell] = s;
                newly += 1;
            }
            touched_slots.push(s);
        }
        (touched_slots, newly)
    }

    /// Updates the voxels of the bricks in `touched_slots` with the frame
    /// (the projective distance, weighted); returns the voxels updated.
    fn update(
        &mut self,
        depth: &[f32],
        [w, h]: [usize; 2],
        k: &Intrinsics,
        camera_to_world: &Pose,
        touched_slots: &[u32],
        simd: bool,
    ) -> u64 {
        let p = self.params;
        let (minz, vs, trunc, origin) =
            (p.min_depth as f32, p.voxel_size, p.truncation, self.origin);
        let r = camera_to_world.rotation.to_rotation_matrix().into_inner();
        let t = camera_to_world.translation.vector;
        // Camera-from-world in f32: c = Rᵀ(x − t).
        let rt = r.transpose();
        let fx = k.fx as f32;
        let fy = k.fy as f32;
        let cx = k.cx as f32 + 0.5; // +½: floor() then gives the nearest pixel centre
        let cy = k.cy as f32 + 0.5;
        let trunc_f = trunc as f32;
        let max_w = p.max_weight;
        let (q_scale, q_inv) = (self.q_scale, self.q_inv);
        let eps_f = (p.behind_full_weight * p.voxel_size) as f32;
        let inv_fall = if p.behind_falloff { 1.0 / (trunc_f - eps_f).max(1e-6) } else { 0.0 };
        let eps_f = if p.behind_falloff { eps_f } else { trunc_f };
        let ex = (rt * Vector3::new(vs, 0.0, 0.0)).map(|x| x as f32);
        let ey = (rt * Vector3::new(0.0, vs, 0.0)).map(|x| x as f32);
        let ez = (rt * Vector3::new(0.0, 0.0, vs)).map(|x| x as f32);
        let ddata = &depth[..];
        let coords = &self.block_coords;
        let mut is_touched = vec![false; self.tsdf.len()];
        for &s in touched_slots {
            is_touched[s as usize] = true;
        }
        let work: Vec<(&mut BrickI16, &mut BrickF32, [u32; 3])> = self
            .tsdf
            .iter_mut()
            .zip(self.weight.iter_mut())
            .enumerate()
            .filter(|(i, _)| is_touched[*i])
            .map(|(i, (t, w))| (t, w, coords[i]))
            .collect();
        let ctx = UpdateCtx {
            origin: origin.coords,
            t,
            rt64: rt,
            vs,
            ex,
            ey,
            ez,
            k: [fx, fy, cx, cy],
            size: [w, h],
            minz,
            trunc: trunc_f,
            eps: eps_f,
            inv_fall,
            max_w,
            q: [q_scale, q_inv],
            depth: ddata,
        };
        #[cfg(target_arch = "x86_64")]
        let fast = simd
            && std::arch::is_x86_feature_detected!("avx2")
            && std::arch::is_x86_feature_detected!("fma");
        #[cfg(not(target_arch = "x86_64"))]
        let _ = simd;
        work.into_par_iter()
            .with_min_len(4)
            .map(|(bt, bw, bc)| {
                #[cfg(target_arch = "x86_64")]
                if fast {
                    // SAFETY: the CPU supports AVX2 and FMA (checked above).
                    return unsafe { update_brick_avx2(&ctx, bt, bw, bc) };
                }
                update_brick(&ctx, bt, bw, bc)
            })
            .sum()
    }

    /// Slots and brick coordinates of all allocated bricks.
    pub(crate) fn allocated(&self) -> impl Iterator<Item = (usize, [u32; 3])> + '_ {
        self.block_coords.iter().copied().enumerate()
    }

    /// Zero crossings of the distance along the grid's x, y and z edges
    /// between observed voxels (the vertices marching cubes would produce),
    /// in world coordinates. Crossings whose two values differ by more than
    /// `max_jump` metres are skipped (silhouette artefacts of the projective
    /// distance); pass `f32::INFINITY` to keep all.
    pub fn surface_points(&self, max_jump: f32) -> Vec<Point3<f32>> {
        let vs = self.params.voxel_size as f32;
        let o = self.origin.map(|x| x as f32);
        let chunks: Vec<Vec<Point3<f32>>> = (0..self.tsdf.len())
            .into_par_iter()
            .map(|slot| {
                let bc = self.block_coords[slot];
                let mut out = Vec::new();
                for i in 0..BLOCK_VOXELS {
                    let Some(a) = self.tsdf_at(slot, i) else { continue };
                    let v = [
                        (bc[0] as usize * BLOCK + (i & 7)) as i32,
                        (bc[1] as usize * BLOCK + ((i >> 3) & 7)) as i32,
                        (bc[2] as usize * BLOCK + (i >> 6)) as i32,
                    ];
                    for axis in 0..3 {
                        let mut n = v;
                        n[axis] += 1;
                        let Some(b) = self.voxel_tsdf(n) else { continue };
                        if (a < 0.0) != (b < 0.0) && (a - b).abs() <= max_jump {
                            let f = a / (a - b);
                            let mut pos = [v[0] as f32, v[1] as f32, v[2] as f32];
                            pos[axis] += f;
                            out.push(Point3::new(
                                o.x + pos[0] * vs,
                                o.y + pos[1] * vs,
                                o.z + pos[2] * vs,
                            ));
                        }
                    }
                }
                out
            })
            .collect();
        chunks.concat()
    }

    // ---- persistence -------------------------------------------------------

    const MAGIC: &'static [u8; 8] = b"DONTSDF\0";
    /// 2 added `edge_margin_px` and the declared workspace's high corner;
    /// version 1 files read with 1 and the grid's bounds.
    const VERSION: u32 = 2;

    /// Writes the volume in this crate's binary format (little-endian):
    /// magic `DONTSDF\0`, version u32, voxel_size, truncation, min_depth,
    /// max_depth (f64), max_weight f32, alloc_stride u32, behind_falloff u32,
    /// behind_full_weight f64, edge_jump f64, edge_margin_px u32, origin 3×f64
    /// (the workspace's low corner), the workspace's high corner 3×f64,
    /// brick grid 3×u32, frames u64, brick count u64, then per brick its
    /// grid coordinates 3×u32, 512 distances f32, 512 weights f32.
    pub fn write_to<W: Write>(&self, mut w: W) -> Result<()> {
        let p = &self.params;
        w.write_all(Self::MAGIC)?;
        w.write_all(&Self::VERSION.to_le_bytes())?;
        for x in [p.voxel_size, p.truncation, p.min_depth, p.max_depth] {
            w.write_all(&x.to_le_bytes())?;
        }
        w.write_all(&p.max_weight.to_le_bytes())?;
        w.write_all(&p.alloc_stride.to_le_bytes())?;
        w.write_all(&(p.behind_falloff as u32).to_le_bytes())?;
        w.write_all(&p.behind_full_weight.to_le_bytes())?;
        w.write_all(&p.edge_jump.to_le_bytes())?;
        w.write_all(&p.edge_margin_px.to_le_bytes())?;
        for a in 0..3 {
            w.write_all(&self.origin[a].to_le_bytes())?;
        }
        for a in 0..3 {
            w.write_all(&self.workspace.max[a].to_le_bytes())?;
        }
        for d in self.dims_blocks {
            w.write_all(&d.to_le_bytes())?;
        }
        w.write_all(&self.frames_integrated.to_le_bytes())?;
        w.write_all(&(self.tsdf.len() as u64).to_le_bytes())?;
        let mut buf = Vec::with_capacity(12 + 8 * BLOCK_VOXELS);
        for (slot, bc) in self.allocated() {
            buf.clear();
            for c in bc {
                buf.extend_from_slice(&c.to_le_bytes());
            }
            for &q in self.tsdf[slot].iter() {
                buf.extend_from_slice(&self.decode(q).unwrap_or(f32::NAN).to_le_bytes());
            }
            for x in self.weight[slot].iter() {
                buf.extend_from_slice(&x.to_le_bytes());
            }
            w.write_all(&buf)?;
        }
        w.flush()?;
        Ok(())
    }

    /// Reads a volume written by [`TsdfVolume::write_to`].
    pub fn read_from<R: Read>(mut r: R) -> Result<Self> {
        fn take<const N: usize, R: Read>(r: &mut R) -> Result<[u8; N]> {
            let mut b = [0u8; N];
            r.read_exact(&mut b)?;
            Ok(b)
        }
        let magic: [u8; 8] = take(&mut r)?;
        if &magic != Self::MAGIC {
            return Err(GeometryError::Format("not a TSDF volume (bad magic)".into()));
        }
        let ver = u32::from_le_bytes(take(&mut r)?);
        if ver != Self::VERSION && ver != 1 {
            return Err(GeometryError::Format(format!(
                "TSDF format version {ver}, expected {}",
                Self::VERSION
            )));
        }
        let f64s = |r: &mut R| -> Result<f64> { Ok(f64::from_le_bytes(take(r)?)) };
        let voxel_size = f64s(&mut r)?;
        let truncation = f64s(&mut r)?;
        let min_depth = f64s(&mut r)?;
        let max_depth = f64s(&mut r)?;
        let max_weight = f32::from_le_bytes(take(&mut r)?);
        let alloc_stride = u32::from_le_bytes(take(&mut r)?);
        let behind_falloff = u32::from_le_bytes(take(&mut r)?) != 0;
        let behind_full_weight = f64s(&mut r)?;
        let edge_jump = f64s(&mut r)?;
        let edge_margin_px = if ver >= 2 { u32::from_le_bytes(take(&mut r)?) } else { 1 };
        let origin = [f64s(&mut r)?, f64s(&mut r)?, f64s(&mut r)?];
        let high =
            if ver >= 2 { Some([f64s(&mut r)?, f64s(&mut r)?, f64s(&mut r)?]) } else { None };
        let mut dims = [0u32; 3];
        for d in &mut dims {
            *d = u32::from_le_bytes(take(&mut r)?);
        }
        let frames = u64::from_le_bytes(take(&mut r)?);
        let nblocks = u64::from_le_bytes(take(&mut r)?) as usize;
        let params = TsdfParams {
            voxel_size,
            truncation,
            min_depth,
            max_depth,
            max_weight,
            alloc_stride,
            behind_falloff,
            behind_full_weight,
            edge_jump,
            edge_margin_px,
        };
        if dims.iter().any(|&d| d == 0 || d as u64 * BLOCK as u64 >= 1 << 20)
            || dims.iter().map(|&d| d as u64).product::<u64>() > 1 << 28
            || !(voxel_size > 0.0)
        {
            return Err(GeometryError::Format(format!(
                "bad brick grid {dims:?} / voxel size {voxel_size}"
            )));
        }
        let grid_high =
            [0, 1, 2].map(|a| origin[a] + (dims[a] as usize * BLOCK - 1) as f64 * voxel_size);
        let high = high.unwrap_or(grid_high);
        if (0..3).any(|a| !(high[a] > origin[a] && high[a] <= grid_high[a] + 1e-9)) {
            return Err(GeometryError::Format(format!(
                "workspace high corner {high:?} outside the grid from {origin:?}"
            )));
        }
        let mut vol = TsdfVolume::with_grid(Aabb::new(origin, high), dims, params);
        vol.frames_integrated = frames;
        let mut buf = vec![0u8; 12 + 8 * BLOCK_VOXELS];
        for _ in 0..nblocks {
            r.read_exact(&mut buf)?;
            let c =
                [0, 1, 2].map(|i| u32::from_le_bytes(buf[4 * i..4 * i + 4].try_into().unwrap()));
            if (0..3).any(|a| c[a] >= dims[a]) {
                return Err(GeometryError::Format(format!("brick {c:?} outside grid {dims:?}")));
            }
            let cell = vol.block_cell(c);
            if vol.block_index[cell] != EMPTY {
                return Err(GeometryError::Format(format!("brick {c:?} stored twice")));
            }
            let mut bt = [UNOBSERVED; BLOCK_VOXELS];
            let mut bw = [0f32; BLOCK_VOXELS];
            for i in 0..BLOCK_VOXELS {
                let o = 12 + 4 * i;
                let t = f32::from_le_bytes(buf[o..o + 4].try_into().unwrap());
                let o = 12 + 4 * (BLOCK_VOXELS + i);
                bw[i] = f32::from_le_bytes(buf[o..o + 4].try_into().unwrap());
                if (bw[i] > 0.0) == t.is_nan()
                    || !(bw[i] >= 0.0)
                    || t.abs() > truncation as f32 * 1.0001
                {
                    return Err(GeometryError::Format(format!(
                        "brick {c:?}: weight/distance invariant broken"
                    )));
                }
                if !t.is_nan() {
                    bt[i] = (t / vol.q_scale).round().clamp(-32767.0, 32767.0) as i16;
                }
            }
            vol.block_index[cell] = vol.tsdf.len() as u32;
            vol.tsdf.push(bt);
            vol.weight.push(bw);
            vol.block_coords.push(c);
        }
        Ok(vol)
    }

    /// Writes the volume to a file (see [`TsdfVolume::write_to`]).
    pub fn save(&self, path: impl AsRef<Path>) -> Result<()> {
        self.write_to(std::io::BufWriter::new(std::fs::File::create(path.as_ref())?))
    }

    /// Reads a volume from a file.
    pub fn load(path: impl AsRef<Path>) -> Result<Self> {
        Self::read_from(std::io::BufReader::new(std::fs::File::open(path.as_ref())?))
    }
}

/// Everything the per-brick update of one frame needs.
struct UpdateCtx<'a> {
    rt64: nalgebra::Matrix3<f64>,
    origin: Vector3<f64>,
    t: Vector3<f64>,
    vs: f64,
    ex: Vector3<f32>,
    ey: Vector3<f32>,
    ez: Vector3<f32>,
    /// fx, fy, cx + ½, cy + ½
    k: [f32; 4],
    size: [usize; 2],
    minz: f32,
    trunc: f32,
    eps: f32,
    inv_fall: f32,
    max_w: f32,
    /// metres per code, codes per metre
    q: [f32; 2],
    depth: &'a [f32],
}

/// [`update_brick`] with the eight voxels of a brick row in the lanes of
/// AVX2 registers (projection, depth gather, fusion, masked stores); the
/// same operations in the same order per voxel, so bit-identical results.
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2,fma")]
fn update_brick_avx2(ctx: &UpdateCtx, bt: &mut BrickI16, bw: &mut BrickF32, bc: [u32; 3]) -> u64 {
    use std::arch::x86_64::*;
    let [fx, fy, cx, cy] = ctx.k;
    let [w, h] = ctx.size;
    let [q_scale, q_inv] = ctx.q;
    let (ex, ey, ez) = (ctx.ex, ctx.ey, ctx.ez);
    let base = ctx.origin
        + Vector3::new(bc[0] as f64, bc[1] as f64, bc[2] as f64) * (ctx.vs * BLOCK as f64);
    let c0 = (ctx.rt64 * (base - ctx.t)).map(|x| x as f32);
    let lane = _mm256_setr_ps(0.0, 1.0, 2.0, 3.0, 4.0, 5.0, 6.0, 7.0);
    let (ex_x, ex_y, ex_z) = (
        _mm256_mul_ps(_mm256_set1_ps(ex.x), lane),
        _mm256_mul_ps(_mm256_set1_ps(ex.y), lane),
        _mm256_mul_ps(_mm256_set1_ps(ex.z), lane),
    );
    let (vfx, vfy, vcx, vcy) =
        (_mm256_set1_ps(fx), _mm256_set1_ps(fy), _mm256_set1_ps(cx), _mm256_set1_ps(cy));
    let (vw, vh, vwi) =
        (_mm256_set1_ps(w as f32), _mm256_set1_ps(h as f32), _mm256_set1_epi32(w as i32));
    let (vminz, zero, one) = (_mm256_set1_ps(ctx.minz), _mm256_setzero_ps(), _mm256_set1_ps(1.0));
    let (vtrunc, vntrunc, vneps) =
        (_mm256_set1_ps(ctx.trunc), _mm256_set1_ps(-ctx.trunc), _mm256_set1_ps(-ctx.eps));
    let (vfall, vmaxw) = (_mm256_set1_ps(ctx.inv_fall), _mm256_set1_ps(ctx.max_w));
    let (vqs, vqi, half, sign) =
        (_mm256_set1_ps(q_scale), _mm256_set1_ps(q_inv), _mm256_set1_ps(0.5), _mm256_set1_ps(-0.0));
    let (qmax, qmin) = (_mm256_set1_epi32(32767), _mm256_set1_epi32(-32767));
    let depth = ctx.depth.as_ptr();
    let mut count = 0u64;
    for z in 0..BLOCK {
        for y in 0..BLOCK {
            let c_row = c0 + ey * y as f32 + ez * z as f32;
            let row = (z * BLOCK + y) * BLOCK;
            // SAFETY (all intrinsics below): AVX2 is enabled for this function;
            // loads and stores stay within this row's 8 voxels of `bt`/`bw`,
            // and the gather reads only lanes whose pixel is inside the image.
            unsafe {
                let px = _mm256_add_ps(_mm256_set1_ps(c_row.x), ex_x);
                let py = _mm256_add_ps(_mm256_set1_ps(c_row.y), ex_y);
                let pz = _mm256_add_ps(_mm256_set1_ps(c_row.z), ex_z);
                let in_front = _mm256_cmp_ps(pz, vminz, _CMP_GT_OQ);
                if _mm256_movemask_ps(in_front) == 0 {
                    continue;
                }
                let inv = _mm256_div_ps(one, pz);
                let uf = _mm256_add_ps(_mm256_mul_ps(_mm256_mul_ps(vfx, px), inv), vcx);
                let vf = _mm256_add_ps(_mm256_mul_ps(_mm256_mul_ps(vfy, py), inv), vcy);
                let inside = _mm256_and_ps(
                    _mm256_and_ps(
                        _mm256_cmp_ps(uf, zero, _CMP_GE_OQ),
                        _mm256_cmp_ps(vf, zero, _CMP_GE_OQ),
                    ),
                    _mm256_and_ps(
                        _mm256_cmp_ps(uf, vw, _CMP_LT_OQ),
                        _mm256_cmp_ps(vf, vh, _CMP_LT_OQ),
                    ),
                );
                let m = _mm256_and_ps(in_front, inside);
                if _mm256_movemask_ps(m) == 0 {
                    continue;
                }
                let mi = _mm256_castps_si256(m);
                let idx = _mm256_and_si256(
                    _mm256_add_epi32(
                        _mm256_mullo_epi32(_mm256_cvttps_epi32(vf), vwi),
                        _mm256_cvttps_epi32(uf),
                    ),
                    mi,
                );
                let d = _mm256_mask_i32gather_ps::<4>(zero, depth, idx, m);
                let sdf = _mm256_sub_ps(d, pz);
                let m = _mm256_and_ps(
                    _mm256_and_ps(m, _mm256_cmp_ps(d, zero, _CMP_GT_OQ)),
                    _mm256_cmp_ps(sdf, vntrunc, _CMP_GT_OQ),
                );
                let bits = _mm256_movemask_ps(m);
                if bits == 0 {
                    continue;
                }
                let val = _mm256_min_ps(sdf, vtrunc);
                let ow = _mm256_blendv_ps(
                    _mm256_mul_ps(_mm256_add_ps(sdf, vtrunc), vfall),
                    one,
                    _mm256_cmp_ps(sdf, vneps, _CMP_GE_OQ),
                );
                let wp = bw.as_mut_ptr().add(row);
                let tp = bt.as_mut_ptr().add(row) as *mut __m128i;
                let wt = _mm256_loadu_ps(wp);
                let old_q = _mm_loadu_si128(tp);
                let old = _mm256_mul_ps(_mm256_cvtepi32_ps(_mm256_cvtepi16_epi32(old_q)), vqs);
                let nw_sum = _mm256_add_ps(wt, ow);
                let blended = _mm256_add_ps(
                    old,
                    _mm256_mul_ps(_mm256_sub_ps(val, old), _mm256_div_ps(ow, nw_sum)),
                );
                let first = _mm256_cmp_ps(wt, zero, _CMP_EQ_OQ);
                let new = _mm256_blendv_ps(blended, val, first);
                let nw = _mm256_blendv_ps(nw_sum, ow, first);
                // Round half away from zero, as update_brick.
                let q = _mm256_mul_ps(new, vqi);
                let qr = _mm256_add_ps(q, _mm256_or_ps(half, _mm256_and_ps(q, sign)));
                let qi = _mm256_max_epi32(_mm256_min_epi32(_mm256_cvttps_epi32(qr), qmax), qmin);
                let packed =
                    _mm_packs_epi32(_mm256_castsi256_si128(qi), _mm256_extracti128_si256::<1>(qi));
                let m16 = _mm_packs_epi32(
                    _mm256_castsi256_si128(_mm256_castps_si256(m)),
                    _mm256_extracti128_si256::<1>(_mm256_castps_si256(m)),
                );
                _mm_storeu_si128(tp, _mm_blendv_epi8(old_q, packed, m16));
                _mm256_storeu_ps(wp, _mm256_blendv_ps(wt, _mm256_min_ps(nw, vmaxw), m));
                count += bits.count_ones() as u64;
            }
        }
    }
    count
}

/// Projects every voxel of one brick into the frame and fuses its sample;
/// returns the number of voxels updated.
#[inline(always)]
fn update_brick(ctx: &UpdateCtx, bt: &mut BrickI16, bw: &mut BrickF32, bc: [u32; 3]) -> u64 {
    let [fx, fy, cx, cy] = ctx.k;
    let [w, h] = ctx.size;
    let (wf, hf) = (w as f32, h as f32);
    let (minz, trunc_f, eps_f, inv_fall, max_w) =
        (ctx.minz, ctx.trunc, ctx.eps, ctx.inv_fall, ctx.max_w);
    let [q_scale, q_inv] = ctx.q;
    let (ex, ey, ez) = (ctx.ex, ctx.ey, ctx.ez);
    let ddata = ctx.depth;
    let base = ctx.origin
        + Vector3::new(bc[0] as f64, bc[1] as f64, bc[2] as f64) * (ctx.vs * BLOCK as f64);
    let c0 = (ctx.rt64 * (base - ctx.t)).map(|x| x as f32);
    let mut count = 0u64;
    for z in 0..BLOCK {
        for y in 0..BLOCK {
            let c_row = c0 + ey * y as f32 + ez * z as f32;
            let row = (z * BLOCK + y) * BLOCK;
            for x in 0..BLOCK {
                // c_row + x·ex, not a running sum: the same rounding as the
                // eight lanes of update_brick_avx2.
                let c = c_row + ex * x as f32;
                let cz = c.z;
                if cz > minz {
                    let inv = 1.0 / cz;
                    let uf = fx * c.x * inv + cx;
                    let vf = fy * c.y * inv + cy;
                    if uf >= 0.0 && vf >= 0.0 && uf < wf && vf < hf {
                        let d = ddata[vf as usize * w + uf as usize];
                        if d > 0.0 {
                            let sdf = d - cz;
                            if sdf > -trunc_f {
                                let val = sdf.min(trunc_f);
                                // Observation weight: 1 in front of and at the
                                // surface, falling linearly to 0 at −trunc behind.
                                let ow =
                                    if sdf >= -eps_f { 1.0 } else { (sdf + trunc_f) * inv_fall };
                                let i = row + x;
                                let wt = bw[i];
                                let old = bt[i] as f32 * q_scale;
                                let (new, nw) = if wt == 0.0 {
                                    (val, ow)
                                } else {
                                    let nw = wt + ow;
                                    (old + (val - old) * (ow / nw), nw)
                                };
                                // Round half away from zero without a libm call.
                                let q = new * q_inv;
                                bt[i] =
                                    ((q + 0.5f32.copysign(q)) as i32).clamp(-32767, 32767) as i16;
                                bw[i] = nw.min(max_w);
                                count += 1;
                            }
                        }
                    }
                }
            }
        }
    }
    count
}

/// Depth with readings outside `[minz, maxz]` and far-side pixels of
/// occluding edges (a 4-neighbour nearer by more than `jump`) set to 0,
/// written into `out` (reused across frames: a fresh 1 MB buffer per frame
/// costs page faults).
fn filter_depth(
    depth: &DepthImage,
    minz: f32,
    maxz: f32,
    jump: f32,
    margin: u32,
    out: &mut Vec<f32>,
) {
    let (w, h) = (depth.width as usize, depth.height as usize);
    out.resize(w * h, 0.0);
    let src = &depth.data;
    if margin > 1 {
        filter_depth_wide(depth, minz, maxz, jump, margin as usize, out);
        return;
    }
    #[cfg(target_arch = "x86_64")]
    let fast = std::arch::is_x86_feature_detected!("avx2");
    out.par_chunks_mut(w).enumerate().for_each(|(v, row)| {
        // Outside the image there is no neighbour: NaN is never "nearer".
        let none = [f32::NAN; 1];
        let nan_row = vec![f32::NAN; if v == 0 || v + 1 == h { w } else { 0 }];
        let up = if v > 0 { &src[(v - 1) * w..v * w] } else { &nan_row[..] };
        let down = if v + 1 < h { &src[(v + 1) * w..(v + 2) * w] } else { &nan_row[..] };
        let rows =
            FilterRows { cur: &src[v * w..(v + 1) * w], up, down, none: &none, minz, maxz, jump };
        #[cfg(target_arch = "x86_64")]
        if fast {
            // SAFETY: the CPU supports AVX2 (checked above).
            unsafe { filter_row_avx2(&rows, row) };
            return;
        }
        filter_row(&rows, row);
    });
}

/// [`filter_depth`] with nearer pixels looked for up to `margin` pixels
/// away along rows and columns. A pixel is on the far side iff
/// `d − n > jump` for the *nearest* valid `n` of its cross (rounding is
/// monotone, so this is exactly the per-neighbour test); each output row
/// first holds that minimum, in loops that vectorise.
fn filter_depth_wide(
    depth: &DepthImage,
    minz: f32,
    maxz: f32,
    jump: f32,
    margin: usize,
    out: &mut [f32],
) {
    let w = depth.width as usize;
    #[cfg(target_arch = "x86_64")]
    let fast = std::arch::is_x86_feature_detected!("avx2");
    let rows = WideRows { src: &depth.data, w, h: depth.height as usize, minz, maxz, jump, margin };
    out.par_chunks_mut(w).enumerate().for_each(|(v, row)| {
        #[cfg(target_arch = "x86_64")]
        if fast {
            // SAFETY: the CPU supports AVX2 (checked above).
            unsafe { wide_row_avx2(&rows, v, row) };
            return;
        }
        wide_row(&rows, v, row);
    });
}

/// What every row of [`filter_depth_wide`] reads.
struct WideRows<'a> {
    src: &'a [f32],
    w: usize,
    h: usize,
    minz: f32,
    maxz: f32,
    jump: f32,
    margin: usize,
}

#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2")]
fn wide_row_avx2(r: &WideRows, v: usize, row: &mut [f32]) {
    wide_row(r, v, row)
}

#[inline(always)]
fn wide_row(r: &WideRows, v: usize, row: &mut [f32]) {
    let (w, h, minz, maxz, jump) = (r.w, r.h, r.minz, r.maxz, r.jump);
    let valid = |d: f32| if (d >= minz) & (d <= maxz) { d } else { f32::INFINITY };
    let cur = &r.src[v * w..(v + 1) * w];
    row.fill(f32::INFINITY);
    for k in 1..=r.margin.min(w) {
        for u in k..w {
            row[u] = row[u].min(valid(cur[u - k]));
        }
        for u in 0..w - k {
            row[u] = row[u].min(valid(cur[u + k]));
        }
    }
    for k in 1..=r.margin {
        for n in [v.checked_sub(k), Some(v + k).filter(|&y| y < h)].into_iter().flatten() {
            for (o, &x) in row.iter_mut().zip(&r.src[n * w..(n + 1) * w]) {
                *o = o.min(valid(x));
            }
        }
    }
    for (o, &d) in row.iter_mut().zip(cur) {
        let keep = (d >= minz) & (d <= maxz) & !(d - *o > jump);
        *o = if keep { d } else { 0.0 };
    }
}

/// One row of [`filter_depth`] and its neighbour rows.
struct FilterRows<'a> {
    cur: &'a [f32],
    up: &'a [f32],
    down: &'a [f32],
    none: &'a [f32; 1],
    minz: f32,
    maxz: f32,
    jump: f32,
}

#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2")]
fn filter_row_avx2(r: &FilterRows, out: &mut [f32]) {
    filter_row(r, out)
}

/// Branch-free over the row so that it vectorises.
#[inline(always)]
fn filter_row(r: &FilterRows, out: &mut [f32]) {
    let (minz, maxz, jump) = (r.minz, r.maxz, r.jump);
    let ok = |d: f32| (d >= minz) & (d <= maxz);
    let keep = |d: f32, l: f32, rt: f32, u: f32, dn: f32| {
        let near = |n: f32| ok(n) & (d - n > jump);
        if ok(d) & !(near(l) | near(rt) | near(u) | near(dn)) { d } else { 0.0 }
    };
    let (c, w) = (r.cur, r.cur.len());
    if w == 0 {
        return;
    }
    if w == 1 {
        out[0] = keep(c[0], r.none[0], r.none[0], r.up[0], r.down[0]);
        return;
    }
    out[0] = keep(c[0], r.none[0], c[1], r.up[0], r.down[0]);
    out[w - 1] = keep(c[w - 1], c[w - 2], r.none[0], r.up[w - 1], r.down[w - 1]);
    let inner = out[1..w - 1]
        .iter_mut()
        .zip(&c[1..w - 1])
        .zip(&c[..w - 2])
        .zip(&c[2..])
        .zip(&r.up[1..w - 1])
        .zip(&r.down[1..w - 1]);
    for (((((o, &d), &l), &rt), &u), &dn) in inner {
        *o = keep(d, l, rt, u, dn);
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::synthetic::{DepthNoise, SyntheticScene, orbit_poses};

    fn frames(n: usize) -> (Intrinsics, Vec<(DepthImage, Pose)>) {
        let scene = SyntheticScene::tabletop();
        let k = Intrinsics::carmine_640x480().scaled(320, 240);
        let poses = orbit_poses(n, Point3::new(0.0, 0.0, 0.05), (0.4, 0.8), (20.0, 80.0), 5);
        let f = poses
            .iter()
            .enumerate()
            .map(|(i, p)| (DepthNoise::default().apply(&scene.render(&k, p).0, i as u64), *p))
            .collect();
        (k, f)
    }

    fn same_bits(a: &TsdfVolume, b: &TsdfVolume) -> bool {
        a.block_coords == b.block_coords
            && a.tsdf == b.tsdf
            && a.weight
                .iter()
                .zip(&b.weight)
                .all(|(x, y)| x.iter().zip(y).all(|(p, q)| p.to_bits() == q.to_bits()))
    }

    #[test]
    fn depth_filter_matches_its_definition() {
        let (w, h) = (37usize, 11usize);
        let mut rng = crate::rng::SplitMix64::new(9);
        let mut depth = DepthImage::new(w as u32, h as u32);
        for d in depth.data.iter_mut() {
            // steps, holes, out-of-range readings and NaNs
            *d = match rng.below(10) {
                0 => 0.0,
                1 => f32::NAN,
                2 => 5.0,
                3 => 0.05,
                _ => 0.5 + 0.02 * rng.below(4) as f32,
            };
        }
        let (minz, maxz, jump) = (0.1, 3.0, 0.02);
        let ok = |d: f32| d >= minz && d <= maxz;
        let at = |u: i64, v: i64| {
            if u < 0 || v < 0 || u >= w as i64 || v >= h as i64 {
                f32::NAN
            } else {
                depth.data[v as usize * w + u as usize]
            }
        };
        for margin in [1, 2, 3] {
            let mut out = Vec::new();
            filter_depth(&depth, minz, maxz, jump, margin, &mut out);
            for v in 0..h as i64 {
                for u in 0..w as i64 {
                    let d = at(u, v);
                    let far_side = (1..=margin as i64)
                        .flat_map(|k| [(-k, 0), (k, 0), (0, -k), (0, k)])
                        .any(|(du, dv)| ok(at(u + du, v + dv)) && d - at(u + du, v + dv) > jump);
                    let want = if ok(d) && !far_side { d } else { 0.0 };
                    assert_eq!(
                        out[v as usize * w + u as usize].to_bits(),
                        want.to_bits(),
                        "margin {margin} at {u},{v}"
                    );
                }
            }
        }
    }

    #[test]
    fn simd_and_scalar_updates_agree_bit_for_bit() {
        let (k, frames) = frames(6);
        let ws = Aabb::new([-0.45, -0.35, -0.05], [0.45, 0.35, 0.3]);
        let mut a = TsdfVolume::new(ws, TsdfParams::default()).unwrap();
        let mut b = TsdfVolume::new(ws, TsdfParams::default()).unwrap();
        for (d, p) in &frames {
            let sa = a.integrate_impl(d, &k, p, true).unwrap();
            let sb = b.integrate_impl(d, &k, p, false).unwrap();
            assert_eq!(sa, sb);
        }
        assert!(a.weight.iter().flatten().filter(|&&w| w > 0.0).count() > 10_000);
        assert!(same_bits(&a, &b));
    }

    /// Same inputs, same volume and same rendered depth, whatever the thread count.
    #[test]
    fn fusion_and_ray_casting_do_not_depend_on_the_thread_count() {
        let (k, frames) = frames(6);
        let ws = Aabb::new([-0.45, -0.35, -0.05], [0.45, 0.35, 0.3]);
        let run = |threads: usize| {
            rayon::ThreadPoolBuilder::new().num_threads(threads).build().unwrap().install(|| {
                let mut v = TsdfVolume::new(ws, TsdfParams::default()).unwrap();
                for (d, p) in &frames {
                    v.integrate(d, &k, p).unwrap();
                }
                let rp = crate::raycast::RaycastParams::default();
                let depth: Vec<u32> = frames
                    .iter()
                    .flat_map(|(_, p)| crate::raycast::render_depth(&v, &k, p, &rp).data)
                    .map(f32::to_bits)
                    .collect();
                (v, depth)
            })
        };
        let (v1, d1) = run(1);
        let (v3, d3) = run(3);
        assert!(same_bits(&v1, &v3));
        assert_eq!(d1, d3);
    }

    #[test]
    fn skip_field_is_exact_chessboard_distance() {
        let params = TsdfParams { voxel_size: 0.01, truncation: 0.02, ..TsdfParams::default() };
        let mut vol = TsdfVolume::new(Aabb::new([0.0; 3], [0.9, 0.7, 0.5]), params).unwrap();
        let dims = vol.dims_blocks;
        let mut rng = crate::rng::SplitMix64::new(3);
        let mut alloc = Vec::new();
        for _ in 0..6 {
            let c = [0, 1, 2].map(|a| rng.below(dims[a] as usize) as u32);
            let cell = vol.block_cell(c);
            if vol.block_index[cell] == EMPTY {
                vol.block_index[cell] = vol.tsdf.len() as u32;
                vol.tsdf.push([UNOBSERVED; BLOCK_VOXELS]);
                vol.weight.push([0.0; BLOCK_VOXELS]);
                vol.block_coords.push(c);
                alloc.push(c);
            }
        }
        let f = vol.skip_field().to_vec();
        for z in 0..dims[2] {
            for y in 0..dims[1] {
                for x in 0..dims[0] {
                    let want = alloc
                        .iter()
                        .map(|c| {
                            (c[0] as i64 - x as i64)
                                .abs()
                                .max((c[1] as i64 - y as i64).abs())
                                .max((c[2] as i64 - z as i64).abs())
                        })
                        .min()
                        .unwrap()
                        .min(255);
                    assert_eq!(f[vol.block_cell([x, y, z])] as i64, want, "at {x},{y},{z}");
                }
            }
        }
    }
}
