//! File writers of the scene format (docs/scene-format.md): PNGs, JSON, contact sheet.

use anyhow::Context;
use nalgebra::Isometry3;
use std::io::BufWriter;
use std::path::Path;

/// PNG compression for all frame images: fdeflate's ultra-fast mode with the "Up" row filter
/// (`Compression::Fastest`): deterministic, several times faster than the default level and the
/// adaptive filter, for somewhat larger files.
const COMPRESSION: png::Compression = png::Compression::Fastest;

pub fn write_rgb8(path: &Path, w: u32, h: u32, data: &[u8]) -> anyhow::Result<()> {
    let f = std::fs::File::create(path).with_context(|| format!("create {}", path.display()))?;
    let mut enc = png::Encoder::new(BufWriter::new(f), w, h);
    enc.set_color(png::ColorType::Rgb);
    enc.set_depth(png::BitDepth::Eight);
    enc.set_compression(COMPRESSION);
    let mut wr = enc.write_header()?;
    wr.write_image_data(data)?;
    wr.finish()?;
    Ok(())
}

pub fn write_gray16(path: &Path, w: u32, h: u32, data: &[u16]) -> anyhow::Result<()> {
    let f = std::fs::File::create(path).with_context(|| format!("create {}", path.display()))?;
    let mut enc = png::Encoder::new(BufWriter::new(f), w, h);
    enc.set_color(png::ColorType::Grayscale);
    enc.set_depth(png::BitDepth::Sixteen);
    enc.set_compression(COMPRESSION);
    let mut wr = enc.write_header()?;
    let mut bytes = Vec::with_capacity(data.len() * 2);
    for v in data {
        bytes.extend_from_slice(&v.to_be_bytes());
    }
    wr.write_image_data(&bytes)?;
    wr.finish()?;
    Ok(())
}

/// Row-major 4×4 of a pose.
pub fn mat4(p: &Isometry3<f64>) -> [[f64; 4]; 4] {
    let m = p.to_homogeneous();
    std::array::from_fn(|r| std::array::from_fn(|c| m[(r, c)]))
}

pub fn write_json<T: serde::Serialize>(path: &Path, v: &T) -> anyhow::Result<()> {
    let mut s = serde_json::to_string_pretty(v)?;
    s.push('\n');
    std::fs::write(path, s).with_context(|| format!("write {}", path.display()))
}

/// Colour map for depth thumbnails (blue near → red far), black for no reading.
pub fn depth_color(z: f64, lo: f64, hi: f64) -> [u8; 3] {
    if z <= 0.0 {
        return [0, 0, 0];
    }
    let t = ((z - lo) / (hi - lo)).clamp(0.0, 1.0);
    // piecewise-linear approximation of "turbo"
    let stops: [[f64; 3]; 6] = [
        [0.19, 0.07, 0.23],
        [0.16, 0.47, 0.93],
        [0.11, 0.85, 0.7],
        [0.64, 0.99, 0.24],
        [0.98, 0.63, 0.16],
        [0.6, 0.06, 0.02],
    ];
    let x = t * (stops.len() - 1) as f64;
    let i = (x.floor() as usize).min(stops.len() - 2);
    let f = x - i as f64;
    std::array::from_fn(|c| ((stops[i][c] * (1.0 - f) + stops[i + 1][c] * f) * 255.0).round() as u8)
}

/// Contact sheet: thumbnails of RGB and depth side by side, `cols` frames per row.
pub struct ContactSheet {
    pub tw: usize,
    pub th: usize,
    pub cols: usize,
    pub cells: Vec<(Vec<u8>, Vec<u8>)>,
}

impl ContactSheet {
    pub fn new(w: u32, h: u32) -> Self {
        let tw = 160usize.min(w as usize);
        let th = ((tw as f64) * h as f64 / w as f64).round().max(1.0) as usize;
        ContactSheet { tw, th, cols: 4, cells: Vec::new() }
    }

    /// Adds one frame (RGB rows top first, depth in mm).
    pub fn add(&mut self, w: usize, h: usize, rgb: &[u8], depth_mm: &[u16], range: (f64, f64)) {
        let (tw, th) = (self.tw, self.th);
        let mut trgb = vec![0u8; tw * th * 3];
        let mut tdep = vec![0u8; tw * th * 3];
        for ty in 0..th {
            let (y0, y1) = (ty * h / th, ((ty + 1) * h / th).max(ty * h / th + 1));
            for tx in 0..tw {
                let (x0, x1) = (tx * w / tw, ((tx + 1) * w / tw).max(tx * w / tw + 1));
                let mut acc = [0u64; 3];
                for y in y0..y1 {
                    for x in x0..x1 {
                        for c in 0..3 {
                            acc[c] += rgb[(y * w + x) * 3 + c] as u64;
                        }
                    }
                }
                let n = ((y1 - y0) * (x1 - x0)) as u64;
                for c in 0..3 {
                    trgb[(ty * tw + tx) * 3 + c] = (acc[c] / n) as u8;
                }
                let z = depth_mm[((y0 + y1) / 2) * w + (x0 + x1) / 2] as f64 / 1000.0;
                tdep[(ty * tw + tx) * 3..(ty * tw + tx) * 3 + 3]
                    .copy_from_slice(&depth_color(z, range.0, range.1));
            }
        }
        self.cells.push((trgb, tdep));
    }

    pub fn write(&self, path: &Path) -> anyhow::Result<()> {
        let (tw, th, cols) = (self.tw, self.th, self.cols);
        let pad = 4;
        let n = self.cells.len().max(1);
        let rows = n.div_ceil(cols);
        let used_cols = n.min(cols);
        let cw = 2 * tw + pad;
        let (sw, sh) = (used_cols * cw + pad, rows * (th + pad) + pad);
        let mut img = vec![32u8; sw * sh * 3];
        for (k, (a, b)) in self.cells.iter().enumerate() {
            let (ox, oy) = (pad + (k % cols) * cw, pad + (k / cols) * (th + pad));
            for y in 0..th {
                for x in 0..tw {
                    let d = ((oy + y) * sw + ox + x) * 3;
                    img[d..d + 3].copy_from_slice(&a[(y * tw + x) * 3..(y * tw + x) * 3 + 3]);
                    let d = ((oy + y) * sw + ox + tw + x) * 3;
                    img[d..d + 3].copy_from_slice(&b[(y * tw + x) * 3..(y * tw + x) * 3 + 3]);
                }
            }
        }
        write_rgb8(path, sw as u32, sh as u32, &img)
    }
}
