//! Measuring dense descriptors the way the paper does (§5.1, Figures 3–4),
//! with ground-truth correspondences from the simulator, beside chance, and
//! drawing the results.
//!
//! - [`metrics`]: for a true match (u_a, u_b), the best match û_b = argmin
//!   over B of the descriptor distance to d_a(u_a) (eq. 6), over the whole
//!   image and restricted to mask B; what a random pick scores on the same
//!   match (chance); per-match rows with the authors' column names;
//!   summaries (medians, fraction under normalised-pixel-error thresholds,
//!   area above the 3D-error CDF).
//! - [`heldout`]: the `evaluate` stage's work on held-out scenes: pairs,
//!   exact matches, model and chance rows, the files it writes, the headline.
//! - [`scenes`]: a held-out scene with its ground truth ([`scenes::HeldOut`]), what both
//!   of the above read.
//! - [`keypoints`]: the `keypoints` mode: named keypoints looked up across
//!   scenes and instances of a class, seen and unseen objects apart.
//! - [`figures`]: Figures 3b, 3c and 4 on `don-chart`, chance dashed in grey.
//! - [`suite`]: a suite's comparison of variants (figures and table).
//! - [`grasp`]: the grasp stage's per-method summary, its success chart with
//!   95% intervals, and a suite's comparison of grasp variants.
//!
//! Knows nothing about TOML, the cache, MuJoCo or tch: descriptors come in
//! as plain `f32` arrays, from a closure the caller gives.

pub mod descriptor_file;
pub mod figures;
pub mod grasp;
pub mod heldout;
pub mod keypoints;
pub mod metrics;
pub mod scenes;
pub mod suite;
