//! Quality metrics for reports and tests: depth error statistics, hole
//! fraction, mask IoU, and point-to-surface distances.

use crate::camera::{Intrinsics, Pose};
use crate::image::{DepthImage, MaskImage};
use crate::mesh::TriangleMesh;
use nalgebra::Point3;
use rayon::prelude::*;
use serde::{Deserialize, Serialize};
use std::collections::HashMap;

/// Summary of a set of non-negative errors (same unit as the input).
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct ErrorStats {
    pub count: usize,
    pub mean: f64,
    pub rmse: f64,
    pub median: f64,
    pub p95: f64,
    pub max: f64,
}

/// The `q`-quantile (0..=1) of sorted data, nearest rank.
pub fn quantile_sorted(sorted: &[f64], q: f64) -> f64 {
    if sorted.is_empty() {
        return f64::NAN;
    }
    sorted[((sorted.len() - 1) as f64 * q.clamp(0.0, 1.0)).round() as usize]
}

/// Stats of the values (NaNs ignored); `None` if there are none.
pub fn error_stats(values: impl IntoIterator<Item = f64>) -> Option<ErrorStats> {
    let mut v: Vec<f64> = values.into_iter().filter(|x| !x.is_nan()).collect();
    if v.is_empty() {
        return None;
    }
    v.sort_by(f64::total_cmp);
    let n = v.len() as f64;
    Some(ErrorStats {
        count: v.len(),
        mean: v.iter().sum::<f64>() / n,
        rmse: (v.iter().map(|x| x * x).sum::<f64>() / n).sqrt(),
        median: quantile_sorted(&v, 0.5),
        p95: quantile_sorted(&v, 0.95),
        max: v[v.len() - 1],
    })
}

/// Depth of a prediction against truth on a set of pixels.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct DepthReport {
    /// Selected pixels where the truth has a value.
    pub pixels: usize,
    /// ... of which the prediction has none.
    pub holes: usize,
    pub hole_fraction: f64,
    /// |pred − truth| (metres) where both have values.
    pub error: Option<ErrorStats>,
}

/// Compares depth images on the pixels where `select` is true (all if
/// `None`) and the truth is valid (> 0).
pub fn depth_report(pred: &DepthImage, truth: &DepthImage, select: Option<&[bool]>) -> DepthReport {
    assert_eq!(pred.data.len(), truth.data.len(), "depth images differ in size");
    let (mut pixels, mut holes) = (0, 0);
    let mut errs = Vec::new();
    for i in 0..truth.data.len() {
        if select.is_some_and(|s| !s[i]) || !(truth.data[i] > 0.0) {
            continue;
        }
        pixels += 1;
        if pred.data[i] > 0.0 {
            errs.push((pred.data[i] - truth.data[i]).abs() as f64);
        } else {
            holes += 1;
        }
    }
    DepthReport {
        pixels,
        holes,
        hole_fraction: holes as f64 / pixels.max(1) as f64,
        error: error_stats(errs),
    }
}

/// Pixels within `radius` pixels (chessboard) of a depth edge of `truth`:
/// both pixels of every pair of 4-neighbours whose true depths differ by
/// more than `jump` metres or of which one has no depth, grown by `radius`.
/// Silhouettes are where fusion and ray casting differ most from the
/// surface, so the fuse report states errors there and away from them apart.
pub fn depth_edge_band(truth: &DepthImage, jump: f32, radius: u32) -> Vec<bool> {
    let (w, h) = (truth.width as usize, truth.height as usize);
    let d = &truth.data;
    let mut edge = vec![false; w * h];
    let differs = |a: f32, b: f32| (a > 0.0) != (b > 0.0) || (a > 0.0 && (a - b).abs() > jump);
    for v in 0..h {
        for u in 0..w {
            let i = v * w + u;
            if u + 1 < w && differs(d[i], d[i + 1]) {
                edge[i] = true;
                edge[i + 1] = true;
            }
            if v + 1 < h && differs(d[i], d[i + w]) {
                edge[i] = true;
                edge[i + w] = true;
            }
        }
    }
    // Chessboard dilation, separably: rows, then columns.
    let r = radius as usize;
    let mut rows = vec![false; w * h];
    for v in 0..h {
        for u in 0..w {
            rows[v * w + u] = (u.saturating_sub(r)..(u + r + 1).min(w)).any(|x| edge[v * w + x]);
        }
    }
    let mut band = vec![false; w * h];
    for v in 0..h {
        for u in 0..w {
            band[v * w + u] = (v.saturating_sub(r)..(v + r + 1).min(h)).any(|y| rows[y * w + u]);
        }
    }
    band
}

/// True-depth step (metres) between 4-neighbours that makes a depth edge in
/// the fuse report's edge band: 2 cm, the fusion's own occluding-edge jump
/// ([`crate::tsdf::TsdfParams::edge_jump`]); a surface seen at a slant
/// changes by less per pixel at the scans' distances.
pub const EDGE_JUMP_M: f32 = 0.02;
/// Width (pixels) of the fuse report's edge band either side of an edge.
pub const EDGE_BAND_PX: u32 = 2;

/// Depth errors on one set of pixels (see [`ObjectDepth`]).
#[derive(Clone, Debug, Default, PartialEq)]
pub struct PixelErrors {
    /// |rendered − truth| (metres) where the rendering has a value.
    pub rendered: Vec<f64>,
    /// |raw − truth| (metres) where the sensor has a value.
    pub raw: Vec<f64>,
    /// Pixels where the rendered depth has a hole.
    pub holes: usize,
    /// Pixels with true depth.
    pub visible: usize,
}

impl PixelErrors {
    fn add(&mut self, z: f32, rendered: f32, raw: f32) {
        self.visible += 1;
        if rendered > 0.0 {
            self.rendered.push((rendered - z).abs() as f64);
        } else {
            self.holes += 1;
        }
        if raw > 0.0 {
            self.raw.push((raw - z).abs() as f64);
        }
    }

    fn extend(&mut self, other: &PixelErrors) {
        self.rendered.extend_from_slice(&other.rendered);
        self.raw.extend_from_slice(&other.raw);
        self.holes += other.holes;
        self.visible += other.visible;
    }

    pub fn summary(&self) -> BandSummary {
        BandSummary {
            pixels: self.visible,
            rendered_m: error_stats(self.rendered.iter().copied()),
            raw_m: error_stats(self.raw.iter().copied()),
            hole_fraction: self.holes as f64 / self.visible.max(1) as f64,
        }
    }
}

/// [`PixelErrors`] as the fuse report states them.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct BandSummary {
    pub pixels: usize,
    pub rendered_m: Option<ErrorStats>,
    pub raw_m: Option<ErrorStats>,
    pub hole_fraction: f64,
}

/// Depth where the object is visible, against noiseless truth, gathered
/// over frames (the fuse stage's report): the errors of the rendered and of
/// the raw depth (metres, where each has a value) and the rendered depth's
/// holes, over all object pixels and, apart, within [`EDGE_BAND_PX`] of a
/// depth edge of the truth ([`depth_edge_band`]) and away from edges.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct ObjectDepth {
    pub near_edges: PixelErrors,
    pub away_from_edges: PixelErrors,
}

impl ObjectDepth {
    /// One frame: `truth` and `object` (id > 0 on an object) are the
    /// simulator's, `rendered` and `raw` the depth to judge.
    pub fn add_frame(
        &mut self,
        truth: &DepthImage,
        object: &MaskImage,
        rendered: &DepthImage,
        raw: &DepthImage,
    ) {
        let band = depth_edge_band(truth, EDGE_JUMP_M, EDGE_BAND_PX);
        for px in 0..truth.data.len() {
            let z = truth.data[px];
            if object.data[px] == 0 || z <= 0.0 {
                continue;
            }
            let side = if band[px] { &mut self.near_edges } else { &mut self.away_from_edges };
            side.add(z, rendered.data[px], raw.data[px]);
        }
    }

    /// Another gathering's pixels after these.
    pub fn extend(&mut self, other: &ObjectDepth) {
        self.near_edges.extend(&other.near_edges);
        self.away_from_edges.extend(&other.away_from_edges);
    }

    /// All object pixels, near edges and away from them.
    pub fn all(&self) -> PixelErrors {
        let mut all = self.near_edges.clone();
        all.extend(&self.away_from_edges);
        all
    }

    /// Share of the visible object pixels where the rendered depth has a hole.
    pub fn hole_fraction(&self) -> f64 {
        let (n, e) = (&self.near_edges, &self.away_from_edges);
        (n.holes + e.holes) as f64 / (n.visible + e.visible).max(1) as f64
    }

    pub fn summary(&self) -> ObjectDepthSummary {
        let all = self.all();
        ObjectDepthSummary {
            rendered_depth_error_on_object_m: error_stats(all.rendered.iter().copied()),
            raw_depth_error_on_object_m: error_stats(all.raw.iter().copied()),
            hole_fraction_on_visible_object: self.hole_fraction(),
            near_depth_edges: self.near_edges.summary(),
            away_from_depth_edges: self.away_from_edges.summary(),
        }
    }
}

/// [`ObjectDepth`] as the fuse report states it.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct ObjectDepthSummary {
    pub rendered_depth_error_on_object_m: Option<ErrorStats>,
    pub raw_depth_error_on_object_m: Option<ErrorStats>,
    pub hole_fraction_on_visible_object: f64,
    /// Object pixels within [`EDGE_BAND_PX`] of a true depth edge.
    pub near_depth_edges: BandSummary,
    /// The other object pixels.
    pub away_from_depth_edges: BandSummary,
}

/// IoU of the foregrounds (id > 0) of two masks; `None` if both are empty.
pub fn mask_iou(pred: &MaskImage, truth: &MaskImage) -> Option<f64> {
    assert_eq!(pred.data.len(), truth.data.len(), "masks differ in size");
    let (mut inter, mut uni) = (0usize, 0usize);
    for (&a, &b) in pred.data.iter().zip(&truth.data) {
        let (a, b) = (a > 0, b > 0);
        inter += (a && b) as usize;
        uni += (a || b) as usize;
    }
    (uni > 0).then(|| inter as f64 / uni as f64)
}

/// Per ground-truth id: the predicted id overlapping it most and their IoU.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct LabelMatch {
    pub truth_id: u16,
    pub pred_id: Option<u16>,
    pub iou: f64,
    pub truth_pixels: usize,
}

/// Matches the ids of two instance masks (ids are arbitrary on either side).
pub fn match_labels(pred: &MaskImage, truth: &MaskImage) -> Vec<LabelMatch> {
    assert_eq!(pred.data.len(), truth.data.len(), "masks differ in size");
    let mut inter: HashMap<(u16, u16), usize> = HashMap::new();
    let mut np: HashMap<u16, usize> = HashMap::new();
    let mut nt: HashMap<u16, usize> = HashMap::new();
    for (&a, &b) in pred.data.iter().zip(&truth.data) {
        if a > 0 {
            *np.entry(a).or_default() += 1;
        }
        if b > 0 {
            *nt.entry(b).or_default() += 1;
            if a > 0 {
                *inter.entry((a, b)).or_default() += 1;
            }
        }
    }
    let mut out: Vec<LabelMatch> = nt
        .iter()
        .map(|(&t, &tn)| {
            let best = inter
                .iter()
                .filter(|((_, b), _)| *b == t)
                .map(|(&(a, _), &i)| (a, i as f64 / (np[&a] + tn - i) as f64))
                .max_by(|x, y| x.1.total_cmp(&y.1).then(y.0.cmp(&x.0)));
            LabelMatch {
                truth_id: t,
                pred_id: best.map(|b| b.0),
                iou: best.map_or(0.0, |b| b.1),
                truth_pixels: tn,
            }
        })
        .collect();
    out.sort_by_key(|m| m.truth_id);
    out
}

/// World points of a depth image (every `stride`-th pixel in both directions).
pub fn backproject_depth(
    depth: &DepthImage,
    k: &Intrinsics,
    camera_to_world: &Pose,
    stride: u32,
) -> Vec<Point3<f64>> {
    let s = stride.max(1) as usize;
    let mut out = Vec::new();
    for v in (0..depth.height as usize).step_by(s) {
        for u in (0..depth.width as usize).step_by(s) {
            let d = depth.data[v * depth.width as usize + u];
            if d > 0.0 {
                out.push(camera_to_world * k.backproject(u as f64, v as f64, d as f64));
            }
        }
    }
    out
}

/// A uniform hash grid over points for nearest-neighbour distance queries.
pub struct PointIndex {
    cell: f64,
    cells: HashMap<(i32, i32, i32), Vec<u32>>,
    points: Vec<Point3<f64>>,
}

impl PointIndex {
    /// Indexes `points` with cubic cells of edge `cell` (metres); pick about
    /// the largest distance you care to resolve.
    pub fn new(points: Vec<Point3<f64>>, cell: f64) -> Self {
        let mut cells: HashMap<(i32, i32, i32), Vec<u32>> = HashMap::new();
        for (i, p) in points.iter().enumerate() {
            cells.entry(Self::key(p, cell)).or_default().push(i as u32);
        }
        PointIndex { cell, cells, points }
    }

    fn key(p: &Point3<f64>, cell: f64) -> (i32, i32, i32) {
        ((p.x / cell).floor() as i32, (p.y / cell).floor() as i32, (p.z / cell).floor() as i32)
    }

    pub fn len(&self) -> usize {
        self.points.len()
    }

    pub fn is_empty(&self) -> bool {
        self.points.is_empty()
    }

    /// Distance to the nearest indexed point if it is within `cell` (exact
    /// within that radius: the 27 cells around the query are searched).
    pub fn nearest_within_cell(&self, p: &Point3<f64>) -> Option<f64> {
        let (x, y, z) = Self::key(p, self.cell);
        let mut best = f64::INFINITY;
        for dz in -1..=1 {
            for dy in -1..=1 {
                for dx in -1..=1 {
                    if let Some(ids) = self.cells.get(&(x + dx, y + dy, z + dz)) {
                        for &i in ids {
                            best = best.min((self.points[i as usize] - p).norm_squared());
                        }
                    }
                }
            }
        }
        let d = best.sqrt();
        (d <= self.cell).then_some(d)
    }
}

/// Distances from each vertex of `mesh` to a reference surface given as a
/// distance function (e.g. analytic truth).
pub fn mesh_to_surface<F: Fn(&Point3<f64>) -> f64 + Sync>(
    mesh: &TriangleMesh,
    distance: F,
) -> Vec<f64> {
    mesh.vertices.par_iter().map(|p| distance(&p.map(|x| x as f64))).collect()
}

/// Distances from each vertex of `mesh` to the nearest point of a reference
/// point cloud (e.g. ground-truth depth back-projected); vertices farther
/// than the index's cell get `max_distance` = the cell size (counted, so
/// outliers are not hidden).
pub fn mesh_to_points(mesh: &TriangleMesh, reference: &PointIndex) -> Vec<f64> {
    mesh.vertices
        .par_iter()
        .map(|p| reference.nearest_within_cell(&p.map(|x| x as f64)).unwrap_or(reference.cell))
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn object_depth_counts_holes_and_errors_on_the_object_only() {
        let img = |d: Vec<f32>| DepthImage { width: 2, height: 2, data: d };
        let truth = img(vec![1.0, 1.0, 2.0, 0.0]);
        let object = MaskImage { width: 2, height: 2, data: vec![1, 1, 0, 1] };
        let mut q = ObjectDepth::default();
        q.add_frame(
            &truth,
            &object,
            &img(vec![1.002, 0.0, 9.0, 1.0]),
            &img(vec![0.0, 0.99, 9.0, 1.0]),
        );
        // Pixel 2 is background, pixel 3 has no true depth: two visible, one of them a hole.
        let all = q.all();
        assert_eq!((all.visible, all.holes), (2, 1));
        assert_eq!((all.rendered.len(), all.raw.len()), (1, 1));
        assert!((all.rendered[0] - 0.002).abs() < 1e-6 && (all.raw[0] - 0.01).abs() < 1e-6);
        assert_eq!(q.hole_fraction(), 0.5);
        let mut twice = ObjectDepth::default();
        twice.extend(&q);
        twice.extend(&q);
        let t = twice.all();
        assert_eq!((t.visible, t.holes, t.rendered.len()), (4, 2, 2));
    }

    /// A 12×7 image: a plane at 1 m with a 3×3 box at 0.9 m (a 10 cm step),
    /// a 1 cm ramp (no edge) and one pixel without depth; the band is
    /// checked against pixels listed by hand.
    #[test]
    fn edge_band_holds_the_pixels_near_steps_and_missing_depth() {
        let (w, h) = (12usize, 7usize);
        let mut d = vec![1.0f32; w * h];
        for v in 2..5 {
            for u in 2..5 {
                d[v * w + u] = 0.9;
            }
        }
        for u in 7..12 {
            d[u] = 1.0 + 0.0045 * (u - 7) as f32; // top row: a gentle ramp, < 2 cm from the row below
        }
        d[5 * w + 10] = 0.0;
        let band =
            depth_edge_band(&DepthImage { width: w as u32, height: h as u32, data: d }, 0.02, 1);
        // Edge pixels: the box's rim and its 4-neighbours outside (the box
        // grown by one without its corners and centre), the hole and its 4-neighbours;
        // the band grows that by one pixel.
        let mut edge = vec![false; w * h];
        for v in 1..6 {
            for u in 1..6 {
                let corner = (v == 1 || v == 5) && (u == 1 || u == 5);
                edge[v * w + u] = !corner && (u, v) != (3, 3);
            }
        }
        for (u, v) in [(10, 5), (9, 5), (11, 5), (10, 4), (10, 6)] {
            edge[v * w + u] = true;
        }
        for v in 0..h {
            for u in 0..w {
                let want = (v.saturating_sub(1)..(v + 2).min(h))
                    .any(|y| (u.saturating_sub(1)..(u + 2).min(w)).any(|x| edge[y * w + x]));
                assert_eq!(band[v * w + u], want, "at {u},{v}");
            }
        }
        // The ramp's pixels away from the hole and the box are outside.
        assert!(!band[8] && !band[w - 1] && !band[0] && band[w + 1]);
    }

    #[test]
    fn object_depth_splits_pixels_at_edges_from_the_rest() {
        // 8×1: object on pixels 0..6 at 1 m, background at 2 m from pixel 6.
        let img = |d: Vec<f32>| DepthImage { width: 8, height: 1, data: d };
        let truth = img(vec![1.0, 1.0, 1.0, 1.0, 1.0, 1.0, 2.0, 2.0]);
        let object = MaskImage { width: 8, height: 1, data: vec![1, 1, 1, 1, 1, 1, 0, 0] };
        let rendered = img(vec![1.001, 1.001, 1.001, 1.003, 1.003, 1.003, 2.0, 2.0]);
        let mut q = ObjectDepth::default();
        q.add_frame(&truth, &object, &rendered, &truth);
        // Edge between pixels 5 and 6; the 2-pixel band reaches back to pixel 3.
        assert_eq!((q.near_edges.visible, q.away_from_edges.visible), (3, 3));
        assert!(q.near_edges.rendered.iter().all(|e| (e - 0.003).abs() < 1e-6));
        assert!(q.away_from_edges.rendered.iter().all(|e| (e - 0.001).abs() < 1e-6));
    }
}
