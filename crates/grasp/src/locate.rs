//! Finding the target in new views: best descriptor match per view, back-projection.

use don_eval::metrics::Descriptors;
use don_geometry::camera::{Intrinsics, Pose};
use nalgebra::Point3;
use serde::Serialize;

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

/// A view's best match.
#[derive(Clone, Copy, Debug, PartialEq, Serialize)]
pub struct ViewMatch {
    pub view: usize,
    /// Pixel in the view's depth image.
    pub pixel: (u32, u32),
    /// L2 distance in descriptor space.
    pub distance: f32,
}

/// Where the target is, or that no view shows it.
#[derive(Clone, Debug, PartialEq)]
pub enum Located {
    Found {
        /// The best match under the threshold with a depth reading near it.
        best: ViewMatch,
        point: Point3<f64>,
        /// Every view's best match (under the threshold or not).
        per_view: Vec<ViewMatch>,
    },
    NotFound {
        per_view: Vec<ViewMatch>,
    },
}

impl Located {
    pub fn per_view(&self) -> &[ViewMatch] {
        match self {
            Located::Found { per_view, .. } | Located::NotFound { per_view } => per_view,
        }
    }
    /// The smallest descriptor distance of any view (NaN with no views).
    pub fn best_distance(&self) -> f32 {
        match self {
            Located::Found { best, .. } => best.distance,
            Located::NotFound { per_view } => per_view.iter().map(|m| m.distance).fold(f32::NAN, f32::min),
        }
    }
}

/// The pixel of `desc` nearest to `target` in descriptor space (eq. 6) and its distance.
pub fn best_match(desc: &Descriptors, target: &[f32]) -> (u32, f32) {
    assert_eq!(desc.dim, target.len(), "target descriptor has {} values, images {}", target.len(), desc.dim);
    let mut best = (0u32, f32::INFINITY);
    for (i, d) in desc.data.chunks_exact(desc.dim).enumerate() {
        let d2: f32 = d.iter().zip(target).map(|(a, b)| (a - b) * (a - b)).sum();
        if d2 < best.1 {
            best = (i as u32, d2);
        }
    }
    (best.0, best.1.sqrt())
}

/// The target's best match in each view (descriptors may be at another resolution than the
/// depth: pixels scale); the best under `threshold` whose `window`-pixel neighbourhood has a
/// depth reading gives the point, with the minimum depth of that window (the authors').
pub fn locate(views: &[DepthView], descriptors: &[Descriptors], target: &[f32], threshold: f32, window: u32) -> Located {
    assert_eq!(views.len(), descriptors.len(), "one descriptor image per view");
    let mut per_view = Vec::with_capacity(views.len());
    for (i, (view, desc)) in views.iter().zip(descriptors).enumerate() {
        let (p, distance) = best_match(desc, target);
        let (du, dv) = (p % desc.width, p / desc.width);
        // descriptor pixel centre → depth pixel (pixel centres at integer coordinates)
        let sx = view.k.width as f64 / desc.width as f64;
        let sy = view.k.height as f64 / desc.height as f64;
        let u = (((du as f64 + 0.5) * sx - 0.5).round() as u32).min(view.k.width - 1);
        let v = (((dv as f64 + 0.5) * sy - 0.5).round() as u32).min(view.k.height - 1);
        per_view.push(ViewMatch { view: i, pixel: (u, v), distance });
    }
    let mut order: Vec<&ViewMatch> = per_view.iter().filter(|m| m.distance < threshold).collect();
    order.sort_by(|a, b| a.distance.total_cmp(&b.distance));
    for m in order {
        let view = &views[m.view];
        if let Some(z) = view.min_depth_near(m.pixel.0, m.pixel.1, window / 2) {
            let point = view.world_point(m.pixel.0 as f64, m.pixel.1 as f64, z as f64);
            return Located::Found { best: *m, point, per_view };
        }
    }
    Located::NotFound { per_view }
}
