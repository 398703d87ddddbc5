//! Variation between scenes, as between days in a lab: the table's cover, things standing at
//! the table's edges, the lights, and the camera's exposure and white balance.
//!
//! **Catalogues.** Covers ([`COVERS`]), edge things ([`DISTRACTORS`]) and light rigs
//! ([`LIGHT_RIGS`]) are finite catalogues whose entries are pure functions of their number, as
//! a lab owns so many table cloths, boxes and lamps. Every fourth entry (number ≡ 3 mod 4) is
//! kept for held-out days ([`Split::Heldout`]), the rest for training days, so a held-out scene
//! never shows a cover, thing or light rig that a training scene can show. Entry families
//! cycle with the number divided by four, so both splits hold every family.
//!
//! **Ranges** (the defaults of [`crate::ScanSpec`], `variation = "lab"`):
//! * cover: one of five families, evenly: wood grain (six stains, ring density 10–30 per tile),
//!   laminate (speckled, white to dark grey or pastel), cloth (plain weave, gingham, tartan or
//!   felt in two random colours), paper (white, kraft, newsprint with text, grid paper), plain
//!   (any hue, saturation 0–0.6, value 0.15–0.9);
//! * edge things: 2–6 per scene from the split's catalogue: cardboard or coloured boxes
//!   (8–20 cm, up to 20 cm high), stacks of 2–4 books, cables (3–5 mm thick, 25–60 cm long),
//!   a monitor on its stand (at most one, on the far edge), bottles. They stand outside the
//!   square of ±[`CLEAR_HALF_M`] around the workspace centre (beyond `fuse`'s default box), on
//!   the table and away from the robot; those over 12 cm high only on the far side, so they
//!   neither block the arm's views of the objects nor enter the reconstruction;
//! * lights: a rig of [`crate::rig::Lighting::sample`] (2–3 lights, position, warm–cool tint,
//!   intensity and ambient scaled by `lighting_variation`);
//! * camera: exposure −0.5…+0.4 EV, white balance ±0.15 EV red against blue, ±0.05 EV green,
//!   drawn per scene (auto exposure differs between scans), applied to the RGB images as gains.
//!
//! Edge things are static geoms of the world body: they are never objects, so they get no
//! object or link id in the ground truth (0, like the table), and the depth sensor sees them
//! as it sees the table. The arm keeps its 2 cm clearance from them.
//!
//! With `variation = "none"` nothing here is drawn: the world is collect v1's (the same wood,
//! no edge things, [`crate::rig::Lighting::sample`] from the scene seed, no camera gains).

use crate::rig::{Lighting, TABLE_HALF_Y, TABLE_X};
use crate::texture::{Noise, Rgb, draw, hash_str, hsv, mix, scale, text_line};
use don_geometry::image::RgbImage;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use serde::{Deserialize, Serialize};
use std::f64::consts::PI;
use std::fmt::Write;

/// Whether scenes vary.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Variation {
    /// Collect v1's constant world.
    None,
    /// A cover, edge things, a light rig and camera settings drawn per scene (module docs).
    #[default]
    Lab,
}

impl From<don_vocab::Variation> for Variation {
    fn from(v: don_vocab::Variation) -> Self {
        match v {
            don_vocab::Variation::Lab => Variation::Lab,
            don_vocab::Variation::None => Variation::None,
        }
    }
}

/// Which part of the catalogues a scene draws from.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Split {
    #[default]
    Train,
    Heldout,
}

/// Scene indices from this one on are held-out days by default ([`Split::of_scene`]); the
/// pipelines declare held-out sets from `scene_offset = 1000`.
pub const HELDOUT_FROM_INDEX: u64 = 1000;

impl Split {
    /// The default split of a scene index: held out from [`HELDOUT_FROM_INDEX`] on.
    pub fn of_scene(index: u64) -> Split {
        if index >= HELDOUT_FROM_INDEX { Split::Heldout } else { Split::Train }
    }

    /// The split a catalogue entry belongs to: every fourth is held out.
    pub fn of_entry(number: usize) -> Split {
        if number % 4 == 3 { Split::Heldout } else { Split::Train }
    }

    /// The split a pipeline declares for scene `index` (`auto`: [`Split::of_scene`]).
    pub fn declared(split: don_vocab::VariationSplit, index: u64) -> Split {
        match split {
            don_vocab::VariationSplit::Train => Split::Train,
            don_vocab::VariationSplit::Heldout => Split::Heldout,
            don_vocab::VariationSplit::Auto => Split::of_scene(index),
        }
    }

    /// Catalogue numbers below `n` of this split.
    pub fn entries(self, n: usize) -> Vec<usize> {
        (0..n).filter(|&k| Split::of_entry(k) == self).collect()
    }
}

/// Sizes of the catalogues.
pub const COVERS: usize = 60;
pub const DISTRACTORS: usize = 80;
pub const LIGHT_RIGS: usize = 40;

/// Edge things stay outside the square of this half width around the workspace centre
/// (metres): `fuse`'s default box is ±0.32 m, and 4 cm more keep its border clear.
pub const CLEAR_HALF_M: f64 = 0.36;
/// Things taller than this (metres) stand only beyond the objects, seen from the robot.
const TALL_M: f64 = 0.12;

fn entry_rng(what: &str, number: usize) -> ChaCha8Rng {
    ChaCha8Rng::seed_from_u64(hash_str(what) ^ (number as u64).wrapping_mul(0x9E37_79B9_7F4A_7C15))
}

#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum CoverFamily {
    Wood,
    Laminate,
    Cloth,
    Paper,
    Plain,
}

/// A table cover of the catalogue: its look is a pure function of these fields.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Cover {
    pub number: usize,
    pub family: CoverFamily,
    /// Pattern within the family (cloth: plain weave, gingham, tartan, felt; paper: white,
    /// kraft, newsprint, grid).
    pub pattern: u32,
    pub colour: Rgb,
    pub accent: Rgb,
    /// Wood: rings per tile.
    pub rings: f64,
    pub texture_seed: u64,
    /// Texture tiles per metre.
    pub repeat: f64,
    pub specular: f64,
    pub shininess: f64,
}

const STAINS: [Rgb; 6] = [
    [0.62, 0.45, 0.28],
    [0.42, 0.27, 0.16],
    [0.72, 0.58, 0.40],
    [0.56, 0.31, 0.20],
    [0.60, 0.58, 0.53],
    [0.30, 0.21, 0.15],
];

impl Cover {
    /// Catalogue entry `number` (< [`COVERS`]).
    pub fn catalogue(number: usize) -> Cover {
        let mut r = entry_rng("cover", number);
        let family = [
            CoverFamily::Wood,
            CoverFamily::Laminate,
            CoverFamily::Cloth,
            CoverFamily::Paper,
            CoverFamily::Plain,
        ][(number / 4) % 5];
        let jitter = |r: &mut ChaCha8Rng, c: Rgb| {
            c.map(|x| (x * r.random_range(0.92..1.08)).clamp(0.0, 1.0))
        };
        let texture_seed = r.random::<u64>();
        let pattern = r.random_range(0..4u32);
        let (colour, accent, repeat, specular, shininess) = match family {
            CoverFamily::Wood => {
                let stain = STAINS[r.random_range(0..STAINS.len())];
                (jitter(&mut r, stain), [0.0; 3], 5.0, 0.2, 0.3)
            }
            CoverFamily::Laminate => {
                let c = if r.random::<f64>() < 0.6 {
                    let v = r.random_range(0.25..0.95);
                    [v, v * r.random_range(0.97..1.0), v * r.random_range(0.93..1.0)]
                } else {
                    hsv(r.random(), r.random_range(0.15..0.4), r.random_range(0.6..0.9))
                };
                (c, [0.0; 3], 4.0, 0.45, 0.5)
            }
            CoverFamily::Cloth => {
                let c = hsv(r.random(), r.random_range(0.3..0.85), r.random_range(0.3..0.85));
                let a = if r.random::<f64>() < 0.5 {
                    [0.93, 0.92, 0.88]
                } else {
                    hsv(r.random(), r.random_range(0.2..0.8), r.random_range(0.2..0.9))
                };
                (c, a, 6.0, 0.02, 0.05)
            }
            CoverFamily::Paper => {
                let c = match pattern {
                    1 => jitter(&mut r, [0.66, 0.52, 0.36]),
                    2 => jitter(&mut r, [0.86, 0.85, 0.81]),
                    _ => jitter(&mut r, [0.93, 0.93, 0.91]),
                };
                let a = if pattern == 3 {
                    hsv(r.random_range(0.3..0.65), 0.5, 0.7)
                } else {
                    [0.15, 0.15, 0.17]
                };
                (c, a, 3.0, 0.05, 0.1)
            }
            CoverFamily::Plain => (
                hsv(r.random(), r.random_range(0.0..0.6), r.random_range(0.15..0.9)),
                [0.0; 3],
                2.0,
                r.random_range(0.05..0.35),
                0.3,
            ),
        };
        let rings = r.random_range(10.0..30.0);
        Cover {
            number,
            family,
            pattern,
            colour,
            accent,
            rings,
            texture_seed,
            repeat,
            specular,
            shininess,
        }
    }

    /// The cover's texture (one tile).
    pub fn image(&self) -> RgbImage {
        let n = Noise { seed: self.texture_seed };
        let (c, a) = (self.colour, self.accent);
        match self.family {
            CoverFamily::Wood => crate::texture::wood_grain(self.texture_seed, c, self.rings, 256),
            CoverFamily::Laminate => draw(256, 256, |u, v| {
                let s = 1.0 + 0.08 * (n.value(u, v, 128) - 0.5) + 0.06 * (n.fbm(u, v, 4, 3) - 0.5);
                scale(c, s)
            }),
            CoverFamily::Cloth => {
                let threads = 48.0;
                draw(256, 256, |u, v| {
                    let (tu, tv) = (u * threads, v * threads);
                    // over/under of warp and weft: the thread on top is lit, the one below shaded
                    let over = ((tu.floor() + tv.floor()) as i64).rem_euclid(2) == 0;
                    let across =
                        if over { (tv.fract() - 0.5).abs() } else { (tu.fract() - 0.5).abs() };
                    let shade = 1.0 - 0.35 * across * across - 0.06 * n.value(u, v, 64);
                    let base = match self.pattern {
                        0 => c,
                        1 => {
                            let (su, sv) = ((u * 6.0).fract() < 0.5, (v * 6.0).fract() < 0.5);
                            match (su, sv) {
                                (true, true) => c,
                                (false, false) => a,
                                _ => mix(c, a, 0.5),
                            }
                        }
                        2 => {
                            let band = |x: f64| -> f64 {
                                let f = (x * 4.0).fract();
                                if f < 0.12 {
                                    1.0
                                } else if (0.45..0.52).contains(&f) {
                                    0.6
                                } else {
                                    0.0
                                }
                            };
                            mix(
                                c,
                                a,
                                band(if over { u } else { v })
                                    .max(0.5 * band(if over { v } else { u })),
                            )
                        }
                        _ => mix(c, scale(c, 0.75), n.fbm(u, v, 16, 4)),
                    };
                    scale(base, shade)
                })
            }
            CoverFamily::Paper => draw(256, 256, |u, v| {
                let fibre = 1.0
                    + 0.06 * (n.fbm(u * 0.5, v, 32, 3) - 0.5)
                    + 0.03 * (n.value(u, v, 128) - 0.5);
                let p = scale(c, fibre);
                match self.pattern {
                    2 => {
                        // newsprint: twelve lines of text in two columns
                        let (col, x) = if u < 0.5 { (0u64, u * 2.0) } else { (1, u * 2.0 - 1.0) };
                        let line = (v * 12.0).floor();
                        let ink = if (0.06..0.94).contains(&x) {
                            text_line(
                                self.texture_seed ^ col << 8 ^ line as u64,
                                (x - 0.06) / 0.88,
                                (v * 12.0).fract(),
                                30,
                            )
                        } else {
                            0.0
                        };
                        mix(p, a, 0.85 * ink)
                    }
                    3 => {
                        let grid = |x: f64, k: f64| (x * k).fract() < 0.06;
                        let heavy = grid(u, 4.0) || grid(v, 4.0);
                        let fine = grid(u, 20.0) || grid(v, 20.0);
                        mix(
                            p,
                            a,
                            if heavy {
                                0.6
                            } else if fine {
                                0.3
                            } else {
                                0.0
                            },
                        )
                    }
                    _ => p,
                }
            }),
            CoverFamily::Plain => {
                draw(64, 64, |u, v| scale(c, 1.0 + 0.03 * (n.fbm(u, v, 8, 2) - 0.5)))
            }
        }
    }
}

#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum DistractorKind {
    Box,
    Books,
    Cable,
    MonitorStand,
    Bottle,
}

/// A thing of the catalogue that may stand at the table's edge.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Distractor {
    pub number: usize,
    pub kind: DistractorKind,
    /// Box: half extents; books: half extents of the stack; cable: [radius, length, curl];
    /// monitor: [screen half width, screen half height, height of the screen's centre];
    /// bottle: [radius, half height, 0].
    pub size: [f64; 3],
    pub colour: Rgb,
    pub accent: Rgb,
    /// Shape details (book thicknesses and colours, the cable's bends).
    pub seed: u64,
}

impl Distractor {
    /// Catalogue entry `number` (< [`DISTRACTORS`]).
    pub fn catalogue(number: usize) -> Distractor {
        let mut r = entry_rng("distractor", number);
        let kind = [
            DistractorKind::Box,
            DistractorKind::Cable,
            DistractorKind::Books,
            DistractorKind::MonitorStand,
            DistractorKind::Bottle,
        ][(number / 4) % 5];
        let seed = r.random::<u64>();
        let (size, colour, accent) = match kind {
            DistractorKind::Box => {
                let size = [
                    r.random_range(0.04..0.1),
                    r.random_range(0.04..0.1),
                    r.random_range(0.015..0.1),
                ];
                let colour = if r.random::<f64>() < 0.5 {
                    scale([0.62, 0.47, 0.3], r.random_range(0.85..1.1))
                } else {
                    hsv(r.random(), r.random_range(0.0..0.8), r.random_range(0.3..0.95))
                };
                (size, colour, [0.8, 0.75, 0.6])
            }
            DistractorKind::Books => (
                [r.random_range(0.07..0.12), r.random_range(0.05..0.09), 0.0],
                hsv(r.random(), 0.6, 0.5),
                [0.92, 0.9, 0.84],
            ),
            DistractorKind::Cable => {
                let colour = [
                    [0.05, 0.05, 0.05],
                    [0.9, 0.9, 0.88],
                    [0.5, 0.5, 0.52],
                    hsv(r.random(), 0.7, 0.6),
                ][r.random_range(0..4)];
                (
                    [
                        r.random_range(0.003..0.005),
                        r.random_range(0.25..0.6),
                        r.random_range(0.2..0.7),
                    ],
                    colour,
                    colour,
                )
            }
            DistractorKind::MonitorStand => (
                [r.random_range(0.2..0.28), r.random_range(0.13..0.18), r.random_range(0.3..0.38)],
                scale([0.12, 0.12, 0.13], r.random_range(0.7..2.5)),
                [0.02, 0.02, 0.03],
            ),
            DistractorKind::Bottle => (
                [r.random_range(0.025..0.045), r.random_range(0.06..0.12), 0.0],
                hsv(r.random(), r.random_range(0.2..0.9), r.random_range(0.3..0.9)),
                hsv(r.random(), 0.5, 0.8),
            ),
        };
        Distractor { number, kind, size, colour, accent, seed }
    }

    /// Points of the footprint in the thing's frame whose hull, grown by [`Self::thickness`],
    /// holds it (cables: the polyline).
    fn outline(&self) -> Vec<[f64; 2]> {
        let rect = |hx: f64, hy: f64| vec![[-hx, -hy], [hx, -hy], [hx, hy], [-hx, hy]];
        match self.kind {
            DistractorKind::Box => rect(self.size[0], self.size[1]),
            // the stack's books are shifted by up to 1 cm and turned by up to 0.15 rad
            DistractorKind::Books => rect(
                self.size[0] + 0.02 + 0.15 * self.size[1],
                self.size[1] + 0.02 + 0.15 * self.size[0],
            ),
            DistractorKind::Cable => self.cable_points(),
            DistractorKind::MonitorStand => {
                let mut v = rect(0.1, 0.12);
                v.extend([
                    [-0.052, -self.size[0]],
                    [-0.028, -self.size[0]],
                    [-0.028, self.size[0]],
                    [-0.052, self.size[0]],
                ]);
                v
            }
            DistractorKind::Bottle => rect(self.size[0], self.size[0]),
        }
    }

    /// How far the thing reaches beyond its outline's hull (metres).
    fn thickness(&self) -> f64 {
        if self.kind == DistractorKind::Cable { self.size[0] } else { 0.0 }
    }

    fn height(&self) -> f64 {
        match self.kind {
            DistractorKind::Box => 2.0 * self.size[2],
            DistractorKind::Books => 0.1,
            DistractorKind::Cable => 2.0 * self.size[0],
            DistractorKind::MonitorStand => self.size[2] + self.size[1],
            DistractorKind::Bottle => 2.6 * self.size[1] + 0.016,
        }
    }

    /// The cable's points in its own frame (on the table plane), from its seed.
    fn cable_points(&self) -> Vec<[f64; 2]> {
        let mut r = ChaCha8Rng::seed_from_u64(self.seed);
        let n = 10;
        let step = self.size[1] / n as f64;
        let (mut p, mut heading) = ([0.0, 0.0], 0.0f64);
        let mut out = vec![p];
        for _ in 0..n {
            heading += r.random_range(-self.size[2]..self.size[2]);
            p = [p[0] + step * heading.cos(), p[1] + step * heading.sin()];
            out.push(p);
        }
        out
    }
}

/// A catalogue thing placed in one scene: at `xy` (world metres), turned by `yaw` about z.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Placed {
    pub thing: Distractor,
    pub xy: [f64; 2],
    pub yaw: f64,
}

/// Camera gains of one scene.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct CameraResponse {
    pub exposure_ev: f64,
    /// Red against blue, EV (positive: warmer).
    pub warmth_ev: f64,
    /// Green, EV.
    pub tint_ev: f64,
}

impl CameraResponse {
    /// Gain per channel (R, G, B).
    pub fn gains(&self) -> [f64; 3] {
        let e = self.exposure_ev;
        [(e + self.warmth_ev).exp2(), (e + self.tint_ev).exp2(), (e - self.warmth_ev).exp2()]
    }

    /// Lookup tables of the 8-bit response per channel (rounded, saturating at 255).
    pub fn tables(&self) -> [[u8; 256]; 3] {
        let g = self.gains();
        std::array::from_fn(|c| std::array::from_fn(|v| (v as f64 * g[c]).round().min(255.0) as u8))
    }
}

/// Applies per-channel tables to interleaved RGB.
pub fn apply_tables(tables: &[[u8; 256]; 3], rgb: &mut [u8]) {
    for px in rgb.chunks_exact_mut(3) {
        for c in 0..3 {
            px[c] = tables[c][px[c] as usize];
        }
    }
}

/// The world of one scene under [`Variation::Lab`]: what `gt/meta.json` records as `variation`.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Day {
    pub split: Split,
    pub cover: Cover,
    pub light_rig: usize,
    pub things: Vec<Placed>,
    pub camera: CameraResponse,
}

/// Seed of light rig `number`.
fn rig_seed(number: usize) -> u64 {
    hash_str("light-rig") ^ (number as u64).wrapping_mul(0xD1B5_4A32_D192_ED03)
}

impl Day {
    /// The day of a scene: drawn from `seed` within `split`'s catalogue entries, around the
    /// workspace centre `centre` (x, y).
    pub fn draw(seed: u64, split: Split, centre: [f64; 2]) -> Day {
        let mut r = ChaCha8Rng::seed_from_u64(seed ^ hash_str("variation").rotate_left(17));
        let pick = |r: &mut ChaCha8Rng, n: usize| {
            let e = split.entries(n);
            e[r.random_range(0..e.len())]
        };
        let cover = Cover::catalogue(pick(&mut r, COVERS));
        let light_rig = pick(&mut r, LIGHT_RIGS);
        let camera = CameraResponse {
            exposure_ev: r.random_range(-0.5..0.4),
            warmth_ev: r.random_range(-0.15..0.15),
            tint_ev: r.random_range(-0.05..0.05),
        };
        let count = r.random_range(2..=6);
        let mut pool = split.entries(DISTRACTORS);
        let mut things: Vec<Placed> = Vec::new();
        while things.len() < count && !pool.is_empty() {
            let thing = Distractor::catalogue(pool.swap_remove(r.random_range(0..pool.len())));
            if thing.kind == DistractorKind::MonitorStand
                && things.iter().any(|p| p.thing.kind == DistractorKind::MonitorStand)
            {
                continue;
            }
            if let Some(p) = place(&mut r, thing, centre, &things) {
                things.push(p);
            }
        }
        Day { split, cover, light_rig, things, camera }
    }

    /// The lights of this day's rig, aimed at `target`.
    pub fn lighting(&self, variation: f64, target: [f64; 3]) -> Lighting {
        Lighting::sample(rig_seed(self.light_rig), variation, target)
    }

    /// `<asset>` children and world-body geoms of the edge things.
    pub fn things_mjcf(&self) -> (String, String) {
        let (mut assets, mut geoms) = (String::new(), String::new());
        for (i, p) in self.things.iter().enumerate() {
            thing_mjcf(i, p, &mut assets, &mut geoms);
        }
        (assets, geoms)
    }
}

/// World points (x, y) of a placed thing's outline.
fn outline_at(thing: &Distractor, xy: [f64; 2], yaw: f64) -> Vec<[f64; 2]> {
    let (c, s) = (yaw.cos(), yaw.sin());
    thing
        .outline()
        .iter()
        .map(|p| [xy[0] + c * p[0] - s * p[1], xy[1] + s * p[0] + c * p[1]])
        .collect()
}

/// True when the hull of `points` grown by `grow` lies outside the square of ±[`CLEAR_HALF_M`]
/// about `centre`: beyond it, or (`tall` false) beside it; each a half plane, so checking the
/// points suffices.
fn outside_square(points: &[[f64; 2]], grow: f64, centre: [f64; 2], tall: bool) -> bool {
    let all = |f: &dyn Fn(f64, f64) -> f64| {
        points.iter().all(|p| f(p[0] - centre[0], p[1] - centre[1]) - grow >= CLEAR_HALF_M)
    };
    all(&|dx, _| dx) || (!tall && (all(&|_, dy| dy) || all(&|_, dy| -dy)))
}

/// A disc (centre, radius) that holds a placed thing, for keeping things apart.
fn disc(points: &[[f64; 2]], grow: f64) -> ([f64; 2], f64) {
    let n = points.len() as f64;
    let c = [
        points.iter().map(|p| p[0]).sum::<f64>() / n,
        points.iter().map(|p| p[1]).sum::<f64>() / n,
    ];
    let r = points.iter().map(|p| (p[0] - c[0]).hypot(p[1] - c[1])).fold(0.0, f64::max);
    (c, r + grow)
}

/// A spot for `thing` at the table's edge (module docs), on the table, not within 25 cm of the
/// workspace centre toward the robot, and 2 cm from the things already placed; None after 60
/// tries.
fn place(
    r: &mut ChaCha8Rng,
    thing: Distractor,
    centre: [f64; 2],
    placed: &[Placed],
) -> Option<Placed> {
    let grow = thing.thickness();
    let tall = thing.height() > TALL_M;
    let margin = 0.02;
    for _ in 0..60 {
        let (xy, yaw) = if thing.kind == DistractorKind::MonitorStand {
            // on the far edge, its screen toward the objects
            let x = TABLE_X.1 - 0.13 - r.random_range(0.0..0.08);
            ([x, centre[1] + r.random_range(-0.25..0.25)], PI + r.random_range(-0.3..0.3))
        } else {
            (
                [
                    r.random_range(centre[0] - 0.25..TABLE_X.1),
                    r.random_range(-TABLE_HALF_Y..TABLE_HALF_Y),
                ],
                r.random_range(-PI..PI),
            )
        };
        let points = outline_at(&thing, xy, yaw);
        let on_table = points.iter().all(|p| {
            p[0] - grow >= TABLE_X.0 + margin
                && p[0] + grow <= TABLE_X.1 - margin
                && p[1].abs() + grow <= TABLE_HALF_Y - margin
                && p[0] - centre[0] >= -0.25
        });
        if !on_table || !outside_square(&points, grow, centre, tall) {
            continue;
        }
        let (dc, dr) = disc(&points, grow);
        let apart = placed.iter().all(|o| {
            let (oc, or) = disc(&outline_at(&o.thing, o.xy, o.yaw), o.thing.thickness());
            (oc[0] - dc[0]).hypot(oc[1] - dc[1]) > dr + or + 0.02
        });
        if apart {
            return Some(Placed { thing, xy, yaw });
        }
    }
    None
}

fn v3(v: [f64; 3]) -> String {
    format!("{:.5} {:.5} {:.5}", v[0], v[1], v[2])
}

/// Material `name` of colour `c` and the geoms of thing `i`.
fn thing_mjcf(i: usize, p: &Placed, assets: &mut String, geoms: &mut String) {
    let t = &p.thing;
    let mut nmat = 0;
    let mut mat = |assets: &mut String, c: Rgb, specular: f64| {
        let name = format!("thing{i}_mat{nmat}");
        nmat += 1;
        let _ = writeln!(
            assets,
            "<material name=\"{name}\" rgba=\"{:.3} {:.3} {:.3} 1\" specular=\"{specular:.2}\" shininess=\"0.3\"/>",
            c[0], c[1], c[2]
        );
        name
    };
    let (c, s) = (p.yaw.cos(), p.yaw.sin());
    // world position of a point in the thing's frame (x, y on the table, z up)
    let at = |x: f64, y: f64, z: f64| [p.xy[0] + c * x - s * y, p.xy[1] + s * x + c * y, z];
    let quat = format!("{:.6} 0 0 {:.6}", (p.yaw / 2.0).cos(), (p.yaw / 2.0).sin());
    let bx = |geoms: &mut String, m: &str, centre: [f64; 3], half: [f64; 3]| {
        let _ = writeln!(
            geoms,
            "<geom class=\"static\" type=\"box\" pos=\"{}\" quat=\"{quat}\" size=\"{}\" material=\"{m}\"/>",
            v3(centre),
            v3(half)
        );
    };
    let mut r = ChaCha8Rng::seed_from_u64(t.seed);
    match t.kind {
        DistractorKind::Box => {
            let m = mat(assets, t.colour, 0.1);
            bx(geoms, &m, at(0.0, 0.0, t.size[2]), t.size);
            // a strip of tape along the top
            let tape = mat(assets, t.accent, 0.4);
            bx(
                geoms,
                &tape,
                at(0.0, 0.0, 2.0 * t.size[2] + 0.0005),
                [t.size[0] + 0.0005, 0.022f64.min(t.size[1] * 0.5), 0.001],
            );
        }
        DistractorKind::Books => {
            let mut z = 0.0;
            for _ in 0..r.random_range(2..=4) {
                let h = r.random_range(0.008..0.025);
                let cover = mat(
                    assets,
                    hsv(r.random(), r.random_range(0.3..0.9), r.random_range(0.2..0.8)),
                    0.15,
                );
                let (ox, oy, rot) = (
                    r.random_range(-0.01..0.01),
                    r.random_range(-0.01..0.01),
                    r.random_range(-0.15..0.15f64),
                );
                let q = format!(
                    "{:.6} 0 0 {:.6}",
                    ((p.yaw + rot) / 2.0).cos(),
                    ((p.yaw + rot) / 2.0).sin()
                );
                let _ = writeln!(
                    geoms,
                    "<geom class=\"static\" type=\"box\" pos=\"{}\" quat=\"{q}\" size=\"{}\" material=\"{cover}\"/>",
                    v3(at(ox, oy, z + h / 2.0)),
                    v3([t.size[0], t.size[1], h / 2.0])
                );
                z += h;
            }
        }
        DistractorKind::Cable => {
            // a tube mesh (rendering tessellates primitives, ray casts do not: meshes keep the
            // ground-truth depth exact); scenery, too thin to matter to the arm's clearance
            let m = mat(assets, t.colour, 0.3);
            let rad = t.size[0];
            let pts: Vec<[f64; 3]> = t.cable_points().iter().map(|q| at(q[0], q[1], rad)).collect();
            let last = (pts.len() - 1) as f64;
            let path = |u: f64| {
                let x = (u * last).min(last - 1e-9);
                let (i, f) = (x.floor() as usize, x.fract());
                std::array::from_fn(|d| pts[i][d] + (pts[i + 1][d] - pts[i][d]) * f)
            };
            // closed ends: the radius falls to 0 over the last 4 mm
            let ends = 0.004 / t.size[1];
            let tube = crate::mesh::tube(8, 12 * pts.len(), [0.0, 0.0, 1.0], path, |u| {
                rad * (u.min(1.0 - u) / ends).min(1.0).sqrt()
            });
            let name = format!("thing{i}_cable");
            assets.push_str(&tube.to_mjcf(&name));
            let _ = writeln!(
                geoms,
                "<geom class=\"scenery\" type=\"mesh\" mesh=\"{name}\" material=\"{m}\"/>"
            );
        }
        DistractorKind::MonitorStand => {
            let (hw, hh, zc) = (t.size[0], t.size[1], t.size[2]);
            let body = mat(assets, t.colour, 0.3);
            let screen = mat(assets, t.accent, 0.8);
            bx(geoms, &body, at(0.0, 0.0, 0.006), [0.1, 0.12, 0.006]);
            bx(geoms, &body, at(-0.06, 0.0, zc / 2.0), [0.012, 0.03, zc / 2.0]);
            bx(geoms, &body, at(-0.04, 0.0, zc), [0.012, hw, hh]);
            // the screen faces +x of the thing (toward the objects)
            bx(geoms, &screen, at(-0.0275, 0.0, zc), [0.0005, hw - 0.012, hh - 0.012]);
        }
        DistractorKind::Bottle => {
            let (rad, hh) = (t.size[0], t.size[1]);
            let m = mat(assets, t.colour, 0.6);
            let cap_mat = mat(assets, t.accent, 0.2);
            // lathed meshes, not cylinders (see the cable): body, shoulder and neck; the cap
            let (neck, top) = (2.3 * hh, 2.6 * hh);
            let body = [
                (0.0, 0.0),
                (rad, 0.0),
                (rad, 2.0 * hh),
                (0.45 * rad, neck),
                (0.45 * rad, top),
                (0.0, top),
            ];
            let cap = [
                (0.0, top - 0.002),
                (0.5 * rad, top - 0.002),
                (0.5 * rad, top + 0.016),
                (0.0, top + 0.016),
            ];
            for (k, (profile, material)) in
                [(&body[..], &m), (&cap[..], &cap_mat)].into_iter().enumerate()
            {
                let n = profile.len() - 1;
                let lathe = crate::mesh::Mesh::revolve(24, n, |_, v| {
                    profile[(v * n as f64).round() as usize]
                })
                .orient_outward()
                .map(|q| at(q[0], q[1], q[2]));
                let name = format!("thing{i}_bottle{k}");
                assets.push_str(&lathe.to_mjcf(&name));
                let _ = writeln!(
                    geoms,
                    "<geom class=\"static\" type=\"mesh\" mesh=\"{name}\" material=\"{material}\"/>"
                );
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn every_family_and_kind_is_in_both_splits() {
        for split in [Split::Train, Split::Heldout] {
            let fams: std::collections::HashSet<_> =
                split.entries(COVERS).into_iter().map(|k| Cover::catalogue(k).family).collect();
            assert_eq!(fams.len(), 5, "{split:?}");
            let kinds: std::collections::HashSet<_> = split
                .entries(DISTRACTORS)
                .into_iter()
                .map(|k| Distractor::catalogue(k).kind)
                .collect();
            assert_eq!(kinds.len(), 5, "{split:?}");
        }
    }

    #[test]
    fn things_stay_outside_the_workspace_square_and_on_the_table() {
        let mut kinds = std::collections::HashSet::new();
        for seed in 0..200 {
            let day = Day::draw(seed, Split::of_scene(seed * 7), [0.62, 0.0]);
            assert!(day.things.len() >= 2, "seed {seed}: only {} things placed", day.things.len());
            for p in &day.things {
                kinds.insert(p.thing.kind);
                let grow = p.thing.thickness();
                let pts = outline_at(&p.thing, p.xy, p.yaw);
                // every outline point beyond one side of the square (a half plane)
                let sides = [(1.0, 0.0), (0.0, 1.0), (0.0, -1.0)];
                let beyond = sides.iter().any(|(ax, ay)| {
                    pts.iter().all(|q| ax * (q[0] - 0.62) + ay * q[1] - grow >= CLEAR_HALF_M - 1e-9)
                });
                assert!(beyond, "seed {seed}: {:?} reaches into the square", p.thing.kind);
                for q in pts {
                    assert!(
                        q[0] + grow <= TABLE_X.1 && q[1].abs() + grow <= TABLE_HALF_Y,
                        "seed {seed}: off the table"
                    );
                }
            }
        }
        assert_eq!(kinds.len(), 5, "every kind gets placed somewhere: {kinds:?}");
    }
}
