//! The `keypoints` mode of `evaluate` (the authors' `evaluate_network_cross_scene_keypoints`):
//! a named keypoint (the caterpillar's tail, a shoe's heel) is clicked in the frame of one
//! scene that sees it best, and looked up by its descriptor in a frame of another scene that
//! shows it: the same object in another configuration, or another instance of its class. The
//! rows have the authors' columns (pixel error, 3D error, fraction of object pixels closer),
//! chance's on the same rows beside them, and say whether B's object was among those the
//! model trained on (`seen`), so class generalisation and instance specificity are numbers.

use crate::metrics::{Descriptors, FrameB, MatchRow, chance_match, evaluate_match};
use anyhow::Result;
use don_dataset::rng::SplitMix64;
use don_geometry::Keypoint;
use std::collections::{BTreeMap, BTreeSet};

use crate::heldout::HeldOut;

/// What the keypoint mode knows besides the scenes.
#[derive(Debug, Clone, Default)]
pub struct KeypointSources {
    /// Each object's named keypoints (objects without any are not scored).
    pub keypoints: BTreeMap<String, Vec<Keypoint>>,
    /// The objects the model trained on; None: unknown (rows say neither seen nor unseen).
    pub trained_objects: Option<BTreeSet<String>>,
}

/// One scored keypoint lookup.
#[derive(Debug, Clone)]
pub struct KeypointRow {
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
    pub model: MatchRow,
    pub chance: MatchRow,
}

/// A (scene, object) with the keypoint of that name.
struct Holder<'h> {
    held: &'h HeldOut,
    object: &'h str,
    class: &'h str,
    keypoint: &'h Keypoint,
}

/// Draws up to `pairs` lookups: scene A, an object there and one of its keypoints; scene B
/// (another scene) holding an object of the same class with a keypoint of that name, and a
/// frame of B that shows it. `describe(scene, frame)` gives a frame's descriptors.
pub fn lookups(
    pairs: u64,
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
                holders.push(Holder { held: h, object: &o.name, class: &o.class, keypoint: k });
            }
        }
    }
    let mut rows = Vec::new();
    let mut tries = 0;
    while (rows.len() as u64) < pairs && tries < pairs * 20 && !holders.is_empty() {
        tries += 1;
        let a = &holders[rng.below(holders.len())];
        let partners: Vec<&Holder<'_>> =
            holders.iter().filter(|b| b.held.index != a.held.index && b.class == a.class && b.keypoint.name == a.keypoint.name).collect();
        if partners.is_empty() {
            continue;
        }
        let b = partners[rng.below(partners.len())];
        let (Some(ka), Some(kb)) = (a.held.truth.keypoint(a.object, a.keypoint), b.held.truth.keypoint(b.object, b.keypoint)) else { continue };
        let Some((fa, ua, va)) = a.held.truth.best_keypoint_view(&ka)? else { continue };
        // A random frame of B that shows the keypoint: frames in a random order, the first that does.
        let n = b.held.scene.frames();
        let start = rng.below(n);
        let mut found = None;
        for step in 0..n {
            let f = (start + step) % n;
            let t = b.held.truth.frame(f)?;
            if let Some((_, u, v)) = b.held.truth.keypoint_pixel(&t, f, &kb) {
                found = Some((f, u, v, t));
                break;
            }
        }
        let Some((fb, ub, vb, tb)) = found else { continue };
        let (da, db) = (describe(a.held, fa)?, describe(b.held, fb)?);
        let cam = b.held.scene.camera;
        let (mask, on_mask) = crate::heldout::object_pixels(&tb);
        let points = |px: u32| crate::heldout::camera_point(&tb, &cam, px);
        let fbv = FrameB { descriptors: &db, mask: &mask, points: &points };
        let (pa, pb) = (va * a.held.scene.camera.width + ua, vb * cam.width + ub);
        rows.push(KeypointRow {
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
            model: evaluate_match(&da, pa, &fbv, pb),
            chance: chance_match(&da, pa, &fbv, pb, &on_mask, &mut |n| chance_rng.below(n)),
        });
        progress(rows.len() as u64);
    }
    Ok(rows)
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

/// `keypoints.csv`: one row per lookup, the authors' columns after the lookup's.
pub fn to_csv(rows: &[KeypointRow]) -> String {
    let extra = ["keypoint", "object_a", "object_b", "seen", "scene_a", "frame_a", "scene_b", "frame_b", "u_a", "v_a", "u_b", "v_b"];
    let mut csv_rows = Vec::new();
    for r in rows {
        let seen = match r.seen {
            Some(true) => "1",
            Some(false) => "0",
            None => "",
        };
        let ex = [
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
        csv_rows.push((ex.into_iter().chain(px).collect(), r.model.clone()));
    }
    crate::metrics::to_csv(&csv_rows, &extra)
}

/// One group's headline: the model's median pixel and 3D error and fraction closer, each with
/// chance's on the same rows (a random pixel on B's object) and the truth's.
pub fn headline(group: &str, rows: &[&KeypointRow], model: &crate::metrics::Summary) -> String {
    let chance_px = crate::metrics::median(rows.iter().map(|r| r.chance.pixel_match_error_l2_masked));
    let chance_3d = crate::metrics::median(rows.iter().map(|r| r.chance.norm_diff_pred_3d_masked));
    let chance_closer = crate::metrics::median(rows.iter().map(|r| r.chance.fraction_pixels_closer_than_ground_truth_masked));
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
