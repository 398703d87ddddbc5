//! A trial's contact sheet: the reference image with the click, then each view the arm
//! recorded, tinted by how near each pixel's descriptor is to the target's (the best-match
//! heatmap), with that view's best match, the true target and every method's planned grasp
//! (the pads' closing segment at the planned opening) drawn in.

use crate::{DepthView, Grasp, ViewMatch};
use don_chart::{Rgb, RgbImage, Tile};
use don_eval::metrics::Descriptors;
use nalgebra::{Point3, Vector3};

/// The colours of the sheet's marks (and of its legend).
pub const HEAT: Rgb = [230, 30, 30];
pub const MATCH: Rgb = [0, 200, 60];
pub const MATCH_OVER: Rgb = [255, 165, 0];
pub const TRUTH: Rgb = [255, 255, 255];
/// Per method, in `GraspMethod::ALL`'s order.
pub const METHOD_COLOURS: [Rgb; 3] = [[0, 114, 178], [0, 220, 220], [204, 121, 167]];

/// Marks drawn into an RGB image (geometry's, which a sheet's tiles hold).
pub trait Marks {
    /// A cross of half-size `r` with a dark outline, readable on any background.
    fn cross(&mut self, at: (f64, f64), r: i64, c: Rgb);
    /// A ring of radius `r`.
    fn ring(&mut self, at: (f64, f64), r: f64, c: Rgb);
    /// A segment two pixels wide.
    fn segment(&mut self, a: (f64, f64), b: (f64, f64), c: Rgb);
    /// Tints each pixel toward [`HEAT`] by how near its descriptor is to `target`, relative to
    /// this view: fully at the view's nearest distance, fading to nothing at the distance of
    /// its nearest tenth of pixels (an absolute scale would tint everything or nothing, as
    /// descriptor spreads differ between models). Descriptors may be smaller than the image:
    /// pixels scale.
    fn heat(&mut self, desc: &Descriptors, target: &[f32]);
}

/// A pixel set where it lies inside the image.
fn put(img: &mut RgbImage, x: i64, y: i64, c: Rgb) {
    if x >= 0 && y >= 0 && x < img.width as i64 && y < img.height as i64 {
        img.set(x as u32, y as u32, c);
    }
}

impl Marks for RgbImage {
    fn cross(&mut self, (u, v): (f64, f64), r: i64, c: Rgb) {
        let (u, v) = (u.round() as i64, v.round() as i64);
        for d in -r..=r {
            for (dx, dy, col) in [(0, -1, [0, 0, 0]), (0, 1, [0, 0, 0]), (0, 0, c)] {
                put(self, u + d, v + dy + dx, col);
                put(self, u + dy + dx, v + d, col);
            }
        }
    }

    fn ring(&mut self, (u, v): (f64, f64), r: f64, c: Rgb) {
        let n = (r * 8.0).ceil() as usize;
        for k in 0..n {
            let a = k as f64 / n as f64 * std::f64::consts::TAU;
            for (dr, col) in [(-1.0, [0, 0, 0]), (0.0, c)] {
                put(
                    self,
                    (u + (r + dr) * a.cos()).round() as i64,
                    (v + (r + dr) * a.sin()).round() as i64,
                    col,
                );
            }
        }
    }

    fn segment(&mut self, a: (f64, f64), b: (f64, f64), c: Rgb) {
        let n = ((b.0 - a.0).hypot(b.1 - a.1).ceil() as usize).max(1);
        for k in 0..=n {
            let t = k as f64 / n as f64;
            let (x, y) = (a.0 + t * (b.0 - a.0), a.1 + t * (b.1 - a.1));
            for (dx, dy) in [(0.0, 0.0), (1.0, 0.0), (0.0, 1.0)] {
                put(self, (x + dx).round() as i64, (y + dy).round() as i64, c);
            }
        }
    }

    fn heat(&mut self, desc: &Descriptors, target: &[f32]) {
        let dist: Vec<f32> = desc
            .data
            .chunks_exact(desc.dim)
            .map(|d| crate::locate::squared_distance(d, target).sqrt())
            .collect();
        let mut sorted = dist.clone();
        sorted.sort_by(f32::total_cmp);
        let (near, tenth) = (sorted[0], sorted[sorted.len() / 10]);
        let span = (tenth - near).max(f32::EPSILON);
        for y in 0..self.height {
            for x in 0..self.width {
                let (dx, dy) = (
                    (x * desc.width / self.width).min(desc.width - 1),
                    (y * desc.height / self.height).min(desc.height - 1),
                );
                let d = dist[(dy * desc.width + dx) as usize];
                let s = (1.0 - (d - near) / span).clamp(0.0, 1.0) as f64 * 0.7;
                let px = &mut self.data[(y * self.width + x) as usize];
                for c in 0..3 {
                    px[c] = (px[c] as f64 * (1.0 - s) + HEAT[c] as f64 * s).round() as u8;
                }
            }
        }
    }
}

/// Where a world point appears in a view (None behind the camera).
fn project(view: &DepthView, p: &Point3<f64>) -> Option<(f64, f64)> {
    let q = view.k.project(&(view.camera_to_world.inverse() * p))?;
    Some((q.x, q.y))
}

/// One view's tile, captioned `label`: the descriptors' heatmap (when the view was described),
/// best match, the true target, and each method's grasp.
pub fn view_tile(
    label: &str,
    rgb: &[u8],
    view: &DepthView,
    desc: Option<&Descriptors>,
    target: &[f32],
    threshold: f32,
    best: Option<&ViewMatch>,
    truth: &Point3<f64>,
    grasps: &[Option<Grasp>],
) -> Tile {
    let mut c = RgbImage::from_rgb_bytes(view.k.width, view.k.height, rgb)
        .expect("a view's RGB is its intrinsics' size");
    if let Some(desc) = desc {
        c.heat(desc, target);
    }
    for (g, colour) in grasps.iter().zip(METHOD_COLOURS) {
        let Some(g) = g else { continue };
        let half = g.tcp.rotation * Vector3::x() * (g.opening_m / 2.0);
        let centre = Point3::from(g.tcp.translation.vector);
        if let (Some(a), Some(b)) =
            (project(view, &(centre - half)), project(view, &(centre + half)))
        {
            c.segment(a, b, colour);
        }
    }
    if let Some(t) = project(view, truth) {
        c.ring(t, 6.0, TRUTH);
    }
    let caption = match best {
        Some(m) => {
            c.cross(
                (m.pixel.0 as f64, m.pixel.1 as f64),
                5,
                if m.distance < threshold { MATCH } else { MATCH_OVER },
            );
            format!("{label}: best match at descriptor distance {:.3}", m.distance)
        }
        None => label.to_string(),
    };
    Tile { caption, image: c }
}
