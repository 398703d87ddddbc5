//! Choosing image pairs within a scene: B must differ from A in camera pose
//! by more than a translation or a rotation threshold (authors: 0.2 m or
//! 20°), so the pair teaches viewpoint invariance.

use crate::rng::SplitMix64;
use don_geometry::camera::{Pose, rotation_angle, translation_distance};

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
    translation_distance(a, b) > p.min_translation_m || rotation_angle(a, b).to_degrees() > p.min_rotation_deg
}

/// A random pair (a, b) of the given frames whose poses differ enough, if any
/// exists among a few draws of a.
pub fn pick_pair(frames: &[usize], poses: &[Pose], p: &PairParams, rng: &mut SplitMix64) -> Option<(usize, usize)> {
    if frames.len() < 2 {
        return None;
    }
    for _ in 0..16 {
        let a = frames[rng.below(frames.len())];
        let candidates: Vec<usize> = frames.iter().copied().filter(|&b| b != a && differ_enough(&poses[a], &poses[b], p)).collect();
        if !candidates.is_empty() {
            return Some((a, candidates[rng.below(candidates.len())]));
        }
    }
    None
}
