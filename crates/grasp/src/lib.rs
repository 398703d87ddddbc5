//! `don-grasp`: grasping a specified point with dense descriptors (paper §5.4, Appendix C), as
//! the robot does it: from a few RGBD views with their forward-kinematics poses, never from the
//! simulator's truth.
//!
//! * [`locate`]: the target descriptor's best match in each view (eq. 6, L2) among what the
//!   view shows of the [`SearchRegion`] (above the table, inside the workspace square), kept
//!   under a threshold (the authors' `threshold_norm_diff`); the best kept match, back-projected with
//!   the minimum valid depth in an 11×11 window around it and its view's pose, is the point to
//!   grasp. No match under the threshold in any view: not found. Or, declared
//!   (`MatchFusion::ViewsAgree`), the point of the fused cloud whose descriptors in the views
//!   that see it are nearest the target on average.
//! * [`cloud`]: the views' depth fused into one point cloud (voxel centroids) with normals
//!   (local principal axes, turned toward the cameras that saw them).
//! * [`plan`]: grasps sampled centred on the point (approach within a cone about straight
//!   down, any closing direction), pruned when the parallel gripper's palm or pads, at the
//!   opening the object needs, would sweep through the cloud or the table on the approach;
//!   the rest scored by antipodality (pad normals against surface normals at both contacts)
//!   less the contacts' distance from the point. The best is returned.
//!
//! * [`rearrange`]: between `collect`'s scenes, the robot moves the object with the same
//!   planner (pick at a random point of what it sees, lift, carry, let go) instead of a fresh
//!   random drop.
//! * [`trials`]: the `grasp` stage's work: trials in new simulated scenes with the
//!   descriptor, oracle and random targets handed to the same planner, scored by the truth;
//!   [`sheet`] draws each trial's contact sheet.
//!
//! Knows nothing of TOML or the cache. `locate`, `cloud` and `plan` know nothing of the
//! simulator either: views in, a grasp pose out.

pub mod cloud;
pub mod locate;
pub mod plan;
pub mod rearrange;
pub mod sheet;
pub mod trials;

pub use cloud::{DepthView, PointCloud, fuse};
pub use locate::{
    Located, SearchRegion, ViewMatch, best_match, locate, locate_across_views, locate_by,
};
pub use plan::{Grasp, Gripper, PlanParams, plan_grasp};
