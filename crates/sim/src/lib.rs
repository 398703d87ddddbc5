//! `don-sim`: the paper's data-collection rig in MuJoCo — a KUKA LBR iiwa 14–like arm with a
//! WSG 50–like gripper and a wrist-mounted Carmine-like RGBD camera scanning objects dropped on
//! a table — writing one scene folder per call in the format of `docs/scene-format.md`.
//!
//! # Design
//! * [`world`]: the rig and the scene's objects as generated MJCF, compiled from a MuJoCo
//!   virtual file system that also carries the procedural PNG textures ([`objects`],
//!   [`texture`], [`mesh`]). Objects drop at random poses and settle under physics
//!   ([`world::World::drop_and_settle`]); the arm is kinematic and physically a ghost (its
//!   contacts are detected with a 2 cm margin but never produce forces).
//! * [`variation`]: what changes between scenes as between days in a lab (table cover, things
//!   at the table's edges, light rig, camera exposure and white balance), drawn from finite
//!   catalogues whose held-out part no training scene draws from; `Variation::None` keeps
//!   collect v1's constant world.
//! * [`scan::plan`]: viewpoints spread over azimuth (sweeping up and down in elevation) at
//!   random distances, gazing at jittered points near the objects, with a random-walk roll
//!   about the optical axis. [`scan::plan_in_view`] (the default) moves the camera between
//!   successive viewpoints along paths that keep gazing at a look point, solving
//!   damped-least-squares IK on MuJoCo Jacobians ([`ik`]) per centimetre of motion, and checks
//!   clearance and that the objects stay in view at every step and every frame; viewpoints it
//!   cannot reach that way are approached without recording or skipped.
//!   [`scan::plan_joint_spline`] is collect v1's: IK per viewpoint and a Catmull–Rom
//!   joint-space spline through them, which can look away between distant waypoints.
//! * [`render`]: EGL offscreen rendering with an intrinsics-exact frustum; RGB, depth and a
//!   segmentation pass per frame. No anti-aliasing and no shadows (the speed choice, see that
//!   module).
//! * [`hand`]: the grasping hand of grasp worlds, a WSG 50–like parallel gripper on a
//!   free-floating wrist (its model, the MJCF the world is built with, in [`gripper`]; the
//!   measures the world, the variation and the hand share in [`rig`]); [`trial`]: a grasp
//!   trial's world and its views, the robot's ([`trial::Observation`]) apart from the truth's.
//!   Objects carry exact named keypoints ([`keypoints`]).
//! * [`sensor`]: structured-light noise, holes, quantization and range limits.
//! * [`scan::scan`] (= [`scan_scene`]): the frame loop. The calling thread renders (it owns the
//!   GL context); two worker threads apply the sensor model, build the ground-truth images and
//!   encode the PNGs (fdeflate "fastest"), fed through a bounded queue.
//!
//! # Invariants
//! * **Determinism**: files are a pure function of the [`ScanSpec`]: all randomness comes from
//!   `spec.seed` (scene) and `spec.calibration_seed` (rig), drawn in a fixed order; sensor noise
//!   is a counter-based hash of (seed, frame, pixel); no clock, no thread count enters. Object
//!   shapes and textures depend only on their names; catalogue entries only on their numbers.
//! * **v1**: a spec with `variation: None` and `keep_in_view: false` writes the bytes collect
//!   v1 wrote (`tests/legacy.rs` holds their digests).
//! * **Threads**: every [`scan_scene`] call builds its own model, data, GL context and renderer
//!   on the calling thread, so calls may run in parallel on different threads (e.g. a rayon
//!   pool sized by the caller). Only MJCF compilation is serialized (a global lock, ~0.1 s).
//! * **Poses**: `poses.json` is FK(flange) × *recorded* extrinsic (with the declared
//!   calibration error); `gt/poses.json` is the true camera pose (FK × true extrinsic, equal to
//!   the camera site); rendering uses the true pose. Camera frame = OpenCV; world z up with the
//!   table top at z = 0.
//! * **Ground truth**: gt depth, object ids and link ids come from the same render as the RGB
//!   (exact pixel-centre depth, 0.1 mm units); objects do not move during a scan, so one
//!   `gt/links.json` per scene holds for all frames. Edge things are scenery: id 0, never an
//!   object.

pub mod gripper;
pub mod hand;
pub mod ik;
pub mod mesh;
pub mod objects;
pub mod output;
pub mod render;
pub mod rig;
pub mod scan;
pub mod sensor;
pub mod spec;
pub mod texture;
pub mod trial;
pub mod variation;
pub mod world;

pub use mujoco_rs;
pub use objects::{Keypoint, ObjectInfo, keypoints, object_info};
pub use spec::{Intrinsics, ObjectEntry, ScanSpec, SceneSummary, SimError};
pub use variation::{Split, Variation};

use std::path::Path;

/// Checks a spec without building anything: known objects, frames ≥ 1, a usable resolution,
/// consistent ranges, and a workspace within the arm's reach.
pub fn validate(spec: &ScanSpec) -> Result<(), SimError> {
    let bad = |name: &'static str, message: String| Err(SimError::InvalidParam { name, message });
    if spec.objects.is_empty() && spec.clutter == 0 {
        return Err(SimError::NoObjects);
    }
    if spec.frames == 0 {
        return Err(SimError::ZeroFrames);
    }
    if !(16..=4096).contains(&spec.width) || !(16..=4096).contains(&spec.height) {
        return Err(SimError::BadResolution { width: spec.width, height: spec.height });
    }
    let finite = [
        spec.extrinsic_error_m,
        spec.extrinsic_error_deg,
        spec.depth_min_m,
        spec.depth_max_m,
        spec.camera_distance_min_m,
        spec.camera_distance_max_m,
        spec.elevation_min_deg,
        spec.elevation_max_deg,
        spec.azimuth_span_deg,
        spec.roll_max_deg,
        spec.workspace_center[0],
        spec.workspace_center[1],
        spec.placement_radius_m,
        spec.lighting_variation,
        spec.settle_seconds,
    ];
    if finite.iter().any(|v| !v.is_finite()) {
        return bad("spec", "all numbers must be finite".into());
    }
    if spec.extrinsic_error_m < 0.0 || spec.extrinsic_error_deg < 0.0 {
        return bad("extrinsic_error", "calibration error magnitudes must be ≥ 0".into());
    }
    if !(spec.depth_min_m > 0.0 && spec.depth_min_m < spec.depth_max_m) {
        return bad(
            "depth_min_m/depth_max_m",
            format!("need 0 < min < max, got {} and {}", spec.depth_min_m, spec.depth_max_m),
        );
    }
    if spec.depth_max_m > 6.5 {
        return bad("depth_max_m", "at most 6.5 m (uint16 millimetres)".into());
    }
    if !(spec.camera_distance_min_m > 0.1
        && spec.camera_distance_min_m <= spec.camera_distance_max_m)
    {
        return bad(
            "camera_distance_min_m/max_m",
            format!(
                "need 0.1 < min ≤ max, got {} and {}",
                spec.camera_distance_min_m, spec.camera_distance_max_m
            ),
        );
    }
    if !(0.0 <= spec.elevation_min_deg
        && spec.elevation_min_deg <= spec.elevation_max_deg
        && spec.elevation_max_deg <= 89.0)
    {
        return bad("elevation_min_deg/max_deg", "need 0 ≤ min ≤ max ≤ 89".into());
    }
    if !(0.0..=360.0).contains(&spec.azimuth_span_deg)
        || !(0.0..=180.0).contains(&spec.roll_max_deg)
    {
        return bad(
            "azimuth_span_deg/roll_max_deg",
            "need span in 0..=360 and roll in 0..=180".into(),
        );
    }
    if !(0.0..=0.3).contains(&spec.placement_radius_m) {
        return bad("placement_radius_m", "need 0..=0.3 m".into());
    }
    if !(0.0..=2.0).contains(&spec.lighting_variation) {
        return bad("lighting_variation", "need 0..=2".into());
    }
    if !(0.2..=30.0).contains(&spec.settle_seconds) {
        return bad("settle_seconds", "need 0.2..=30".into());
    }
    if spec.clutter > 30 || spec.objects.len() > 30 {
        return bad("objects/clutter", "at most 30 of each".into());
    }
    // Reach: the camera sits ≈ 0.1 m past the flange; the flange reaches ≤ 0.82 + 0.126 m from
    // the shoulder (J2 at z = 0.36). The closest camera position of the declared range must be
    // inside that sphere, and the table area must not overlap the robot base.
    let (cx, cy) = (spec.workspace_center[0], spec.workspace_center[1]);
    let horiz = (cx * cx + cy * cy).sqrt();
    if horiz < 0.3 {
        return Err(SimError::UnreachableWorkspace(format!(
            "workspace_center ({cx:.2}, {cy:.2}) is {horiz:.2} m from the robot base; objects must be ≥ 0.3 m away"
        )));
    }
    let shoulder =
        nalgebra::Vector3::new(0.0, 0.0, world::LINK_OFFSETS[0] + world::LINK_OFFSETS[1]);
    let reach: f64 = world::LINK_OFFSETS[2..].iter().sum::<f64>() + 0.1;
    let d = spec.camera_distance_min_m;
    let mut best = f64::INFINITY;
    for ei in 0..=8 {
        let el = (spec.elevation_min_deg
            + (spec.elevation_max_deg - spec.elevation_min_deg) * ei as f64 / 8.0)
            .to_radians();
        for ai in 0..=16 {
            let az0 = (-cy).atan2(-cx);
            let span = spec.azimuth_span_deg.to_radians();
            let az = az0 - span / 2.0 + span * ai as f64 / 16.0;
            let eye = nalgebra::Vector3::new(
                cx + d * el.cos() * az.cos(),
                cy + d * el.cos() * az.sin(),
                0.05 + d * el.sin(),
            );
            best = best.min((eye - shoulder).norm());
        }
    }
    if best > reach {
        return Err(SimError::UnreachableWorkspace(format!(
            "the nearest camera position ({:.2} m from the shoulder) is beyond the arm's reach ({reach:.2} m) for \
             workspace_center ({cx:.2}, {cy:.2}) and camera distance ≥ {d:.2} m",
            best
        )));
    }
    Ok(())
}

/// Scans one scene into `scene_dir` (created if missing): `images/`, `camera.json`,
/// `poses.json`, `objects.json`, `contact_sheet.png`, `gt/…` as in `docs/scene-format.md`.
/// `progress(done, total)` is called after every frame. Safe to call from several threads at
/// once (one scene per thread); the same spec gives byte-identical files.
pub fn scan_scene(
    spec: &ScanSpec,
    scene_dir: &Path,
    progress: &mut dyn FnMut(usize, usize),
) -> anyhow::Result<SceneSummary> {
    scan::scan(spec, scene_dir, progress)
}

/// Scans every spec into `dir(spec)` (created if missing), several scenes at once within
/// `threads`; `progress(done, total)` counts frames over all of them. Each scan renders on its
/// own thread and uses helper threads of its own for encoding, so the files do not depend on
/// `threads`.
pub fn scan_scenes(
    specs: &[ScanSpec],
    dir: &(dyn Fn(&ScanSpec) -> std::path::PathBuf + Sync),
    threads: usize,
    progress: &(dyn Fn(u64, u64) + Sync),
) -> anyhow::Result<Vec<SceneSummary>> {
    use rayon::prelude::*;
    use std::sync::atomic::{AtomicU64, Ordering};
    let total: u64 = specs.iter().map(|s| s.frames as u64).sum();
    let done = AtomicU64::new(0);
    let pool = rayon::ThreadPoolBuilder::new().num_threads(threads.max(1)).build()?;
    pool.install(|| {
        specs
            .par_iter()
            .map(|s| {
                let d = dir(s);
                std::fs::create_dir_all(&d)?;
                let mut last = 0usize;
                let summary = scan_scene(s, &d, &mut |n, _| {
                    let all =
                        done.fetch_add((n - last) as u64, Ordering::Relaxed) + (n - last) as u64;
                    last = n;
                    progress(all, total);
                })?;
                println!(
                    "scene {:06}: {} frames, {} of {} waypoints reached",
                    s.scene_index,
                    summary.frames,
                    summary.waypoints_reached,
                    summary.waypoints_planned
                );
                Ok(summary)
            })
            .collect()
    })
}
