//! Choosing image pairs: within a scene, B must differ from A in camera
//! pose by more than a translation or a rotation threshold (authors: 0.2 m
//! or 20°), so the pair teaches viewpoint invariance; across scenes and
//! objects, [`draw_pair`] picks the scenes each comparison type needs.

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

use anyhow::Result;
use don_geometry::camera::{Pose, rotation_angle, translation_distance};
use don_vocab::Comparison;

use crate::correspond::{Match, MatchParams, PixelSet, View, find_matches};
use crate::layering::layer_matches;
use crate::pools::{Overlay, Pair};
use crate::rng::SplitMix64;
use crate::scene::{Scene, names, read_json, read_mask, read_rendered_depth};

#[derive(Debug, Clone, Copy)]
pub struct PairParams {
    pub min_translation_m: f64,
    pub min_rotation_deg: f64,
}

impl Default for PairParams {
    fn default() -> Self {
        PairParams { min_translation_m: 0.2, min_rotation_deg: 20.0 }
    }
}

/// Whether two camera poses differ enough to be a training pair.
pub fn differ_enough(a: &Pose, b: &Pose, p: &PairParams) -> bool {
    translation_distance(a, b) > p.min_translation_m
        || rotation_angle(a, b).to_degrees() > p.min_rotation_deg
}

/// A random pair (a, b) of the given frames whose poses differ enough, if any
/// exists among a few draws of a.
pub fn pick_pair(
    frames: &[usize],
    poses: &[Pose],
    p: &PairParams,
    rng: &mut SplitMix64,
) -> Option<(usize, usize)> {
    if frames.len() < 2 {
        return None;
    }
    for _ in 0..16 {
        let a = frames[rng.below(frames.len())];
        let candidates: Vec<usize> = frames
            .iter()
            .copied()
            .filter(|&b| b != a && differ_enough(&poses[a], &poses[b], p))
            .collect();
        if !candidates.is_empty() {
            return Some((a, candidates[rng.below(candidates.len())]));
        }
    }
    None
}

/// One scene as pairs are drawn from it: its scan, the frames downsample
/// kept, and the folders of its rendered depth (fuse) and masks (mask).
pub struct SceneData {
    pub index: u64,
    pub scene: Scene,
    pub kept: Vec<usize>,
    /// The scene's folder in the fuse artifact (`rendered_images/`).
    pub fused: PathBuf,
    /// The scene's folder in the mask artifact (`image_masks/`).
    pub masks: PathBuf,
    /// Object names, in the scene's order.
    pub objects: Vec<String>,
}

impl SceneData {
    /// Scene `index` from the artifacts of collect (`scans`), fuse, mask and
    /// downsample (their root folders); nothing under `gt/` is read.
    pub fn open(
        index: u64,
        scans: &Path,
        fuse: &Path,
        mask: &Path,
        downsample: &Path,
    ) -> Result<SceneData> {
        let rel = names::scene_dir(index);
        let scene = Scene::open(scans.join(&rel))?;
        let kept: Vec<usize> = read_json(&downsample.join(&rel).join(names::KEPT_FRAMES))?;
        let objects = scene.objects.iter().map(|o| o.name.clone()).collect();
        Ok(SceneData {
            index,
            scene,
            kept,
            fused: fuse.join(&rel),
            masks: mask.join(&rel),
            objects,
        })
    }

    /// The matches of frames `fa`, `fb`, drawn on mask A (`on_mask`) or over
    /// the whole image, through the rendered depth and the recorded poses.
    pub fn matches(
        &self,
        fa: usize,
        fb: usize,
        on_mask: bool,
        params: &MatchParams,
        rng: &mut SplitMix64,
    ) -> Result<Vec<Match>> {
        let cam = &self.scene.camera;
        let (da, db) =
            (read_rendered_depth(&self.fused, fa)?, read_rendered_depth(&self.fused, fb)?);
        let from = if on_mask {
            PixelSet::from_mask(&read_mask(&self.masks, fa)?, |m| m > 0)
        } else {
            PixelSet::whole(cam.width, cam.height)
        };
        let va = View { k: cam, camera_to_world: &self.scene.poses[fa], depth: &da };
        let vb = View { k: cam, camera_to_world: &self.scene.poses[fb], depth: &db };
        Ok(find_matches(va, vb, &from, params, rng))
    }
}

/// The matches of a pair with matches, drawn on mask A (`on_mask`) or over
/// the whole image; for a synthetic pair, the base's that the overlay leaves
/// visible, then the overlay's (its `base_matches` set), drawn on the
/// overlay's mask since only its object is pasted.
pub fn pair_matches(
    pair: &mut Pair,
    scenes: &BTreeMap<u64, &SceneData>,
    on_mask: bool,
    params: &MatchParams,
    rng: &mut SplitMix64,
) -> Result<Vec<Match>> {
    let mut matches =
        scenes[&pair.scene_a].matches(pair.frame_a, pair.frame_b, on_mask, params, rng)?;
    if let Some(o) = &mut pair.overlay {
        let top = scenes[&o.scene];
        let on_top = top.matches(o.frame_a, o.frame_b, true, params, rng)?;
        let (layered, from_base) = layer_matches(
            &matches,
            &on_top,
            &read_mask(&top.masks, o.frame_a)?,
            &read_mask(&top.masks, o.frame_b)?,
        );
        o.base_matches = from_base;
        matches = layered;
    }
    Ok(matches)
}

/// A pair of `comparison`'s pool: which scenes and frames (no matches yet);
/// `None` when the scenes do not fit the type ([`Comparison::needs`] says
/// what it needs).
pub fn draw_pair(
    comparison: Comparison,
    data: &[SceneData],
    thresholds: &PairParams,
    rng: &mut SplitMix64,
) -> Option<Pair> {
    let single: Vec<&SceneData> = data.iter().filter(|s| s.objects.len() == 1).collect();
    let pick = |v: &[&SceneData], rng: &mut SplitMix64| -> Option<usize> {
        (!v.is_empty()).then(|| rng.below(v.len()))
    };
    let frame = |s: &SceneData, rng: &mut SplitMix64| s.kept[rng.below(s.kept.len())];
    let within = |s: &SceneData, rng: &mut SplitMix64| -> Option<Pair> {
        let (a, b) = pick_pair(&s.kept, &s.scene.poses, thresholds, rng)?;
        Some(Pair {
            scene_a: s.index,
            frame_a: a,
            scene_b: s.index,
            frame_b: b,
            matches: 0,
            overlay: None,
        })
    };
    let across = |a: &SceneData, others: Vec<&SceneData>, rng: &mut SplitMix64| -> Option<Pair> {
        let b = others[pick(&others, rng)?];
        Some(Pair {
            scene_a: a.index,
            frame_a: frame(a, rng),
            scene_b: b.index,
            frame_b: frame(b, rng),
            matches: 0,
            overlay: None,
        })
    };
    match comparison {
        Comparison::SingleObjectWithinScene => within(single[pick(&single, rng)?], rng),
        Comparison::MultiObjectWithinScene => {
            let multi: Vec<&SceneData> = data.iter().filter(|s| s.objects.len() > 1).collect();
            within(multi[pick(&multi, rng)?], rng)
        }
        Comparison::SingleObjectAcrossScene => {
            let a = single[pick(&single, rng)?];
            across(
                a,
                single
                    .iter()
                    .copied()
                    .filter(|s| s.index != a.index && s.objects == a.objects)
                    .collect(),
                rng,
            )
        }
        Comparison::DifferentObject => {
            let a = single[pick(&single, rng)?];
            across(a, single.iter().copied().filter(|s| s.objects != a.objects).collect(), rng)
        }
        Comparison::SyntheticMultiObject => {
            // The overlay comes from another object's scene where there is
            // one, else from another scene of the same object.
            let base = single[pick(&single, rng)?];
            let mut tops: Vec<&SceneData> =
                single.iter().copied().filter(|s| s.objects != base.objects).collect();
            if tops.is_empty() {
                tops = single.iter().copied().filter(|s| s.index != base.index).collect();
            }
            let top = tops[pick(&tops, rng)?];
            let (a, b) = pick_pair(&base.kept, &base.scene.poses, thresholds, rng)?;
            let (oa, ob) = pick_pair(&top.kept, &top.scene.poses, thresholds, rng)?;
            let overlay = Overlay { scene: top.index, frame_a: oa, frame_b: ob, base_matches: 0 };
            Some(Pair {
                scene_a: base.index,
                frame_a: a,
                scene_b: base.index,
                frame_b: b,
                matches: 0,
                overlay: Some(overlay),
            })
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::scene::ObjectEntry;
    use don_geometry::camera::Intrinsics;
    use nalgebra::Isometry3;

    /// Scene `index` showing `objects`, four frames 0.3 m apart (every pair differs enough).
    fn scene(index: u64, objects: &[&str]) -> SceneData {
        let poses = (0..4).map(|i| Isometry3::translation(0.3 * i as f64, 0.0, 0.0)).collect();
        let entries = objects
            .iter()
            .enumerate()
            .map(|(i, n)| ObjectEntry {
                id: i as u32 + 1,
                name: n.to_string(),
                class: String::new(),
            })
            .collect();
        let scene = Scene {
            root: PathBuf::new(),
            camera: Intrinsics::carmine_640x480(),
            depth_scale: 0.001,
            poses,
            objects: entries,
        };
        SceneData {
            index,
            scene,
            kept: vec![0, 1, 2, 3],
            fused: PathBuf::new(),
            masks: PathBuf::new(),
            objects: objects.iter().map(|s| s.to_string()).collect(),
        }
    }

    fn draws(c: Comparison, data: &[SceneData]) -> Vec<Option<Pair>> {
        (0..40)
            .map(|i| draw_pair(c, data, &PairParams::default(), &mut SplitMix64::new(i)))
            .collect()
    }

    #[test]
    fn each_comparison_type_draws_the_scenes_it_names() {
        let data = [
            scene(0, &["mug_0"]),
            scene(1, &["mug_0"]),
            scene(2, &["shoe_0"]),
            scene(3, &["mug_0", "hat_0"]),
        ];
        let objects = |i: u64| &data.iter().find(|s| s.index == i).unwrap().objects;
        for p in draws(Comparison::SingleObjectWithinScene, &data).into_iter().map(Option::unwrap) {
            assert!(p.scene_a == p.scene_b && p.scene_a != 3 && p.frame_a != p.frame_b, "{p:?}");
        }
        for p in draws(Comparison::MultiObjectWithinScene, &data).into_iter().map(Option::unwrap) {
            assert_eq!((p.scene_a, p.scene_b), (3, 3));
        }
        // The shoe has no second scene: a draw that starts there finds none.
        let across: Vec<Pair> =
            draws(Comparison::SingleObjectAcrossScene, &data).into_iter().flatten().collect();
        assert!(across.len() > 10, "{} of 40 across-scene draws", across.len());
        for p in across {
            assert!(
                p.scene_a != p.scene_b && objects(p.scene_a) == objects(p.scene_b) && p.scene_a < 2,
                "{p:?}"
            );
        }
        for p in draws(Comparison::DifferentObject, &data).into_iter().map(Option::unwrap) {
            assert!(
                objects(p.scene_a) != objects(p.scene_b) && p.scene_a != 3 && p.scene_b != 3,
                "{p:?}"
            );
        }
        for p in draws(Comparison::SyntheticMultiObject, &data).into_iter().map(Option::unwrap) {
            let o = p.overlay.clone().expect("an overlay");
            assert!(p.scene_a == p.scene_b && objects(o.scene) != objects(p.scene_a), "{p:?}");
        }
    }

    #[test]
    fn a_type_the_scenes_do_not_fit_draws_nothing() {
        let data = [scene(0, &["mug_0"]), scene(1, &["shoe_0"])];
        assert!(draws(Comparison::MultiObjectWithinScene, &data).iter().all(Option::is_none));
        assert!(draws(Comparison::SingleObjectAcrossScene, &data).iter().all(Option::is_none));
    }
}
