//! The procedural object library: mugs, shoes and hats (6 instances each), a caterpillar plush
//! (a chain of links on ball joints), a single-colour block and a printed cereal box, plus
//! random distractors ("clutter").
//!
//! An instance's shape, colours and textures are a pure function of its *name* (never of the
//! scene seed), so `mug_3` looks the same in every scene; scenes differ only in pose (and the
//! caterpillar's configuration), lighting and viewpoints.
//!
//! Every object is one or more rigid bodies ("links"). Geometry is triangle meshes with uvs
//! (collision uses MuJoCo's convex hull of each mesh; rendering and ray casts use the triangles)
//! plus a few primitive spheres/capsules (eyes, feet, antennae).

use crate::mesh::{Mesh, box_mesh, ellipsoid, tube};
use crate::texture::{Noise, Rgb, draw, glyph, hash_str, hash01, hsv, mix, png, scale, text_line};
use don_geometry::image::RgbImage;
use don_vocab::Object;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use serde::{Deserialize, Serialize};
use std::f64::consts::{PI, TAU};
use std::fmt::Write;

/// Public description of a library object.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct ObjectInfo {
    pub name: String,
    pub class: String,
    /// Link names (rigid bodies), the root first.
    pub links: Vec<String>,
    /// Half extents of the root link's geometry bounding box, in the root link frame (for the
    /// box class this *is* the box).
    pub half_extents: [f64; 3],
    /// Centre of that bounding box in the root link frame.
    pub center: [f64; 3],
    pub description: String,
}

/// A body of an object model.
#[derive(Clone, Debug)]
pub(crate) struct BodyNode {
    pub link: String,
    pub pos: [f64; 3],
    /// Joint to the parent (MJCF text without name), None for the root (which gets a free joint).
    pub joint: Option<String>,
    /// Geom elements (MJCF text).
    pub geoms: Vec<String>,
    /// Collision geoms only grasp worlds have (a hand touches them; scan worlds keep collect's
    /// bytes without them).
    pub grasp_geoms: Vec<String>,
    pub mass: f64,
    pub com: [f64; 3],
    pub inertia: [f64; 3],
    pub children: Vec<BodyNode>,
}

/// Everything the world builder needs from one object.
#[derive(Clone, Debug)]
pub(crate) struct ObjectModel {
    pub info: ObjectInfo,
    /// `<asset>` children (meshes, textures, materials), named uniquely per object name.
    pub assets: String,
    /// PNG files for the VFS.
    pub files: Vec<(String, Vec<u8>)>,
    pub root: BodyNode,
    /// Radius of a sphere about the root origin that holds the object in any configuration.
    pub radius: f64,
    /// Height above the table at which the root origin is safe to drop from (any orientation).
    pub drop_radius: f64,
    /// A rigid object's mesh vertices in its frame (None for jointed ones): how far it reaches
    /// below and above its origin in the orientation it is dropped in.
    pub vertices: Option<std::sync::Arc<Vec<[f64; 3]>>>,
    /// Named points on the surface ([`keypoints`]).
    pub keypoints: Vec<Keypoint>,
}

pub use don_geometry::Keypoint;

fn keypoint(name: &str, link: &str, position: [f64; 3], normal: [f64; 3]) -> Keypoint {
    Keypoint { name: name.into(), link: link.into(), position, normal }
}

/// The named keypoints of a library object (empty for objects without any: the block, the
/// box).
pub fn keypoints(object: Object) -> Vec<Keypoint> {
    build(object).keypoints
}

struct Builder {
    key: String,
    assets: String,
    files: Vec<(String, Vec<u8>)>,
    nmesh: usize,
    nmat: usize,
}

impl Builder {
    fn new(key: &str) -> Self {
        Builder {
            key: key.to_string(),
            assets: String::new(),
            files: Vec::new(),
            nmesh: 0,
            nmat: 0,
        }
    }

    fn mesh(&mut self, m: &Mesh) -> String {
        let name = format!("{}_mesh{}", self.key, self.nmesh);
        self.nmesh += 1;
        self.assets.push_str(&m.to_mjcf(&name));
        name
    }

    /// A textured material; `rgba` multiplies the texture.
    fn material(
        &mut self,
        img: Option<&RgbImage>,
        rgba: [f64; 4],
        specular: f64,
        shininess: f64,
    ) -> String {
        let name = format!("{}_mat{}", self.key, self.nmat);
        self.nmat += 1;
        let tex = if let Some(img) = img {
            let tname = format!("{name}_tex");
            let file = format!("{tname}.png");
            let _ =
                writeln!(self.assets, "<texture name=\"{tname}\" type=\"2d\" file=\"{file}\"/>");
            self.files.push((file, png(img)));
            format!(" texture=\"{tname}\"")
        } else {
            String::new()
        };
        let _ = writeln!(
            self.assets,
            "<material name=\"{name}\"{tex} rgba=\"{:.3} {:.3} {:.3} {:.3}\" specular=\"{specular:.3}\" \
             shininess=\"{shininess:.3}\"/>",
            rgba[0], rgba[1], rgba[2], rgba[3]
        );
        name
    }
}

fn mesh_geom(mesh: &str, mat: &str) -> String {
    format!("<geom class=\"obj\" type=\"mesh\" mesh=\"{mesh}\" material=\"{mat}\"/>")
}

fn rgb_attr(c: Rgb) -> String {
    format!("{:.3} {:.3} {:.3} 1", c[0], c[1], c[2])
}

/// Box inertia of a solid of mass m filling the bounds.
fn box_inertia(m: f64, lo: [f64; 3], hi: [f64; 3]) -> ([f64; 3], [f64; 3]) {
    let s = [hi[0] - lo[0], hi[1] - lo[1], hi[2] - lo[2]];
    let c = [(hi[0] + lo[0]) / 2.0, (hi[1] + lo[1]) / 2.0, (hi[2] + lo[2]) / 2.0];
    let i = [
        m / 12.0 * (s[1] * s[1] + s[2] * s[2]),
        m / 12.0 * (s[0] * s[0] + s[2] * s[2]),
        m / 12.0 * (s[0] * s[0] + s[1] * s[1]),
    ];
    (c, i)
}

/// Centre of mass of a thin shell of uniform thickness over the mesh's surface (area-weighted
/// triangle centroids).
fn shell_centroid(m: &Mesh) -> [f64; 3] {
    let (mut c, mut total) = ([0.0; 3], 0.0);
    for f in &m.faces {
        let [a, b, d] = f.map(|i| m.pos[i as usize]);
        let (u, v) =
            ([b[0] - a[0], b[1] - a[1], b[2] - a[2]], [d[0] - a[0], d[1] - a[1], d[2] - a[2]]);
        let n = [u[1] * v[2] - u[2] * v[1], u[2] * v[0] - u[0] * v[2], u[0] * v[1] - u[1] * v[0]];
        let area = 0.5 * (n[0] * n[0] + n[1] * n[1] + n[2] * n[2]).sqrt();
        for k in 0..3 {
            c[k] += area * (a[k] + b[k] + d[k]) / 3.0;
        }
        total += area;
    }
    c.map(|x| x / total.max(1e-12))
}

/// A mug's collision pieces (MJCF geoms of class `obj_collision`): the floor, the tapered wall
/// as 24 staves, the handle as capsules along its centreline.
fn mug_collision(
    rb: f64,
    rt: f64,
    h: f64,
    t: f64,
    tb: f64,
    tr: f64,
    centreline: impl Fn(f64) -> [f64; 3],
) -> Vec<String> {
    let mut out = vec![format!(
        "<geom class=\"obj_collision\" type=\"cylinder\" size=\"{:.4} {:.4}\" pos=\"0 0 {:.4}\"/>",
        rb - 0.001,
        tb / 2.0,
        tb / 2.0
    )];
    let staves = 24;
    let lean = ((rt - rb) / h).atan();
    let (sl, cl) = lean.sin_cos();
    let r_mid = (rb + rt) / 2.0 - t / 2.0;
    let half_width = PI * (rb.max(rt)) / staves as f64 * 1.05;
    for k in 0..staves {
        let th = TAU * k as f64 / staves as f64;
        let (st, ct) = th.sin_cos();
        // x: outward across the wall (normal to the leaning stave), y: around, z: up the wall
        out.push(format!(
            "<geom class=\"obj_collision\" type=\"box\" size=\"{:.4} {half_width:.4} {:.4}\" pos=\"{:.4} {:.4} {:.4}\" xyaxes=\"{:.5} {:.5} {:.5} {:.5} {:.5} 0\"/>",
            t / 2.0,
            h / 2.0 / cl,
            r_mid * ct,
            r_mid * st,
            h / 2.0,
            cl * ct,
            cl * st,
            -sl,
            -st,
            ct
        ));
    }
    let n = 8;
    for k in 0..n {
        let (a, b) = (centreline(k as f64 / n as f64), centreline((k + 1) as f64 / n as f64));
        out.push(format!(
            "<geom class=\"obj_collision\" type=\"capsule\" size=\"{tr:.4}\" fromto=\"{:.4} {:.4} {:.4} {:.4} {:.4} {:.4}\"/>",
            a[0], a[1], a[2], b[0], b[1], b[2]
        ));
    }
    out
}

/// Collect v1's physics for a model built today: every rigid object's mass at the centre of its
/// bounds, and meshes that collide as their convex hulls (no separate collision pieces).
pub(crate) fn v1_physics(m: &mut ObjectModel) {
    if m.vertices.is_some() {
        m.root.com = m.info.center;
        m.root.geoms.retain(|g| !g.contains("class=\"obj_collision\""));
        for g in &mut m.root.geoms {
            *g = g.replacen("class=\"obj_visual\"", "class=\"obj\"", 1);
        }
    }
}

fn max_radius(m: &Mesh) -> f64 {
    m.pos.iter().map(|p| (p[0] * p[0] + p[1] * p[1] + p[2] * p[2]).sqrt()).fold(0.0, f64::max)
}

fn rigid(
    b: Builder,
    name: &str,
    class: &str,
    description: String,
    parts: Vec<(Mesh, String)>,
    mass: f64,
) -> ObjectModel {
    let mut all = Mesh::default();
    for (m, _) in &parts {
        all.append(m);
    }
    let (lo, hi) = all.bounds();
    let (com, inertia) = box_inertia(mass, lo, hi);
    let mut bld = b;
    let geoms = parts.iter().map(|(m, mat)| mesh_geom(&bld.mesh(m), mat)).collect();
    ObjectModel {
        info: ObjectInfo {
            name: name.into(),
            class: class.into(),
            links: vec!["body".into()],
            half_extents: [(hi[0] - lo[0]) / 2.0, (hi[1] - lo[1]) / 2.0, (hi[2] - lo[2]) / 2.0],
            center: com,
            description,
        },
        assets: bld.assets,
        files: bld.files,
        root: BodyNode {
            link: "body".into(),
            pos: [0.0; 3],
            joint: None,
            geoms,
            grasp_geoms: vec![],
            mass,
            com,
            inertia,
            children: vec![],
        },
        radius: max_radius(&all),
        drop_radius: max_radius(&all),
        vertices: Some(std::sync::Arc::new(all.pos.clone())),
        keypoints: Vec::new(),
    }
}

fn rng_for(name: &str) -> ChaCha8Rng {
    ChaCha8Rng::seed_from_u64(hash_str(name) ^ 0x5EED_0B1E_C7D0_u64)
}

fn rand_color(rng: &mut ChaCha8Rng, sat: (f64, f64), val: (f64, f64)) -> Rgb {
    hsv(rng.random::<f64>(), rng.random_range(sat.0..sat.1), rng.random_range(val.0..val.1))
}

/// Cumulative normalized arc length of a polyline.
fn arc_params(pts: &[(f64, f64)]) -> Vec<f64> {
    let mut acc = vec![0.0];
    for w in pts.windows(2) {
        let d = ((w[1].0 - w[0].0).powi(2) + (w[1].1 - w[0].1).powi(2)).sqrt();
        acc.push(acc.last().unwrap() + d.max(1e-9));
    }
    let total = *acc.last().unwrap();
    acc.iter().map(|a| a / total).collect()
}

/// Revolves profile points (r, z), which may depend on the angle, at parameters `vs`.
fn revolve_points(nu: usize, vs: &[f64], prof: impl Fn(f64, usize) -> (f64, f64)) -> Mesh {
    let us: Vec<f64> = (0..=nu).map(|i| i as f64 / nu as f64).collect();
    Mesh::grid_at(&us, vs, |u, v| {
        let j = vs.iter().position(|&x| x == v).unwrap_or(0);
        let th = u * TAU;
        let (r, z) = prof(th, j);
        [r * th.cos(), r * th.sin(), z]
    })
    .orient_outward()
}

// ---------------------------------------------------------------------------------------------
// Mugs

fn mug(i: u32) -> ObjectModel {
    let name = format!("mug_{i}");
    let mut rng = rng_for(&name);
    let rb = rng.random_range(0.032..0.042);
    let h = rng.random_range(0.085..0.115);
    let rt = rb * rng.random_range(0.95..1.15);
    let (t, tb) = (0.0045, 0.008);
    // closed profile: bottom centre → foot → outer wall → rounded rim → inner wall → inner floor
    let mut pts =
        vec![(0.0, 0.0), (rb * 0.5, 0.0), (rb - 0.004, 0.0), (rb - 0.001, 0.0012), (rb, 0.004)];
    let nw = 10;
    for k in 1..nw {
        let z = 0.004 + (h - 0.006 - 0.004) * k as f64 / nw as f64;
        pts.push((rb + (rt - rb) * z / h, z));
    }
    let wall_top = pts.len();
    for k in 0..=6 {
        // semicircular rim of diameter t
        let a = PI * k as f64 / 6.0;
        let rc = rt - t / 2.0;
        pts.push((rc + t / 2.0 * a.cos(), h - t / 2.0 + t / 2.0 * a.sin()));
    }
    let rim_end = pts.len();
    for k in 1..nw {
        let z = h - t / 2.0 - (h - t / 2.0 - tb - 0.004) * k as f64 / nw as f64;
        pts.push((rb + (rt - rb) * z / h - t, z));
    }
    pts.push((rb - t - 0.003, tb));
    pts.push(((rb - t) * 0.5, tb));
    pts.push((0.0, tb));
    let vs = arc_params(&pts);
    let (v_wall0, v_wall1) = (vs[4], vs[wall_top]);
    let _ = rim_end;
    let body = revolve_points(64, &vs, |_, j| pts[j]);

    // handle: a tube in the xz plane, ends buried in the wall
    let zc = h * rng.random_range(0.5..0.58);
    let hh = h * rng.random_range(0.26..0.34);
    let p = rng.random_range(0.022..0.032);
    let tr = rng.random_range(0.0055..0.008);
    let squash = rng.random_range(0.7..1.0);
    let centreline = |s: f64| {
        let z = zc + hh * (PI * s).cos();
        let r_wall = rb + (rt - rb) * z / h;
        [r_wall - 0.003 + p * (PI * s).sin().powf(squash), 0.0, z]
    };
    let handle =
        tube(16, 32, [0.0, 1.0, 0.0], centreline, |s| tr * (s.min(1.0 - s) / 0.06).min(1.0).sqrt());

    let style = i % 6;
    let base = rand_color(&mut rng, (0.35, 0.9), (0.45, 0.95));
    let accent = rand_color(&mut rng, (0.2, 0.9), (0.2, 0.95));
    let inner = if rng.random::<f64>() < 0.5 { [0.93, 0.92, 0.88] } else { base };
    let noise = Noise { seed: hash_str(&name) };
    let nstripes = rng.random_range(3..9) as f64;
    let dots = rng.random_range(5..10) as f64;
    let tseed = hash_str(&name) ^ 77;
    let img = draw(512, 512, |u, v| {
        if v < v_wall0 || v > v_wall1 {
            return mix(inner, scale(inner, 0.92), noise.value(u, v, 64));
        }
        let w = (v - v_wall0) / (v_wall1 - v_wall0); // 0 at foot, 1 at rim
        let grain = 0.93 + 0.07 * noise.fbm(u, v, 32, 3);
        let c = match style {
            0 => {
                if ((w * nstripes).fract() < 0.45) ^ (w > 0.8) {
                    accent
                } else {
                    base
                }
            }
            1 => {
                let (x, y) = ((u * dots * 3.0).fract() - 0.5, (w * dots).fract() - 0.5);
                if x * x + y * y < 0.09 { accent } else { base }
            }
            2 => {
                let band = (0.35..0.65).contains(&w);
                if band {
                    let ink = text_line(tseed, (u * 2.0).fract(), (w - 0.35) / 0.3, 9);
                    mix([0.97, 0.97, 0.95], accent, ink)
                } else if (0.3..0.33).contains(&w) || (0.67..0.7).contains(&w) {
                    accent
                } else {
                    base
                }
            }
            3 => {
                let m = noise.fbm(u + 0.3 * noise.fbm(u, w, 4, 2), w, 6, 4);
                mix(base, accent, ((m * 14.0).sin() * 0.5 + 0.5).powf(4.0))
            }
            4 => {
                if (0.15..0.45).contains(&w) {
                    let cu = (u * 24.0).floor() as i64;
                    let cv = (w * 10.0).floor() as i64;
                    if (cu + cv) % 2 == 0 { accent } else { [0.95, 0.95, 0.95] }
                } else {
                    base
                }
            }
            _ => {
                let hue = mix(base, accent, w);
                let (x, y) = ((u * 12.0).fract() - 0.5, (w * 4.0).fract() - 0.5);
                if x.abs() + y.abs() < 0.22 { [0.98, 0.98, 0.98] } else { hue }
            }
        };
        scale(c, grain)
    });
    let mut b = Builder::new(&name);
    let mat = b.material(Some(&img), [1.0, 1.0, 1.0, 1.0], 0.5, 0.6);
    let hmat = b.material(None, [base[0], base[1], base[2], 1.0], 0.5, 0.6);
    let style_name =
        ["striped", "dotted", "printed", "marbled", "checkered", "diamond"][style as usize];
    // handle: the outermost point of the tube's middle (s = ½: centre r_wall − 3 mm + p, radius
    // tr, cross-section in the xy plane there); rim: the top of the rim opposite the handle
    let handle_x = rb + (rt - rb) * zc / h - 0.003 + p + tr;
    let keypoints = vec![
        keypoint("handle", "body", [handle_x, 0.0, zc], [1.0, 0.0, 0.0]),
        keypoint("rim", "body", [-(rt - t / 2.0), 0.0, h], [0.0, 0.0, 1.0]),
    ];
    let mut model = rigid(
        b,
        &name,
        "mug",
        format!("{style_name} mug, {:.0} mm tall, {:.0} mm across", h * 1000.0, 2000.0 * rt),
        vec![(body.clone(), mat), (handle.clone(), hmat)],
        0.3,
    );
    // a mug is a ceramic shell: its mass sits low and near the axis, not at the centre of its
    // bounds (which the handle pulls 15–20 mm off the axis, enough to tip a tilted drop over)
    let mut shell = body;
    shell.append(&handle);
    model.root.com = shell_centroid(&shell);
    // and it is hollow: MuJoCo collides a mesh's convex hull, a solid frustum with the handle's
    // loop filled in, which stopped the hand's pad over the opening and tipped the mug in 5 of
    // 24 oracle grasps of the handle; so the meshes only show, and convex pieces collide
    for g in &mut model.root.geoms {
        *g = g.replacen("class=\"obj\"", "class=\"obj_visual\"", 1);
    }
    model.root.geoms.extend(mug_collision(rb, rt, h, t, tb, tr, centreline));
    model.keypoints = keypoints;
    model
}

// ---------------------------------------------------------------------------------------------
// Hats

fn hat(i: u32) -> ObjectModel {
    let name = format!("hat_{i}");
    let mut rng = rng_for(&name);
    let cap = i < 3;
    let rc = rng.random_range(0.082..0.094);
    let hgt = if cap { rng.random_range(0.075..0.095) } else { rng.random_range(0.085..0.11) };
    let k = if cap { rng.random_range(1.8..2.4) } else { rng.random_range(2.5..4.0) };
    let brim = if cap { rng.random_range(0.06..0.08) } else { rng.random_range(0.03..0.06) };
    let droop = if cap { rng.random_range(0.0..0.01) } else { rng.random_range(0.005..0.02) };
    let (t, tb) = (0.004, 0.005);
    let brim_r = move |th: f64| {
        if cap { rc + 0.002 + brim * th.cos().max(0.0).powf(1.3) } else { rc + brim }
    };
    let dome = move |r: f64, rmax: f64, hh: f64| {
        hh * (1.0 - (r / rmax).clamp(0.0, 1.0).powf(k)).max(0.0).powf(1.0 / k)
    };
    // point layout: inner crown (n1), underside (n2), edge (2), top (n2), outer crown (n1)
    let (n1, n2) = (14usize, 8usize);
    let total = 2 * n1 + 2 * n2 + 2;
    let prof = move |th: f64, j: usize| -> (f64, f64) {
        let rb = brim_r(th);
        let edge_z = |r: f64| -droop * ((r - rc) / (rb - rc).max(1e-6)).clamp(0.0, 1.0).powi(2);
        if j < n1 {
            // inner apex → inner crown rim at z = 0
            let s = j as f64 / (n1 - 1) as f64;
            let r = (rc - t) * (s * PI / 2.0).sin();
            (r, dome(r, rc - t, hgt - t).max(0.0))
        } else if j < n1 + n2 {
            let s = (j - n1 + 1) as f64 / n2 as f64;
            let r = rc - t + (rb - rc + t) * s;
            (r, edge_z(r))
        } else if j < n1 + n2 + 2 {
            let r = rb + 0.0015 * (j - n1 - n2) as f64;
            (r, edge_z(rb) + tb * (j - n1 - n2) as f64)
        } else if j < n1 + 2 * n2 + 2 {
            let s = (j - n1 - n2 - 2 + 1) as f64 / n2 as f64;
            let r = rb - (rb - rc) * s;
            (r, edge_z(r) + tb)
        } else {
            let s = (j - n1 - 2 * n2 - 2) as f64 / (n1 - 1) as f64;
            let r = rc * ((1.0 - s) * PI / 2.0).sin();
            (r, dome(r, rc, hgt).max(tb))
        }
    };
    let vs: Vec<f64> = (0..total).map(|j| j as f64 / (total - 1) as f64).collect();
    let v_top = vs[n1 + n2 + 2];
    let v_crown = vs[n1 + 2 * n2 + 2];
    let mesh = revolve_points(72, &vs, prof);

    let style = i % 6;
    let base = rand_color(&mut rng, (0.3, 0.85), (0.3, 0.85));
    let accent = rand_color(&mut rng, (0.3, 0.9), (0.5, 1.0));
    let lining = scale(base, 0.55);
    let noise = Noise { seed: hash_str(&name) };
    let tseed = hash_str(&name) ^ 99;
    let img = draw(512, 512, |u, v| {
        if v < v_top {
            return mix(lining, scale(lining, 0.8), noise.fbm(u, v, 32, 3));
        }
        let crown = v >= v_crown;
        let w =
            if crown { (v - v_crown) / (1.0 - v_crown) } else { (v - v_top) / (v_crown - v_top) };
        let fabric = 0.9 + 0.1 * noise.fbm(u * 1.0, v, 64, 2);
        let c = match style {
            0 | 1 => {
                // six panels with seams, a front logo, a top button
                let seam = ((u * 6.0 + 0.5).fract() - 0.5).abs() < 0.012 && crown;
                let front = !(0.12..=0.88).contains(&u);
                let mut c = if style == 1 && crown && !(1.0 / 6.0..=5.0 / 6.0).contains(&u) {
                    accent
                } else {
                    base
                };
                if crown && front && (0.15..0.55).contains(&w) {
                    let x = ((u + 0.5).fract() - 0.5) / 0.24 + 0.5;
                    let ink = text_line(tseed, x, (w - 0.15) / 0.4, 4);
                    c = mix(c, if style == 1 { base } else { accent }, ink);
                }
                if w > 0.96 && crown {
                    c = accent;
                }
                if seam { scale(c, 0.6) } else { c }
            }
            2 => {
                let m = noise.fbm(u, v, 5, 3);
                let m2 = Noise { seed: noise.seed ^ 5 }.fbm(u, v, 7, 3);
                if m > 0.55 {
                    scale(base, 0.5)
                } else if m2 > 0.55 {
                    accent
                } else {
                    base
                }
            }
            3 => {
                if crown && (0.05..0.22).contains(&w) {
                    if (w * 40.0).fract() < 0.1 { scale(accent, 0.7) } else { accent }
                } else {
                    mix(base, scale(base, 0.8), noise.fbm(u, v, 48, 4))
                }
            }
            4 => {
                let a = ((u * 16.0).fract() < 0.25) as u8 as f64;
                let b = ((v * 16.0).fract() < 0.25) as u8 as f64;
                let c = mix(base, accent, 0.5 * a + 0.5 * b);
                if ((u * 16.0).fract() - 0.6).abs() < 0.03 { [0.95, 0.95, 0.9] } else { c }
            }
            _ => {
                let rib = ((u * 90.0).fract() - 0.5).abs() * 2.0;
                let stripe = (w * 7.0).floor() as i64 % 2 == 0;
                scale(if stripe { base } else { accent }, 0.8 + 0.2 * rib)
            }
        };
        scale(c, fabric)
    });
    let mut b = Builder::new(&name);
    let mat = b.material(Some(&img), [1.0; 4], 0.1, 0.2);
    let kind = if cap {
        "baseball cap"
    } else {
        ["fedora", "bucket hat", "beanie-brim hat"][(i - 3) as usize]
    };
    let mut model = rigid(
        b,
        &name,
        "hat",
        format!("{kind}, brim {:.0} mm", brim * 1000.0),
        vec![(mesh, mat)],
        0.12,
    );
    // brim: the middle of the brim's outer edge at θ = 0 (a cap's peak); crown: the apex
    let rb = brim_r(0.0);
    model.keypoints = vec![
        keypoint("brim", "body", [rb + 0.00075, 0.0, -droop + tb / 2.0], [1.0, 0.0, 0.0]),
        keypoint("crown", "body", [0.0, 0.0, hgt], [0.0, 0.0, 1.0]),
    ];
    model
}

// ---------------------------------------------------------------------------------------------
// Shoes

fn smoothstep(a: f64, b: f64, x: f64) -> f64 {
    let t = ((x - a) / (b - a)).clamp(0.0, 1.0);
    t * t * (3.0 - 2.0 * t)
}

/// A shoe as it is built where a hand takes it (grasp v18): a closed toe box and vamp, and
/// behind the tongue the foot's opening, walled by the heel counter and the quarters, 5 mm
/// thick, over the insole ([`shoe_parts`]).
fn shoe(i: u32) -> ObjectModel {
    shoe_model(i, true)
}

/// Collect v1's shoe: one closed, rounded surface, no opening (`variation = "none"` keeps its
/// scenes' bytes with it).
pub(crate) fn shoe_closed(i: u32) -> ObjectModel {
    shoe_model(i, false)
}

fn shoe_model(i: u32, opening: bool) -> ObjectModel {
    let name = format!("shoe_{i}");
    let mut rng = rng_for(&name);
    let boot = i == 5;
    let len = rng.random_range(0.24..0.29);
    let wid = rng.random_range(0.085..0.10);
    let toe_h = rng.random_range(0.035..0.048);
    let heel_h = if boot { rng.random_range(0.15..0.17) } else { rng.random_range(0.07..0.095) };
    let hs = rng.random_range(0.016..0.026);
    let ball = rng.random_range(0.62..0.74);
    let shape = ShoeShape { len, wid, toe_h, heel_h, hs };
    let surface = move |t: f64, v: f64| -> [f64; 3] {
        let phi = v * TAU;
        let e = (PI * t).sin().max(0.0).powf(0.35);
        let w = wid / 2.0 * (0.78 + 0.22 * (-((t - ball) / 0.18).powi(2)).exp()) * e;
        let top = shape.top(t);
        let (c, s) = (phi.cos(), phi.sin());
        let y = w * c.signum() * c.abs().powf(0.7);
        let zr =
            if s >= 0.0 { hs + (top - hs) * s.powf(0.7) } else { hs * (1.0 - s.abs().powf(0.3)) };
        let zc = top * 0.45;
        let ez = (PI * t).sin().max(0.0).powf(0.18);
        let z = zc + (zr - zc) * ez + 0.012 * smoothstep(0.82, 1.0, t);
        [(t - 0.45) * len, y, z]
    };

    let upper = rand_color(&mut rng, (0.2, 0.9), (0.25, 0.9));
    let accent = rand_color(&mut rng, (0.5, 1.0), (0.6, 1.0));
    let sole = if rng.random::<f64>() < 0.6 { [0.93, 0.92, 0.9] } else { [0.25, 0.22, 0.2] };
    let noise = Noise { seed: hash_str(&name) };
    let style = i % 3;
    let lining = scale(upper, 0.45);
    let img = draw(512, 512, |t, v| {
        // the opening's lining and insole: a band of the texture the closed shoe shows and the
        // open one's front body (t from SHOE_TONGUE_T) does not
        if opening && (0.215..0.305).contains(&t) {
            return scale(lining, 0.9 + 0.1 * noise.fbm(t, v, 64, 2));
        }
        // v: 0.25 top (laces), 0.75 bottom (sole), 0/0.5 sides
        let dv_bottom = (v - 0.75).abs();
        if dv_bottom < 0.10 {
            let tread = ((t * 60.0).fract() < 0.5) ^ ((v * 80.0).fract() < 0.5);
            return scale(sole, if tread && dv_bottom < 0.07 { 0.8 } else { 1.0 });
        }
        if dv_bottom < 0.12 {
            return scale(accent, 0.8);
        }
        let fabric = 0.88 + 0.12 * noise.fbm(t, v, 96, 2);
        let mut c = upper;
        if boot {
            c = mix(upper, scale(upper, 0.6), noise.fbm(t, v, 12, 4));
        }
        // laces and eyelets on top
        let dv_top = (v - 0.25).abs();
        if (0.3..0.68).contains(&t) && dv_top < 0.05 {
            let x = (t * 40.0).fract();
            let lace = ((x - 0.5).abs() - (dv_top / 0.05) * 0.5).abs() < 0.12;
            c = if lace { [0.96, 0.96, 0.94] } else { scale(c, 0.7) };
        } else if (0.3..0.68).contains(&t) && dv_top < 0.06 {
            c = [0.2, 0.2, 0.2];
        }
        // side decoration
        let side = |vc: f64| -> f64 {
            let x = (v - vc) / 0.08;
            let curve = 0.35 * ((t - 0.3) * 5.0).sin();
            if (0.25..0.8).contains(&t) && (x - curve).abs() < 0.18 { 1.0 } else { 0.0 }
        };
        if !boot {
            let deco = side(0.05).max(side(0.45)).max(side(1.05));
            c = match style {
                0 => mix(c, accent, deco),
                1 => {
                    if ((t * 30.0).fract() < 0.5) && deco > 0.0 {
                        accent
                    } else {
                        c
                    }
                }
                _ => mix(c, [0.95, 0.95, 0.95], deco),
            };
        }
        // heel counter
        if t < 0.12 && dv_bottom > 0.2 {
            c = mix(c, accent, 0.6);
        }
        // stitching
        if ((t * 120.0).fract() < 0.3) && (dv_bottom - 0.19).abs() < 0.004 {
            c = [0.9, 0.9, 0.9];
        }
        scale(c, fabric)
    });
    let mut b = Builder::new(&name);
    let mat = b.material(Some(&img), [1.0; 4], 0.15, 0.3);
    let kind = if boot {
        "boot"
    } else {
        ["running shoe", "striped sneaker", "canvas sneaker"][style as usize]
    };
    let description = format!("{kind}, {:.0} mm long", len * 1000.0);
    let mut model = if opening {
        let (front, cup) = shoe_parts(&shape, &surface);
        let mut model = rigid(
            b,
            &name,
            "shoe",
            description,
            vec![(front.clone(), mat.clone()), (cup.clone(), mat)],
            0.35,
        );
        // a shell's mass: the upper and the sole, not the centre of the bounds
        let mut shell = front;
        shell.append(&cup);
        model.root.com = shell_centroid(&shell);
        // the meshes show; convex pieces collide (a mesh collides as its convex hull, which
        // would fill the opening the hand reaches into)
        for g in &mut model.root.geoms {
            *g = g.replacen("class=\"obj\"", "class=\"obj_visual\"", 1);
        }
        let (assets, geoms) = shoe_collision(&shape, &name, &format!("{name}_mesh0"));
        model.assets.push_str(&assets);
        model.root.geoms.extend(geoms);
        model
    } else {
        let mesh = Mesh::grid(56, 40, surface).orient_outward();
        rigid(b, &name, "shoe", description, vec![(mesh, mat)], 0.35)
    };
    // the surface's poles: t = 0 (heel, at 45 % of the heel height) and t = 1 (toe); the open
    // shoe's heel counter has its back there (`shoe_parts`) and its front body the toe
    let (heel, toe) = (surface(0.0, 0.0), surface(1.0, 0.0));
    model.keypoints = vec![
        keypoint("heel", "body", heel, [-1.0, 0.0, 0.0]),
        keypoint("toe", "body", toe, [1.0, 0.0, 0.0]),
    ];
    model
}

/// Where the open shoe's front body ends, as a fraction of the length from the heel: the
/// tongue, the front of the foot's opening (the laces begin here).
const SHOE_TONGUE_T: f64 = 0.32;
/// The heel counter's and the quarters' thickness (metres): leather, stiffener and lining.
pub const SHOE_WALL_M: f64 = 0.005;

/// A shoe's dimensions (metres): length, width, the toe's and the heel's height, the sole
/// line's height.
#[derive(Clone, Copy)]
struct ShoeShape {
    len: f64,
    wid: f64,
    toe_h: f64,
    heel_h: f64,
    hs: f64,
}

impl ShoeShape {
    /// The upper's height along the length (t from the heel).
    fn top(&self, t: f64) -> f64 {
        self.toe_h + (self.heel_h - self.toe_h) * (1.0 - smoothstep(0.22, 0.62, t))
    }

    /// The back of the heel (x; the shoe's frame has its origin 45 % of the length from it).
    fn x_back(&self) -> f64 {
        -0.45 * self.len
    }

    /// The heel cup's radius in plan: a real heel is narrower than the ball.
    fn heel_radius(&self) -> f64 {
        0.7 * self.wid / 2.0
    }

    /// From the back of the heel to the tongue (metres).
    fn opening_len(&self) -> f64 {
        SHOE_TONGUE_T * self.len
    }

    /// The collar's height at `xr` from the back of the heel: the heel counter's top at the
    /// heel's height, the quarters' dropping to half the tongue's height above the sole line
    /// where they meet it.
    fn collar(&self, xr: f64) -> f64 {
        let z_tongue = self.hs + 0.5 * (self.top(SHOE_TONGUE_T) - self.hs);
        let r = self.heel_radius();
        self.heel_h - (self.heel_h - z_tongue) * smoothstep(0.5 * r, self.opening_len(), xr)
    }

    /// The cup's outer half-width at `xr` behind the semicircle: the heel's radius, narrowing
    /// by a tenth over the last 2 cm to tuck under the front body's sides.
    fn cup_half_width(&self, xr: f64) -> f64 {
        let l = self.opening_len();
        self.heel_radius() * (1.0 - 0.1 * smoothstep(l - 0.02, l, xr))
    }

    /// The insole's height (the top of the sole inside the heel).
    fn insole(&self) -> f64 {
        self.hs
    }

    /// A point of the heel cup's U in plan (x, y), outer wall (`inner` false) or inner, at
    /// `p` ∈ [0, 1] along it: the left quarter from 2 cm inside the front body back to the
    /// heel, the semicircle round the heel, the right quarter forward again.
    fn cup_outline(&self, p: f64, inner: bool) -> [f64; 2] {
        let (r, w) = (self.heel_radius(), SHOE_WALL_M);
        let xb = self.x_back();
        let x_end = xb + self.opening_len() + 0.02;
        let side = x_end - (xb + r);
        let arc = std::f64::consts::PI * r;
        let s = p.clamp(0.0, 1.0) * (2.0 * side + arc);
        let inset = if inner { w } else { 0.0 };
        if s < side {
            let x = x_end - s;
            [x, self.cup_half_width(x - xb) - inset]
        } else if s < side + arc {
            let a = std::f64::consts::FRAC_PI_2 - (s - side) / r;
            [xb + r - (r - inset) * a.cos(), (r - inset) * a.sin()]
        } else {
            let x = xb + r + (s - side - arc);
            [x, -(self.cup_half_width(x - xb) - inset)]
        }
    }
}

/// The open shoe's two visual meshes: the front body (the rounded shoe's surface from the
/// tongue to the toe, capped at the tongue) and the heel cup, a closed solid whose outline is
/// the U of [`ShoeShape::cup_outline`] closed by a segment inside the front body: its bottom,
/// its outer wall up to the collar, the collar's top, the inner wall (the counter's and
/// quarters' lining) and the insole. Texture coordinates: the front body's are the closed
/// shoe's; the cup's outer wall takes the texture's heel end (t up to 0.2, the sole's band at
/// its foot, the counter's colour above 40 % of the heel's height), its lining the band only
/// it uses.
fn shoe_parts(s: &ShoeShape, surface: &impl Fn(f64, f64) -> [f64; 3]) -> (Mesh, Mesh) {
    // front body
    let (nt, nv) = (40usize, 40usize);
    let ts: Vec<f64> =
        (0..=nt).map(|i| SHOE_TONGUE_T + (1.0 - SHOE_TONGUE_T) * i as f64 / nt as f64).collect();
    let vs: Vec<f64> = (0..=nv).map(|j| j as f64 / nv as f64).collect();
    let mut front = Mesh::grid_at(&ts, &vs, surface);
    let ring: Vec<u32> = (0..=nv).map(|j| (j * (nt + 1)) as u32).collect();
    let mut centre = [0.0; 3];
    for &k in &ring[..nv] {
        for d in 0..3 {
            centre[d] += front.pos[k as usize][d] / nv as f64;
        }
    }
    let c = front.pos.len() as u32;
    front.pos.push(centre);
    front.uv.push([0.26, 0.5]);
    // the cap's faces run each ring edge opposite to the grid's face beside it
    for w in ring.windows(2) {
        front.faces.push([w[0], w[1], c]);
    }
    let front = front.orient_outward();

    // heel cup: around the loop (the U, then the closing segment at its open end), across a
    // profile from the bottom's centre out, up, over the collar, down the lining, to the
    // insole's centre
    let (n_u, n_front) = (48usize, 4usize);
    let n = n_u + n_front;
    let xb = s.x_back();
    let x_end = xb + s.opening_len() + 0.02;
    let outline = |k: usize, inner: bool| -> [f64; 2] {
        if k <= n_u {
            s.cup_outline(k as f64 / n_u as f64, inner)
        } else {
            // the closing segment, right end to left, inside the front body
            let f = (k - n_u) as f64 / n_front as f64;
            let (a, b) = (s.cup_outline(1.0, inner), s.cup_outline(0.0, inner));
            [x_end, a[1] + (b[1] - a[1]) * f]
        }
    };
    let chamfer = 0.003;
    let (xc, zin) = ((xb + x_end) / 2.0, s.insole());
    let profile = 7usize;
    let us: Vec<f64> = (0..=n).map(|k| k as f64 / n as f64).collect();
    let pv: Vec<f64> = (0..profile).map(|j| j as f64 / (profile - 1) as f64).collect();
    let mut cup = Mesh::grid_at(&us, &pv, |u, v| {
        let k = ((u * n as f64).round() as usize) % n;
        let j = (v * (profile - 1) as f64).round() as usize;
        let (o, i) = (outline(k, false), outline(k, true));
        let top = s.collar(o[0] - xb);
        match j {
            0 => [xc, 0.0, 0.0],
            1 => {
                let f = chamfer / SHOE_WALL_M;
                [o[0] + (i[0] - o[0]) * f, o[1] + (i[1] - o[1]) * f, 0.0]
            }
            2 => [o[0], o[1], chamfer],
            3 => [o[0], o[1], top],
            4 => [i[0], i[1], top],
            5 => [i[0], i[1], zin],
            _ => [xc, 0.0, zin],
        }
    });
    for (idx, uv) in cup.uv.iter_mut().enumerate() {
        let j = idx / (n + 1);
        let p = cup.pos[idx];
        *uv = if j <= 3 {
            let t = 0.2 * ((p[0] - xb) / s.opening_len()).clamp(0.0, 1.0);
            [t, 0.75 - 0.5 * p[2] / s.heel_h]
        } else {
            [0.26, 0.5]
        };
    }
    (front, cup.orient_outward())
}

/// The open shoe's collision pieces (class `obj_collision`) and the assets they need: the
/// front body's mesh (`front_mesh`, its hull), the sole under the heel cup (the hull of the
/// U's outline from the table to the insole) and the counter's and quarters' wall as boxes,
/// one per stretch of the U, from the insole to the collar.
fn shoe_collision(s: &ShoeShape, key: &str, front_mesh: &str) -> (String, Vec<String>) {
    let mut geoms =
        vec![format!("<geom class=\"obj_collision\" type=\"mesh\" mesh=\"{front_mesh}\"/>")];
    let xb = s.x_back();
    let n_sole = 24;
    let mut vertex = String::new();
    for k in 0..=n_sole {
        let o = s.cup_outline(k as f64 / n_sole as f64, false);
        for z in [0.0, s.insole()] {
            let _ = write!(vertex, "{:.5} {:.5} {z:.5} ", o[0], o[1]);
        }
    }
    let sole = format!("{key}_sole");
    let assets = format!("<mesh name=\"{sole}\" vertex=\"{}\"/>\n", vertex.trim_end());
    geoms.push(format!("<geom class=\"obj_collision\" type=\"mesh\" mesh=\"{sole}\"/>"));
    // stretches: 3 along each quarter up to the tongue, 12 round the heel
    let (r, w) = (s.heel_radius(), SHOE_WALL_M);
    let x_end = xb + s.opening_len() + 0.02;
    let (side, arc) = (x_end - (xb + r), std::f64::consts::PI * r);
    let total = 2.0 * side + arc;
    let visible = side - 0.02; // the quarter up to the tongue; the front body holds the rest
    let mut stops: Vec<f64> = (0..=3).map(|k| 0.02 + visible * k as f64 / 3.0).collect();
    stops.extend((1..=12).map(|k| side + arc * k as f64 / 12.0));
    stops.extend((1..=3).map(|k| side + arc + visible * k as f64 / 3.0));
    for win in stops.windows(2) {
        let (a, b) = (win[0] / total, win[1] / total);
        let (oa, ob) = (s.cup_outline(a, false), s.cup_outline(b, false));
        let (ia, ib) = (s.cup_outline(a, true), s.cup_outline(b, true));
        let mid = [(oa[0] + ob[0] + ia[0] + ib[0]) / 4.0, (oa[1] + ob[1] + ia[1] + ib[1]) / 4.0];
        let (tx, ty) = (ob[0] - oa[0], ob[1] - oa[1]);
        let chord = tx.hypot(ty);
        let (tx, ty) = (tx / chord, ty / chord);
        // x across the wall, y along it, z up (x × y = z)
        let (nx, ny) = (ty, -tx);
        let top = s.collar((oa[0] + ob[0]) / 2.0 - xb);
        let bottom = s.insole() - 0.002;
        geoms.push(format!(
            "<geom class=\"obj_collision\" type=\"box\" size=\"{:.5} {:.5} {:.5}\" pos=\"{:.5} {:.5} {:.5}\" \
             xyaxes=\"{nx:.5} {ny:.5} 0 {tx:.5} {ty:.5} 0\"/>",
            w / 2.0,
            chord / 2.0 * 1.08,
            (top - bottom) / 2.0,
            mid[0],
            mid[1],
            (top + bottom) / 2.0
        ));
    }
    (assets, geoms)
}

// ---------------------------------------------------------------------------------------------
// Caterpillar

/// Segments of the caterpillar, head first.
pub const CATERPILLAR_SEGMENTS: usize = 9;

/// The caterpillar's antenna on side `s` (±1 in y) of a head of radius `r`: its stalk (a
/// capsule) and the ball at its tip, as geoms of `class` with the further attributes `attrs`
/// (stalk, ball). The shown antenna and the colliding one are the same shapes.
fn antenna(class: &str, r: f64, s: f64, attrs: [&str; 2]) -> [String; 2] {
    let [stalk, ball] = attrs;
    let (root, tip) = ([r * 0.3, s * r * 0.4, r * 0.8], [r * 0.6, s * r * 0.9, r * 1.7]);
    [
        format!(
            "<geom class=\"{class}\" type=\"capsule\" size=\"0.0025\" \
             fromto=\"{:.4} {:.4} {:.4} {:.4} {:.4} {:.4}\" {stalk}/>",
            root[0], root[1], root[2], tip[0], tip[1], tip[2]
        ),
        format!(
            "<geom class=\"{class}\" type=\"sphere\" size=\"0.006\" \
             pos=\"{:.4} {:.4} {:.4}\" {ball}/>",
            tip[0], tip[1], tip[2]
        ),
    ]
}

fn caterpillar() -> ObjectModel {
    let name = "caterpillar";
    let mut b = Builder::new(name);
    let noise = Noise { seed: 4242 };
    let fur = draw(256, 256, |u, v| {
        let f = noise.fbm(u, v, 32, 3);
        let spots = Noise { seed: 17 }.value(u, v, 6);
        let s = 0.78 + 0.22 * f - if spots > 0.72 { 0.25 } else { 0.0 };
        [s, s, s]
    });
    let palette: [Rgb; 5] = [
        [0.35, 0.75, 0.25],
        [0.95, 0.75, 0.15],
        [0.9, 0.35, 0.3],
        [0.3, 0.55, 0.9],
        [0.7, 0.4, 0.85],
    ];
    let n = CATERPILLAR_SEGMENTS;
    let radii: Vec<f64> = (0..n)
        .map(|k| if k == 0 { 0.031 } else { 0.026 - 0.008 * (k - 1) as f64 / (n - 2) as f64 })
        .collect();
    let mut nodes: Vec<BodyNode> = Vec::new();
    let mut total_len = 0.0;
    for k in 0..n {
        let r = radii[k];
        let col = if k == 0 { [0.35, 0.75, 0.25] } else { palette[k % palette.len()] };
        let mat = b.material(Some(&fur), [col[0], col[1], col[2], 1.0], 0.05, 0.1);
        let m = ellipsoid([r * 0.95, r, r * 0.92], 24, 12);
        let mesh = b.mesh(&m);
        let mut geoms = vec![mesh_geom(&mesh, &mat)];
        let mut grasp_geoms = Vec::new();
        if k == 0 {
            for s in [-1.0f64, 1.0] {
                // the antennae and their balls (the ears) are what a hand pinches there: in
                // grasp worlds they collide, as soft as the plush (a contact 3 mm wide), in
                // group 3 beside the shown ones
                let soft = "solref=\"0.01 1\" solimp=\"0.9 0.95 0.003\"";
                grasp_geoms.extend(antenna("obj_collision", r, s, [soft, soft]));
                geoms.push(format!(
                    "<geom class=\"obj_deco\" type=\"sphere\" size=\"0.0065\" pos=\"{:.4} {:.4} {:.4}\" rgba=\"0.05 0.05 0.05 1\"/>",
                    r * 0.72, s * r * 0.45, r * 0.35
                ));
                geoms.extend(antenna(
                    "obj_deco",
                    r,
                    s,
                    ["rgba=\"0.2 0.2 0.2 1\"", "rgba=\"0.95 0.3 0.5 1\""],
                ));
            }
            geoms.push(format!(
                "<geom class=\"obj_deco\" type=\"sphere\" size=\"0.007\" pos=\"{:.4} 0 {:.4}\" rgba=\"0.9 0.2 0.2 1\"/>",
                r * 0.97, -r * 0.05
            ));
        } else {
            for s in [-1.0f64, 1.0] {
                geoms.push(format!(
                    "<geom class=\"obj\" type=\"sphere\" size=\"{:.4}\" pos=\"0 {:.4} {:.4}\" rgba=\"{}\"/>",
                    r * 0.3,
                    s * r * 0.55,
                    -r * 0.82,
                    rgb_attr(scale(col, 0.6))
                ));
            }
        }
        let spacing = if k == 0 { 0.0 } else { 0.82 * (radii[k - 1] + r) };
        total_len += spacing;
        let mass = 0.02;
        let i = 0.4 * mass * r * r;
        nodes.push(BodyNode {
            link: format!("seg_{k}"),
            pos: [-spacing, 0.0, 0.0],
            joint: if k == 0 {
                None
            } else {
                Some(format!(
                    "<joint type=\"ball\" pos=\"{:.4} 0 0\" range=\"0 0.55\" damping=\"0.004\" \
                     frictionloss=\"0.0025\" armature=\"0.0002\"/>",
                    spacing * 0.5
                ))
            },
            geoms,
            grasp_geoms,
            mass,
            com: [0.0; 3],
            inertia: [i, i, i],
            children: vec![],
        });
    }
    // nest the chain: seg_k is the child of seg_{k-1}
    let mut chain = nodes.pop().unwrap();
    while let Some(mut parent) = nodes.pop() {
        parent.children.push(chain);
        chain = parent;
    }
    let r0 = radii[0];
    ObjectModel {
        info: ObjectInfo {
            name: name.into(),
            class: "caterpillar".into(),
            links: (0..n).map(|k| format!("seg_{k}")).collect(),
            half_extents: [r0 * 0.95, r0, r0 * 0.92],
            center: [0.0; 3],
            description: format!(
                "plush caterpillar, {n} links on ball joints, {:.0} mm long",
                (total_len + 0.06) * 1000.0
            ),
        },
        assets: b.assets,
        files: b.files,
        root: chain,
        radius: total_len + 0.06,
        drop_radius: 0.09,
        vertices: None,
        // head: the tip of the nose (sphere of 7 mm at (0.97 r, 0, −0.05 r)); tail: the back
        // pole of the last segment's ellipsoid; right ear: the top of the right (−y: the
        // caterpillar faces +x) antenna's ball (6 mm at (0.6 r, −0.9 r, 1.7 r))
        keypoints: vec![
            keypoint("head", "seg_0", [r0 * 0.97 + 0.007, 0.0, -r0 * 0.05], [1.0, 0.0, 0.0]),
            keypoint(
                "tail",
                &format!("seg_{}", n - 1),
                [-radii[n - 1] * 0.95, 0.0, 0.0],
                [-1.0, 0.0, 0.0],
            ),
            keypoint(
                "right_ear",
                "seg_0",
                [r0 * 0.6, -r0 * 0.9, r0 * 1.7 + 0.006],
                [0.0, 0.0, 1.0],
            ),
        ],
    }
}

// ---------------------------------------------------------------------------------------------
// Low-texture block and the cereal box

fn plain_block() -> ObjectModel {
    let name = "plain_block";
    let h = [0.07, 0.045, 0.034];
    let e = 0.25; // superquadric exponent: rounded box
    let sq = |c: f64, p: f64| c.signum() * c.abs().powf(p);
    let mesh = Mesh::grid(48, 24, |u, v| {
        let (th, ph) = (u * TAU, v * PI - PI / 2.0);
        [
            h[0] * sq(ph.cos(), e) * sq(th.cos(), e),
            h[1] * sq(ph.cos(), e) * sq(th.sin(), e),
            h[2] * sq(ph.sin(), e),
        ]
    })
    .orient_outward();
    let mut b = Builder::new(name);
    let mat = b.material(None, [0.2, 0.55, 0.6, 1.0], 0.3, 0.4);
    rigid(
        b,
        name,
        "lowtex",
        "single-colour rounded block, no texture".into(),
        vec![(mesh, mat)],
        0.2,
    )
}

fn cereal_box() -> ObjectModel {
    let name = "cereal_box";
    let h = [0.085, 0.032, 0.12];
    let mesh = box_mesh(h);
    let noise = Noise { seed: 777 };
    let bg1 = [0.95, 0.75, 0.1];
    let bg2 = [0.85, 0.15, 0.15];
    let img = draw(768, 512, |u, v| {
        let cell = (u * 3.0).floor() as u64 + 3 * (v * 2.0).floor() as u64;
        let (x, y) = ((u * 3.0).fract(), (v * 2.0).fract());
        let seed = 1000 + cell;
        let mut c = mix(bg1, bg2, y * 0.8 + 0.2 * noise.fbm(u, v, 8, 3));
        // concentric rings ("bowl")
        let (dx, dy) = (x - 0.5 - 0.15 * hash01(seed) + 0.07, y - 0.62);
        let d = (dx * dx + dy * dy).sqrt();
        if d < 0.28 {
            c = if ((d * 60.0) as i64) % 3 == 0 {
                [0.98, 0.98, 0.95]
            } else {
                mix([0.6, 0.35, 0.1], [0.9, 0.6, 0.2], noise.value(u, v, 128))
            };
        }
        // title block
        if (0.06..0.26).contains(&y) && (0.08..0.92).contains(&x) {
            let ink = text_line(seed, (x - 0.08) / 0.84, (y - 0.06) / 0.2, 6);
            c = mix([0.1, 0.2, 0.7], [1.0, 1.0, 1.0], ink);
        }
        // small print
        if (0.3..0.34).contains(&y) || (0.92..0.96).contains(&y) {
            let ink = text_line(seed ^ 5, x, ((y * 25.0) - (y * 25.0).floor()).clamp(0.0, 1.0), 20);
            c = mix(c, [0.05, 0.05, 0.05], ink);
        }
        // stars
        for k in 0..5u64 {
            let (sx, sy) = (hash01(seed * 31 + k), 0.35 + 0.5 * hash01(seed * 17 + k));
            let (ddx, ddy) = (x - sx, y - sy);
            let a = ddy.atan2(ddx);
            let rr = 0.035 * (0.6 + 0.4 * (5.0 * a).cos());
            if (ddx * ddx + ddy * ddy).sqrt() < rr {
                c = [1.0, 1.0, 1.0];
            }
        }
        // barcode on the bottom face (cell 5 = -z)
        if cell == 5 && (0.6..0.9).contains(&y) && (0.2..0.8).contains(&x) {
            c = if glyph(((x * 60.0) as u64) * 7, 0.5, 0.5) > 0.0 || hash01((x * 90.0) as u64) < 0.5
            {
                [0.0; 3]
            } else {
                [1.0; 3]
            };
        }
        c
    });
    let mut b = Builder::new(name);
    let mat = b.material(Some(&img), [1.0; 4], 0.3, 0.5);
    rigid(b, name, "box", "printed cereal box, 170×64×240 mm".into(), vec![(mesh, mat)], 0.4)
}

// ---------------------------------------------------------------------------------------------
// Clutter

/// A random distractor (box, cylinder or squat ellipsoid with a random texture).
pub(crate) fn clutter(seed: u64, k: usize) -> ObjectModel {
    let name = format!("clutter_{k}");
    let mut rng = ChaCha8Rng::seed_from_u64(seed ^ 0xC1u64.wrapping_mul(k as u64 + 1));
    let key = format!("clutter_{k}_{:x}", seed & 0xffff_ffff);
    let a = rng.random_range(0.02..0.05);
    let bb = rng.random_range(0.02..0.05);
    let c = rng.random_range(0.015..0.04);
    let kind = rng.random_range(0..3);
    let mesh = match kind {
        0 => box_mesh([a, bb, c]),
        1 => {
            let r = a.min(bb);
            let pts = [(0.0, -c), (r, -c), (r, c), (0.0, c)];
            let vs = arc_params(&pts);
            revolve_points(40, &vs, |_, j| pts[j])
        }
        _ => ellipsoid([a, bb, c * 0.7], 24, 12),
    };
    let c1 = rand_color(&mut rng, (0.3, 1.0), (0.3, 1.0));
    let c2 = rand_color(&mut rng, (0.0, 1.0), (0.2, 1.0));
    let pattern = rng.random_range(0..3);
    let cells = rng.random_range(3..9) as f64;
    let noise = Noise { seed: rng.random() };
    let img = draw(128, 128, |u, v| match pattern {
        0 => {
            if (((u * cells).floor() + (v * cells).floor()) as i64) % 2 == 0 {
                c1
            } else {
                c2
            }
        }
        1 => mix(c1, c2, ((u * cells * 2.0 * PI).sin() * 0.5 + 0.5).round()),
        _ => mix(c1, c2, noise.fbm(u, v, 4, 4)),
    });
    let mut bld = Builder::new(&key);
    let mat = bld.material(Some(&img), [1.0; 4], 0.3, 0.4);
    let kinds = ["box", "cylinder", "pebble"];
    rigid(bld, &name, "clutter", format!("random {}", kinds[kind]), vec![(mesh, mat)], 0.1)
}

/// Builds a library object: the vocabulary's objects, each by its procedure (an exhaustive
/// match, so a new word is built or the crate does not compile).
pub(crate) fn build(object: Object) -> ObjectModel {
    use Object::*;
    let model = match object {
        Caterpillar => caterpillar(),
        CerealBox => cereal_box(),
        PlainBlock => plain_block(),
        Hat0 => hat(0),
        Hat1 => hat(1),
        Hat2 => hat(2),
        Hat3 => hat(3),
        Hat4 => hat(4),
        Hat5 => hat(5),
        Mug0 => mug(0),
        Mug1 => mug(1),
        Mug2 => mug(2),
        Mug3 => mug(3),
        Mug4 => mug(4),
        Mug5 => mug(5),
        Shoe0 => shoe(0),
        Shoe1 => shoe(1),
        Shoe2 => shoe(2),
        Shoe3 => shoe(3),
        Shoe4 => shoe(4),
        Shoe5 => shoe(5),
    };
    // a procedure seeds its shapes and colours with its own name: it must be the word's
    debug_assert_eq!(
        (model.info.name.as_str(), model.info.class.as_str()),
        (object.name(), object.class().name())
    );
    model
}

/// A library object as collect v1's world has it: the closed shoes (grasp v18 opened them),
/// every other object as [`build`] makes it.
pub(crate) fn build_v1(object: Object) -> ObjectModel {
    use Object::*;
    match object {
        Shoe0 => shoe_closed(0),
        Shoe1 => shoe_closed(1),
        Shoe2 => shoe_closed(2),
        Shoe3 => shoe_closed(3),
        Shoe4 => shoe_closed(4),
        Shoe5 => shoe_closed(5),
        _ => build(object),
    }
}

/// Public description of a library object.
pub fn object_info(object: Object) -> ObjectInfo {
    build(object).info
}
