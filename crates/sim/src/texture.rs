//! Procedural RGB textures (value noise, stripes, dots, plaid, knit, glyph rows, wood grain),
//! encoded as PNG for MuJoCo's virtual file system. Deterministic: a texture is a pure function
//! of its parameters and seed.

use don_geometry::image::RgbImage;

pub type Rgb = [f64; 3];

/// Integer hash → [0, 1).
pub fn hash01(mut x: u64) -> f64 {
    x ^= x >> 33;
    x = x.wrapping_mul(0xff51afd7ed558ccd);
    x ^= x >> 33;
    x = x.wrapping_mul(0xc4ceb9fe1a85ec53);
    x ^= x >> 33;
    (x >> 11) as f64 / (1u64 << 53) as f64
}

/// Stable 64-bit hash of a string (FNV-1a), for per-name seeds.
pub fn hash_str(s: &str) -> u64 {
    let mut h: u64 = 0xcbf29ce484222325;
    for b in s.bytes() {
        h ^= b as u64;
        h = h.wrapping_mul(0x100000001b3);
    }
    h
}

/// Tileable value noise with period `px` × `py` lattice cells over the unit square.
#[derive(Clone, Copy, Debug)]
pub struct Noise {
    pub seed: u64,
}

impl Noise {
    fn lattice(&self, ix: i64, iy: i64, px: i64, py: i64) -> f64 {
        let (x, y) = (ix.rem_euclid(px) as u64, iy.rem_euclid(py) as u64);
        hash01(
            self.seed ^ (x.wrapping_mul(0x9E3779B97F4A7C15)) ^ (y.wrapping_mul(0xC2B2AE3D27D4EB4F)),
        )
    }

    /// Value noise at (u, v) ∈ [0,1)², period 1 in both directions, `cells` lattice cells.
    pub fn value(&self, u: f64, v: f64, cells: u32) -> f64 {
        let c = cells as i64;
        let (x, y) = (u * cells as f64, v * cells as f64);
        let (x0, y0) = (x.floor(), y.floor());
        let (fx, fy) = (x - x0, y - y0);
        let s = |t: f64| t * t * (3.0 - 2.0 * t);
        let (sx, sy) = (s(fx), s(fy));
        let (ix, iy) = (x0 as i64, y0 as i64);
        let a = self.lattice(ix, iy, c, c);
        let b = self.lattice(ix + 1, iy, c, c);
        let cc = self.lattice(ix, iy + 1, c, c);
        let d = self.lattice(ix + 1, iy + 1, c, c);
        a + (b - a) * sx + (cc - a) * sy + (a - b - cc + d) * sx * sy
    }

    /// Fractal sum of octaves, in [0, 1).
    pub fn fbm(&self, u: f64, v: f64, cells: u32, octaves: u32) -> f64 {
        let (mut sum, mut amp, mut norm, mut c) = (0.0, 1.0, 0.0, cells);
        for o in 0..octaves {
            let n = Noise { seed: self.seed.wrapping_add(o as u64 * 7919) };
            sum += amp * n.value(u, v, c);
            norm += amp;
            amp *= 0.5;
            c *= 2;
        }
        sum / norm
    }
}

pub fn mix(a: Rgb, b: Rgb, t: f64) -> Rgb {
    let t = t.clamp(0.0, 1.0);
    [a[0] + (b[0] - a[0]) * t, a[1] + (b[1] - a[1]) * t, a[2] + (b[2] - a[2]) * t]
}

pub fn scale(a: Rgb, s: f64) -> Rgb {
    [a[0] * s, a[1] * s, a[2] * s]
}

/// HSV (h in turns) to RGB in [0, 1].
pub fn hsv(h: f64, s: f64, v: f64) -> Rgb {
    let h = h.rem_euclid(1.0) * 6.0;
    let i = h.floor() as i32;
    let f = h - i as f64;
    let (p, q, t) = (v * (1.0 - s), v * (1.0 - s * f), v * (1.0 - s * (1.0 - f)));
    match i {
        0 => [v, t, p],
        1 => [q, v, p],
        2 => [p, v, t],
        3 => [p, q, v],
        4 => [t, p, v],
        _ => [v, p, q],
    }
}

/// A texture: `f(u, v)` evaluated at every pixel centre (u right, v down, both in [0, 1)),
/// as geometry's `RgbImage` (rows top first).
pub fn draw(w: u32, h: u32, f: impl Fn(f64, f64) -> Rgb) -> RgbImage {
    let mut data = Vec::with_capacity((w * h) as usize);
    for y in 0..h {
        for x in 0..w {
            let c = f((x as f64 + 0.5) / w as f64, (y as f64 + 0.5) / h as f64);
            data.push(c.map(|k| (k.clamp(0.0, 1.0) * 255.0).round() as u8));
        }
    }
    RgbImage { width: w, height: h, data }
}

/// A texture's PNG bytes for MuJoCo's virtual file system (fast compression; deterministic).
pub fn png(img: &RgbImage) -> Vec<u8> {
    let mut out = Vec::new();
    {
        let mut enc = png::Encoder::new(&mut out, img.width, img.height);
        enc.set_color(png::ColorType::Rgb);
        enc.set_depth(png::BitDepth::Eight);
        enc.set_compression(png::Compression::Fast);
        let mut wr = enc.write_header().expect("png header");
        wr.write_image_data(img.rgb_bytes()).expect("png data");
    }
    out
}

/// Signed distance-ish glyph field: a row of pseudo-letters made of strokes in a cell, for
/// "printed text" on boxes and mugs. Returns ink coverage in [0, 1] at cell coordinates (x, y)
/// ∈ [0, 1]², glyph chosen by `code`.
pub fn glyph(code: u64, x: f64, y: f64) -> f64 {
    // 3×5 stroke grid; each glyph lights a hashed subset of 15 cells, always one stem
    if !(0.1..0.9).contains(&x) || !(0.1..0.9).contains(&y) {
        return 0.0;
    }
    let gx = (((x - 0.1) / 0.8) * 3.0).floor() as u64;
    let gy = (((y - 0.1) / 0.8) * 5.0).floor() as u64;
    let bit = gy * 3 + gx;
    let mask = (hash01(code.wrapping_mul(2654435761)) * 32768.0) as u64 | 0b001_001_001_001_001;
    if mask >> bit & 1 == 1 { 1.0 } else { 0.0 }
}

/// Ink coverage of a line of glyphs across a band: (u, v) in band coordinates ∈ [0, 1]²,
/// `n` glyphs per line.
pub fn text_line(seed: u64, u: f64, v: f64, n: u32) -> f64 {
    let x = u * n as f64;
    let i = x.floor();
    // word gaps
    if hash01(seed ^ (i as u64).wrapping_mul(31)) < 0.18 {
        return 0.0;
    }
    glyph(seed ^ (i as u64).wrapping_mul(0x9E37), x - i, v)
}

/// Wood-grain table top (collect v1's: 18 rings on 512×512).
pub fn wood(seed: u64, base: Rgb) -> RgbImage {
    wood_grain(seed, base, 18.0, 512)
}

/// Wood grain of `rings` rings across a `size`×`size` tile.
pub fn wood_grain(seed: u64, base: Rgb, rings: f64, size: u32) -> RgbImage {
    let n = Noise { seed };
    draw(size, size, |u, v| {
        let warp = n.fbm(u, v, 4, 3) * 6.0;
        let rings = ((v * rings + warp).sin() * 0.5 + 0.5).powf(3.0);
        let fine = n.fbm(u, v * 0.25, 64, 2);
        let c = mix(base, scale(base, 0.6), rings * 0.6 + fine * 0.25);
        mix(c, scale(base, 1.15), (n.value(u, v, 128) - 0.5).max(0.0) * 0.4)
    })
}

/// Floor tiles.
pub fn tiles(seed: u64) -> RgbImage {
    let n = Noise { seed };
    draw(256, 256, |u, v| {
        let (tu, tv) = ((u * 4.0).fract(), (v * 4.0).fract());
        let grout = tu < 0.03 || tv < 0.03;
        let cell = ((u * 4.0).floor() + 4.0 * (v * 4.0).floor()) as u64;
        let shade = 0.55 + 0.1 * hash01(seed ^ cell) + 0.1 * n.fbm(u, v, 16, 3);
        if grout { [0.3, 0.3, 0.3] } else { [shade, shade * 0.97, shade * 0.92] }
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn noise_is_tileable_and_bounded() {
        let n = Noise { seed: 5 };
        for k in 0..50 {
            let v = k as f64 / 50.0;
            assert!((n.value(0.0, v, 8) - n.value(1.0, v, 8)).abs() < 1e-12);
            let f = n.fbm(0.3, v, 4, 4);
            assert!((0.0..1.0).contains(&f));
        }
    }
}
