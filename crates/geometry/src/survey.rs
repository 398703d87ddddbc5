//! What a scan's depth says before anything is fused: per frame how many
//! readings and their median, the readings in world coordinates (through
//! the recorded poses), the dominant plane among them (the table, in any
//! orientation) and each camera's height above it. Import checks a log's
//! declared units and up axis with it, and fuse and mask say with it why
//! they found nothing (depth units, the world's up axis, the workspace box).
//!
//! Why it tells units apart: a reading at the wrong scale `s` puts a table
//! point `X` seen from camera `C` at `C + s (X − C)`, so each frame's table
//! moves toward (or away from) its own camera. A scan whose cameras stand at
//! different heights then has no common plane; one at a constant height has
//! a plane parallel to the true one, whose cameras stand `s` times their
//! true height above it: centimetres read as millimetres put a camera 60 cm
//! above its table 6 cm above it, 0.1 mm read as millimetres 6 m.

use crate::camera::{Intrinsics, Pose};
use crate::image::DepthImage;
use crate::plane::{RansacParams, fit_plane};
use nalgebra::{Point3, Vector3};
use serde::Serialize;

/// How much of a scan is surveyed.
#[derive(Clone, Copy, Debug)]
pub struct SurveyParams {
    /// Every n-th pixel in each direction.
    pub stride_px: usize,
    /// A point this close to the dominant plane is on it, metres.
    pub inlier_m: f64,
    /// A frame sees the plane when this share of its points are on it.
    pub frame_share: f64,
}

impl Default for SurveyParams {
    fn default() -> Self {
        SurveyParams { stride_px: 4, inlier_m: 0.01, frame_share: 0.2 }
    }
}

/// `k` frame indices spread evenly over `n` (all of them when `n ≤ k`).
pub fn spread(n: usize, k: usize) -> Vec<usize> {
    if n <= k {
        return (0..n).collect();
    }
    let mut v: Vec<usize> =
        (0..k).map(|i| ((i as f64 + 0.5) * n as f64 / k as f64) as usize).collect();
    v.dedup();
    v
}

/// One surveyed frame.
#[derive(Clone, Debug, Serialize)]
pub struct FrameDepth {
    pub frame: usize,
    /// Pixels with a reading (> 0) among those surveyed.
    pub readings: usize,
    /// Median reading, metres; none for a blank frame.
    pub median_m: Option<f64>,
    /// The camera's height above the dominant plane (on the side the cameras are), metres.
    pub camera_height_m: Option<f64>,
    /// Share of this frame's points on the dominant plane.
    pub on_plane: f64,
}

/// The dominant plane of the surveyed readings, its normal toward the cameras.
#[derive(Clone, Debug, Serialize)]
pub struct Table {
    pub normal: [f64; 3],
    pub offset: f64,
    /// Angle between the normal and world +z, degrees (0: z is up).
    pub tilt_deg: f64,
    /// Share of all surveyed points on it.
    pub inlier_fraction: f64,
    /// Frames (of those with readings) that see it.
    pub frames_seeing: usize,
    /// Median camera height above it, metres.
    pub camera_height_m: f64,
    /// Where it lies along z at the median of its points (for a level table: its height).
    pub z_m: f64,
}

/// What the depth of some frames says.
#[derive(Clone, Debug, Serialize)]
pub struct Survey {
    pub frames: Vec<FrameDepth>,
    pub table: Option<Table>,
    /// 5th and 95th percentiles of the points' world coordinates, per axis.
    pub low: [f64; 3],
    pub high: [f64; 3],
    /// Median of the frames' medians, metres.
    pub median_m: Option<f64>,
    #[serde(skip)]
    pub points: Vec<Point3<f64>>,
}

impl Survey {
    /// Frames with at least one reading.
    pub fn with_readings(&self) -> usize {
        self.frames.iter().filter(|f| f.readings > 0).count()
    }

    /// Share of the surveyed points inside the box `[lo, hi]`.
    pub fn share_inside(&self, lo: [f64; 3], hi: [f64; 3]) -> f64 {
        let inside =
            self.points.iter().filter(|p| (0..3).all(|a| p[a] >= lo[a] && p[a] <= hi[a])).count();
        inside as f64 / self.points.len().max(1) as f64
    }

    /// In words, for a refusal: how much of the readings lie in the box `[lo, hi]`, where they lie,
    /// their median beside `max_depth`, and the dominant plane's tilt, height and the cameras' height above it.
    pub fn beside_box(&self, lo: [f64; 3], hi: [f64; 3], max_depth: f64) -> String {
        let Some(median) = self.median_m else {
            return format!(
                "none of {} frames spread over the scan has a depth reading: check that the depth images are the sensor's depth",
                self.frames.len()
            );
        };
        let r = |v: [f64; 3]| format!("({:.2}, {:.2}, {:.2})", v[0], v[1], v[2]);
        let mut said = format!(
            "of the depth readings of {} frames, {:.1}% lie inside the fused box {}–{}; they lie within {}–{} (5th–95th percentiles); their median depth is {median:.3} m (max_depth {max_depth} m)",
            self.frames.len(),
            100.0 * self.share_inside(lo, hi),
            r(lo),
            r(hi),
            r(self.low),
            r(self.high)
        );
        if let Some(t) = &self.table {
            said += &format!(
                "; their largest plane lies {:.0}° from level at z = {:.3} m, the cameras {:.3} m above it",
                t.tilt_deg, t.z_m, t.camera_height_m
            );
        }
        said
    }
}

fn median(v: &mut [f64]) -> Option<f64> {
    if v.is_empty() {
        return None;
    }
    let mid = v.len() / 2;
    Some(*v.select_nth_unstable_by(mid, f64::total_cmp).1)
}

fn quantile(v: &mut [f64], q: f64) -> f64 {
    if v.is_empty() {
        return f64::NAN;
    }
    v.sort_by(f64::total_cmp);
    v[((v.len() - 1) as f64 * q).round() as usize]
}

/// Surveys the given frames: `(frame index, depth in metres, camera_to_world)`.
pub fn survey(
    frames: &[(usize, DepthImage, Pose)],
    camera: &Intrinsics,
    p: &SurveyParams,
) -> Survey {
    let stride = p.stride_px.max(1);
    let mut per_frame: Vec<Vec<Point3<f64>>> = Vec::new();
    let mut out = Vec::new();
    for (i, depth, pose) in frames {
        let mut pts = Vec::new();
        let mut d = Vec::new();
        for v in (0..depth.height).step_by(stride) {
            for u in (0..depth.width).step_by(stride) {
                let z = depth.get(u, v) as f64;
                if z > 0.0 && z.is_finite() {
                    d.push(z);
                    pts.push(pose * camera.backproject(u as f64, v as f64, z));
                }
            }
        }
        out.push(FrameDepth {
            frame: *i,
            readings: d.len(),
            median_m: median(&mut d),
            camera_height_m: None,
            on_plane: 0.0,
        });
        per_frame.push(pts);
    }
    let points: Vec<Point3<f64>> = per_frame.iter().flatten().copied().collect();
    let mut medians: Vec<f64> = out.iter().filter_map(|f| f.median_m).collect();
    let median_m = median(&mut medians);
    let axis = |a: usize, q: f64| quantile(&mut points.iter().map(|x| x[a]).collect::<Vec<_>>(), q);
    let (low, high) = (
        [axis(0, 0.05), axis(1, 0.05), axis(2, 0.05)],
        [axis(0, 0.95), axis(1, 0.95), axis(2, 0.95)],
    );
    // Any orientation: the up axis is what is being checked.
    let ransac = RansacParams {
        inlier_threshold: p.inlier_m,
        max_tilt_deg: 90.0,
        iterations: 400,
        ..RansacParams::default()
    };
    let table = fit_plane(&points, &ransac).map(|fit| {
        let centres: Vec<Vector3<f64>> =
            frames.iter().map(|(_, _, pose)| pose.translation.vector).collect();
        let mut plane = fit.plane;
        let side: f64 = centres.iter().map(|c| plane.normal.dot(c) + plane.offset).sum();
        if side < 0.0 {
            plane.normal = -plane.normal;
            plane.offset = -plane.offset;
        }
        let mut heights = Vec::new();
        let mut seeing = 0;
        for ((f, pts), c) in out.iter_mut().zip(&per_frame).zip(&centres) {
            if pts.is_empty() {
                continue;
            }
            let h = plane.normal.dot(c) + plane.offset;
            f.camera_height_m = Some(h);
            heights.push(h);
            f.on_plane = pts.iter().filter(|q| plane.signed_distance(q).abs() < p.inlier_m).count()
                as f64
                / pts.len() as f64;
            if f.on_plane >= p.frame_share {
                seeing += 1;
            }
        }
        let mut zs: Vec<f64> = points
            .iter()
            .filter(|q| plane.signed_distance(q).abs() < p.inlier_m)
            .map(|q| q.z)
            .collect();
        Table {
            normal: [plane.normal.x, plane.normal.y, plane.normal.z],
            offset: plane.offset,
            tilt_deg: plane.normal.z.clamp(-1.0, 1.0).acos().to_degrees(),
            inlier_fraction: fit.inlier_fraction,
            frames_seeing: seeing,
            camera_height_m: median(&mut heights).unwrap_or(f64::NAN),
            z_m: median(&mut zs).unwrap_or(f64::NAN),
        }
    });
    Survey { frames: out, table, low, high, median_m, points }
}

impl Table {
    /// Height of a world point above the table, metres (positive on the cameras' side).
    pub fn height(&self, p: &Point3<f64>) -> f64 {
        Vector3::from(self.normal).dot(&p.coords) + self.offset
    }
}

/// The pixels of one frame whose depth reading stands more than `min_height_m` above `table`:
/// what the robot's own view shows on the table (the object, others beside it), from its
/// sensor and recorded pose alone. A pixel without a reading is not above it.
pub fn above_table(
    depth: &DepthImage,
    camera_to_world: &Pose,
    camera: &Intrinsics,
    table: &Table,
    min_height_m: f64,
) -> Vec<bool> {
    let mut out = vec![false; (depth.width * depth.height) as usize];
    for v in 0..depth.height {
        for u in 0..depth.width {
            let z = depth.get(u, v) as f64;
            if z > 0.0 && z.is_finite() {
                let p = camera_to_world * camera.backproject(u as f64, v as f64, z);
                out[(v * depth.width + u) as usize] = table.height(&p) > min_height_m;
            }
        }
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::synthetic::{SyntheticScene, orbit_poses};

    fn scan(
        n: usize,
        elevation: (f64, f64),
    ) -> (Intrinsics, Vec<(usize, DepthImage, Pose)>, Vec<Pose>) {
        let k = Intrinsics::new(160, 120, 140.0, 140.0, 79.5, 59.5);
        let scene = SyntheticScene::tabletop();
        let poses = orbit_poses(n, Point3::new(0.0, 0.0, 0.05), (0.55, 0.7), elevation, 7);
        let frames =
            poses.iter().enumerate().map(|(i, p)| (i, scene.render(&k, p).0, *p)).collect();
        (k, frames, poses)
    }

    #[test]
    fn above_the_table_is_what_stands_on_it() {
        // The synthetic tabletop: a table at z = 0 with a ball, a box and a can on it; the
        // renderer's object ids say which pixels show an object (the ball's underside within
        // 1 cm of the table may go either way).
        let (k, frames, poses) = scan(6, (35.0, 60.0));
        let s = survey(&frames, &k, &SurveyParams::default());
        let t = s.table.expect("a table");
        let (_, depth, pose) = &frames[2];
        let ids = SyntheticScene::tabletop().render(&k, &poses[2]).1;
        let above = above_table(depth, pose, &k, &t, 0.01);
        let (mut agree, mut n, mut on) = (0, 0, 0);
        for v in 0..depth.height {
            for u in 0..depth.width {
                let z = depth.get(u, v) as f64;
                if z <= 0.0 {
                    assert!(!above[(v * depth.width + u) as usize]);
                    continue;
                }
                let truth = ids.get(u, v) != 0;
                n += 1;
                on += truth as usize;
                agree += (truth == above[(v * depth.width + u) as usize]) as usize;
            }
        }
        assert!(on > 50 && on < n - 50, "the frame sees objects and table: {on} of {n}");
        assert!(agree as f64 / n as f64 > 0.99, "{agree} of {n}");
    }

    #[test]
    fn the_table_and_camera_heights_are_the_scenes() {
        let (k, frames, poses) = scan(6, (35.0, 60.0));
        let s = survey(&frames, &k, &SurveyParams::default());
        let t = s.table.expect("a table");
        assert!(t.tilt_deg < 1.0, "{t:?}");
        assert!(t.z_m.abs() < 0.005, "the synthetic table top is z = 0: {t:?}");
        for (f, p) in s.frames.iter().zip(&poses) {
            let h = f.camera_height_m.unwrap();
            assert!(
                (h - p.translation.vector.z).abs() < 0.005,
                "frame {}: {h} vs {}",
                f.frame,
                p.translation.vector.z
            );
        }
        assert_eq!(t.frames_seeing, 6);
    }

    #[test]
    fn depth_at_a_tenth_of_its_scale_shrinks_each_frames_table_toward_its_camera() {
        let (k, frames, poses) = scan(6, (35.0, 60.0));
        let shrunk: Vec<_> =
            frames.into_iter().map(|(i, d, p)| (i, d.map(|z| z * 0.1), p)).collect();
        let s = survey(&shrunk, &k, &SurveyParams::default());
        // Cameras at different heights: no one plane under most frames, or cameras a tenth as high above it.
        let t = s.table.expect("some plane");
        let true_height: f64 =
            poses.iter().map(|p| p.translation.vector.z).sum::<f64>() / poses.len() as f64;
        assert!(t.frames_seeing <= 2 || t.camera_height_m < 0.2 * true_height, "{t:?}");
        assert!(s.median_m.unwrap() < 0.1);
    }

    #[test]
    fn a_world_without_z_up_tilts_the_table() {
        let (k, frames, poses) = scan(6, (35.0, 60.0));
        // Poses relative to the first camera, as SLAM writes them.
        let first = poses[0].inverse();
        let rel: Vec<_> = frames.into_iter().map(|(i, d, p)| (i, d, first * p)).collect();
        let t = survey(&rel, &k, &SurveyParams::default()).table.unwrap();
        assert!(t.tilt_deg > 60.0, "{t:?}");
        assert!(
            t.camera_height_m > 0.3,
            "heights above the table do not change with the frame: {t:?}"
        );
    }

    #[test]
    fn a_box_beside_the_scene_holds_none_of_its_readings() {
        let (k, frames, _) = scan(4, (35.0, 60.0));
        let s = survey(&frames, &k, &SurveyParams::default());
        assert!(s.share_inside([-0.5, -0.5, -0.05], [0.5, 0.5, 0.3]) > 0.95);
        let said = s.beside_box([1.5, 1.5, 0.0], [2.0, 2.0, 0.4], 1.4);
        assert!(said.starts_with("of the depth readings of 4 frames, 0.0% lie inside the fused box (1.50, 1.50, 0.00)–(2.00, 2.00, 0.40)"), "{said}");
        assert!(said.contains("0° from level at z = 0.000 m"), "{said}");
    }

    #[test]
    fn spread_picks_evenly() {
        assert_eq!(spread(3, 8), vec![0, 1, 2]);
        assert_eq!(spread(100, 4), vec![12, 37, 62, 87]);
    }
}
