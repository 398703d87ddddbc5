//! The views' depth fused into a point cloud with normals.

use don_geometry::camera::{Intrinsics, Pose};
use nalgebra::{Matrix3, Point3, Vector3};
use std::collections::HashMap;

/// One depth view as the robot recorded it.
#[derive(Clone, Debug)]
pub struct DepthView {
    pub k: Intrinsics,
    /// Camera-to-world (OpenCV axes), from forward kinematics and the calibrated extrinsic.
    pub camera_to_world: Pose,
    /// Depth in metres, rows top first; 0 = no reading.
    pub depth_m: Vec<f32>,
}

impl DepthView {
    /// The smallest valid depth in the (2r+1)² window about (u, v), None when all are missing.
    pub fn min_depth_near(&self, u: u32, v: u32, r: u32) -> Option<f32> {
        let (w, h) = (self.k.width, self.k.height);
        let mut best: Option<f32> = None;
        for y in v.saturating_sub(r)..=(v + r).min(h - 1) {
            for x in u.saturating_sub(r)..=(u + r).min(w - 1) {
                let d = self.depth_m[(y * w + x) as usize];
                if d > 0.0 && best.is_none_or(|b| d < b) {
                    best = Some(d);
                }
            }
        }
        best
    }

    /// The world point seen at pixel (u, v) at depth `z`.
    pub fn world_point(&self, u: f64, v: f64, z: f64) -> Point3<f64> {
        self.camera_to_world * self.k.backproject(u, v, z)
    }
}

/// Points (voxel centroids) with unit normals facing the cameras that saw them.
#[derive(Clone, Debug, Default)]
pub struct PointCloud {
    pub points: Vec<Point3<f64>>,
    pub normals: Vec<Vector3<f64>>,
}

type Cell = (i64, i64, i64);

fn cell(p: &Point3<f64>, voxel: f64) -> Cell {
    ((p.x / voxel).floor() as i64, (p.y / voxel).floor() as i64, (p.z / voxel).floor() as i64)
}

/// Back-projects every valid depth pixel within `radius` (horizontally) of `center` and below
/// `center.z + height`, averages them per `voxel`-sized cell (cells of fewer than 3 pixels
/// dropped), and estimates each point's
/// normal from the centroids of its 3×3×3 neighbouring cells (the smallest principal axis),
/// turned toward the mean viewing direction of the cell's pixels.
pub fn fuse(
    views: &[DepthView],
    center: &Point3<f64>,
    radius: f64,
    height: f64,
    voxel: f64,
) -> PointCloud {
    // per cell: sum of points, count, sum of unit directions toward the cameras
    let mut cells: HashMap<Cell, (Vector3<f64>, usize, Vector3<f64>)> = HashMap::new();
    for view in views {
        let (w, h) = (view.k.width, view.k.height);
        let eye = view.camera_to_world.translation.vector;
        for v in 0..h {
            for u in 0..w {
                let z = view.depth_m[(v * w + u) as usize];
                if z <= 0.0 {
                    continue;
                }
                let p = view.world_point(u as f64, v as f64, z as f64);
                let d = p - center;
                if d.x * d.x + d.y * d.y > radius * radius || d.z > height {
                    continue;
                }
                let e =
                    cells.entry(cell(&p, voxel)).or_insert((Vector3::zeros(), 0, Vector3::zeros()));
                e.0 += p.coords;
                e.1 += 1;
                e.2 += (eye - p.coords).normalize();
            }
        }
    }
    // cells seen by fewer than 3 pixels are mostly edge readings the sensor put in mid-air
    cells.retain(|_, (_, n, _)| *n >= 3);
    let mut keys: Vec<Cell> = cells.keys().copied().collect();
    keys.sort_unstable(); // a fixed order: the cloud does not depend on hashing
    let centroid = |c: &Cell| cells.get(c).map(|(s, n, _)| Point3::from(s / *n as f64));
    let mut cloud = PointCloud::default();
    for c in &keys {
        let p = centroid(c).expect("a cell of the map");
        let mut nb = Vec::with_capacity(27);
        for dx in -1..=1 {
            for dy in -1..=1 {
                for dz in -1..=1 {
                    if let Some(q) = centroid(&(c.0 + dx, c.1 + dy, c.2 + dz)) {
                        nb.push(q);
                    }
                }
            }
        }
        let view_dir = cells[c].2;
        let normal = if nb.len() >= 3 {
            let mean = nb.iter().fold(Vector3::zeros(), |a, q| a + q.coords) / nb.len() as f64;
            let cov = nb.iter().fold(Matrix3::zeros(), |a, q| {
                let d = q.coords - mean;
                a + d * d.transpose()
            });
            let eig = cov.symmetric_eigen();
            let i = eig.eigenvalues.imin();
            eig.eigenvectors.column(i).into_owned()
        } else {
            view_dir
        };
        let normal = if normal.dot(&view_dir) < 0.0 { -normal } else { normal };
        cloud.points.push(p);
        cloud.normals.push(normal.normalize());
    }
    cloud
}
