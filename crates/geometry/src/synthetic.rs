//! Analytic scenes for tests and benchmarks: a table top with primitives on
//! it, rendered by exact ray–primitive intersection, camera orbits like a
//! robot's scan, and a depth-noise model of the Carmine-class sensor.
//!
//! This is independent ground truth for the rest of the crate: nothing here
//! uses the TSDF. Ids follow `gt/NNNNNN_object.png`: 0 = table/background,
//! objects from 1.

use crate::camera::{Intrinsics, Pose, look_at};
use crate::image::{DepthImage, MaskImage};
use crate::rng::{SplitMix64, mix_seed};
use nalgebra::{Point3, UnitQuaternion, Vector3};
use rayon::prelude::*;

/// An analytic surface.
#[derive(Clone, Debug, PartialEq)]
pub enum Shape {
    /// The rectangle z = 0, |x − cx| ≤ hx, |y − cy| ≤ hy (a table top).
    TableTop {
        center: [f64; 2],
        half: [f64; 2],
    },
    Sphere {
        center: Point3<f64>,
        radius: f64,
    },
    /// A box turned by `yaw` (radians) about the world z axis.
    Cuboid {
        center: Point3<f64>,
        half: Vector3<f64>,
        yaw: f64,
    },
    /// A capped cylinder with a vertical axis.
    Cylinder {
        center: Point3<f64>,
        radius: f64,
        half_height: f64,
    },
}

const EPS: f64 = 1e-9;

fn yaw_to_local(p: &Vector3<f64>, yaw: f64) -> Vector3<f64> {
    let (s, c) = yaw.sin_cos();
    Vector3::new(c * p.x + s * p.y, -s * p.x + c * p.y, p.z)
}

impl Shape {
    /// Smallest ray parameter `t > 0` with `o + t·d` on the surface.
    pub fn intersect(&self, o: &Point3<f64>, d: &Vector3<f64>) -> Option<f64> {
        match self {
            Shape::TableTop { center, half } => {
                if d.z.abs() < EPS {
                    return None;
                }
                let t = -o.z / d.z;
                let p = o + d * t;
                (t > EPS
                    && (p.x - center[0]).abs() <= half[0]
                    && (p.y - center[1]).abs() <= half[1])
                    .then_some(t)
            }
            Shape::Sphere { center, radius } => {
                let oc = o - center;
                let a = d.dot(d);
                let b = oc.dot(d);
                let c = oc.dot(&oc) - radius * radius;
                let disc = b * b - a * c;
                if disc < 0.0 {
                    return None;
                }
                let sq = disc.sqrt();
                let t0 = (-b - sq) / a;
                let t1 = (-b + sq) / a;
                if t0 > EPS {
                    Some(t0)
                } else if t1 > EPS {
                    Some(t1)
                } else {
                    None
                }
            }
            Shape::Cuboid { center, half, yaw } => {
                let ol = yaw_to_local(&(o - center), *yaw);
                let dl = yaw_to_local(d, *yaw);
                let (mut tn, mut tf) = (f64::NEG_INFINITY, f64::INFINITY);
                for a in 0..3 {
                    if dl[a].abs() < EPS {
                        if ol[a].abs() > half[a] {
                            return None;
                        }
                    } else {
                        let mut t0 = (-half[a] - ol[a]) / dl[a];
                        let mut t1 = (half[a] - ol[a]) / dl[a];
                        if t0 > t1 {
                            std::mem::swap(&mut t0, &mut t1);
                        }
                        tn = tn.max(t0);
                        tf = tf.min(t1);
                    }
                }
                if tn > tf {
                    return None;
                }
                if tn > EPS {
                    Some(tn)
                } else if tf > EPS {
                    Some(tf)
                } else {
                    None
                }
            }
            Shape::Cylinder { center, radius, half_height } => {
                let ol = o - center;
                let mut best = f64::INFINITY;
                let a = d.x * d.x + d.y * d.y;
                if a > EPS * EPS {
                    let b = ol.x * d.x + ol.y * d.y;
                    let c = ol.x * ol.x + ol.y * ol.y - radius * radius;
                    let disc = b * b - a * c;
                    if disc >= 0.0 {
                        let sq = disc.sqrt();
                        for t in [(-b - sq) / a, (-b + sq) / a] {
                            if t > EPS && (ol.z + t * d.z).abs() <= *half_height {
                                best = best.min(t);
                            }
                        }
                    }
                }
                if d.z.abs() > EPS {
                    for zc in [-half_height, *half_height] {
                        let t = (zc - ol.z) / d.z;
                        let (x, y) = (ol.x + t * d.x, ol.y + t * d.y);
                        if t > EPS && x * x + y * y <= radius * radius {
                            best = best.min(t);
                        }
                    }
                }
                best.is_finite().then_some(best)
            }
        }
    }

    /// Euclidean distance from `p` to the surface.
    pub fn distance(&self, p: &Point3<f64>) -> f64 {
        match self {
            Shape::TableTop { center, half } => {
                let dx = ((p.x - center[0]).abs() - half[0]).max(0.0);
                let dy = ((p.y - center[1]).abs() - half[1]).max(0.0);
                (dx * dx + dy * dy + p.z * p.z).sqrt()
            }
            Shape::Sphere { center, radius } => ((p - center).norm() - radius).abs(),
            Shape::Cuboid { center, half, yaw } => {
                let q = yaw_to_local(&(p - center), *yaw).abs() - half;
                let outside = q.map(|x| x.max(0.0)).norm();
                let inside = q.max().min(0.0);
                (outside + inside).abs()
            }
            Shape::Cylinder { center, radius, half_height } => {
                let l = p - center;
                let dr = (l.x * l.x + l.y * l.y).sqrt() - radius;
                let dz = l.z.abs() - half_height;
                let outside = (dr.max(0.0).powi(2) + dz.max(0.0).powi(2)).sqrt();
                (outside + dr.max(dz).min(0.0)).abs()
            }
        }
    }
}

/// A shape with an id (0 = table/background, objects from 1).
#[derive(Clone, Debug, PartialEq)]
pub struct SceneObject {
    pub id: u16,
    pub shape: Shape,
}

/// A set of analytic surfaces.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct SyntheticScene {
    pub objects: Vec<SceneObject>,
}

impl SyntheticScene {
    /// A 0.8 × 0.6 m table top at z = 0 holding a sphere (id 1), a turned box
    /// (id 2) and a cylinder (id 3), well apart.
    pub fn tabletop() -> Self {
        SyntheticScene::on_table([
            SceneObject {
                id: 1,
                shape: Shape::Sphere { center: Point3::new(0.08, 0.07, 0.06), radius: 0.06 },
            },
            SceneObject {
                id: 2,
                shape: Shape::Cuboid {
                    center: Point3::new(-0.09, -0.04, 0.045),
                    half: Vector3::new(0.05, 0.035, 0.045),
                    yaw: 0.5,
                },
            },
            SceneObject {
                id: 3,
                shape: Shape::Cylinder {
                    center: Point3::new(0.07, -0.11, 0.05),
                    radius: 0.035,
                    half_height: 0.05,
                },
            },
        ])
    }

    /// The 0.8 × 0.6 m table top at z = 0 (id 0, the first object) with `objects` on it.
    pub fn on_table(objects: impl IntoIterator<Item = SceneObject>) -> Self {
        let table =
            SceneObject { id: 0, shape: Shape::TableTop { center: [0.0, 0.0], half: [0.4, 0.3] } };
        SyntheticScene { objects: std::iter::once(table).chain(objects).collect() }
    }

    /// Nearest hit `(t, id)` along `o + t·d`.
    pub fn intersect(&self, o: &Point3<f64>, d: &Vector3<f64>) -> Option<(f64, u16)> {
        self.objects
            .iter()
            .filter_map(|ob| ob.shape.intersect(o, d).map(|t| (t, ob.id)))
            .min_by(|a, b| a.0.total_cmp(&b.0))
    }

    /// Where the surface point seen through pixel `idx` of camera A (pose `a`) appears in
    /// camera B (pose `b`), both with intrinsics `k`, by ray casting: the truth of a
    /// correspondence. None when A sees nothing there or B does not see the point (the first
    /// hit from B toward it is not within 1 mm of it); the point may fall outside B's image.
    pub fn true_match(&self, k: &Intrinsics, a: &Pose, b: &Pose, idx: u32) -> Option<(f64, f64)> {
        let o = Point3::from(a.translation.vector);
        let d = a.rotation * k.ray((idx % k.width) as f64, (idx / k.width) as f64);
        let (t, _) = self.intersect(&o, &d)?;
        let x = o + d * t;
        let q = k.project(&(b.inverse() * x))?;
        let ob = Point3::from(b.translation.vector);
        let to = x - ob;
        let (tb, _) = self.intersect(&ob, &to)?;
        ((1.0 - tb) * to.norm() < 1e-3).then_some((q.x, q.y))
    }

    /// Distance from `p` to the nearest surface of any object (table included).
    pub fn distance(&self, p: &Point3<f64>) -> f64 {
        self.objects.iter().map(|o| o.shape.distance(p)).fold(f64::INFINITY, f64::min)
    }

    /// Exact depth (z along the optical axis, 0 = nothing) and object ids
    /// through every pixel centre.
    pub fn render(&self, k: &Intrinsics, camera_to_world: &Pose) -> (DepthImage, MaskImage) {
        let (w, h) = (k.width as usize, k.height as usize);
        let mut depth = DepthImage::new(k.width, k.height);
        let mut ids = MaskImage::new(k.width, k.height);
        let o = Point3::from(camera_to_world.translation.vector);
        let r = camera_to_world.rotation;
        depth.data.par_chunks_mut(w).zip(ids.data.par_chunks_mut(w)).enumerate().for_each(
            |(v, (drow, irow))| {
                for u in 0..w {
                    let d = r * k.ray(u as f64, v as f64);
                    if let Some((t, id)) = self.intersect(&o, &d) {
                        drow[u] = t as f32; // d has unit z in the camera frame, so t is depth
                        irow[u] = id;
                    }
                }
            },
        );
        debug_assert_eq!(depth.data.len(), w * h);
        (depth, ids)
    }
}

/// `n` camera poses around `target` like a robot's scan: azimuth sweeping
/// once around, elevation going up and down three times between the bounds
/// (degrees above the horizon), distance uniform in `radius`, the look-at
/// point jittered by ±2 cm and the camera rolled by ±15°. Deterministic in `seed`.
pub fn orbit_poses(
    n: usize,
    target: Point3<f64>,
    radius: (f64, f64),
    elevation_deg: (f64, f64),
    seed: u64,
) -> Vec<Pose> {
    let mut rng = SplitMix64::new(seed);
    (0..n)
        .map(|i| {
            let s = i as f64 / n.max(1) as f64;
            let az = std::f64::consts::TAU * s + 0.05 * (rng.uniform() - 0.5);
            let tri = 1.0 - ((3.0 * s).fract() * 2.0 - 1.0).abs(); // 0→1→0, three times
            let el = (elevation_deg.0 + (elevation_deg.1 - elevation_deg.0) * tri).to_radians();
            let rad = radius.0 + (radius.1 - radius.0) * rng.uniform();
            let eye =
                target + Vector3::new(el.cos() * az.cos(), el.cos() * az.sin(), el.sin()) * rad;
            let jitter =
                Vector3::new(rng.uniform() - 0.5, rng.uniform() - 0.5, rng.uniform() - 0.5) * 0.04;
            let pose = look_at(&eye, &(target + jitter), &Vector3::z())
                .expect("camera not looking straight down");
            let roll = (rng.uniform() - 0.5) * 30f64.to_radians();
            pose * UnitQuaternion::from_axis_angle(&Vector3::z_axis(), roll)
        })
        .collect()
}

/// Depth noise of a structured-light sensor (Nguyen, Izadi, Lovell 2012):
/// axial σ(z) = `sigma_base + sigma_quad·(z − z_ref)²`, random dropout,
/// dropout next to depth discontinuities, quantisation.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct DepthNoise {
    pub sigma_base: f64,
    pub sigma_quad: f64,
    pub z_ref: f64,
    /// Probability that any pixel reads 0.
    pub dropout: f64,
    /// Probability that a pixel on the far side of a depth jump reads 0.
    pub edge_dropout: f64,
    /// Depth difference to a 4-neighbour that counts as a jump (metres).
    pub edge_jump: f64,
    /// Output is rounded to multiples of this (metres; 0.001 = uint16 mm).
    pub quantum: f64,
}

impl Default for DepthNoise {
    fn default() -> Self {
        DepthNoise {
            sigma_base: 0.0012,
            sigma_quad: 0.0019,
            z_ref: 0.4,
            dropout: 0.01,
            edge_dropout: 0.5,
            edge_jump: 0.02,
            quantum: 0.001,
        }
    }
}

impl DepthNoise {
    /// No noise, no holes, no quantisation.
    pub fn none() -> Self {
        DepthNoise {
            sigma_base: 0.0,
            sigma_quad: 0.0,
            z_ref: 0.0,
            dropout: 0.0,
            edge_dropout: 0.0,
            edge_jump: f64::INFINITY,
            quantum: 0.0,
        }
    }

    /// A noisy copy of `depth`; deterministic in `seed` (independent per row,
    /// so the result does not depend on thread count).
    pub fn apply(&self, depth: &DepthImage, seed: u64) -> DepthImage {
        let (w, h) = (depth.width as usize, depth.height as usize);
        let mut out = depth.clone();
        out.data.par_chunks_mut(w).enumerate().for_each(|(v, row)| {
            let mut rng = SplitMix64::new(mix_seed(seed, v as u64));
            for u in 0..w {
                let z = depth.data[v * w + u] as f64;
                // Draw all numbers unconditionally so streams do not shift.
                let (n, drop, edge) = (rng.normal(), rng.uniform(), rng.uniform());
                if z <= 0.0 {
                    row[u] = 0.0;
                    continue;
                }
                let far_side = [(-1i64, 0i64), (1, 0), (0, -1), (0, 1)].iter().any(|&(du, dv)| {
                    let (x, y) = (u as i64 + du, v as i64 + dv);
                    if x < 0 || y < 0 || x >= w as i64 || y >= h as i64 {
                        return false;
                    }
                    let zn = depth.data[y as usize * w + x as usize] as f64;
                    zn > 0.0 && z - zn > self.edge_jump
                });
                if drop < self.dropout || (far_side && edge < self.edge_dropout) {
                    row[u] = 0.0;
                    continue;
                }
                let sigma = self.sigma_base + self.sigma_quad * (z - self.z_ref).powi(2);
                let mut zn = z + sigma * n;
                if self.quantum > 0.0 {
                    zn = (zn / self.quantum).round() * self.quantum;
                }
                row[u] = if zn > 0.0 { zn as f32 } else { 0.0 };
            }
        });
        out
    }
}
