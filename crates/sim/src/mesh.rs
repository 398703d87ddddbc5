//! Triangle meshes with texture coordinates, built from parametric surfaces, and their MJCF
//! `<mesh>` text.

use std::collections::HashMap;
use std::fmt::Write;

/// A closed triangle mesh in its body's frame (metres), with one uv per vertex.
#[derive(Clone, Debug, Default)]
pub struct Mesh {
    pub pos: Vec<[f64; 3]>,
    pub uv: Vec<[f64; 2]>,
    pub faces: Vec<[u32; 3]>,
}

fn sub(a: [f64; 3], b: [f64; 3]) -> [f64; 3] {
    [a[0] - b[0], a[1] - b[1], a[2] - b[2]]
}
fn cross(a: [f64; 3], b: [f64; 3]) -> [f64; 3] {
    [a[1] * b[2] - a[2] * b[1], a[2] * b[0] - a[0] * b[2], a[0] * b[1] - a[1] * b[0]]
}
fn dot(a: [f64; 3], b: [f64; 3]) -> f64 {
    a[0] * b[0] + a[1] * b[1] + a[2] * b[2]
}

impl Mesh {
    /// A surface over a (nu+1)×(nv+1) grid of parameters u, v ∈ [0, 1]; uv = (u, v).
    /// Triangles of zero area (at poles) are dropped.
    pub fn grid(nu: usize, nv: usize, f: impl Fn(f64, f64) -> [f64; 3]) -> Mesh {
        let us: Vec<f64> = (0..=nu).map(|i| i as f64 / nu as f64).collect();
        let vs: Vec<f64> = (0..=nv).map(|j| j as f64 / nv as f64).collect();
        Mesh::grid_at(&us, &vs, f)
    }

    /// As [`Mesh::grid`] at the given parameter values (at least two of each).
    pub fn grid_at(us: &[f64], vs: &[f64], f: impl Fn(f64, f64) -> [f64; 3]) -> Mesh {
        let (nu, nv) = (us.len() - 1, vs.len() - 1);
        let mut m = Mesh::default();
        for &v in vs {
            for &u in us {
                m.pos.push(f(u, v));
                m.uv.push([u, v]);
            }
        }
        let idx = |i: usize, j: usize| (j * (nu + 1) + i) as u32;
        for j in 0..nv {
            for i in 0..nu {
                let (a, b, c, d) = (idx(i, j), idx(i + 1, j), idx(i + 1, j + 1), idx(i, j + 1));
                m.push_face([a, b, c]);
                m.push_face([a, c, d]);
            }
        }
        m
    }

    fn push_face(&mut self, f: [u32; 3]) {
        let p = |k: u32| self.pos[k as usize];
        let n = cross(sub(p(f[1]), p(f[0])), sub(p(f[2]), p(f[0])));
        if dot(n, n).sqrt() > 1e-12 {
            self.faces.push(f);
        }
    }

    /// Surface of revolution about z of a profile (r, z) given as a function of s ∈ [0, 1];
    /// the profile may also depend on the angle θ ∈ [0, 2π) (asymmetric brims, visors).
    pub fn revolve(nu: usize, nv: usize, profile: impl Fn(f64, f64) -> (f64, f64)) -> Mesh {
        Mesh::grid(nu, nv, |u, v| {
            let th = u * std::f64::consts::TAU;
            let (r, z) = profile(th, v);
            [r * th.cos(), r * th.sin(), z]
        })
    }

    /// Signed enclosed volume (positive for outward-facing triangles of a closed mesh).
    pub fn signed_volume(&self) -> f64 {
        self.faces
            .iter()
            .map(|f| {
                let (a, b, c) =
                    (self.pos[f[0] as usize], self.pos[f[1] as usize], self.pos[f[2] as usize]);
                dot(a, cross(b, c)) / 6.0
            })
            .sum()
    }

    /// Flips the winding if the mesh is inside out, so normals face outward.
    pub fn orient_outward(mut self) -> Mesh {
        if self.signed_volume() < 0.0 {
            for f in &mut self.faces {
                f.swap(1, 2);
            }
        }
        self
    }

    /// Appends another mesh (its uvs unchanged).
    pub fn append(&mut self, other: &Mesh) {
        let off = self.pos.len() as u32;
        self.pos.extend_from_slice(&other.pos);
        self.uv.extend_from_slice(&other.uv);
        self.faces.extend(other.faces.iter().map(|f| [f[0] + off, f[1] + off, f[2] + off]));
    }

    /// Applies a point map to every vertex.
    pub fn map(mut self, f: impl Fn([f64; 3]) -> [f64; 3]) -> Mesh {
        for p in &mut self.pos {
            *p = f(*p);
        }
        self
    }

    /// Area-weighted vertex normals, shared between vertices at the same position (uv seams and
    /// poles stay smooth).
    pub fn normals(&self) -> Vec<[f64; 3]> {
        let key = |p: [f64; 3]| {
            [(p[0] * 1e6).round() as i64, (p[1] * 1e6).round() as i64, (p[2] * 1e6).round() as i64]
        };
        let mut acc: HashMap<[i64; 3], [f64; 3]> = HashMap::new();
        for f in &self.faces {
            let (a, b, c) =
                (self.pos[f[0] as usize], self.pos[f[1] as usize], self.pos[f[2] as usize]);
            let n = cross(sub(b, a), sub(c, a));
            for &k in f {
                let e = acc.entry(key(self.pos[k as usize])).or_insert([0.0; 3]);
                for d in 0..3 {
                    e[d] += n[d];
                }
            }
        }
        self.pos
            .iter()
            .map(|&p| {
                let n = acc.get(&key(p)).copied().unwrap_or([0.0, 0.0, 1.0]);
                let l = dot(n, n).sqrt();
                if l > 0.0 { [n[0] / l, n[1] / l, n[2] / l] } else { [0.0, 0.0, 1.0] }
            })
            .collect()
    }

    /// Axis-aligned bounds (min, max).
    pub fn bounds(&self) -> ([f64; 3], [f64; 3]) {
        let mut lo = [f64::INFINITY; 3];
        let mut hi = [f64::NEG_INFINITY; 3];
        for p in &self.pos {
            for d in 0..3 {
                lo[d] = lo[d].min(p[d]);
                hi[d] = hi[d].max(p[d]);
            }
        }
        (lo, hi)
    }

    /// The MJCF `<mesh>` element (inline vertices, normals, texcoords, faces). `inertia="shell"`
    /// keeps the compiler happy for thin or open shapes; bodies carry explicit inertials anyway.
    pub fn to_mjcf(&self, name: &str) -> String {
        let mut s = String::with_capacity(self.pos.len() * 80 + self.faces.len() * 20);
        let _ = write!(s, "<mesh name=\"{name}\" inertia=\"shell\" vertex=\"");
        for p in &self.pos {
            let _ = write!(s, "{:.6} {:.6} {:.6} ", p[0], p[1], p[2]);
        }
        s.push_str("\" normal=\"");
        for n in self.normals() {
            let _ = write!(s, "{:.5} {:.5} {:.5} ", n[0], n[1], n[2]);
        }
        s.push_str("\" texcoord=\"");
        for t in &self.uv {
            let _ = write!(s, "{:.5} {:.5} ", t[0], t[1]);
        }
        s.push_str("\" face=\"");
        for f in &self.faces {
            let _ = write!(s, "{} {} {} ", f[0], f[1], f[2]);
        }
        s.push_str("\"/>\n");
        s
    }
}

/// A box centred at the origin with half extents `h`, one texture atlas cell per face
/// (3 columns × 2 rows: +x, −x, +y / −y, +z, −z).
pub fn box_mesh(h: [f64; 3]) -> Mesh {
    let mut m = Mesh::default();
    // (axis, sign, atlas cell)
    let faces = [(0, 1.0, 0), (0, -1.0, 1), (1, 1.0, 2), (1, -1.0, 3), (2, 1.0, 4), (2, -1.0, 5)];
    for (axis, sign, cell) in faces {
        let (a1, a2) = ((axis + 1) % 3, (axis + 2) % 3);
        let (cu, cv) = ((cell % 3) as f64 / 3.0, (cell / 3) as f64 / 2.0);
        let base = m.pos.len() as u32;
        for (su, sv) in [(-1.0, -1.0), (1.0, -1.0), (1.0, 1.0), (-1.0, 1.0)] {
            let mut p = [0.0; 3];
            p[axis] = sign * h[axis];
            p[a1] = su * h[a1];
            p[a2] = sv * h[a2];
            m.pos.push(p);
            // inset uv a little so mipmaps do not bleed between atlas cells
            let inset = 0.01;
            m.uv.push([
                cu + (inset + (su + 1.0) * 0.5 * (1.0 - 2.0 * inset)) / 3.0,
                cv + (inset + (sv + 1.0) * 0.5 * (1.0 - 2.0 * inset)) / 2.0,
            ]);
        }
        // a1 × a2 = axis: counter-clockwise seen from +axis; flip for the negative face
        if sign > 0.0 {
            m.faces.push([base, base + 1, base + 2]);
            m.faces.push([base, base + 2, base + 3]);
        } else {
            m.faces.push([base, base + 2, base + 1]);
            m.faces.push([base, base + 3, base + 2]);
        }
    }
    m
}

/// Ellipsoid with semi-axes `r`, uv = (longitude, latitude).
pub fn ellipsoid(r: [f64; 3], nu: usize, nv: usize) -> Mesh {
    use std::f64::consts::{PI, TAU};
    Mesh::grid(nu, nv, |u, v| {
        let (th, ph) = (u * TAU, v * PI);
        [r[0] * ph.sin() * th.cos(), r[1] * ph.sin() * th.sin(), -r[2] * ph.cos()]
    })
    .orient_outward()
}

/// A tube of radius `radius(s)` along a path `c(s)`, s ∈ [0, 1], using the path's plane normal
/// `n` for the frame (the path must be planar, perpendicular to `n`).
pub fn tube(
    nu: usize,
    nv: usize,
    n: [f64; 3],
    c: impl Fn(f64) -> [f64; 3],
    radius: impl Fn(f64) -> f64,
) -> Mesh {
    Mesh::grid(nu, nv, |u, v| {
        let s = v;
        let eps = 1e-4;
        let (a, b) = (c((s - eps).max(0.0)), c((s + eps).min(1.0)));
        let t = sub(b, a);
        let tl = dot(t, t).sqrt().max(1e-12);
        let t = [t[0] / tl, t[1] / tl, t[2] / tl];
        let bn = cross(t, n);
        let th = u * std::f64::consts::TAU;
        let (r, p) = (radius(s), c(s));
        let mut q = [0.0; 3];
        for d in 0..3 {
            q[d] = p[d] + r * (th.cos() * n[d] + th.sin() * bn[d]);
        }
        q
    })
    .orient_outward()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn box_and_ellipsoid_are_closed_and_outward() {
        let b = box_mesh([0.1, 0.2, 0.3]);
        assert!((b.signed_volume() - 0.2 * 0.4 * 0.6).abs() < 1e-12);
        let e = ellipsoid([0.1, 0.1, 0.1], 32, 16);
        let v = 4.0 / 3.0 * std::f64::consts::PI * 1e-3;
        assert!((e.signed_volume() - v).abs() / v < 0.03);
    }
}
