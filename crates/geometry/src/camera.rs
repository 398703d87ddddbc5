//! Pinhole camera model and rigid poses.
//!
//! Conventions (those of `docs/scene-format.md`):
//! * camera frame is OpenCV's: x right, y down, z forward (along the optical axis);
//! * pixel centres are at integer coordinates, the top-left pixel is (0, 0);
//! * depth is the z coordinate in the camera frame (not the range along the ray);
//! * a [`Pose`] is `camera_to_world`: it maps camera-frame points to world points.

use crate::error::{GeometryError, Result};
use nalgebra::{
    Isometry3, Matrix3, Point2, Point3, Rotation3, Translation3, UnitQuaternion, Vector3,
};
use serde::{Deserialize, Serialize};

/// A rigid transform. Used as `camera_to_world` throughout the crate.
pub type Pose = Isometry3<f64>;

/// Pinhole intrinsics of an image of `width × height` pixels (no distortion).
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct Intrinsics {
    pub width: u32,
    pub height: u32,
    pub fx: f64,
    pub fy: f64,
    pub cx: f64,
    pub cy: f64,
}

impl Intrinsics {
    pub fn new(width: u32, height: u32, fx: f64, fy: f64, cx: f64, cy: f64) -> Self {
        Intrinsics { width, height, fx, fy, cx, cy }
    }

    /// The Primesense Carmine 1.09 at 640×480 (values of the authors' code).
    pub fn carmine_640x480() -> Self {
        Intrinsics::new(640, 480, 533.64, 534.78, 319.41, 236.44)
    }

    /// The same camera at another resolution (same field of view). With pixel
    /// centres at integer coordinates, a pixel's left edge is at `u − ½`, so
    /// `c' = (c + ½)·s − ½` and `f' = f·s` per axis.
    pub fn scaled(&self, width: u32, height: u32) -> Self {
        let sx = width as f64 / self.width as f64;
        let sy = height as f64 / self.height as f64;
        Intrinsics {
            width,
            height,
            fx: self.fx * sx,
            fy: self.fy * sy,
            cx: (self.cx + 0.5) * sx - 0.5,
            cy: (self.cy + 0.5) * sy - 0.5,
        }
    }

    /// The 3×3 matrix K.
    pub fn matrix(&self) -> Matrix3<f64> {
        Matrix3::new(self.fx, 0.0, self.cx, 0.0, self.fy, self.cy, 0.0, 0.0, 1.0)
    }

    /// Number of pixels.
    pub fn pixel_count(&self) -> usize {
        self.width as usize * self.height as usize
    }

    /// Continuous pixel coordinates of a camera-frame point; `None` when the
    /// point is not in front of the camera (z ≤ 0).
    pub fn project(&self, p: &Point3<f64>) -> Option<Point2<f64>> {
        if p.z <= 0.0 {
            return None;
        }
        Some(Point2::new(self.fx * p.x / p.z + self.cx, self.fy * p.y / p.z + self.cy))
    }

    /// The pixel (nearest centre) a camera-frame point falls on, if inside the image.
    pub fn pixel_of(&self, p: &Point3<f64>) -> Option<(u32, u32)> {
        let q = self.project(p)?;
        let (u, v) = ((q.x + 0.5).floor(), (q.y + 0.5).floor());
        if u < 0.0 || v < 0.0 || u >= self.width as f64 || v >= self.height as f64 {
            return None;
        }
        Some((u as u32, v as u32))
    }

    /// The camera-frame point at pixel (u, v) with the given depth (z).
    pub fn backproject(&self, u: f64, v: f64, depth: f64) -> Point3<f64> {
        Point3::new((u - self.cx) / self.fx * depth, (v - self.cy) / self.fy * depth, depth)
    }

    /// The ray direction through pixel (u, v) in the camera frame, scaled so that z = 1
    /// (a point at depth `d` on it is `d · ray`).
    pub fn ray(&self, u: f64, v: f64) -> Vector3<f64> {
        Vector3::new((u - self.cx) / self.fx, (v - self.cy) / self.fy, 1.0)
    }

    /// Checks that an image of `width × height` matches these intrinsics.
    pub fn check_size(&self, width: u32, height: u32) -> Result<()> {
        if width != self.width || height != self.height {
            return Err(GeometryError::SizeMismatch(format!(
                "image is {width}×{height}, intrinsics are {}×{}",
                self.width, self.height
            )));
        }
        Ok(())
    }
}

/// A pose from a row-major 4×4 matrix as stored in `poses.json`
/// (`camera_to_world`). The last row must be `[0,0,0,1]` and the rotation
/// block orthonormal with determinant +1 to 1e-4; the rotation is then
/// re-orthonormalised (nearest rotation) so round-off in the file does not
/// accumulate.
pub fn pose_from_rows(m: &[[f64; 4]; 4]) -> Result<Pose> {
    if m.iter().flatten().any(|x| !x.is_finite()) {
        return Err(GeometryError::InvalidPose("non-finite entry".into()));
    }
    let last = m[3];
    if last[0].abs() > 1e-6
        || last[1].abs() > 1e-6
        || last[2].abs() > 1e-6
        || (last[3] - 1.0).abs() > 1e-6
    {
        return Err(GeometryError::InvalidPose(format!(
            "last row is {last:?}, expected [0,0,0,1]"
        )));
    }
    let r = Matrix3::new(
        m[0][0], m[0][1], m[0][2], m[1][0], m[1][1], m[1][2], m[2][0], m[2][1], m[2][2],
    );
    let ortho_err = (r.transpose() * r - Matrix3::identity()).abs().max();
    if ortho_err > 1e-4 {
        return Err(GeometryError::InvalidPose(format!(
            "rotation block not orthonormal (error {ortho_err:.2e})"
        )));
    }
    if r.determinant() < 0.0 {
        return Err(GeometryError::InvalidPose("rotation block is a reflection (det < 0)".into()));
    }
    let rot = Rotation3::from_matrix_eps(&r, 1e-12, 100, Rotation3::identity());
    Ok(Isometry3::from_parts(
        Translation3::new(m[0][3], m[1][3], m[2][3]),
        UnitQuaternion::from_rotation_matrix(&rot),
    ))
}

/// The row-major 4×4 matrix of a pose (inverse of [`pose_from_rows`]).
pub fn pose_to_rows(p: &Pose) -> [[f64; 4]; 4] {
    let m = p.to_homogeneous();
    let mut out = [[0.0; 4]; 4];
    for (r, row) in out.iter_mut().enumerate() {
        for (c, x) in row.iter_mut().enumerate() {
            *x = m[(r, c)];
        }
    }
    out
}

/// Angle (radians, in [0, π]) of the relative rotation between two poses.
pub fn rotation_angle(a: &Pose, b: &Pose) -> f64 {
    a.rotation.angle_to(&b.rotation)
}

/// Distance between the two poses' origins (for camera poses: the optical centres).
pub fn translation_distance(a: &Pose, b: &Pose) -> f64 {
    (a.translation.vector - b.translation.vector).norm()
}

/// A camera-to-world pose of a camera at `eye` looking at `target`, with the
/// image "up" (−y of the camera) as close to `up` as possible. OpenCV frame.
/// Returns `None` when `eye == target` or the viewing direction is parallel to `up`.
pub fn look_at(eye: &Point3<f64>, target: &Point3<f64>, up: &Vector3<f64>) -> Option<Pose> {
    let z = (target - eye).try_normalize(1e-12)?;
    let x = z.cross(up).try_normalize(1e-9)?;
    let y = z.cross(&x);
    let r = Matrix3::from_columns(&[x, y, z]);
    let rot = Rotation3::from_matrix_unchecked(r);
    Some(Isometry3::from_parts(
        Translation3::from(eye.coords),
        UnitQuaternion::from_rotation_matrix(&rot),
    ))
}
