//! Finding the target in new views: best descriptor match per view, back-projection.

use crate::cloud::{DepthView, PointCloud};
use don_eval::metrics::Descriptors;
use don_geometry::camera::Pose;
use don_vocab::MatchFusion;
use nalgebra::Point3;
use serde::Serialize;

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
        /// The match that gives the point: the best under the threshold with a depth reading
        /// near it; with [`MatchFusion::ViewsAgree`], the view that describes the chosen point
        /// best, its `distance` the views' mean there.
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
            Located::NotFound { per_view } => {
                per_view.iter().map(|m| m.distance).fold(f32::NAN, f32::min)
            }
        }
    }
}

/// Where the robot looks for the target: what stands on the table (a depth reading more than
/// [`crate::plan::TABLE_BAND_M`] above the plane `table_z` the robot knows) inside the square
/// of the table it places objects on (`centre` ± `half_width_m` in x and y; the scenes keep
/// the things at the table's edge beyond it: `don_sim::variation::CLEAR_HALF_M`, which is
/// `fuse`'s default box too). The table is never the target, nor a lamp's foot or a box at the
/// table's edge: the table or a shadow beside an object's end, or a dark foot in the corner of
/// a view, can be described much like the end, and cannot be the object.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct SearchRegion {
    pub table_z: f64,
    pub centre: [f64; 2],
    pub half_width_m: f64,
}

impl SearchRegion {
    /// The trial's workspace square about `centre` on a table at `table_z`.
    pub fn workspace(centre: [f64; 2], table_z: f64) -> Self {
        SearchRegion { table_z, centre, half_width_m: don_sim::variation::CLEAR_HALF_M }
    }

    pub fn contains(&self, p: &Point3<f64>) -> bool {
        !crate::plan::on_table(p, self.table_z)
            && (p.x - self.centre[0]).abs() <= self.half_width_m
            && (p.y - self.centre[1]).abs() <= self.half_width_m
    }
}

/// The squared L2 distance between two descriptors.
pub fn squared_distance(a: &[f32], b: &[f32]) -> f32 {
    a.iter().zip(b).map(|(x, y)| (x - y) * (x - y)).sum()
}

/// The pixel of `desc` nearest to `target` in descriptor space (eq. 6) and its distance.
pub fn best_match(desc: &Descriptors, target: &[f32]) -> (u32, f32) {
    best_match_where(desc, target, |_| true).unwrap_or((0, f32::INFINITY))
}

/// [`best_match`] among the pixels `allowed` keeps (None: it keeps none).
fn best_match_where(
    desc: &Descriptors,
    target: &[f32],
    allowed: impl Fn(u32) -> bool,
) -> Option<(u32, f32)> {
    assert_eq!(
        desc.dim,
        target.len(),
        "target descriptor has {} values, images {}",
        target.len(),
        desc.dim
    );
    let mut best: Option<(u32, f32)> = None;
    for (i, d) in desc.data.chunks_exact(desc.dim).enumerate() {
        let d2 = squared_distance(d, target);
        if best.is_none_or(|b| d2 < b.1) && allowed(i as u32) {
            best = Some((i as u32, d2));
        }
    }
    best.map(|(p, d2)| (p, d2.sqrt()))
}

/// Each view's best match of `target` among what the view shows in the search `region`, at
/// the view's depth pixel (descriptors may be at another resolution than the depth: pixels
/// scale, centres at integer coordinates). A view that shows nothing of the region reports
/// its best match anywhere.
fn best_per_view(
    views: &[DepthView],
    descriptors: &[Descriptors],
    target: &[f32],
    region: &SearchRegion,
) -> Vec<ViewMatch> {
    assert_eq!(views.len(), descriptors.len(), "one descriptor image per view");
    let mut per_view = Vec::with_capacity(views.len());
    for (i, (view, desc)) in views.iter().zip(descriptors).enumerate() {
        let sx = view.k.width as f64 / desc.width as f64;
        let sy = view.k.height as f64 / desc.height as f64;
        let depth_pixel = |p: u32| {
            let (du, dv) = (p % desc.width, p / desc.width);
            let u = (((du as f64 + 0.5) * sx - 0.5).round() as u32).min(view.k.width - 1);
            let v = (((dv as f64 + 0.5) * sy - 0.5).round() as u32).min(view.k.height - 1);
            (u, v)
        };
        let inside = |p: u32| {
            let (u, v) = depth_pixel(p);
            let z = view.depth_m[(v * view.k.width + u) as usize];
            z > 0.0 && region.contains(&view.world_point(u as f64, v as f64, z as f64))
        };
        let (p, distance) =
            best_match_where(desc, target, inside).unwrap_or_else(|| best_match(desc, target));
        per_view.push(ViewMatch { view: i, pixel: depth_pixel(p), distance });
    }
    per_view
}

/// The target's best match in each view in the search `region`; the best under `threshold`
/// whose `window`-pixel neighbourhood has a depth reading gives the point, with the minimum
/// depth of that window (the authors', [`MatchFusion::BestView`], but for the region).
pub fn locate(
    views: &[DepthView],
    descriptors: &[Descriptors],
    target: &[f32],
    threshold: f32,
    window: u32,
    region: &SearchRegion,
) -> Located {
    let per_view = best_per_view(views, descriptors, target, region);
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

/// How near a view's depth reading must be to a cloud point for the view to see it (metres):
/// the cloud's 4 mm voxels and the sensor's noise at 0.6 m, with room to spare.
const SEEN_WITHIN_M: f64 = 0.01;

/// The point of `cloud` whose descriptors, in the views that see it, are nearest `target`
/// on average ([`MatchFusion::ViewsAgree`]): one view's best match can be the far end of a
/// nearly symmetric object, a point every view describes as the target cannot. A point is
/// seen by a view when it projects into the image with a depth reading within
/// [`SEEN_WITHIN_M`] of its own depth; points no view sees are skipped. Found when that mean
/// distance is under `threshold`; `best` is then the view that describes the point best.
/// Points outside the search `region` are never the target.
pub fn locate_across_views(
    views: &[DepthView],
    descriptors: &[Descriptors],
    cloud: &PointCloud,
    target: &[f32],
    threshold: f32,
    region: &SearchRegion,
) -> Located {
    let per_view = best_per_view(views, descriptors, target, region);
    let world_to_camera: Vec<Pose> = views.iter().map(|v| v.camera_to_world.inverse()).collect();
    // (mean distance, views that see it, index), and the best view's match
    let mut best: Option<(f32, usize, usize, ViewMatch)> = None;
    for (j, p) in cloud.points.iter().enumerate() {
        if !region.contains(p) {
            continue;
        }
        let (mut sum, mut n, mut nearest) = (0.0f32, 0usize, None::<ViewMatch>);
        for (i, (view, desc)) in views.iter().zip(descriptors).enumerate() {
            let pc = world_to_camera[i] * p;
            let Some((u, v)) = view.k.pixel_of(&pc) else { continue };
            let z = view.depth_m[(v * view.k.width + u) as usize] as f64;
            if z <= 0.0 || (z - pc.z).abs() > SEEN_WITHIN_M {
                continue;
            }
            let du = ((u as f64 + 0.5) * desc.width as f64 / view.k.width as f64) as u32;
            let dv = ((v as f64 + 0.5) * desc.height as f64 / view.k.height as f64) as u32;
            let d = squared_distance(
                desc.at(dv.min(desc.height - 1) * desc.width + du.min(desc.width - 1)),
                target,
            )
            .sqrt();
            sum += d;
            n += 1;
            if nearest.is_none_or(|m| d < m.distance) {
                nearest = Some(ViewMatch { view: i, pixel: (u, v), distance: d });
            }
        }
        let Some(nearest) = nearest else { continue };
        let mean = sum / n as f32;
        // ties go to the point more views agree on
        if best.is_none_or(|(m, k, _, _)| mean < m || (mean == m && n > k)) {
            best = Some((mean, n, j, nearest));
        }
    }
    match best {
        Some((mean, _, j, nearest)) if mean < threshold => Located::Found {
            best: ViewMatch { distance: mean, ..nearest },
            point: cloud.points[j],
            per_view,
        },
        _ => Located::NotFound { per_view },
    }
}

/// The target point by `fusion` in the search `region`; `window` is [`locate`]'s depth window.
#[allow(clippy::too_many_arguments)]
pub fn locate_by(
    fusion: MatchFusion,
    views: &[DepthView],
    descriptors: &[Descriptors],
    cloud: &PointCloud,
    target: &[f32],
    threshold: f32,
    window: u32,
    region: &SearchRegion,
) -> Located {
    match fusion {
        MatchFusion::BestView => locate(views, descriptors, target, threshold, window, region),
        MatchFusion::ViewsAgree => {
            locate_across_views(views, descriptors, cloud, target, threshold, region)
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use don_geometry::camera::Intrinsics;
    use nalgebra::{Isometry3, Translation3, UnitQuaternion, Vector3};

    /// A camera `h` metres above the point (x, 0, 0) of the plane z = 0, looking straight down.
    fn view_from_above(x: f64, h: f64) -> DepthView {
        let k = Intrinsics::new(160, 120, 160.0, 160.0, 79.5, 59.5);
        // OpenCV axes: camera z (forward) is world −z, camera y (down the image) world −y
        let camera_to_world = Isometry3::from_parts(
            Translation3::new(x, 0.0, h),
            UnitQuaternion::from_axis_angle(&Vector3::x_axis(), std::f64::consts::PI),
        );
        DepthView { k, camera_to_world, depth_m: vec![h as f32; 160 * 120] }
    }

    /// Each pixel's descriptor is the plane point it sees, (x, y, 0.02): the target (tx, ty, 0)
    /// is 0.02 from its own point in every view; `decoy` pixels of a view (within 1 cm of a
    /// world point) carry the target's descriptor exactly.
    fn describe(view: &DepthView, decoy: Option<(f64, f64)>, target: [f32; 3]) -> Descriptors {
        let (w, h) = (view.k.width, view.k.height);
        let mut data = Vec::new();
        for i in 0..w * h {
            let p =
                view.world_point((i % w) as f64, (i / w) as f64, view.depth_m[i as usize] as f64);
            let near_decoy = decoy.is_some_and(|(x, y)| (p.x - x).hypot(p.y - y) < 0.01);
            data.extend(if near_decoy { target } else { [p.x as f32, p.y as f32, 0.02] });
        }
        Descriptors::new(w, h, 3, data)
    }

    /// The plane the views see is an object's top, the table 10 cm below it; no edge of the
    /// workspace in sight.
    const TABLE_Z: f64 = -0.1;
    const REGION: SearchRegion =
        SearchRegion { table_z: TABLE_Z, centre: [0.0, 0.0], half_width_m: f64::INFINITY };

    #[test]
    fn the_best_view_never_picks_the_table() {
        // A view 0.5 m above an object's top (z = 0); its left quarter sees the table 10 cm
        // lower, and there the pixels carry the target's descriptor exactly. The true point
        // on the top is 0.02 from it.
        let mut view = view_from_above(0.0, 0.5);
        let (w, h) = (view.k.width, view.k.height);
        for i in 0..w * h {
            if i % w < w / 4 {
                view.depth_m[i as usize] = 0.6;
            }
        }
        let t = (0.03, 0.02);
        let target = [t.0 as f32, t.1 as f32, 0.0];
        let mut descriptors = describe(&view, None, target);
        for i in 0..w * h {
            if i % w < w / 4 {
                descriptors.data[(3 * i) as usize..(3 * i + 3) as usize].copy_from_slice(&target);
            }
        }
        let views = [view];
        let descriptors = [descriptors];
        match locate(&views, &descriptors, &target, 0.25, 11, &REGION) {
            Located::Found { point, best, .. } => {
                assert!(
                    (point.x - t.0).hypot(point.y - t.1) < 0.006 && point.z.abs() < 1e-6,
                    "found {point}"
                );
                assert!((best.distance - 0.02).abs() < 1e-4, "{best:?}");
            }
            other => panic!("not found: {other:?}"),
        }
        // with the table's plane put below the table, its pixels stand on it: the decoy wins
        let below = SearchRegion { table_z: -1.0, ..REGION };
        match locate(&views, &descriptors, &target, 0.25, 11, &below) {
            Located::Found { point, best, .. } => assert!(
                best.distance == 0.0 && (point.z - TABLE_Z).abs() < 1e-6,
                "{point} {best:?}"
            ),
            other => panic!("not found: {other:?}"),
        }
    }

    #[test]
    fn views_agreeing_find_the_point_one_view_s_decoy_would_hide() {
        let views = [view_from_above(-0.05, 0.5), view_from_above(0.05, 0.5)];
        let (t, q) = ((0.025, 0.035), (-0.08, -0.04)); // the true point (a 1 cm cell's centre); a decoy both views see
        let target = [t.0 as f32, t.1 as f32, 0.0];
        let descriptors = [describe(&views[0], Some(q), target), describe(&views[1], None, target)];
        let cloud = crate::fuse(&views, &Point3::new(0.0, 0.0, 0.0), 0.3, 0.1, 0.01);
        let point_of = |l: Located| match l {
            Located::Found { point, .. } => point,
            other => panic!("not found: {other:?}"),
        };
        // the best view's match is the decoy, where view 0 says "exactly the target"
        let best = point_of(locate(&views, &descriptors, &target, 0.25, 11, &REGION));
        assert!((best.x - q.0).hypot(best.y - q.1) < 0.012, "best view: {best}");
        // where both views see it, the decoy's mean distance is half its 0.11 m to the target
        let agreed =
            point_of(locate_across_views(&views, &descriptors, &cloud, &target, 0.25, &REGION));
        assert!(
            (agreed.x - t.0).hypot(agreed.y - t.1) < 0.003 && agreed.z.abs() < 1e-6,
            "views agree: {agreed}"
        );
        // a threshold under the true point's 0.02: nowhere do the views agree closely enough
        assert!(matches!(
            locate_across_views(&views, &descriptors, &cloud, &target, 0.015, &REGION),
            Located::NotFound { .. }
        ));
    }

    #[test]
    fn a_decoy_beyond_the_workspace_s_edge_is_passed_over() {
        // The view 0.5 m above (0, 0) sees the plane from x = -0.25 to 0.25 m; where x > 0.15
        // (beyond a workspace square of half width 0.15 about the origin: a lamp's foot at the
        // table's edge) the pixels carry the target's descriptor exactly; the true point, 0.02
        // from it, lies inside.
        let view = view_from_above(0.0, 0.5);
        let t = (0.03, 0.02);
        let target = [t.0 as f32, t.1 as f32, 0.0];
        let mut descriptors = describe(&view, None, target);
        let w = view.k.width;
        for i in 0..w * view.k.height {
            let p = view.world_point((i % w) as f64, (i / w) as f64, 0.5);
            if p.x > 0.15 {
                descriptors.data[(3 * i) as usize..(3 * i + 3) as usize].copy_from_slice(&target);
            }
        }
        let (views, descriptors) = ([view], [descriptors]);
        let square = SearchRegion { half_width_m: 0.15, ..REGION };
        match locate(&views, &descriptors, &target, 0.25, 11, &square) {
            Located::Found { point, best, .. } => assert!(
                (point.x - t.0).hypot(point.y - t.1) < 0.006 && (best.distance - 0.02).abs() < 1e-4,
                "found {point} {best:?}"
            ),
            other => panic!("not found: {other:?}"),
        }
        // without the square the decoy wins
        match locate(&views, &descriptors, &target, 0.25, 11, &REGION) {
            Located::Found { point, best, .. } => {
                assert!(best.distance == 0.0 && point.x > 0.15, "{point} {best:?}")
            }
            other => panic!("not found: {other:?}"),
        }
    }
}
