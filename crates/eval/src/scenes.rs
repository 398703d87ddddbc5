//! The held-out scenes evaluation reads, shared by the `evaluate` stage's modes ([`crate::heldout`])
//! and its keypoint lookups ([`crate::keypoints`]), so neither imports the other for them.

use don_dataset::scene::Scene;
use don_dataset::truth::{FrameTruth, SceneTruth};

/// One held-out scene with its ground truth.
pub struct HeldOut {
    pub index: u64,
    pub scene: Scene,
    pub truth: SceneTruth,
}

/// The camera-frame point of pixel `px` at B's true depth (None without depth).
pub(crate) fn camera_point(
    tb: &FrameTruth,
    k: &don_geometry::camera::Intrinsics,
    px: u32,
) -> Option<[f64; 3]> {
    let z = tb.depth.data[px as usize] as f64;
    (z > 0.0).then(|| {
        let q = k.backproject((px % k.width) as f64, (px / k.width) as f64, z);
        [q.x, q.y, q.z]
    })
}
