//! Scene data as the stages after `collect` see it, and the pixel
//! correspondences the paper's training is built on.
//!
//! - [`scene`]: read a scene folder (docs/scene-format.md): intrinsics,
//!   recorded poses, objects, RGB and depth frames; the names of the files
//!   fuse, mask and downsample add.
//! - [`correspond`]: matches between two frames by reprojecting pixels of A
//!   through A's depth and both camera poses into B, with field-of-view and
//!   occlusion checks (paper §3.1; authors' 3 mm tolerance), and non-matches
//!   per match on the object and on the background, never near the true match.
//! - [`layering`]: synthetic multi-object pairs: one pair's masked object
//!   pasted over another's images, occluded matches dropped.
//! - [`pairs`]: which frame pairs of a scene differ enough in pose.
//! - [`truth`]: the simulator's exact correspondences from `gt/`, for
//!   evaluation and tests only. Its readers take the `gt/` folder itself, so a
//!   stage can only reach them through the firewall of `don::kind::InputArtifact`.
//!
//! Knows nothing about TOML or the cache. Pixels are addressed by their
//! row-major index `v * width + u`; coordinates follow the scene format
//! (pixel centres at integers, OpenCV camera frame, camera_to_world poses).

pub mod correspond;
pub mod layering;
pub mod pairs;
pub mod pools;
pub mod rng;
pub mod scene;
pub mod truth;
