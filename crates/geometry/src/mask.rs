//! Object masks from the reconstruction alone (paper, Appendix B: "crop the
//! reconstruction to the area above the table").
//!
//! 1. Table: the dominant near-horizontal plane of the reconstruction's
//!    surface points ([`TsdfVolume::surface_points`]) by RANSAC + least
//!    squares ([`crate::plane::fit_plane`]); its extent is the 0.5–99.5 %
//!    range of its inliers in plane coordinates unless bounds are given.
//! 2. Seeds: surface voxels (observed, |distance| ≤ `surface_band` voxels)
//!    whose centre is at least `min_height` and at most `max_height` above
//!    the plane and inside the table's extent and the volume's declared
//!    workspace (the grid reaches up to a brick beyond it, where scenery
//!    may stand).
//! 3. Objects: 26-connected components of the seeds, each taking in the
//!    voxels inside the surface (distance ≤ 0) at least `grow_min_height`
//!    above the plane (and within the bounds above) it reaches through such
//!    voxels (hysteresis: an object's flat parts, lower than `min_height`
//!    and far from its body, stay its own; the voxels just above the table
//!    are in front of it, positive); components smaller than `min_component_voxels` are
//!    dropped; ids 1.. by decreasing size.
//! 4. The labels are grown by `dilation` (chessboard BFS through allocated
//!    voxels) so that an object's lowest rim, below `min_height` and thus not
//!    a seed, still finds its label.
//! 5. Rendering ray-casts the *whole* TSDF (so the table and other objects
//!    occlude as they should) and labels a hit with the grown label of its
//!    nearest voxel, provided the hit lies at least `render_min_height`
//!    above the plane (hits on the table next to an object stay 0).

use crate::camera::{Intrinsics, Pose};
use crate::error::{GeometryError, Result};
use crate::image::{DepthImage, Image, MaskImage};
use crate::mesh::TriangleMesh;
use crate::plane::{Plane, PlaneFit, RansacParams, fit_plane};
use crate::raycast::{RaycastParams, render_with};
use crate::tsdf::{BLOCK, BLOCK_VOXELS, TsdfVolume};
use nalgebra::Point3;
use serde::{Deserialize, Serialize};
use std::collections::VecDeque;

/// Parameters of [`segment_objects`].
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct MaskParams {
    /// Seeds must be this far above the table (metres).
    pub min_height: f64,
    /// Voxels inside the surface this far above the table join a component
    /// they touch (metres; ≥ `min_height`: seeds only).
    pub grow_min_height: f64,
    /// ... and at most this far (crops whatever hangs above the workspace).
    pub max_height: f64,
    /// Rendered hits lower than this above the plane are table (metres).
    /// 4 mm: the reconstruction rounds the corner where an object meets the
    /// table into a skirt; on the quickstart's scans 3 mm left a fifth of
    /// the wrong mask pixels at 3–4 mm (IoU median 0.947 → 0.949 at 4 mm,
    /// 5–6 mm lose more of objects' lower rims than they gain).
    pub render_min_height: f64,
    /// Table extent in plane coordinates `[u_min, u_max, v_min, v_max]`
    /// (for a level table at z = 0: world x and y); `None`: from the inliers.
    pub table_bounds: Option<[f64; 4]>,
    /// Surface voxels: |distance| ≤ this many voxel sizes.
    pub surface_band: f64,
    pub min_component_voxels: usize,
    /// Label growth (metres); `None`: `min_height` + 2 voxels.
    pub dilation: Option<f64>,
    pub plane: RansacParams,
}

impl MaskParams {
    /// The defaults, which `mask` declares as its own.
    pub const DEFAULT: MaskParams = MaskParams {
        min_height: 0.01,
        grow_min_height: 0.003,
        max_height: 0.5,
        render_min_height: 0.004,
        table_bounds: None,
        surface_band: 1.0,
        min_component_voxels: 50,
        dilation: None,
        plane: RansacParams::DEFAULT,
    };
}

impl Default for MaskParams {
    fn default() -> Self {
        Self::DEFAULT
    }
}

/// One object found above the table.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Component {
    pub id: u16,
    /// Voxels in the component (seeds and the inside voxels grown from them).
    pub voxels: usize,
    pub centroid: [f64; 3],
    pub min: [f64; 3],
    pub max: [f64; 3],
}

/// Result of [`segment_objects`]: table plane, objects and a label per voxel
/// (aligned with the volume's bricks; valid for that volume only).
#[derive(Clone, Debug)]
pub struct Segmentation {
    pub table: PlaneFit,
    pub table_bounds: [f64; 4],
    pub components: Vec<Component>,
    pub params: MaskParams,
    /// Grown labels per brick slot.
    labels: Vec<[u16; BLOCK_VOXELS]>,
}

impl Segmentation {
    /// The object id at a world point (0: table / background / nothing).
    pub fn label_at(&self, vol: &TsdfVolume, p: &Point3<f64>) -> u16 {
        let h = self.table.plane.signed_distance(p);
        if h < self.params.render_min_height || h > self.params.max_height {
            return 0;
        }
        let g = (p - vol.origin()) / vol.voxel_size();
        let v =
            [(g.x + 0.5).floor() as i32, (g.y + 0.5).floor() as i32, (g.z + 0.5).floor() as i32];
        match vol.slot_of_voxel(v) {
            Some(s) if (s as usize) < self.labels.len() => {
                self.labels[s as usize][TsdfVolume::local_index(v)]
            }
            _ => 0,
        }
    }

    /// Colours mesh vertices by object (table and background grey).
    pub fn colorize(&self, vol: &TsdfVolume, mesh: &mut TriangleMesh) {
        const PALETTE: [[u8; 3]; 8] = [
            [230, 25, 75],
            [60, 180, 75],
            [255, 225, 25],
            [0, 130, 200],
            [245, 130, 48],
            [145, 30, 180],
            [70, 240, 240],
            [240, 50, 230],
        ];
        mesh.colors = mesh
            .vertices
            .iter()
            .map(|p| match self.label_at(vol, &p.map(|x| x as f64)) {
                0 => [160, 160, 160],
                id => PALETTE[(id as usize - 1) % PALETTE.len()],
            })
            .collect();
    }
}

/// Finds the table and the objects on it (see the module docs).
pub fn segment_objects(vol: &TsdfVolume, params: &MaskParams) -> Result<Segmentation> {
    let vs = vol.voxel_size();
    // 1. table plane
    let pts: Vec<Point3<f64>> =
        vol.surface_points(3.0 * vs as f32).iter().map(|p| p.map(|x| x as f64)).collect();
    let table = fit_plane(&pts, &params.plane).ok_or_else(|| {
        GeometryError::NoPlane(format!(
            "no plane within {}° of up among {} surface points",
            params.plane.max_tilt_deg,
            pts.len()
        ))
    })?;
    let bounds = params
        .table_bounds
        .unwrap_or_else(|| inlier_bounds(&pts, &table.plane, params.plane.inlier_threshold));
    // 2. seeds, 3. connected components, 4. labels grown
    let seeds = seed_labels(vol, params, &table.plane, bounds);
    let (mut labels, components) = components(vol, seeds, params.min_component_voxels);
    let radius = (params.dilation.unwrap_or(params.min_height + 2.0 * vs) / vs).ceil() as u32;
    grow_labels(vol, &mut labels, radius);
    Ok(Segmentation { table, table_bounds: bounds, components, params: *params, labels })
}

/// A seed voxel, not yet in a component.
const SEED: u32 = u32::MAX;
/// A voxel that joins a component it touches but starts none.
const WEAK: u32 = u32::MAX - 1;

/// The table's extent in plane coordinates: the 0.5% and 99.5% quantiles of its inliers.
fn inlier_bounds(pts: &[Point3<f64>], plane: &Plane, inlier_threshold: f64) -> [f64; 4] {
    let (mut us, mut vs): (Vec<f64>, Vec<f64>) = pts
        .iter()
        .filter(|p| plane.signed_distance(p).abs() < inlier_threshold)
        .map(|p| plane.plane_coords(p))
        .map(|[u, v]| (u, v))
        .unzip();
    us.sort_by(f64::total_cmp);
    vs.sort_by(f64::total_cmp);
    let q = |s: &[f64], f: f64| s[((s.len() - 1) as f64 * f).round() as usize];
    [q(&us, 0.005), q(&us, 0.995), q(&vs, 0.005), q(&vs, 0.995)]
}

/// The voxel coordinates of voxel `i` of brick `slot`.
fn voxel_of(vol: &TsdfVolume, slot: usize, i: usize) -> [i32; 3] {
    let bc = vol.block_coords[slot];
    [
        (bc[0] as usize * BLOCK + (i & 7)) as i32,
        (bc[1] as usize * BLOCK + ((i >> 3) & 7)) as i32,
        (bc[2] as usize * BLOCK + (i >> 6)) as i32,
    ]
}

/// The allocated voxels of the 3×3×3 block about `v` (itself included), as (slot, index).
fn neighbourhood(vol: &TsdfVolume, v: [i32; 3]) -> impl Iterator<Item = (u32, usize)> + '_ {
    (-1..=1)
        .flat_map(move |dz| {
            (-1..=1).flat_map(move |dy| (-1..=1).map(move |dx| [v[0] + dx, v[1] + dy, v[2] + dz]))
        })
        .filter_map(|q| vol.slot_of_voxel(q).map(|qs| (qs, TsdfVolume::local_index(q))))
}

/// Per voxel [`SEED`], [`WEAK`] or 0: near the surface, above the table's plane
/// within its bounds and the volume's workspace, and high enough.
fn seed_labels(
    vol: &TsdfVolume,
    params: &MaskParams,
    plane: &Plane,
    bounds: [f64; 4],
) -> Vec<[u32; BLOCK_VOXELS]> {
    let (bu, bv) = plane.basis();
    let workspace = vol.workspace();
    let in_bounds = |p: &Point3<f64>| {
        let (u, v) = (bu.dot(&p.coords), bv.dot(&p.coords));
        u >= bounds[0]
            && u <= bounds[1]
            && v >= bounds[2]
            && v <= bounds[3]
            && workspace.contains(p)
    };
    let band = (params.surface_band * vol.voxel_size()) as f32;
    let mut lab: Vec<[u32; BLOCK_VOXELS]> = vec![[0; BLOCK_VOXELS]; vol.block_coords.len()];
    for (slot, l) in lab.iter_mut().enumerate() {
        for (i, li) in l.iter_mut().enumerate() {
            let Some(t) = vol.tsdf_at(slot, i) else { continue };
            if t > band {
                continue;
            }
            let p = vol.voxel_position(voxel_of(vol, slot, i));
            let h = plane.signed_distance(&p);
            if h <= params.max_height && in_bounds(&p) {
                if h >= params.min_height && t >= -band {
                    *li = SEED;
                } else if h >= params.grow_min_height && t <= 0.0 {
                    *li = WEAK;
                }
            }
        }
    }
    lab
}

/// The seeds' connected components (26-neighbourhood, weak voxels joining),
/// those of at least `min_voxels`, largest first: per voxel its component's
/// id (0: none), and the components.
fn components(
    vol: &TsdfVolume,
    mut lab: Vec<[u32; BLOCK_VOXELS]>,
    min_voxels: usize,
) -> (Vec<[u16; BLOCK_VOXELS]>, Vec<Component>) {
    let nslots = lab.len();
    let mut comps: Vec<(u32, Vec<(u32, u16)>)> = Vec::new(); // (provisional id, members)
    let mut queue = VecDeque::new();
    for slot in 0..nslots {
        for i in 0..BLOCK_VOXELS {
            if lab[slot][i] != SEED {
                continue;
            }
            let id = comps.len() as u32 + 1;
            let mut members = Vec::new();
            lab[slot][i] = id;
            queue.push_back((slot as u32, i as u16));
            while let Some((s, li)) = queue.pop_front() {
                members.push((s, li));
                for (qs, qi) in neighbourhood(vol, voxel_of(vol, s as usize, li as usize)) {
                    if lab[qs as usize][qi] >= WEAK {
                        lab[qs as usize][qi] = id;
                        queue.push_back((qs, qi as u16));
                    }
                }
            }
            comps.push((id, members));
        }
    }
    comps.retain(|(_, m)| m.len() >= min_voxels);
    comps.sort_by(|a, b| b.1.len().cmp(&a.1.len()).then(a.0.cmp(&b.0)));
    comps.truncate(u16::MAX as usize - 1);
    let mut labels: Vec<[u16; BLOCK_VOXELS]> = vec![[0; BLOCK_VOXELS]; nslots];
    let mut components = Vec::new();
    for (n, (_, members)) in comps.iter().enumerate() {
        let id = (n + 1) as u16;
        let mut sum = nalgebra::Vector3::zeros();
        let (mut lo, mut hi) = ([f64::INFINITY; 3], [f64::NEG_INFINITY; 3]);
        for &(s, li) in members {
            labels[s as usize][li as usize] = id;
            let p = vol.voxel_position(voxel_of(vol, s as usize, li as usize));
            sum += p.coords;
            for a in 0..3 {
                lo[a] = lo[a].min(p[a]);
                hi[a] = hi[a].max(p[a]);
            }
        }
        let c = sum / members.len() as f64;
        components.push(Component {
            id,
            voxels: members.len(),
            centroid: [c.x, c.y, c.z],
            min: lo,
            max: hi,
        });
    }
    (labels, components)
}

/// Labels grown breadth first into unlabelled allocated voxels, up to `radius` voxels (254 at most).
fn grow_labels(vol: &TsdfVolume, labels: &mut [[u16; BLOCK_VOXELS]], radius: u32) {
    let mut dist: Vec<[u8; BLOCK_VOXELS]> = vec![[u8::MAX; BLOCK_VOXELS]; labels.len()];
    let mut queue = VecDeque::new();
    for (slot, l) in labels.iter().enumerate() {
        for (i, &id) in l.iter().enumerate() {
            if id != 0 {
                dist[slot][i] = 0;
                queue.push_back((slot as u32, i as u16));
            }
        }
    }
    while let Some((s, li)) = queue.pop_front() {
        let d = dist[s as usize][li as usize];
        if d as u32 >= radius.min(254) {
            continue;
        }
        let id = labels[s as usize][li as usize];
        for (qs, qi) in neighbourhood(vol, voxel_of(vol, s as usize, li as usize)) {
            if dist[qs as usize][qi] == u8::MAX {
                dist[qs as usize][qi] = d + 1;
                labels[qs as usize][qi] = id;
                queue.push_back((qs, qi as u16));
            }
        }
    }
}

/// Renders the object-id mask of a frame with occlusion (ray casting the
/// whole reconstruction). `seg` must come from the same `vol`.
pub fn render_mask(
    vol: &TsdfVolume,
    seg: &Segmentation,
    k: &Intrinsics,
    camera_to_world: &Pose,
    params: &RaycastParams,
) -> MaskImage {
    render_with(vol, k, camera_to_world, params, 0u16, |h| {
        seg.label_at(vol, &h.point.map(|x| x as f64))
    })
}

/// Depth and mask in one pass.
pub fn render_depth_and_mask(
    vol: &TsdfVolume,
    seg: &Segmentation,
    k: &Intrinsics,
    camera_to_world: &Pose,
    params: &RaycastParams,
) -> (DepthImage, MaskImage) {
    let both: Image<(f32, u16)> =
        render_with(vol, k, camera_to_world, params, (0.0f32, 0u16), |h| {
            (h.depth, seg.label_at(vol, &h.point.map(|x| x as f64)))
        });
    (both.map(|x| x.0), both.map(|x| x.1))
}
