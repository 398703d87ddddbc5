//! Autonomous rearrangement between scenes (the paper's video, issue 14 item 8): instead of a
//! fresh random drop, the robot moves what lies on the table with the grasp planner. From the
//! pre-set views it picks a random point of the cloud above the table, plans a grasp there
//! ([`crate::plan_grasp`], the trials' planner), lifts, carries the object to a random spot of
//! the placement disc turned by a random yaw, and lets go. The planner sees the views only;
//! the simulator's truth decides nothing but whether the object is still on the table.

use crate::{DepthView, PlanParams, fuse, plan_grasp};
use don_sim::ScanSpec;
use don_sim::trial::{TrialWorld, ViewPreset};
use nalgebra::{Isometry3, Point3, Translation3, UnitQuaternion, Vector3};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use serde::Serialize;

/// Grasp attempts before the robot gives up and the scene starts from a random drop.
pub const ATTEMPTS: usize = 5;

/// How one rearrangement went (collect's `rearrangement.json`, one per scene after the first).
#[derive(Clone, Debug, Serialize)]
pub struct Rearranged {
    pub scene: u64,
    /// Grasps executed (planned ones; points without a plan are drawn again, at most 20).
    pub attempts: usize,
    /// The object was held, carried and let go on the table.
    pub moved: bool,
    /// How far the grasped object's root moved (metres; 0 when not moved).
    pub moved_m: f64,
    /// No attempt succeeded: the scene starts from a random drop instead.
    pub dropped_instead: bool,
    #[serde(skip)]
    pub configuration: Vec<f64>,
}

/// Where the objects of `spec` (a spec without `start_configuration`) lie after the robot has
/// rearranged them from `from`
/// ([`don_sim::world::World::object_configuration`]); randomness from `spec.seed`.
pub fn rearrange(spec: &ScanSpec, from: &[f64]) -> anyhow::Result<Rearranged> {
    let mut rng =
        ChaCha8Rng::seed_from_u64(don_sim::world::World::seed_mix(spec.seed, "rearrange"));
    let mut trial = TrialWorld {
        world: don_sim::world::World::with_objects_and_hand(spec)?,
        spec: spec.clone(),
    };
    trial.world.set_object_configuration(from)?;
    trial.world.park_hand();
    let start = trial.world.state();
    let center = Point3::new(spec.workspace_center[0], spec.workspace_center[1], 0.0);
    let (seen, _) = trial.observe(&ViewPreset::default().viewpoints(spec.workspace_center))?;
    let views: Vec<DepthView> = seen.iter().map(crate::trials::depth_view).collect();
    let cloud = fuse(&views, &center, 0.5, 0.4, 0.004);
    // what the robot knows: the table plane (points a centimetre above it are things on it)
    // and where it put things (the placement disc, not the table's edges)
    let reach = spec.placement_radius_m + 0.1;
    let above: Vec<Point3<f64>> = cloud
        .points
        .iter()
        .filter(|p| p.z > 0.01 && (p.x - center.x).hypot(p.y - center.y) <= reach)
        .copied()
        .collect();
    let (gripper, params) = (crate::trials::simulated_gripper(), PlanParams::default());
    let mut out = Rearranged {
        scene: spec.scene_index,
        attempts: 0,
        moved: false,
        moved_m: 0.0,
        dropped_instead: false,
        configuration: Vec::new(),
    };
    for _ in 0..20 {
        if above.is_empty() || out.attempts == ATTEMPTS {
            break;
        }
        let point = above[rng.random_range(0..above.len())];
        let Some(grasp) = plan_grasp(&cloud, &point, &gripper, &params, &mut rng) else { continue };
        out.attempts += 1;
        trial.world.restore(&start);
        let before = trial.world.link_poses();
        let outcome = trial.world.execute_grasp(&grasp.tcp, grasp.opening_m, 1);
        if !outcome.pinched || outcome.rise_m < 0.5 * don_sim::hand::LIFT_M {
            continue;
        }
        // carry: to a random spot of the placement disc, turned about the vertical
        let held = trial.world.hand_target();
        let (a, r) = (
            rng.random_range(0.0..std::f64::consts::TAU),
            spec.placement_radius_m * rng.random::<f64>().sqrt(),
        );
        let yaw = UnitQuaternion::from_axis_angle(
            &Vector3::z_axis(),
            rng.random_range(-std::f64::consts::PI..std::f64::consts::PI),
        );
        let shift =
            Vector3::new(center.x + r * a.cos() - point.x, center.y + r * a.sin() - point.y, 0.0);
        let to = Isometry3::from_parts(
            Translation3::from(held.translation.vector + shift),
            yaw * held.rotation,
        );
        trial.world.carry_hand(&to, 1.5);
        trial.world.release_hand(0.5);
        trial.world.park_hand();
        trial.world.settle(spec.settle_seconds);
        if trial.world.objects_on_table(spec) {
            let after = trial.world.link_poses();
            out.moved_m = before
                .iter()
                .zip(&after)
                .map(|(b, a)| (a.translation.vector - b.translation.vector).norm())
                .fold(0.0, f64::max);
            out.moved = true;
            out.configuration = trial.world.object_configuration();
            return Ok(out);
        }
    }
    // the robot could not move it: a fresh random drop, as without rearranging
    out.dropped_instead = true;
    out.configuration = don_sim::scan::settled_configuration(spec)?;
    Ok(out)
}

/// The specs of consecutive scenes, each after the first starting where the robot left the
/// objects of the one before; the reports, one per rearranged scene.
pub fn chain(
    specs: &[ScanSpec],
    progress: &mut dyn FnMut(usize, usize),
) -> anyhow::Result<(Vec<ScanSpec>, Vec<Rearranged>)> {
    let mut out: Vec<ScanSpec> = Vec::with_capacity(specs.len());
    let mut reports = Vec::new();
    for (i, spec) in specs.iter().enumerate() {
        let mut spec = spec.clone();
        if let Some(before) = out.last() {
            let from = don_sim::scan::settled_configuration(before)?;
            let r = rearrange(&spec, &from)?;
            spec.start_configuration = Some(r.configuration.clone());
            reports.push(r);
        }
        out.push(spec);
        progress(i + 1, specs.len());
    }
    Ok((out, reports))
}
