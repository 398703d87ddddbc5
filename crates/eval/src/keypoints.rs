//! The `keypoints` mode of `evaluate` (the authors' `evaluate_network_cross_scene_keypoints`):
//! a named keypoint (the caterpillar's tail, a shoe's heel) is clicked in the frame of one
//! scene that sees it best, and looked up by its descriptor in a frame of another scene that
//! shows it: the same object in another configuration, or another instance of its class. Every
//! keypoint gets the same number of lookups. The rows have the authors' columns (pixel error,
//! 3D error, fraction of object pixels closer; the `_masked` ones restricted to the target's
//! own object), chance's on the same rows beside them, where each match landed (on the object,
//! swapped: nearer another named keypoint of it than the target), and say whether B's object
//! was among those the model trained on (`seen`), so class generalisation and instance
//! specificity are numbers. A third way to pick the match uses no truth: among the pixels
//! the robot's own view of B shows standing on the table ([`AboveTable`]: its sensor depth
//! and recorded pose against the table its scan's depth shows), which is what a robot that
//! grasps can do. Per keypoint, [`summarize`] gives the median 3D error, the fraction within
//! 2 cm, swapped and off the object, over the whole image, above the table and on the object,
//! the model's beside chance's and the oracle's; [`table`] prints them.

use crate::metrics::{
    Descriptors, FrameB, MatchRow, best_among, chance_match_at, distance_3d, distance_m,
    evaluate_match_at, median,
};
use anyhow::Result;
use don_dataset::rng::SplitMix64;
use don_geometry::Keypoint;
use don_geometry::survey::{SurveyParams, Table, above_table, spread, survey};
use serde::Serialize;
use std::collections::{BTreeMap, BTreeSet};

use crate::scenes::HeldOut;

/// What the keypoint mode knows besides the scenes.
#[derive(Debug, Clone, Default)]
pub struct KeypointSources {
    /// Each object's named keypoints (objects without any are not scored).
    pub keypoints: BTreeMap<String, Vec<Keypoint>>,
    /// The objects the model trained on; None: unknown (rows say neither seen nor unseen).
    pub trained_objects: Option<BTreeSet<String>>,
}

/// Where a best match (or chance's pick, or the true pixel) landed in B, as the truth sees it.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Landing {
    /// On the target's own object (B's object mask).
    pub on_object: bool,
    /// On the object and nearer another named keypoint of it than the target: the object's
    /// ends (or two parts) swapped. A match off the object is never a swap, whatever it lies
    /// nearest: that failure is `on_object` false.
    pub swapped: bool,
}

/// Where B's pixel with camera-frame point `point` (None: no true depth) lands, for a target
/// keypoint at `target` and the object's other named keypoints at `others` (camera frame too).
pub fn landing(
    on_object: bool,
    point: Option<[f64; 3]>,
    target: [f64; 3],
    others: &[[f64; 3]],
) -> Landing {
    let d = distance_m;
    let swapped =
        on_object && point.is_some_and(|x| others.iter().any(|&o| d(x, o) < d(x, target)));
    Landing { on_object, swapped }
}

/// One scored keypoint lookup. The `_masked` columns of `model` and `chance` restrict the best
/// match (and chance's pick) to B's object: the target's own object, not every object in B.
#[derive(Debug, Clone)]
pub struct KeypointRow {
    pub class: String,
    pub keypoint: String,
    pub object_a: String,
    pub object_b: String,
    /// Whether B's object was trained on (None: unknown).
    pub seen: Option<bool>,
    pub scene_a: u64,
    pub frame_a: usize,
    pub scene_b: u64,
    pub frame_b: usize,
    pub pixel_a: (u32, u32),
    pub pixel_b: (u32, u32),
    /// How squarely the keypoint's surface faces B's camera (cosine between its normal and the
    /// direction to the camera; below 0 past the silhouette, where the visible surface at its
    /// pixel lies in front of it by up to the tolerance of
    /// [`don_dataset::truth::SceneTruth::keypoint_pixel`]).
    pub facing_b: f64,
    pub model: MatchRow,
    pub chance: MatchRow,
    /// Where the model's best match landed: over the whole image, restricted to the object.
    pub model_landing: [Landing; 2],
    /// Where chance's picks landed: a random pixel of the image, of the object.
    pub chance_landing: [Landing; 2],
    /// Where the true pixel lies (the oracle's pick, scored by the same rule), and its 3D
    /// error (0 where it has a true depth, as it always has: the keypoint's pixel shows it).
    pub oracle_landing: Landing,
    pub oracle_error_m: f64,
    /// The match among the pixels the robot sees standing on B's table.
    pub above_table: AboveTable,
}

/// The best match among the pixels of B whose sensor depth stands more than [`ABOVE_TABLE_M`]
/// above the table of B's scan (its dominant plane, surveyed from the scan's own depth and
/// recorded poses: no truth), and chance's pick among the same pixels.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct AboveTable {
    /// The model's pick and chance's (None: no pixel above the table).
    pub model: Option<u32>,
    pub chance: Option<u32>,
    /// Their 3D errors, metres (NaN without a pick or a true depth there).
    pub model_error_m: f64,
    pub chance_error_m: f64,
    pub model_landing: Landing,
    pub chance_landing: Landing,
    /// Whether the true pixel is among those above the table.
    pub truth_above: bool,
}

/// A pixel this high above the table is on something standing on it, metres: above the
/// sensor's noise on the table and below the thinnest part that is clicked.
pub const ABOVE_TABLE_M: f64 = 0.01;

/// The table of a scan, surveyed from 8 of its frames' sensor depth and recorded poses.
fn table_of(h: &HeldOut) -> Result<Option<Table>> {
    let frames = spread(h.scene.frames(), 8)
        .into_iter()
        .map(|f| Ok((f, h.scene.depth(f)?, h.scene.poses[f])))
        .collect::<Result<Vec<_>>>()?;
    Ok(survey(&frames, &h.scene.camera, &SurveyParams::default()).table)
}

/// A (scene, object) with the keypoint of that name.
struct Holder<'h> {
    held: &'h HeldOut,
    object: &'h str,
    object_id: u32,
    class: &'h str,
    keypoint: &'h Keypoint,
}

/// Draws `per_keypoint` lookups of every keypoint (a class's keypoint name: the caterpillar's
/// tail, a mug's handle), so that no keypoint's numbers rest on a few lookups: scene A, an
/// object there with that keypoint, the frame that shows it best (the user's click); scene B
/// (another scene) holding an object of the same class with a keypoint of that name, and a
/// random frame of B that shows it. A keypoint that no two scenes show gets fewer (after 20
/// tries per lookup asked for). `describe(scene, frame)` gives a frame's descriptors. The
/// draws come from `rng`, chance's picks from `chance_rng` only, so the model's rows do not
/// depend on chance's seed.
pub fn lookups(
    per_keypoint: u64,
    held: &[HeldOut],
    sources: &KeypointSources,
    describe: &mut dyn FnMut(&HeldOut, usize) -> Result<Descriptors>,
    rng: &mut SplitMix64,
    chance_rng: &mut SplitMix64,
    progress: &mut dyn FnMut(u64),
) -> Result<Vec<KeypointRow>> {
    let mut holders: Vec<Holder<'_>> = Vec::new();
    for h in held {
        for o in &h.scene.objects {
            for k in sources.keypoints.get(&o.name).into_iter().flatten() {
                holders.push(Holder {
                    held: h,
                    object: &o.name,
                    object_id: o.id,
                    class: &o.class,
                    keypoint: k,
                });
            }
        }
    }
    let keys: BTreeSet<(&str, &str)> =
        holders.iter().map(|h| (h.class, h.keypoint.name.as_str())).collect();
    let mut rows = Vec::new();
    let mut tables = Tables::default();
    for (class, name) in keys {
        // A's click and its descriptors are the same for every lookup from that scene: kept
        // for this keypoint's lookups (a frame per scene), not read and described again.
        let mut clicks = Clicks::default();
        let these: Vec<&Holder<'_>> =
            holders.iter().filter(|h| h.class == class && h.keypoint.name == name).collect();
        let (mut got, mut tries) = (0, 0);
        while got < per_keypoint && tries < per_keypoint * 20 {
            tries += 1;
            let a = these[rng.below(these.len())];
            let partners: Vec<&Holder<'_>> =
                these.iter().copied().filter(|b| b.held.index != a.held.index).collect();
            if partners.is_empty() {
                break;
            }
            let b = partners[rng.below(partners.len())];
            let Some(row) = lookup(
                a,
                b,
                held_keypoints(sources, b),
                sources,
                &mut clicks,
                &mut tables,
                describe,
                rng,
                chance_rng,
            )?
            else {
                continue;
            };
            rows.push(row);
            got += 1;
            progress(rows.len() as u64);
        }
    }
    Ok(rows)
}

/// The other named keypoints of B's object (what a match may be swapped with).
fn held_keypoints<'s>(sources: &'s KeypointSources, b: &Holder<'_>) -> Vec<&'s Keypoint> {
    sources
        .keypoints
        .get(b.object)
        .into_iter()
        .flatten()
        .filter(|k| k.name != b.keypoint.name)
        .collect()
}

/// Per (scene, object) of one keypoint: the click (frame and pixel; None: no frame shows it)
/// and that frame's descriptors.
#[derive(Default)]
struct Clicks(BTreeMap<(u64, String), Option<(usize, u32, u32, Descriptors)>>);

/// Per scene, its table (None: its depth shows no plane).
#[derive(Default)]
struct Tables(BTreeMap<u64, Option<Table>>);

/// One lookup of A's keypoint in B (None: A or B does not show it).
#[allow(clippy::too_many_arguments)]
fn lookup(
    a: &Holder<'_>,
    b: &Holder<'_>,
    others: Vec<&Keypoint>,
    sources: &KeypointSources,
    clicks: &mut Clicks,
    tables: &mut Tables,
    describe: &mut dyn FnMut(&HeldOut, usize) -> Result<Descriptors>,
    rng: &mut SplitMix64,
    chance_rng: &mut SplitMix64,
) -> Result<Option<KeypointRow>> {
    let (Some(ka), Some(kb)) =
        (a.held.truth.keypoint(a.object, a.keypoint), b.held.truth.keypoint(b.object, b.keypoint))
    else {
        return Ok(None);
    };
    let click = match clicks.0.entry((a.held.index, a.object.to_string())) {
        std::collections::btree_map::Entry::Occupied(e) => e.into_mut(),
        std::collections::btree_map::Entry::Vacant(e) => {
            let best = a.held.truth.best_keypoint_view(&ka)?;
            e.insert(match best {
                Some((f, u, v)) => Some((f, u, v, describe(a.held, f)?)),
                None => None,
            })
        }
    };
    let Some((fa, ua, va, da)) = click.as_ref() else { return Ok(None) };
    let (fa, ua, va) = (*fa, *ua, *va);
    // A random frame of B that shows the keypoint: frames in a random order, the first that does.
    let n = b.held.scene.frames();
    let start = rng.below(n);
    let mut found = None;
    for step in 0..n {
        let f = (start + step) % n;
        let t = b.held.truth.frame(f)?;
        if let Some((facing, u, v)) = b.held.truth.keypoint_pixel(&t, f, &kb) {
            found = Some((f, u, v, facing, t));
            break;
        }
    }
    let Some((fb, ub, vb, facing_b, tb)) = found else { return Ok(None) };
    let db = describe(b.held, fb)?;
    let cam = b.held.scene.camera;
    // Restricted to the target's own object: B's pixels of that object.
    let mask: Vec<bool> = tb.object.data.iter().map(|&o| o as u32 == b.object_id).collect();
    let on_mask: Vec<u32> = (0..mask.len() as u32).filter(|&p| mask[p as usize]).collect();
    let points = |px: u32| crate::scenes::camera_point(&tb, &cam, px);
    let salt = [b.held.index, fb as u64, a.held.index, fa as u64]
        .into_iter()
        .fold(0, don_geometry::rng::mix_seed);
    let fbv = FrameB { descriptors: &db, mask: &mask, points: &points, tie_salt: salt };
    let (pa, pb) = (va * a.held.scene.camera.width + ua, vb * cam.width + ub);
    let (model, model_at) = evaluate_match_at(da, pa, &fbv, pb);
    let (chance, chance_at) =
        chance_match_at(da, pa, &fbv, pb, &on_mask, &mut |n| chance_rng.below(n));
    // The keypoints' true points in B's camera frame.
    let to_camera = tb.camera_to_world.inverse();
    let in_b = |k: &Keypoint| {
        b.held.truth.keypoint(b.object, k).map(|x| to_camera * x.point).map(|p| [p.x, p.y, p.z])
    };
    let target = in_b(b.keypoint).expect("B holds the keypoint's link");
    let others: Vec<[f64; 3]> = others.into_iter().filter_map(in_b).collect();
    let land = |p: Option<u32>| match p {
        Some(p) => landing(mask[p as usize], points(p), target, &others),
        None => Landing { on_object: false, swapped: false },
    };
    // What the robot sees standing on B's table; without a table, every pixel with a reading.
    let table = match tables.0.entry(b.held.index) {
        std::collections::btree_map::Entry::Occupied(e) => e.into_mut(),
        std::collections::btree_map::Entry::Vacant(e) => e.insert(table_of(b.held)?),
    };
    let depth_b = b.held.scene.depth(fb)?;
    let above = match table {
        Some(t) => above_table(&depth_b, &b.held.scene.poses[fb], &cam, t, ABOVE_TABLE_M),
        None => depth_b.data.iter().map(|&z| z > 0.0).collect(),
    };
    let above_px: Vec<u32> = (0..above.len() as u32).filter(|&p| above[p as usize]).collect();
    let model_above = best_among(da.at(pa), &db, &above_px, salt, pa);
    let chance_above = (!above_px.is_empty()).then(|| above_px[chance_rng.below(above_px.len())]);
    let error = |p: Option<u32>| p.map_or(f64::NAN, |p| distance_3d(&fbv, p, pb));
    let above_table = AboveTable {
        model: model_above,
        chance: chance_above,
        model_error_m: error(model_above),
        chance_error_m: error(chance_above),
        model_landing: land(model_above),
        chance_landing: land(chance_above),
        truth_above: above[pb as usize],
    };
    Ok(Some(KeypointRow {
        class: a.class.to_string(),
        keypoint: a.keypoint.name.clone(),
        object_a: a.object.to_string(),
        object_b: b.object.to_string(),
        seen: sources.trained_objects.as_ref().map(|t| t.contains(b.object)),
        scene_a: a.held.index,
        frame_a: fa,
        scene_b: b.held.index,
        frame_b: fb,
        pixel_a: (ua, va),
        pixel_b: (ub, vb),
        facing_b,
        model,
        chance,
        model_landing: [land(Some(model_at.image)), land(model_at.object)],
        chance_landing: [land(Some(chance_at.image)), land(chance_at.object)],
        oracle_landing: land(Some(pb)),
        oracle_error_m: if points(pb).is_some() { 0.0 } else { f64::NAN },
        above_table,
    }))
}

/// The groups a summary is given for: all lookups, then seen and unseen objects where known.
pub fn groups(rows: &[KeypointRow]) -> Vec<(&'static str, Vec<&KeypointRow>)> {
    let mut out = vec![("keypoints", rows.iter().collect::<Vec<_>>())];
    for (name, want) in [("keypoints_seen", true), ("keypoints_unseen", false)] {
        let g: Vec<&KeypointRow> = rows.iter().filter(|r| r.seen == Some(want)).collect();
        if !g.is_empty() {
            out.push((name, g));
        }
    }
    out
}

/// `keypoints.csv`: one row per lookup, the authors' columns after the lookup's and where the
/// model's best match landed (`on_object`, `swapped`: over the whole image; `swapped_masked`:
/// restricted to the object). Chance's rows are not written: they are drawn, not measured.
pub fn to_csv(rows: &[KeypointRow]) -> String {
    let extra = [
        "class",
        "keypoint",
        "object_a",
        "object_b",
        "seen",
        "scene_a",
        "frame_a",
        "scene_b",
        "frame_b",
        "u_a",
        "v_a",
        "u_b",
        "v_b",
        "on_object",
        "swapped",
        "swapped_masked",
        "norm_diff_pred_3d_above_table",
        "on_object_above_table",
        "swapped_above_table",
        "truth_above_table",
        "facing_b",
    ];
    let mut csv_rows = Vec::new();
    for r in rows {
        let seen = match r.seen {
            Some(true) => "1",
            Some(false) => "0",
            None => "",
        };
        let ex = [
            r.class.clone(),
            r.keypoint.clone(),
            r.object_a.clone(),
            r.object_b.clone(),
            seen.to_string(),
            r.scene_a.to_string(),
            r.frame_a.to_string(),
            r.scene_b.to_string(),
            r.frame_b.to_string(),
        ];
        let px = [r.pixel_a.0, r.pixel_a.1, r.pixel_b.0, r.pixel_b.1].map(|v| v.to_string());
        let [image, object] = r.model_landing;
        let landed =
            [image.on_object, image.swapped, object.swapped].map(|b| (b as u8).to_string());
        let t = &r.above_table;
        let above = [format!("{}", t.model_error_m)].into_iter().chain(
            [t.model_landing.on_object, t.model_landing.swapped, t.truth_above]
                .map(|b| (b as u8).to_string()),
        );
        let facing = [format!("{:.3}", r.facing_b)];
        csv_rows.push((
            ex.into_iter().chain(px).chain(landed).chain(above).chain(facing).collect(),
            r.model.clone(),
        ));
    }
    crate::metrics::to_csv(&csv_rows, &extra)
}

/// A keypoint's numbers for one way of picking the match: the median 3D error (over lookups
/// whose match has a true depth), the fraction within 2 cm (no depth counts as not within),
/// swapped and off the object.
#[derive(Debug, Clone, Serialize, PartialEq)]
pub struct Scores {
    pub median_error_3d_m: f64,
    pub within_2cm: f64,
    pub swapped: f64,
    pub off_object: f64,
}

/// The match over the whole image, among what the robot sees above the table, and
/// restricted to the object (the truth's mask).
#[derive(Debug, Clone, Serialize, PartialEq)]
pub struct Picks {
    pub image: Scores,
    pub above_table: Scores,
    pub object: Scores,
}

/// One keypoint's summary: the model, chance (a uniformly random pixel of the image, resp. of
/// the object, on the same lookups) and the oracle (the true pixel), scored by one rule.
#[derive(Debug, Clone, Serialize, PartialEq)]
pub struct KeypointSummary {
    pub class: String,
    pub keypoint: String,
    pub lookups: usize,
    pub model: Picks,
    pub chance: Picks,
    pub oracle: Picks,
}

/// Within 2 cm: the threshold for "found".
pub const FOUND_M: f64 = 0.02;

fn scores(errors: &[f64], landings: &[Landing]) -> Scores {
    let n = errors.len().max(1) as f64;
    Scores {
        median_error_3d_m: median(errors.iter().copied()),
        within_2cm: errors.iter().filter(|e| **e < FOUND_M).count() as f64 / n,
        swapped: landings.iter().filter(|l| l.swapped).count() as f64 / n,
        off_object: landings.iter().filter(|l| !l.on_object).count() as f64 / n,
    }
}

/// Per keypoint (class and name, in that order), its summary over `rows`.
pub fn summarize(rows: &[&KeypointRow]) -> Vec<KeypointSummary> {
    let keys: BTreeSet<(&str, &str)> =
        rows.iter().map(|r| (r.class.as_str(), r.keypoint.as_str())).collect();
    keys.into_iter()
        .map(|(class, keypoint)| {
            let g: Vec<&KeypointRow> = rows
                .iter()
                .copied()
                .filter(|r| r.class == class && r.keypoint == keypoint)
                .collect();
            let col =
                |f: &dyn Fn(&KeypointRow) -> f64| g.iter().map(|r| f(r)).collect::<Vec<f64>>();
            let land = |f: &dyn Fn(&KeypointRow) -> Landing| {
                g.iter().map(|r| f(r)).collect::<Vec<Landing>>()
            };
            let oracle = scores(&col(&|r| r.oracle_error_m), &land(&|r| r.oracle_landing));
            KeypointSummary {
                class: class.to_string(),
                keypoint: keypoint.to_string(),
                lookups: g.len(),
                model: Picks {
                    image: scores(
                        &col(&|r| r.model.norm_diff_pred_3d),
                        &land(&|r| r.model_landing[0]),
                    ),
                    above_table: scores(
                        &col(&|r| r.above_table.model_error_m),
                        &land(&|r| r.above_table.model_landing),
                    ),
                    object: scores(
                        &col(&|r| r.model.norm_diff_pred_3d_masked),
                        &land(&|r| r.model_landing[1]),
                    ),
                },
                chance: Picks {
                    image: scores(
                        &col(&|r| r.chance.norm_diff_pred_3d),
                        &land(&|r| r.chance_landing[0]),
                    ),
                    above_table: scores(
                        &col(&|r| r.above_table.chance_error_m),
                        &land(&|r| r.above_table.chance_landing),
                    ),
                    object: scores(
                        &col(&|r| r.chance.norm_diff_pred_3d_masked),
                        &land(&|r| r.chance_landing[1]),
                    ),
                },
                oracle: Picks {
                    image: oracle.clone(),
                    above_table: oracle.clone(),
                    object: oracle,
                },
            }
        })
        .collect()
}

/// A group's per-keypoint table for the headline: each cell the model's number, then chance's
/// and the oracle's on the same lookups.
pub fn table(group: &str, summaries: &[KeypointSummary]) -> String {
    let mut t = crate::suite::Table::new(&[
        "keypoint",
        "lookups",
        "best match over",
        "median 3D error",
        "within 2 cm",
        "swapped",
        "off the object",
    ]);
    let cm = |s: &Scores| {
        if s.median_error_3d_m.is_finite() {
            format!("{:.1}", 100.0 * s.median_error_3d_m)
        } else {
            "–".to_string()
        }
    };
    let pct = |x: f64| format!("{:.0}%", 100.0 * x);
    for k in summaries {
        let over = [
            ("image", &k.model.image, &k.chance.image, &k.oracle.image),
            ("above the table", &k.model.above_table, &k.chance.above_table, &k.oracle.above_table),
            ("object (truth's mask)", &k.model.object, &k.chance.object, &k.oracle.object),
        ];
        for (over, m, c, o) in over {
            t.rows.push(vec![
                format!("{}/{}", k.class, k.keypoint),
                k.lookups.to_string(),
                over.to_string(),
                format!("{} cm ({}; {})", cm(m), cm(c), cm(o)),
                format!("{} ({}; {})", pct(m.within_2cm), pct(c.within_2cm), pct(o.within_2cm)),
                format!("{} ({}; {})", pct(m.swapped), pct(c.swapped), pct(o.swapped)),
                format!("{} ({}; {})", pct(m.off_object), pct(c.off_object), pct(o.off_object)),
            ]);
        }
    }
    format!(
        "{group} per keypoint: model (chance: a random pixel of the image, above the table or of the object, on the same lookups; oracle: the true pixel)\n{}",
        t.markdown().trim_end()
    )
}

/// One group's headline: the model's median pixel and 3D error and fraction closer, each with
/// chance's on the same rows (a random pixel on B's object) and the truth's.
pub fn headline(group: &str, rows: &[&KeypointRow], model: &crate::metrics::Summary) -> String {
    let chance_px =
        crate::metrics::median(rows.iter().map(|r| r.chance.pixel_match_error_l2_masked));
    let chance_3d = crate::metrics::median(rows.iter().map(|r| r.chance.norm_diff_pred_3d_masked));
    let chance_closer = crate::metrics::median(
        rows.iter().map(|r| r.chance.fraction_pixels_closer_than_ground_truth_masked),
    );
    let names: BTreeSet<&str> = rows.iter().map(|r| r.keypoint.as_str()).collect();
    format!(
        "{group}: {} lookups of {}; median pixel error {:.1} px (chance: random pixel on the object {:.1} px; truth 0 px); \
         median 3D error {:.1} cm (chance {:.1} cm; truth 0); median fraction of object pixels closer than the truth {:.4} (chance {:.4}; truth 0)",
        rows.len(),
        names.into_iter().collect::<Vec<_>>().join(", "),
        model.median_pixel_match_error_l2,
        chance_px,
        100.0 * model.median_norm_diff_pred_3d,
        100.0 * chance_3d,
        model.median_fraction_pixels_closer_than_ground_truth_masked,
        chance_closer,
    )
}
