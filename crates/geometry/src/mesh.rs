//! Marching cubes and PLY meshes.
//!
//! The triangulation table is generated at first use (not transcribed): for
//! each of the 256 sign patterns of a cube's corners, the iso-contour is
//! traced on the cube's faces — on a face with two crossed edges they are
//! joined, on an ambiguous face (four crossed edges, diagonal corners alike)
//! the segments cut off the *inside* (negative) corners — the resulting
//! closed loops are fan-triangulated and oriented so that normals point
//! from negative to positive (out of objects, towards free space). Face
//! decisions depend only on the face's four corners, so neighbouring cubes
//! agree and the mesh is watertight wherever the field is defined.
//! Vertices on shared grid edges are shared.

use crate::error::{GeometryError, Result};
use crate::tsdf::{BLOCK, TsdfVolume};
use nalgebra::{Point3, Vector3};
use rayon::prelude::*;
use std::collections::HashMap;
use std::io::{BufRead, Read, Write};
use std::path::Path;
use std::sync::OnceLock;

/// An indexed triangle mesh (vertices in metres, world frame).
#[derive(Clone, Debug, Default, PartialEq)]
pub struct TriangleMesh {
    pub vertices: Vec<Point3<f32>>,
    /// Unit vertex normals (empty or one per vertex).
    pub normals: Vec<Vector3<f32>>,
    /// Vertex colours (empty or one per vertex).
    pub colors: Vec<[u8; 3]>,
    /// Counter-clockwise seen from the side the normals point to.
    pub triangles: Vec<[u32; 3]>,
}

/// Corner `c` of a unit cube is at `(c & 1, (c >> 1) & 1, (c >> 2) & 1)`.
const fn corner(c: usize) -> [i32; 3] {
    [(c & 1) as i32, ((c >> 1) & 1) as i32, ((c >> 2) & 1) as i32]
}

/// The 12 edges as (lower corner, axis); the other end is the corner + unit(axis).
const EDGES: [(usize, usize); 12] = [
    (0, 0),
    (2, 0),
    (4, 0),
    (6, 0), // x edges
    (0, 1),
    (1, 1),
    (4, 1),
    (5, 1), // y edges
    (0, 2),
    (1, 2),
    (2, 2),
    (3, 2), // z edges
];

fn edge_between(a: usize, b: usize) -> usize {
    let (lo, hi) = if a < b { (a, b) } else { (b, a) };
    let axis = (hi ^ lo).trailing_zeros() as usize;
    EDGES.iter().position(|&(c, ax)| c == lo && ax == axis).expect("corners share an edge")
}

/// Triangles (as edge-index triples) per sign pattern; bit c set = corner c inside (< 0).
fn tri_table() -> &'static Vec<Vec<[u8; 3]>> {
    static T: OnceLock<Vec<Vec<[u8; 3]>>> = OnceLock::new();
    T.get_or_init(|| (0..256).map(triangulate_case).collect())
}

fn triangulate_case(case: usize) -> Vec<[u8; 3]> {
    let inside = |c: usize| case >> c & 1 == 1;
    // Faces as cycles of corners (consecutive corners share an edge).
    const FACES: [[usize; 4]; 6] =
        [[0, 2, 6, 4], [1, 3, 7, 5], [0, 1, 5, 4], [2, 3, 7, 6], [0, 1, 3, 2], [4, 5, 7, 6]];
    let mut nbr: [Vec<usize>; 12] = Default::default();
    for f in FACES {
        let e = |k: usize| edge_between(f[k], f[(k + 1) % 4]);
        let crossed: Vec<usize> =
            (0..4).filter(|&k| inside(f[k]) != inside(f[(k + 1) % 4])).collect();
        let mut link = |a: usize, b: usize| {
            nbr[a].push(b);
            nbr[b].push(a);
        };
        match crossed.len() {
            0 => {}
            2 => link(e(crossed[0]), e(crossed[1])),
            4 => {
                // Separate the inside corners: each inside corner k gets its
                // two edges (k−1, k) and (k, k+1) joined.
                for k in 0..4 {
                    if inside(f[k]) {
                        link(e((k + 3) % 4), e(k));
                    }
                }
            }
            _ => unreachable!("a face has an even number of crossed edges"),
        }
    }
    let mid = |e: usize| {
        let (c, ax) = EDGES[e];
        let mut p = corner(c).map(|x| x as f64);
        p[ax] += 0.5;
        Vector3::new(p[0], p[1], p[2])
    };
    let mut used = [false; 12];
    let mut tris = Vec::new();
    for start in 0..12 {
        if used[start] || nbr[start].is_empty() {
            continue;
        }
        // Trace the loop through `start`.
        let mut lp = vec![start];
        used[start] = true;
        let mut prev = start;
        let mut cur = nbr[start][0];
        while cur != start {
            lp.push(cur);
            used[cur] = true;
            let n = &nbr[cur];
            let nx = if n[0] != prev { n[0] } else { n[1] };
            prev = cur;
            cur = nx;
        }
        // Orientation: Newell normal vs direction from inside to outside corners.
        let mut nrm = Vector3::zeros();
        for i in 0..lp.len() {
            let (a, b) = (mid(lp[i]), mid(lp[(i + 1) % lp.len()]));
            nrm += a.cross(&b);
        }
        let mut grad = Vector3::zeros();
        for &e in &lp {
            let (c, ax) = EDGES[e];
            let mut c2 = corner(c);
            c2[ax] += 1;
            let c2i = (c2[0] + 2 * c2[1] + 4 * c2[2]) as usize;
            let (pa, pb) = (corner(c), c2);
            let d = Vector3::new(
                (pb[0] - pa[0]) as f64,
                (pb[1] - pa[1]) as f64,
                (pb[2] - pa[2]) as f64,
            );
            // d points from corner c to c2; outside minus inside:
            grad += if inside(c) && !inside(c2i) { d } else { -d };
        }
        if nrm.dot(&grad) < 0.0 {
            lp.reverse();
        }
        for i in 1..lp.len() - 1 {
            tris.push([lp[0] as u8, lp[i] as u8, lp[i + 1] as u8]);
        }
    }
    tris
}

/// Marching cubes over the cells `[lo, hi)` (cell = its min voxel) of a
/// scalar field given by `value(voxel) -> Option<f32>` (`None`: undefined;
/// cells touching an undefined voxel are skipped). `to_world` maps
/// continuous voxel coordinates to positions. Crossings whose two values
/// differ by more than `max_jump` are not surfaces (cell skipped).
pub fn marching_cubes<V, P>(
    lo: [i32; 3],
    hi: [i32; 3],
    value: V,
    to_world: P,
    max_jump: f32,
) -> TriangleMesh
where
    V: Fn([i32; 3]) -> Option<f32> + Sync,
    P: Fn([f32; 3]) -> Point3<f32> + Sync,
{
    let zs: Vec<i32> = (lo[2]..hi[2]).collect();
    let parts: Vec<CellOutput> = zs
        .par_iter()
        .map(|&z| {
            let mut out = CellOutput::default();
            for y in lo[1]..hi[1] {
                for x in lo[0]..hi[0] {
                    polygonise([x, y, z], lo, &value, max_jump, &mut out);
                }
            }
            out
        })
        .collect();
    assemble(parts, &to_world)
}

#[derive(Default)]
struct CellOutput {
    /// (edge key, continuous voxel position)
    verts: Vec<(u64, [f32; 3])>,
    tris: Vec<[u64; 3]>,
}

fn edge_key(v: [i32; 3], axis: usize, base: [i32; 3]) -> u64 {
    let x = (v[0] - base[0] + 1) as u64;
    let y = (v[1] - base[1] + 1) as u64;
    let z = (v[2] - base[2] + 1) as u64;
    ((x << 42) | (y << 21) | z) * 3 + axis as u64
}

#[inline]
fn polygonise<V: Fn([i32; 3]) -> Option<f32>>(
    c: [i32; 3],
    key_base: [i32; 3],
    value: &V,
    max_jump: f32,
    out: &mut CellOutput,
) {
    let mut vals = [0f32; 8];
    let mut case = 0usize;
    for (i, v) in vals.iter_mut().enumerate() {
        let o = corner(i);
        let Some(f) = value([c[0] + o[0], c[1] + o[1], c[2] + o[2]]) else { return };
        *v = f;
        if f < 0.0 {
            case |= 1 << i;
        }
    }
    if case == 0 || case == 255 {
        return;
    }
    let tris = &tri_table()[case];
    // Reject silhouette artefacts (a + to − jump far steeper than a surface).
    for &(a, ax) in EDGES.iter() {
        let b = a | (1 << ax);
        if (case >> a & 1) != (case >> b & 1) && (vals[a] - vals[b]).abs() > max_jump {
            return;
        }
    }
    let mut keys = [u64::MAX; 12];
    for tri in tris {
        let mut k3 = [0u64; 3];
        for (j, &e) in tri.iter().enumerate() {
            let e = e as usize;
            if keys[e] == u64::MAX {
                let (a, ax) = EDGES[e];
                let b = a | (1 << ax);
                let (fa, fb) = (vals[a], vals[b]);
                let tpar = if fa == fb { 0.5 } else { fa / (fa - fb) };
                let o = corner(a);
                let va = [c[0] + o[0], c[1] + o[1], c[2] + o[2]];
                let mut p = [va[0] as f32, va[1] as f32, va[2] as f32];
                p[ax] += tpar;
                keys[e] = edge_key(va, ax, key_base);
                out.verts.push((keys[e], p));
            }
            k3[j] = keys[e];
        }
        out.tris.push(k3);
    }
}

fn assemble<P: Fn([f32; 3]) -> Point3<f32>>(parts: Vec<CellOutput>, to_world: &P) -> TriangleMesh {
    let mut index: HashMap<u64, u32> = HashMap::new();
    let mut mesh = TriangleMesh::default();
    for part in &parts {
        for &(k, p) in &part.verts {
            index.entry(k).or_insert_with(|| {
                mesh.vertices.push(to_world(p));
                (mesh.vertices.len() - 1) as u32
            });
        }
    }
    for part in &parts {
        for t in &part.tris {
            let tri = [index[&t[0]], index[&t[1]], index[&t[2]]];
            if tri[0] != tri[1] && tri[1] != tri[2] && tri[0] != tri[2] {
                mesh.triangles.push(tri);
            }
        }
    }
    mesh
}

impl TsdfVolume {
    /// Marching cubes over the observed part of the volume (the zero level
    /// set of the fused distance). Cells with an unobserved corner are
    /// skipped, as are cells where the distance jumps across the surface by
    /// more than `max_jump` metres (a true surface changes the distance by
    /// about one voxel per voxel; the projective distance jumps from +trunc
    /// to −trunc at occluding silhouettes). Vertex normals come from the
    /// distance's gradient.
    pub fn extract_mesh(&self, max_jump: f32) -> TriangleMesh {
        let vs = self.voxel_size() as f32;
        let o = self.origin().map(|x| x as f32);
        let to_world = |p: [f32; 3]| Point3::new(o.x + p[0] * vs, o.y + p[1] * vs, o.z + p[2] * vs);
        let value = |v: [i32; 3]| self.voxel_tsdf(v);
        let parts: Vec<CellOutput> = self
            .block_coords
            .par_iter()
            .map(|bc| {
                let mut out = CellOutput::default();
                let base = bc.map(|b| (b as usize * BLOCK) as i32);
                for z in 0..BLOCK as i32 {
                    for y in 0..BLOCK as i32 {
                        for x in 0..BLOCK as i32 {
                            polygonise(
                                [base[0] + x, base[1] + y, base[2] + z],
                                [0; 3],
                                &value,
                                max_jump,
                                &mut out,
                            );
                        }
                    }
                }
                out
            })
            .collect();
        let mut mesh = assemble(parts, &to_world);
        mesh.normals = mesh
            .vertices
            .par_iter()
            .map(|p| {
                let g = self.gradient(&p.map(|x| x as f64)).unwrap_or_else(Vector3::zeros);
                g.try_normalize(1e-12).unwrap_or_else(Vector3::zeros).map(|x| x as f32)
            })
            .collect();
        // Where the gradient is undefined (edge of the observed region) use face normals.
        if mesh.normals.iter().any(|n| n.norm_squared() == 0.0) {
            let face = mesh.face_normals_accumulated();
            for (n, f) in mesh.normals.iter_mut().zip(face) {
                if n.norm_squared() == 0.0 {
                    *n = f;
                }
            }
        }
        mesh
    }
}

impl TriangleMesh {
    /// Area-weighted vertex normals from the triangles (unit; zero for isolated vertices).
    pub fn face_normals_accumulated(&self) -> Vec<Vector3<f32>> {
        let mut acc = vec![Vector3::<f32>::zeros(); self.vertices.len()];
        for t in &self.triangles {
            let [a, b, c] = t.map(|i| self.vertices[i as usize]);
            let n = (b - a).cross(&(c - a));
            for &i in t {
                acc[i as usize] += n;
            }
        }
        acc.into_iter().map(|n| n.try_normalize(1e-20).unwrap_or_else(Vector3::zeros)).collect()
    }

    /// Sets `normals` from the triangles.
    pub fn compute_normals(&mut self) {
        self.normals = self.face_normals_accumulated();
    }

    /// Total surface area (m²).
    pub fn area(&self) -> f64 {
        self.triangles
            .iter()
            .map(|t| {
                let [a, b, c] = t.map(|i| self.vertices[i as usize].map(|x| x as f64));
                0.5 * (b - a).cross(&(c - a)).norm()
            })
            .sum()
    }

    /// Writes a PLY file (binary little-endian, or ASCII), with normals and
    /// colours when present. Opens in MeshLab, CloudCompare, Open3D, Blender.
    pub fn write_ply<W: Write>(&self, mut w: W, binary: bool) -> Result<()> {
        let has_n = !self.normals.is_empty();
        let has_c = !self.colors.is_empty();
        if (has_n && self.normals.len() != self.vertices.len())
            || (has_c && self.colors.len() != self.vertices.len())
        {
            return Err(GeometryError::SizeMismatch("normals/colours must match vertices".into()));
        }
        let mut h = String::from("ply\n");
        h += if binary { "format binary_little_endian 1.0\n" } else { "format ascii 1.0\n" };
        h += "comment written by don-geometry\n";
        h += &format!(
            "element vertex {}\nproperty float x\nproperty float y\nproperty float z\n",
            self.vertices.len()
        );
        if has_n {
            h += "property float nx\nproperty float ny\nproperty float nz\n";
        }
        if has_c {
            h += "property uchar red\nproperty uchar green\nproperty uchar blue\n";
        }
        h += &format!(
            "element face {}\nproperty list uchar int vertex_indices\nend_header\n",
            self.triangles.len()
        );
        w.write_all(h.as_bytes())?;
        if binary {
            let mut buf = Vec::with_capacity(self.vertices.len() * 27 + self.triangles.len() * 13);
            for i in 0..self.vertices.len() {
                for x in self.vertices[i].iter() {
                    buf.extend_from_slice(&x.to_le_bytes());
                }
                if has_n {
                    for x in self.normals[i].iter() {
                        buf.extend_from_slice(&x.to_le_bytes());
                    }
                }
                if has_c {
                    buf.extend_from_slice(&self.colors[i]);
                }
            }
            for t in &self.triangles {
                buf.push(3);
                for &i in t {
                    buf.extend_from_slice(&(i as i32).to_le_bytes());
                }
            }
            w.write_all(&buf)?;
        } else {
            let mut s = String::new();
            use std::fmt::Write as _;
            for i in 0..self.vertices.len() {
                let p = self.vertices[i];
                let _ = write!(s, "{} {} {}", p.x, p.y, p.z);
                if has_n {
                    let n = self.normals[i];
                    let _ = write!(s, " {} {} {}", n.x, n.y, n.z);
                }
                if has_c {
                    let c = self.colors[i];
                    let _ = write!(s, " {} {} {}", c[0], c[1], c[2]);
                }
                s.push('\n');
            }
            for t in &self.triangles {
                let _ = writeln!(s, "3 {} {} {}", t[0], t[1], t[2]);
            }
            w.write_all(s.as_bytes())?;
        }
        w.flush()?;
        Ok(())
    }

    /// Writes a binary PLY file.
    pub fn save_ply(&self, path: impl AsRef<Path>) -> Result<()> {
        self.write_ply(std::io::BufWriter::new(std::fs::File::create(path.as_ref())?), true)
    }

    /// Reads a PLY (ASCII or binary little-endian) with float/double x, y, z,
    /// optional nx, ny, nz and uchar red, green, blue, and faces as lists of
    /// (u)int indices (polygons are fan-triangulated). Other vertex
    /// properties are skipped.
    pub fn read_ply<R: BufRead>(mut r: R) -> Result<TriangleMesh> {
        let header = PlyHeader::read(&mut r)?;
        let layout = VertexLayout::of(&header.vertex)?;
        let mut mesh = TriangleMesh::default();
        if header.n_face > 0 && header.face_list.is_none() {
            return Err(ply_error("faces without a vertex index list"));
        }
        if header.binary {
            let mut vals = vec![0f64; header.vertex.len()];
            for _ in 0..header.n_vert {
                for (v, (_, t)) in vals.iter_mut().zip(&header.vertex) {
                    *v = t.read_le(&mut r)?;
                }
                layout.push(&vals, &mut mesh);
            }
            if let Some((count, index)) = header.face_list {
                let mut idx = Vec::new();
                for _ in 0..header.n_face {
                    let n = count.read_le(&mut r)? as usize;
                    idx.clear();
                    for _ in 0..n {
                        idx.push(index.read_le(&mut r)? as i64);
                    }
                    push_face(&idx, header.n_vert, &mut mesh)?;
                }
            }
        } else {
            let mut rest = String::new();
            r.read_to_string(&mut rest)?;
            let mut lines = rest.lines().filter(|l| !l.trim().is_empty());
            for _ in 0..header.n_vert {
                let l = lines.next().ok_or_else(|| ply_error("too few vertex lines"))?;
                let vals: Vec<f64> = l
                    .split_whitespace()
                    .map(|x| x.parse::<f64>())
                    .collect::<std::result::Result<_, _>>()
                    .map_err(|_| ply_error("bad number"))?;
                if vals.len() < header.vertex.len() {
                    return Err(ply_error("short vertex line"));
                }
                layout.push(&vals, &mut mesh);
            }
            for _ in 0..header.n_face {
                let l = lines.next().ok_or_else(|| ply_error("too few face lines"))?;
                let vals: Vec<i64> = l
                    .split_whitespace()
                    .map(|x| x.parse::<i64>())
                    .collect::<std::result::Result<_, _>>()
                    .map_err(|_| ply_error("bad index"))?;
                let n = *vals.first().ok_or_else(|| ply_error("empty face line"))? as usize;
                if vals.len() < n + 1 {
                    return Err(ply_error("short face line"));
                }
                push_face(&vals[1..=n], header.n_vert, &mut mesh)?;
            }
        }
        Ok(mesh)
    }

    /// Reads a PLY file (see [`TriangleMesh::read_ply`]).
    pub fn load_ply(path: impl AsRef<Path>) -> Result<TriangleMesh> {
        Self::read_ply(std::io::BufReader::new(std::fs::File::open(path.as_ref())?))
    }
}

fn ply_error(what: &str) -> GeometryError {
    GeometryError::Format(format!("PLY: {what}"))
}

/// A PLY property's scalar type.
#[derive(Clone, Copy, PartialEq)]
enum PlyType {
    I8,
    U8,
    I16,
    U16,
    I32,
    U32,
    F32,
    F64,
}

impl PlyType {
    fn parse(s: &str) -> Result<PlyType> {
        Ok(match s {
            "char" | "int8" => PlyType::I8,
            "uchar" | "uint8" => PlyType::U8,
            "short" | "int16" => PlyType::I16,
            "ushort" | "uint16" => PlyType::U16,
            "int" | "int32" => PlyType::I32,
            "uint" | "uint32" => PlyType::U32,
            "float" | "float32" => PlyType::F32,
            "double" | "float64" => PlyType::F64,
            _ => return Err(ply_error(&format!("unknown type {s}"))),
        })
    }

    /// One little-endian value.
    fn read_le(self, r: &mut impl Read) -> Result<f64> {
        let size = match self {
            PlyType::I8 | PlyType::U8 => 1,
            PlyType::I16 | PlyType::U16 => 2,
            PlyType::I32 | PlyType::U32 | PlyType::F32 => 4,
            PlyType::F64 => 8,
        };
        let mut b = [0u8; 8];
        r.read_exact(&mut b[..size])?;
        Ok(match self {
            PlyType::I8 => b[0] as i8 as f64,
            PlyType::U8 => b[0] as f64,
            PlyType::I16 => i16::from_le_bytes([b[0], b[1]]) as f64,
            PlyType::U16 => u16::from_le_bytes([b[0], b[1]]) as f64,
            PlyType::I32 => i32::from_le_bytes([b[0], b[1], b[2], b[3]]) as f64,
            PlyType::U32 => u32::from_le_bytes([b[0], b[1], b[2], b[3]]) as f64,
            PlyType::F32 => f32::from_le_bytes([b[0], b[1], b[2], b[3]]) as f64,
            PlyType::F64 => f64::from_le_bytes(b),
        })
    }
}

/// What a PLY header declares.
struct PlyHeader {
    binary: bool,
    n_vert: usize,
    n_face: usize,
    /// The vertex properties in file order.
    vertex: Vec<(String, PlyType)>,
    /// The face list's count and index types.
    face_list: Option<(PlyType, PlyType)>,
}

impl PlyHeader {
    /// Reads up to and including `end_header`.
    fn read(r: &mut impl BufRead) -> Result<PlyHeader> {
        let mut line = String::new();
        r.read_line(&mut line)?;
        if line.trim() != "ply" {
            return Err(ply_error("missing magic"));
        }
        let mut h =
            PlyHeader { binary: false, n_vert: 0, n_face: 0, vertex: Vec::new(), face_list: None };
        let mut current = String::new();
        loop {
            line.clear();
            if r.read_line(&mut line)? == 0 {
                return Err(ply_error("unexpected end of header"));
            }
            let toks: Vec<&str> = line.split_whitespace().collect();
            match toks.as_slice() {
                ["format", "ascii", _] => h.binary = false,
                ["format", "binary_little_endian", _] => h.binary = true,
                ["format", f, _] => return Err(ply_error(&format!("unsupported format {f}"))),
                ["element", name, n] => {
                    current = name.to_string();
                    let n: usize = n.parse().map_err(|_| ply_error("bad element count"))?;
                    match *name {
                        "vertex" => h.n_vert = n,
                        "face" => h.n_face = n,
                        _ if n == 0 => {}
                        _ => return Err(ply_error(&format!("unsupported element {name}"))),
                    }
                }
                ["property", "list", ct, it, _] if current == "face" => {
                    h.face_list = Some((PlyType::parse(ct)?, PlyType::parse(it)?))
                }
                ["property", t, name] if current == "vertex" => {
                    h.vertex.push((name.to_string(), PlyType::parse(t)?))
                }
                ["property", ..] => {}
                ["end_header"] => return Ok(h),
                _ => {}
            }
        }
    }
}

/// Where the properties a mesh keeps lie among a vertex's values.
struct VertexLayout {
    position: [usize; 3],
    normal: Option<[usize; 3]>,
    color: Option<[usize; 3]>,
}

impl VertexLayout {
    fn of(props: &[(String, PlyType)]) -> Result<VertexLayout> {
        let pos = |n: &str| props.iter().position(|(p, _)| p == n);
        let three = |names: [&str; 3]| -> Option<[usize; 3]> {
            Some([pos(names[0])?, pos(names[1])?, pos(names[2])?])
        };
        for axis in ["x", "y", "z"] {
            pos(axis).ok_or_else(|| ply_error(&format!("no {axis}")))?;
        }
        Ok(VertexLayout {
            position: three(["x", "y", "z"]).expect("checked"),
            normal: three(["nx", "ny", "nz"]),
            color: three(["red", "green", "blue"]),
        })
    }

    fn push(&self, vals: &[f64], mesh: &mut TriangleMesh) {
        let [x, y, z] = self.position.map(|i| vals[i] as f32);
        mesh.vertices.push(Point3::new(x, y, z));
        if let Some(n) = self.normal {
            let [a, b, c] = n.map(|i| vals[i] as f32);
            mesh.normals.push(Vector3::new(a, b, c));
        }
        if let Some(c) = self.color {
            mesh.colors.push(c.map(|i| vals[i] as u8));
        }
    }
}

/// A polygon of vertex indices, fan-triangulated.
fn push_face(idx: &[i64], n_vert: usize, mesh: &mut TriangleMesh) -> Result<()> {
    if idx.len() < 3 || idx.iter().any(|&i| i < 0 || i as usize >= n_vert) {
        return Err(ply_error("bad face"));
    }
    for k in 1..idx.len() - 1 {
        mesh.triangles.push([idx[0] as u32, idx[k] as u32, idx[k + 1] as u32]);
    }
    Ok(())
}
