//! Planes and robust plane fitting (RANSAC, then least-squares refinement).

use crate::rng::SplitMix64;
use nalgebra::{Matrix3, Point3, SymmetricEigen, Vector3};
use serde::{Deserialize, Serialize};

/// The plane `normal · p + offset = 0` (unit normal); `signed_distance` is
/// positive on the side the normal points to.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct Plane {
    pub normal: Vector3<f64>,
    pub offset: f64,
}

impl Plane {
    /// Through three points (`None` if they are collinear).
    pub fn through(a: &Point3<f64>, b: &Point3<f64>, c: &Point3<f64>) -> Option<Plane> {
        let n = (b - a).cross(&(c - a)).try_normalize(1e-12)?;
        Some(Plane { normal: n, offset: -n.dot(&a.coords) })
    }

    /// Least-squares plane of points (smallest-eigenvalue direction of the
    /// covariance through the centroid); `None` for fewer than 3 points.
    pub fn least_squares<'a>(points: impl IntoIterator<Item = &'a Point3<f64>>) -> Option<Plane> {
        let pts: Vec<&Point3<f64>> = points.into_iter().collect();
        if pts.len() < 3 {
            return None;
        }
        let c = pts.iter().fold(Vector3::zeros(), |s, p| s + p.coords) / pts.len() as f64;
        let mut cov = Matrix3::zeros();
        for p in &pts {
            let d = p.coords - c;
            cov += d * d.transpose();
        }
        let eig = SymmetricEigen::new(cov);
        let i = eig.eigenvalues.imin();
        let n = eig.eigenvectors.column(i).into_owned().try_normalize(1e-12)?;
        Some(Plane { normal: n, offset: -n.dot(&c) })
    }

    pub fn signed_distance(&self, p: &Point3<f64>) -> f64 {
        self.normal.dot(&p.coords) + self.offset
    }

    /// The same plane with the normal flipped if needed so that `normal · up ≥ 0`.
    pub fn oriented(self, up: &Vector3<f64>) -> Plane {
        if self.normal.dot(up) < 0.0 {
            Plane { normal: -self.normal, offset: -self.offset }
        } else {
            self
        }
    }

    /// An orthonormal in-plane basis (u, v) with u the projection of world x
    /// (or world y if x is nearly normal to the plane) and v = n × u. For the
    /// table z = 0 with normal +z, (u, v) is world (x, y).
    pub fn basis(&self) -> (Vector3<f64>, Vector3<f64>) {
        let n = self.normal;
        let pick = if n.x.abs() < 0.9 { Vector3::x() } else { Vector3::y() };
        let u = (pick - n * n.dot(&pick)).normalize();
        (u, n.cross(&u))
    }

    /// In-plane coordinates of a point (its projection, in the [`Plane::basis`]).
    pub fn plane_coords(&self, p: &Point3<f64>) -> [f64; 2] {
        let (u, v) = self.basis();
        [u.dot(&p.coords), v.dot(&p.coords)]
    }
}

/// RANSAC parameters.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct RansacParams {
    pub iterations: usize,
    /// Inlier distance (metres).
    pub inlier_threshold: f64,
    /// Expected normal direction; the fitted normal is oriented along it.
    pub up: [f64; 3],
    /// Hypotheses tilted more than this (degrees) from `up` are rejected.
    pub max_tilt_deg: f64,
    /// Hypotheses are scored on at most this many points (a deterministic sample).
    pub max_points: usize,
    /// Least-squares refinement rounds on all inliers.
    pub refine_rounds: usize,
    pub seed: u64,
}

impl RansacParams {
    pub const DEFAULT: RansacParams = RansacParams {
        iterations: 500,
        inlier_threshold: 0.004,
        up: [0.0, 0.0, 1.0],
        max_tilt_deg: 30.0,
        max_points: 20_000,
        refine_rounds: 3,
        seed: 0x5eed,
    };
}

impl Default for RansacParams {
    fn default() -> Self {
        Self::DEFAULT
    }
}

/// A fitted plane and its support.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct PlaneFit {
    pub plane: Plane,
    /// Points within the inlier threshold of the refined plane.
    pub inliers: usize,
    pub inlier_fraction: f64,
    /// RMS distance of the inliers.
    pub rms: f64,
}

/// The dominant plane (most inliers among hypotheses within `max_tilt_deg`
/// of `up`), refined by least squares on its inliers. `None` with fewer
/// than 3 points or no admissible hypothesis.
pub fn fit_plane(points: &[Point3<f64>], params: &RansacParams) -> Option<PlaneFit> {
    if points.len() < 3 {
        return None;
    }
    let up = Vector3::from(params.up).try_normalize(1e-12)?;
    let cos_tilt = params.max_tilt_deg.to_radians().cos();
    let mut rng = SplitMix64::new(params.seed);
    let stride = points.len().div_ceil(params.max_points.max(3));
    let sample: Vec<&Point3<f64>> = points.iter().step_by(stride).collect();
    let thr = params.inlier_threshold;
    let mut best: Option<(usize, Plane)> = None;
    for _ in 0..params.iterations {
        let (i, j, k) = (rng.below(sample.len()), rng.below(sample.len()), rng.below(sample.len()));
        if i == j || j == k || i == k {
            continue;
        }
        let Some(pl) = Plane::through(sample[i], sample[j], sample[k]) else { continue };
        if pl.normal.dot(&up).abs() < cos_tilt {
            continue;
        }
        let count = sample.iter().filter(|p| pl.signed_distance(p).abs() < thr).count();
        if best.is_none_or(|(c, _)| count > c) {
            best = Some((count, pl));
        }
    }
    let (_, mut plane) = best?;
    for _ in 0..params.refine_rounds {
        let inl = points.iter().filter(|p| plane.signed_distance(p).abs() < thr);
        match Plane::least_squares(inl) {
            Some(p) => plane = p,
            None => break,
        }
    }
    let plane = plane.oriented(&up);
    let d: Vec<f64> =
        points.iter().map(|p| plane.signed_distance(p)).filter(|d| d.abs() < thr).collect();
    let rms = (d.iter().map(|x| x * x).sum::<f64>() / d.len().max(1) as f64).sqrt();
    Some(PlaneFit {
        plane,
        inliers: d.len(),
        inlier_fraction: d.len() as f64 / points.len() as f64,
        rms,
    })
}
