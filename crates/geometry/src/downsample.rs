//! Pose-diversity downsampling (paper, Appendix B: keep a frame only if its
//! pose differs enough from the frames already kept).

use crate::camera::{Pose, rotation_angle, translation_distance};
use serde::{Deserialize, Serialize};

/// Thresholds of [`downsample_poses`].
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct DownsampleParams {
    /// Metres between camera centres (paper: 5 cm).
    pub min_translation: f64,
    /// Degrees of relative rotation (paper: 10°).
    pub min_rotation_deg: f64,
}

impl Default for DownsampleParams {
    fn default() -> Self {
        DownsampleParams { min_translation: 0.05, min_rotation_deg: 10.0 }
    }
}

/// Indices of the frames kept, in order. Greedy in frame order: the first
/// frame is kept; a later frame is kept iff, for *every* frame kept so far,
/// its camera centre is at least `min_translation` away **or** its rotation
/// differs by at least `min_rotation_deg`. (A frame close in both respects
/// to any kept frame is dropped.) O(n · kept).
pub fn downsample_poses(poses: &[Pose], params: &DownsampleParams) -> Vec<usize> {
    let min_rot = params.min_rotation_deg.to_radians();
    let mut kept: Vec<usize> = Vec::new();
    for (i, p) in poses.iter().enumerate() {
        let novel = kept.iter().all(|&j| {
            let q = &poses[j];
            translation_distance(p, q) >= params.min_translation || rotation_angle(p, q) >= min_rot
        });
        if novel {
            kept.push(i);
        }
    }
    kept
}
