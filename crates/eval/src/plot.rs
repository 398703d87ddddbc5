//! PNG charts: line charts (CDFs, training curves) and scatter plots,
//! rasterised directly (anti-aliasing is not needed at these sizes).

use crate::font::{glyph, text_width};
use std::path::Path;

pub type Rgb = [u8; 3];

/// Distinct colours for series (colour-blind-safe Okabe–Ito order).
pub const PALETTE: &[Rgb] = &[[0, 114, 178], [213, 94, 0], [0, 158, 115], [204, 121, 167], [230, 159, 0], [86, 180, 233], [240, 228, 66], [0, 0, 0]];

pub struct Canvas {
    pub width: u32,
    pub height: u32,
    pub pixels: Vec<Rgb>,
}

impl Canvas {
    pub fn new(width: u32, height: u32, background: Rgb) -> Canvas {
        Canvas { width, height, pixels: vec![background; (width * height) as usize] }
    }

    #[inline]
    pub fn put(&mut self, x: i64, y: i64, c: Rgb) {
        if x >= 0 && y >= 0 && (x as u32) < self.width && (y as u32) < self.height {
            self.pixels[(y as u32 * self.width + x as u32) as usize] = c;
        }
    }

    pub fn fill_rect(&mut self, x0: i64, y0: i64, x1: i64, y1: i64, c: Rgb) {
        for y in y0.min(y1)..=y0.max(y1) {
            for x in x0.min(x1)..=x0.max(x1) {
                self.put(x, y, c);
            }
        }
    }

    /// A line `thickness` pixels wide (Bresenham with a square brush).
    pub fn line(&mut self, (x0, y0): (f64, f64), (x1, y1): (f64, f64), thickness: i64, c: Rgb) {
        let (mut x, mut y) = (x0.round() as i64, y0.round() as i64);
        let (xe, ye) = (x1.round() as i64, y1.round() as i64);
        let (dx, dy) = ((xe - x).abs(), -(ye - y).abs());
        let (sx, sy) = (if x < xe { 1 } else { -1 }, if y < ye { 1 } else { -1 });
        let mut err = dx + dy;
        let r0 = -(thickness - 1) / 2;
        let r1 = thickness / 2;
        loop {
            self.fill_rect(x + r0, y + r0, x + r1, y + r1, c);
            if x == xe && y == ye {
                break;
            }
            let e2 = 2 * err;
            if e2 >= dy {
                err += dy;
                x += sx;
            }
            if e2 <= dx {
                err += dx;
                y += sy;
            }
        }
    }

    pub fn disc(&mut self, cx: f64, cy: f64, r: f64, c: Rgb) {
        let ri = r.ceil() as i64;
        for dy in -ri..=ri {
            for dx in -ri..=ri {
                if ((dx * dx + dy * dy) as f64) <= r * r {
                    self.put(cx.round() as i64 + dx, cy.round() as i64 + dy, c);
                }
            }
        }
    }

    pub fn text(&mut self, x: i64, y: i64, s: &str, scale: u32, c: Rgb) {
        for (i, ch) in s.chars().enumerate() {
            let g = glyph(ch);
            let ox = x + (i as i64) * 6 * scale as i64;
            for (row, bits) in g.iter().enumerate() {
                for col in 0..5 {
                    if bits >> (4 - col) & 1 == 1 {
                        let (px, py) = (ox + col * scale as i64, y + row as i64 * scale as i64);
                        self.fill_rect(px, py, px + scale as i64 - 1, py + scale as i64 - 1, c);
                    }
                }
            }
        }
    }

    /// Text rotated 90° counter-clockwise (for a y-axis label), starting at the bottom.
    pub fn text_vertical(&mut self, x: i64, y: i64, s: &str, scale: u32, c: Rgb) {
        for (i, ch) in s.chars().enumerate() {
            let g = glyph(ch);
            let oy = y - (i as i64) * 6 * scale as i64;
            for (row, bits) in g.iter().enumerate() {
                for col in 0..5i64 {
                    if bits >> (4 - col) & 1 == 1 {
                        let (px, py) = (x + row as i64 * scale as i64, oy - col * scale as i64);
                        self.fill_rect(px, py, px + scale as i64 - 1, py - scale as i64 + 1, c);
                    }
                }
            }
        }
    }

    pub fn save_png(&self, path: &Path) -> anyhow::Result<()> {
        let f = std::fs::File::create(path).map_err(|e| anyhow::anyhow!("cannot create {}: {e}", path.display()))?;
        let mut enc = png::Encoder::new(std::io::BufWriter::new(f), self.width, self.height);
        enc.set_color(png::ColorType::Rgb);
        enc.set_depth(png::BitDepth::Eight);
        let mut w = enc.write_header()?;
        let bytes: Vec<u8> = self.pixels.iter().flatten().copied().collect();
        w.write_image_data(&bytes)?;
        Ok(())
    }
}

/// Round tick positions covering [lo, hi] (about `n` of them).
pub fn ticks(lo: f64, hi: f64, n: usize) -> Vec<f64> {
    if !(hi > lo) {
        return vec![lo];
    }
    let raw = (hi - lo) / n.max(1) as f64;
    let mag = 10f64.powf(raw.log10().floor());
    let step = [1.0, 2.0, 2.5, 5.0, 10.0].iter().map(|m| m * mag).find(|s| *s >= raw).unwrap_or(10.0 * mag);
    let first = (lo / step).ceil() * step;
    (0..).map(|i| first + i as f64 * step).take_while(|t| *t <= hi + step * 1e-9).collect()
}

fn tick_label(t: f64) -> String {
    if t == 0.0 {
        return "0".into();
    }
    let a = t.abs();
    if (1e-3..1e5).contains(&a) {
        let s = format!("{t:.4}");
        s.trim_end_matches('0').trim_end_matches('.').to_string()
    } else {
        format!("{t:.0e}")
    }
}

pub enum Mark {
    Line,
    Points(f64),
}

pub struct Series {
    pub name: String,
    pub color: Rgb,
    pub points: Vec<(f64, f64)>,
    pub mark: Mark,
}

pub struct Chart {
    pub title: String,
    pub x_label: String,
    pub y_label: String,
    pub x_range: (f64, f64),
    pub y_range: (f64, f64),
    pub series: Vec<Series>,
    pub width: u32,
    pub height: u32,
}

impl Chart {
    pub fn new(title: &str, x_label: &str, y_label: &str, x_range: (f64, f64), y_range: (f64, f64)) -> Chart {
        Chart { title: title.into(), x_label: x_label.into(), y_label: y_label.into(), x_range, y_range, series: Vec::new(), width: 800, height: 560 }
    }

    pub fn line(mut self, name: &str, points: Vec<(f64, f64)>) -> Chart {
        let color = PALETTE[self.series.len() % PALETTE.len()];
        self.series.push(Series { name: name.into(), color, points, mark: Mark::Line });
        self
    }

    pub fn scatter(mut self, name: &str, points: Vec<(f64, f64)>, color: Rgb, radius: f64) -> Chart {
        self.series.push(Series { name: name.into(), color, points, mark: Mark::Points(radius) });
        self
    }

    /// Where data point (x, y) lands on the canvas.
    pub fn to_canvas(&self, x: f64, y: f64) -> (f64, f64) {
        let (l, r, t, b) = self.plot_area();
        let fx = (x - self.x_range.0) / (self.x_range.1 - self.x_range.0);
        let fy = (y - self.y_range.0) / (self.y_range.1 - self.y_range.0);
        (l as f64 + fx * (r - l) as f64, b as f64 - fy * (b - t) as f64)
    }

    fn plot_area(&self) -> (i64, i64, i64, i64) {
        (90, self.width as i64 - 30, 50, self.height as i64 - 70)
    }

    pub fn render(&self) -> Canvas {
        let (l, r, t, b) = self.plot_area();
        let mut c = Canvas::new(self.width, self.height, [255, 255, 255]);
        let grey = [225, 225, 225];
        let ink = [40, 40, 40];
        for tx in ticks(self.x_range.0, self.x_range.1, 8) {
            let (x, _) = self.to_canvas(tx, self.y_range.0);
            c.line((x, t as f64), (x, b as f64), 1, grey);
            let s = tick_label(tx);
            c.text(x as i64 - text_width(&s, 2) as i64 / 2, b + 10, &s, 2, ink);
        }
        for ty in ticks(self.y_range.0, self.y_range.1, 6) {
            let (_, y) = self.to_canvas(self.x_range.0, ty);
            c.line((l as f64, y), (r as f64, y), 1, grey);
            let s = tick_label(ty);
            c.text(l - 8 - text_width(&s, 2) as i64, y as i64 - 7, &s, 2, ink);
        }
        // Clip series to the plot area by drawing them on a copy region check.
        for s in &self.series {
            let clip = |(x, y): (f64, f64)| (x.clamp(l as f64, r as f64), y.clamp(t as f64, b as f64));
            match s.mark {
                Mark::Line => {
                    for w in s.points.windows(2) {
                        let (p, q) = (clip(self.to_canvas(w[0].0, w[0].1)), clip(self.to_canvas(w[1].0, w[1].1)));
                        c.line(p, q, 3, s.color);
                    }
                }
                Mark::Points(radius) => {
                    for &(x, y) in &s.points {
                        let (px, py) = self.to_canvas(x, y);
                        if px >= l as f64 && px <= r as f64 && py >= t as f64 && py <= b as f64 {
                            c.disc(px, py, radius, s.color);
                        }
                    }
                }
            }
        }
        for (a, z) in [((l, t), (r, t)), ((r, t), (r, b)), ((l, b), (r, b)), ((l, t), (l, b))] {
            c.line((a.0 as f64, a.1 as f64), (z.0 as f64, z.1 as f64), 2, ink);
        }
        c.text((self.width as i64 - text_width(&self.title, 2) as i64) / 2, 16, &self.title, 2, ink);
        c.text((l + r) / 2 - text_width(&self.x_label, 2) as i64 / 2, b + 38, &self.x_label, 2, ink);
        c.text_vertical(14, (t + b) / 2 + text_width(&self.y_label, 2) as i64 / 2, &self.y_label, 2, ink);
        // Legend, top left inside the plot.
        let named: Vec<&Series> = self.series.iter().filter(|s| !s.name.is_empty()).collect();
        if !named.is_empty() {
            let w = named.iter().map(|s| text_width(&s.name, 2)).max().unwrap_or(0) as i64 + 44;
            let h = named.len() as i64 * 22 + 8;
            let (x0, y0) = if matches!(named[0].mark, Mark::Line) { (r - w - 10, b - h - 10) } else { (l + 10, t + 10) };
            c.fill_rect(x0, y0, x0 + w, y0 + h, [250, 250, 250]);
            for (i, s) in named.iter().enumerate() {
                let y = y0 + 8 + i as i64 * 22;
                c.fill_rect(x0 + 8, y + 4, x0 + 30, y + 9, s.color);
                c.text(x0 + 36, y, &s.name, 2, ink);
            }
        }
        c
    }

    pub fn save(&self, path: &Path) -> anyhow::Result<()> {
        self.render().save_png(path)
    }
}
