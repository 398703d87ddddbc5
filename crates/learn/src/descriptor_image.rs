//! Descriptor images and loss curves as PNG.
//!
//! A D = 3 descriptor image is shown as RGB with each channel stretched
//! linearly from its minimum to its maximum over the image (over the mask's
//! pixels only for the masked variant, whose off-mask pixels are black).

use std::io::BufWriter;
use std::path::Path;

use anyhow::{Context, Result, bail};
use tch::{Kind, Tensor};

use crate::image::{Mask, RgbImage};

/// `desc`: `[3, H, W]`. Per-channel min–max normalisation over the image, or
/// over the pixels of `mask` when one is given (then off-mask pixels are 0).
pub fn descriptor_rgb(desc: &Tensor, mask: Option<&Mask>) -> Result<RgbImage> {
    let s = desc.size();
    if s.len() != 3 || s[0] != 3 {
        bail!("descriptor_rgb needs a [3, H, W] descriptor image, got {s:?}");
    }
    let (h, w) = (s[1] as usize, s[2] as usize);
    if let Some(m) = mask
        && (m.width, m.height) != (w, h)
    {
        bail!("mask is {}×{}, descriptors {w}×{h}", m.width, m.height);
    }
    let flat = desc.detach().to_device(tch::Device::Cpu).to_kind(Kind::Float).contiguous().view([-1]);
    let values: Vec<f32> = Vec::<f32>::try_from(&flat).context("copying descriptors")?;
    let n = w * h;
    let use_px = |i: usize| mask.is_none_or(|m| m.data[i]);
    let mut out = vec![0u8; n * 3];
    for c in 0..3 {
        let ch = &values[c * n..(c + 1) * n];
        let (mut lo, mut hi) = (f32::INFINITY, f32::NEG_INFINITY);
        for (i, &x) in ch.iter().enumerate() {
            if use_px(i) {
                lo = lo.min(x);
                hi = hi.max(x);
            }
        }
        let span = if hi > lo { hi - lo } else { 1.0 };
        for (i, &x) in ch.iter().enumerate() {
            if use_px(i) {
                out[3 * i + c] = (((x - lo) / span) * 255.0).round().clamp(0.0, 255.0) as u8;
            }
        }
    }
    RgbImage::new(w, h, out)
}

/// Writes an 8-bit RGB PNG.
pub fn write_png(path: &Path, image: &RgbImage) -> Result<()> {
    let file = std::fs::File::create(path).with_context(|| format!("creating {}", path.display()))?;
    let mut enc = png::Encoder::new(BufWriter::new(file), image.width as u32, image.height as u32);
    enc.set_color(png::ColorType::Rgb);
    enc.set_depth(png::BitDepth::Eight);
    let mut writer = enc.write_header()?;
    writer.write_image_data(&image.data)?;
    writer.finish()?;
    Ok(())
}

/// One curve of [`plot_curves`]: `values[i]` is plotted at x = i.
#[derive(Debug, Clone, Copy)]
pub struct Series<'a> {
    pub name: &'a str,
    pub values: &'a [f64],
    pub color: [u8; 3],
}

/// 3×5 glyphs, rows top to bottom, 3 bits per row (MSB left).
fn glyph(c: char) -> [u8; 5] {
    match c.to_ascii_uppercase() {
        '0' => [7, 5, 5, 5, 7],
        '1' => [2, 6, 2, 2, 7],
        '2' => [7, 1, 7, 4, 7],
        '3' => [7, 1, 7, 1, 7],
        '4' => [5, 5, 7, 1, 1],
        '5' => [7, 4, 7, 1, 7],
        '6' => [7, 4, 7, 5, 7],
        '7' => [7, 1, 1, 1, 1],
        '8' => [7, 5, 7, 5, 7],
        '9' => [7, 5, 7, 1, 7],
        'A' => [2, 5, 7, 5, 5],
        'B' => [6, 5, 6, 5, 6],
        'C' => [3, 4, 4, 4, 3],
        'D' => [6, 5, 5, 5, 6],
        'E' => [7, 4, 6, 4, 7],
        'F' => [7, 4, 6, 4, 4],
        'G' => [3, 4, 5, 5, 3],
        'H' => [5, 5, 7, 5, 5],
        'I' => [7, 2, 2, 2, 7],
        'J' => [1, 1, 1, 5, 2],
        'K' => [5, 5, 6, 5, 5],
        'L' => [4, 4, 4, 4, 7],
        'M' => [5, 7, 7, 5, 5],
        'N' => [6, 5, 5, 5, 5],
        'O' => [2, 5, 5, 5, 2],
        'P' => [6, 5, 6, 4, 4],
        'Q' => [2, 5, 5, 6, 3],
        'R' => [6, 5, 6, 5, 5],
        'S' => [3, 4, 2, 1, 6],
        'T' => [7, 2, 2, 2, 2],
        'U' => [5, 5, 5, 5, 7],
        'V' => [5, 5, 5, 5, 2],
        'W' => [5, 5, 7, 7, 5],
        'X' => [5, 5, 2, 5, 5],
        'Y' => [5, 5, 2, 2, 2],
        'Z' => [7, 1, 2, 4, 7],
        '-' => [0, 0, 7, 0, 0],
        '+' => [0, 2, 7, 2, 0],
        '.' => [0, 0, 0, 0, 2],
        '_' => [0, 0, 0, 0, 7],
        _ => [0; 5],
    }
}

struct Canvas {
    img: RgbImage,
}

impl Canvas {
    fn put(&mut self, x: i64, y: i64, c: [u8; 3]) {
        if x >= 0 && y >= 0 && (x as usize) < self.img.width && (y as usize) < self.img.height {
            let i = 3 * (y as usize * self.img.width + x as usize);
            self.img.data[i..i + 3].copy_from_slice(&c);
        }
    }
    fn line(&mut self, (mut x0, mut y0): (i64, i64), (x1, y1): (i64, i64), c: [u8; 3]) {
        let (dx, dy) = ((x1 - x0).abs(), -(y1 - y0).abs());
        let (sx, sy) = (if x0 < x1 { 1 } else { -1 }, if y0 < y1 { 1 } else { -1 });
        let mut err = dx + dy;
        loop {
            self.put(x0, y0, c);
            if x0 == x1 && y0 == y1 {
                break;
            }
            let e2 = 2 * err;
            if e2 >= dy {
                err += dy;
                x0 += sx;
            }
            if e2 <= dx {
                err += dx;
                y0 += sy;
            }
        }
    }
    /// Text at scale 2 (each glyph 6×10 pixels, 8 pixels apart).
    fn text(&mut self, x: i64, y: i64, s: &str, c: [u8; 3]) {
        for (k, ch) in s.chars().enumerate() {
            let g = glyph(ch);
            for (row, bits) in g.iter().enumerate() {
                for col in 0..3 {
                    if bits & (4 >> col) != 0 {
                        for (ox, oy) in [(0, 0), (1, 0), (0, 1), (1, 1)] {
                            self.put(x + 8 * k as i64 + 2 * col + ox, y + 2 * row as i64 + oy, c);
                        }
                    }
                }
            }
        }
    }
}

fn tick_label(v: f64, log: bool) -> String {
    if log || v.abs() >= 1e4 || (v != 0.0 && v.abs() < 1e-2) {
        format!("{v:.0e}").to_uppercase()
    } else {
        let s = format!("{v:.3}");
        s.trim_end_matches('0').trim_end_matches('.').to_string()
    }
}

/// A line plot of `series` against their index (e.g. the step), white
/// background, grid, tick labels and a legend. With `log_y`, values ≤ 0 or
/// non-finite leave gaps; otherwise only non-finite ones do.
pub fn plot_curves(series: &[Series], width: usize, height: usize, log_y: bool) -> RgbImage {
    let mut cv = Canvas { img: RgbImage::filled(width, height, [255, 255, 255]) };
    let (left, right, top, bottom) = (64i64, 12i64, 14 + 14 * series.len() as i64, 26i64);
    let (pw, ph) = (width as i64 - left - right, height as i64 - top - bottom);
    let tf = |v: f64| if log_y { v.log10() } else { v };
    let ok = |v: f64| v.is_finite() && (!log_y || v > 0.0);
    let vals = series.iter().flat_map(|s| s.values.iter().copied().filter(|&v| ok(v)).map(tf));
    let (mut lo, mut hi) = vals.fold((f64::INFINITY, f64::NEG_INFINITY), |(a, b), v| (a.min(v), b.max(v)));
    let n = series.iter().map(|s| s.values.len()).max().unwrap_or(0);
    if pw < 10 || ph < 10 {
        return cv.img;
    }
    if !lo.is_finite() {
        (lo, hi) = (0.0, 1.0);
    }
    if log_y {
        (lo, hi) = (lo.floor(), hi.ceil().max(lo.floor() + 1.0));
    } else if hi - lo < 1e-12 {
        (lo, hi) = (lo - 0.5, hi + 0.5);
    } else if lo > 0.0 && lo < 0.3 * hi {
        lo = 0.0;
    }
    let xmax = (n.max(2) - 1) as f64;
    let px = |i: f64| left + (i / xmax * (pw - 1) as f64).round() as i64;
    let py = |v: f64| top + ph - 1 - ((v - lo) / (hi - lo) * (ph - 1) as f64).round() as i64;
    let (grid, axis, ink) = ([225, 225, 225], [80, 80, 80], [40, 40, 40]);
    // Horizontal grid lines with labels.
    let ticks: Vec<f64> =
        if log_y { (lo as i64..=hi as i64).map(|e| e as f64).collect() } else { (0..=4).map(|k| lo + (hi - lo) * k as f64 / 4.0).collect() };
    for &t in &ticks {
        let y = py(t);
        cv.line((left, y), (left + pw - 1, y), grid);
        let label = tick_label(if log_y { 10f64.powf(t) } else { t }, log_y);
        cv.text(left - 6 - 8 * label.len() as i64, y - 5, &label, ink);
    }
    // Vertical grid lines at 0, ¼, ½, ¾, end.
    for k in 0..=4 {
        let i = (xmax * k as f64 / 4.0).round();
        let x = px(i);
        cv.line((x, top), (x, top + ph - 1), grid);
        let label = format!("{}", i as u64);
        cv.text(x - 4 * label.len() as i64, top + ph + 6, &label, ink);
    }
    cv.line((left, top), (left, top + ph - 1), axis);
    cv.line((left, top + ph - 1), (left + pw - 1, top + ph - 1), axis);
    for (k, s) in series.iter().enumerate() {
        let mut prev: Option<(i64, i64)> = None;
        for (i, &v) in s.values.iter().enumerate() {
            if !ok(v) {
                prev = None;
                continue;
            }
            let p = (px(i as f64), py(tf(v).clamp(lo, hi)));
            match prev {
                Some(q) => cv.line(q, p, s.color),
                None => cv.put(p.0, p.1, s.color),
            }
            prev = Some(p);
        }
        let y = 6 + 14 * k as i64;
        for dy in 3..7 {
            cv.line((left, y + dy), (left + 18, y + dy), s.color);
        }
        cv.text(left + 26, y, s.name, ink);
    }
    cv.img
}

/// Centered moving average over `window` values (non-finite values skipped).
pub fn smooth(values: &[f64], window: usize) -> Vec<f64> {
    let half = window / 2;
    (0..values.len())
        .map(|i| {
            let (a, b) = (i.saturating_sub(half), (i + half + 1).min(values.len()));
            let good: Vec<f64> = values[a..b].iter().copied().filter(|v| v.is_finite()).collect();
            if good.is_empty() { f64::NAN } else { good.iter().sum::<f64>() / good.len() as f64 }
        })
        .collect()
}

/// The training curves of a run: loss, match loss, non-match loss and
/// hard-negative rate per step, each smoothed over `window` steps, log scale.
pub fn plot_training_curves(records: &[crate::train::StepRecord], window: usize, width: usize, height: usize) -> RgbImage {
    let col = |f: fn(&crate::train::StepRecord) -> f64| smooth(&records.iter().map(f).collect::<Vec<_>>(), window.max(1));
    let loss = col(|r| r.loss);
    let m = col(|r| r.match_loss);
    let nm = col(|r| r.non_match_loss);
    let hn = col(|r| r.hard_negative_rate);
    plot_curves(
        &[
            Series { name: "loss", values: &loss, color: [0, 0, 0] },
            Series { name: "match loss", values: &m, color: [31, 119, 180] },
            Series { name: "non-match loss", values: &nm, color: [214, 39, 40] },
            Series { name: "hard-negative rate", values: &hn, color: [44, 160, 44] },
        ],
        width,
        height,
        true,
    )
}

#[cfg(test)]
mod tests {
    use super::*;
    use tch::Device;

    #[test]
    fn descriptor_rgb_stretches_each_channel_and_masks() {
        // 1×3 image; channel 0 = [0, 1, 2], channel 1 = [5, 5, 5], channel 2 = [-1, 0, 3]
        let d = Tensor::from_slice(&[0f32, 1.0, 2.0, 5.0, 5.0, 5.0, -1.0, 0.0, 3.0]).view([3, 1, 3]);
        let im = descriptor_rgb(&d, None).unwrap();
        assert_eq!(im.data, vec![0, 0, 0, 128, 0, 64, 255, 0, 255]);
        let mask = Mask::new(3, 1, vec![false, true, true]).unwrap();
        let im = descriptor_rgb(&d, Some(&mask)).unwrap();
        // Over pixels 1, 2 only: ch0 [1, 2] → 0, 255; ch2 [0, 3] → 0, 255.
        assert_eq!(im.data, vec![0, 0, 0, 0, 0, 0, 255, 0, 255]);
        assert!(descriptor_rgb(&Tensor::zeros([2, 1, 3], (Kind::Float, Device::Cpu)), None).is_err());
    }

    #[test]
    fn curves_plot_draws_lines_and_writes_png() {
        let a: Vec<f64> = (0..100).map(|i| 1.0 / (1.0 + i as f64)).collect();
        let b: Vec<f64> = (0..100).map(|i| if i == 50 { f64::NAN } else { 0.5 }).collect();
        let im = plot_curves(
            &[Series { name: "loss", values: &a, color: [255, 0, 0] }, Series { name: "rate", values: &b, color: [0, 0, 255] }],
            320,
            200,
            true,
        );
        assert_eq!((im.width, im.height), (320, 200));
        let count = |c: [u8; 3]| (0..im.width * im.height).filter(|&i| im.data[3 * i..3 * i + 3] == c).count();
        assert!(count([255, 0, 0]) > 200 && count([0, 0, 255]) > 200);
        let dir = std::env::temp_dir().join(format!("don-learn-png-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let p = dir.join("curves.png");
        write_png(&p, &im).unwrap();
        let bytes = std::fs::read(&p).unwrap();
        assert_eq!(&bytes[1..4], b"PNG");
        std::fs::remove_dir_all(&dir).ok();
        assert_eq!(smooth(&[1.0, 2.0, 3.0, f64::NAN, 5.0], 3), vec![1.5, 2.0, 2.5, 4.0, 5.0]);
    }
}
