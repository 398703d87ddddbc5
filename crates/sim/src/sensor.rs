//! A structured-light depth sensor in the manner of the Primesense Carmine 1.09, applied to the
//! renderer's exact depth.
//!
//! In order, per frame:
//! 1. **Lateral error**: every pixel reads the depth of a neighbour displaced by a smooth random
//!    field (σ 0.8 px at 640 wide, 8-px correlation), so edges wobble as in block matching.
//! 2. **Projector shadow**: the IR projector sits `baseline` to the right (+x) of the IR camera.
//!    A pixel is unlit when another pixel to its right maps to a smaller projector column
//!    (p = u − f·b/z): background just left of an occluding edge, and self-shadowed grazing
//!    surfaces, read 0.
//! 3. **Edge holes**: pixels next to a depth discontinuity (> 2 cm + 3 % of z) drop with
//!    probability ½.
//! 4. **Grazing angles**: with θ between the surface normal (from the depth image) and the
//!    viewing ray, readings drop with probability ((θ − 70°)/15°)² above 70°.
//! 5. **Dark surfaces** (RGB luminance < 0.08) drop with probability 0.7; random speckle drops
//!    with probability 0.002.
//! 6. **Axial noise** (Nguyen, Izadi, Lovell 2012): σ(z, θ) = 0.0012 + 0.0019·(z − 0.4)² +
//!    0.0001/√z · θ²/(π/2 − θ)² metres (θ capped at 80°), 60 % of the variance spatially
//!    correlated (4-px cells), 40 % per pixel.
//! 7. **Quantization** in disparity: 1/8 px at the 640-wide focal length and the baseline, then
//!    millimetres; **range** limits give 0 outside [min, max].
//!
//! Randomness is a counter-based hash of (seed, pixel), so the result does not depend on
//! evaluation order or threads.

use crate::spec::Intrinsics;

#[derive(Clone, Debug)]
pub struct SensorModel {
    pub min_m: f64,
    pub max_m: f64,
    pub noise: bool,
    /// Projector–camera baseline (metres).
    pub baseline_m: f64,
    /// Disparity resolution (pixels at 640 wide).
    pub subpixel: f64,
}

impl SensorModel {
    pub fn carmine(min_m: f64, max_m: f64, noise: bool) -> Self {
        SensorModel { min_m, max_m, noise, baseline_m: 0.075, subpixel: 0.125 }
    }

    /// Axial σ (metres) at depth z and incidence angle θ (radians).
    pub fn sigma(z: f64, theta: f64) -> f64 {
        let th = theta.min(80f64.to_radians());
        0.0012
            + 0.0019 * (z - 0.4).powi(2)
            + 0.0001 / z.sqrt() * th * th / (std::f64::consts::FRAC_PI_2 - th).powi(2)
    }

    /// Sensor depth in millimetres (0 = no reading) from exact depth `z` (metres, 0 = none)
    /// and the RGB image of the same view.
    pub fn apply(&self, z: &[f32], rgb: &[u8], k: &Intrinsics, seed: u64, out: &mut Vec<u16>) {
        let (w, h) = (k.width as usize, k.height as usize);
        out.clear();
        out.resize(w * h, 0);
        if !self.noise {
            for i in 0..w * h {
                let d = z[i] as f64;
                out[i] = if d > 0.0 && self.in_range(d) { (d * 1000.0).round() as u16 } else { 0 };
            }
            return;
        }
        let draws = Draws { seed, w, h };
        let px_scale = k.width as f64 / 640.0;
        let zl = draws.lateral_error(z, px_scale);
        let mut valid: Vec<bool> = zl.iter().map(|&d| d > 0.0).collect();
        self.projector_shadow(&zl, k, &mut valid);
        let cos_t = draws.edges_and_incidence(&zl, k, &mut valid);
        self.read_out(&draws, &zl, &cos_t, &valid, rgb, k, out);
    }

    fn in_range(&self, d: f64) -> bool {
        d >= self.min_m && d <= self.max_m
    }

    /// 2. Projector shadow (projector at +x): each row scanned right to left.
    fn projector_shadow(&self, zl: &[f64], k: &Intrinsics, valid: &mut [bool]) {
        let (w, h) = (k.width as usize, k.height as usize);
        let fb = k.fx * self.baseline_m;
        for y in 0..h {
            let mut pmin = f64::INFINITY;
            for x in (0..w).rev() {
                let i = y * w + x;
                let d = zl[i];
                if d <= 0.0 {
                    continue;
                }
                let p = x as f64 - fb / d;
                if p > pmin + 0.5 {
                    valid[i] = false;
                }
                pmin = pmin.min(p);
            }
        }
    }

    /// 5.–7. Dark surfaces and speckle, axial noise, quantization in disparity and the range:
    /// the readings, in millimetres.
    #[allow(clippy::too_many_arguments)]
    fn read_out(
        &self,
        draws: &Draws,
        zl: &[f64],
        cos_t: &[f64],
        valid: &[bool],
        rgb: &[u8],
        k: &Intrinsics,
        out: &mut [u16],
    ) {
        let px_scale = k.width as f64 / 640.0;
        let corr = draws.field(5, ((4.0 * px_scale).round() as usize).max(2));
        let f640 = k.fx / px_scale;
        let q = self.subpixel;
        let cos20 = 20f64.to_radians().cos();
        for i in 0..draws.w * draws.h {
            if !valid[i] {
                continue;
            }
            let lum = (0.299 * rgb[i * 3] as f64
                + 0.587 * rgb[i * 3 + 1] as f64
                + 0.114 * rgb[i * 3 + 2] as f64)
                / 255.0;
            let u = draws.unif(6, i);
            if (lum < 0.08 && u < 0.7) || u > 0.998 {
                continue;
            }
            let d = zl[i];
            // below 20° the angle term is < 10 µm: skip the acos
            let theta = if cos_t[i] < cos20 { cos_t[i].acos() } else { 0.0 };
            let s = SensorModel::sigma(d, theta);
            let noisy = d + s * (0.775 * corr[i] as f64 + 0.632 * draws.gauss(8, i));
            if noisy <= 0.0 {
                continue;
            }
            let disp = f640 * self.baseline_m / noisy;
            let dq = (disp / q).round() * q;
            if dq <= 0.0 {
                continue;
            }
            let zq = f640 * self.baseline_m / dq;
            if self.in_range(zq) {
                out[i] = (zq * 1000.0).round().min(65535.0) as u16;
            }
        }
    }
}

/// A frame's random draws: per (tag, index) bits from a counter-based hash of the seed, so no
/// draw depends on evaluation order; `w`×`h` the image's size.
struct Draws {
    seed: u64,
    w: usize,
    h: usize,
}

impl Draws {
    /// splitmix64 of a counter.
    fn bits(&self, tag: u64, i: usize) -> u64 {
        let mut x = self.seed
            ^ tag.wrapping_mul(0x9E3779B97F4A7C15)
            ^ (i as u64).wrapping_mul(0xD1B54A32D192ED03);
        x = (x ^ (x >> 30)).wrapping_mul(0xbf58476d1ce4e5b9);
        x = (x ^ (x >> 27)).wrapping_mul(0x94d049bb133111eb);
        x ^ (x >> 31)
    }

    fn unif(&self, tag: u64, i: usize) -> f64 {
        (self.bits(tag, i) >> 11) as f64 * (1.0 / (1u64 << 53) as f64)
    }

    /// ≈ N(0, 1): Irwin–Hall sum of four 16-bit uniforms (one hash per draw).
    fn gauss(&self, tag: u64, i: usize) -> f64 {
        let b = self.bits(tag, i);
        let s = (b & 0xffff) + (b >> 16 & 0xffff) + (b >> 32 & 0xffff) + (b >> 48);
        (s as f64 / 65536.0 - 2.0) * 1.7320508
    }

    /// A smooth random field: bilinear interpolation of N(0,1) nodes every `cell` pixels,
    /// rescaled by 1.5 (bilinear blending of independent nodes shrinks σ to ≈ 2/3).
    fn field(&self, tag: u64, cell: usize) -> Vec<f32> {
        let (w, h) = (self.w, self.h);
        let (gw, gh) = (w / cell + 2, h / cell + 2);
        let nodes: Vec<f32> = (0..gw * gh).map(|i| 1.5 * self.gauss(tag, i) as f32).collect();
        let mut f = vec![0.0f32; w * h];
        let inv = 1.0 / cell as f32;
        for y in 0..h {
            let (gy, fy) = (y / cell, (y % cell) as f32 * inv);
            let (r0, r1) = (&nodes[gy * gw..(gy + 1) * gw], &nodes[(gy + 1) * gw..(gy + 2) * gw]);
            let row = &mut f[y * w..(y + 1) * w];
            for (x, out) in row.iter_mut().enumerate() {
                let (gx, fx) = (x / cell, (x % cell) as f32 * inv);
                let top = r0[gx] + (r0[gx + 1] - r0[gx]) * fx;
                let bot = r1[gx] + (r1[gx + 1] - r1[gx]) * fx;
                *out = top + (bot - top) * fy;
            }
        }
        f
    }

    /// 1. Lateral error: every pixel reads the depth of a neighbour displaced by the smooth
    /// fields of tags 1 and 2.
    fn lateral_error(&self, z: &[f32], px_scale: f64) -> Vec<f64> {
        let (w, h) = (self.w, self.h);
        let lat_cell = ((8.0 * px_scale).round() as usize).max(2);
        let (fx_, fy_) = (self.field(1, lat_cell), self.field(2, lat_cell));
        let sig_lat = (0.8 * px_scale) as f32;
        let mut zl = vec![0.0f64; w * h];
        let (wm, hm) = ((w - 1) as f32, (h - 1) as f32);
        for y in 0..h {
            for x in 0..w {
                let i = y * w + x;
                let sx = (x as f32 + sig_lat * fx_[i]).round().clamp(0.0, wm) as usize;
                let sy = (y as f32 + sig_lat * fy_[i]).round().clamp(0.0, hm) as usize;
                zl[i] = z[sy * w + sx] as f64;
            }
        }
        zl
    }

    /// 3./4. Edge holes and grazing angles: cos θ per pixel from the depth image's normal, the
    /// pixels these drop cleared in `valid`.
    fn edges_and_incidence(&self, zl: &[f64], k: &Intrinsics, valid: &mut [bool]) -> Vec<f64> {
        let (w, h) = (self.w, self.h);
        let mut cos_t = vec![1.0f64; w * h];
        let (ifx, ify) = (1.0 / k.fx, 1.0 / k.fy);
        let cos70 = 70f64.to_radians().cos();
        for y in 0..h {
            for x in 0..w {
                let i = y * w + x;
                let d = zl[i];
                if d <= 0.0 {
                    continue;
                }
                let jump = 0.02 + 0.03 * d;
                let l = if x > 0 { zl[i - 1] } else { d };
                let r = if x + 1 < w { zl[i + 1] } else { d };
                let u = if y > 0 { zl[i - w] } else { d };
                let dn = if y + 1 < h { zl[i + w] } else { d };
                let edge = [l, r, u, dn].iter().any(|&n| n <= 0.0 || (n - d).abs() > jump);
                if edge {
                    if self.unif(3, i) < 0.5 {
                        valid[i] = false;
                    }
                    continue;
                }
                if x == 0 || y == 0 || x + 1 >= w || y + 1 >= h {
                    continue;
                }
                // back-projected neighbours: P(x, y) = ((x − cx)/fx·z, (y − cy)/fy·z, z)
                let px = |xx: usize, zz: f64| (xx as f64 - k.cx) * ifx * zz;
                let py = |yy: usize, zz: f64| (yy as f64 - k.cy) * ify * zz;
                let du = [px(x + 1, r) - px(x - 1, l), py(y, r) - py(y, l), r - l];
                let dv = [px(x, dn) - px(x, u), py(y + 1, dn) - py(y - 1, u), dn - u];
                let n = [
                    du[1] * dv[2] - du[2] * dv[1],
                    du[2] * dv[0] - du[0] * dv[2],
                    du[0] * dv[1] - du[1] * dv[0],
                ];
                let p = [px(x, d), py(y, d), d];
                let nn = n[0] * n[0] + n[1] * n[1] + n[2] * n[2];
                let pn = p[0] * p[0] + p[1] * p[1] + p[2] * p[2];
                if nn > 0.0 {
                    let c = ((n[0] * p[0] + n[1] * p[1] + n[2] * p[2]) / (nn * pn).sqrt())
                        .abs()
                        .min(1.0);
                    cos_t[i] = c;
                    if c < cos70 {
                        let deg = c.acos().to_degrees();
                        if self.unif(4, i) < ((deg - 70.0) / 15.0).powi(2) {
                            valid[i] = false;
                        }
                    }
                }
            }
        }
        cos_t
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn flat_wall_noise_matches_model() {
        let k = Intrinsics::carmine_640x480().scaled(160, 120);
        let z = vec![1.0f32; 160 * 120];
        let rgb = vec![128u8; 160 * 120 * 3];
        let mut out = Vec::new();
        SensorModel::carmine(0.35, 1.4, true).apply(&z, &rgb, &k, 7, &mut out);
        let vals: Vec<f64> = out.iter().filter(|&&v| v > 0).map(|&v| v as f64 / 1000.0).collect();
        assert!(vals.len() > 160 * 120 * 9 / 10, "few valid: {}", vals.len());
        let mean = vals.iter().sum::<f64>() / vals.len() as f64;
        let sd = (vals.iter().map(|v| (v - mean).powi(2)).sum::<f64>() / vals.len() as f64).sqrt();
        // σ(1 m) = 1.88 mm plus quantization at 1/8 px (≈ 3 mm steps at 160 px… at 640-focal 3.1 mm)
        assert!((mean - 1.0).abs() < 0.002, "mean {mean}");
        assert!(sd > 0.0012 && sd < 0.004, "sd {sd}");
        // out of range reads 0
        let z = vec![1.6f32; 160 * 120];
        SensorModel::carmine(0.35, 1.4, true).apply(&z, &rgb, &k, 7, &mut out);
        assert!(out.iter().all(|&v| v == 0));
    }
}
