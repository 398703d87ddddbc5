//! The descriptor images `describe` writes and `don view` serves: float16,
//! little-endian, D×H×W (one plane per channel), so a browser reads them
//! into typed arrays as they are and computes distances itself.

use crate::metrics::Descriptors;

/// D×H×W float16 bytes of a pixel-major descriptor image.
pub fn encode_f16_dhw(d: &Descriptors) -> Vec<u8> {
    let n = d.width as usize * d.height as usize;
    let mut out = Vec::with_capacity(n * d.dim * 2);
    for c in 0..d.dim {
        for p in 0..n {
            out.extend_from_slice(&half::f16::from_f32(d.data[p * d.dim + c]).to_le_bytes());
        }
    }
    out
}

/// The inverse of [`encode_f16_dhw`].
pub fn decode_f16_dhw(
    bytes: &[u8],
    dim: usize,
    width: u32,
    height: u32,
) -> anyhow::Result<Descriptors> {
    let n = width as usize * height as usize;
    anyhow::ensure!(
        bytes.len() == n * dim * 2,
        "{} bytes for {dim}×{height}×{width} float16",
        bytes.len()
    );
    let mut data = vec![0f32; n * dim];
    for (i, b) in bytes.chunks_exact(2).enumerate() {
        let (c, p) = (i / n, i % n);
        data[p * dim + c] = half::f16::from_le_bytes([b[0], b[1]]).to_f32();
    }
    Ok(Descriptors::new(width, height, dim, data))
}

/// The pixel (x, y) of `b` nearest in descriptor space to pixel (x, y) of `a`, and its distance
/// (ties: the first in row-major order).
pub fn best_match(a: &Descriptors, x: u32, y: u32, b: &Descriptors) -> ((u32, u32), f32) {
    let q = a.at(y * a.width + x);
    let mut best = (0u32, f32::INFINITY);
    for p in 0..b.width * b.height {
        let d: f32 = b.at(p).iter().zip(q).map(|(u, v)| (u - v) * (u - v)).sum();
        if d < best.1 {
            best = (p, d);
        }
    }
    ((best.0 % b.width, best.0 / b.width), best.1.sqrt())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn round_trip_and_best_match() {
        // 3×2 image, D = 2; pixel (2, 1) of b equals pixel (0, 0) of a.
        let a = Descriptors::new(
            3,
            2,
            2,
            vec![0.5, -1.0, 0.0, 0.0, 1.0, 1.0, 2.0, 2.0, 3.0, 3.0, 4.0, 4.0],
        );
        let b = Descriptors::new(
            3,
            2,
            2,
            vec![9.0, 9.0, 8.0, 8.0, 7.0, 7.0, 6.0, 6.0, 1.0, 1.0, 0.5, -1.0],
        );
        let bytes = encode_f16_dhw(&a);
        assert_eq!(bytes.len(), 3 * 2 * 2 * 2);
        // Channel-major: the first plane holds channel 0 of every pixel.
        assert_eq!(half::f16::from_le_bytes([bytes[2], bytes[3]]).to_f32(), 0.0);
        assert_eq!(half::f16::from_le_bytes([bytes[12], bytes[13]]).to_f32(), -1.0);
        assert_eq!(decode_f16_dhw(&bytes, 2, 3, 2).unwrap(), a);
        assert_eq!(best_match(&a, 0, 0, &b), ((2, 1), 0.0));
        // a's (1, 0) is [0, 0]: b's (2, 1) = [0.5, -1] is √1.25 away, (1, 1) = [1, 1] √2.
        let ((x, y), d) = best_match(&a, 1, 0, &b);
        assert_eq!((x, y), (2, 1));
        assert!((d - 1.25f32.sqrt()).abs() < 1e-6);
    }
}
