//! One grasp trial's world (paper Appendix C): the spec's objects dropped and settled in a world
//! with the grasping hand, observed by the wrist camera from a handful of pre-set viewpoints.
//!
//! What the robot sees ([`Observation`]: RGB with the day's camera response, sensor depth, the
//! forward-kinematics pose with the *recorded* extrinsic) is kept apart from what only scoring
//! may use ([`ViewTruth`]: object ids per pixel, the true pose), so a planner handed the
//! observations cannot see the truth.

use crate::ik;
use crate::render::{RenderedFrame, Renderer};
use crate::scan::Viewpoint;
use crate::sensor::SensorModel;
use crate::spec::{Intrinsics, ScanSpec};
use crate::world::{Q_REST, World, recorded_flange_from_camera};
use nalgebra::{Isometry3, Vector3};
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;

/// One view as the robot records it.
#[derive(Clone, Debug)]
pub struct Observation {
    pub k: Intrinsics,
    /// Camera-to-world (OpenCV axes): FK × the recorded extrinsic.
    pub camera_to_world: Isometry3<f64>,
    /// 8-bit RGB, rows top first.
    pub rgb: Vec<u8>,
    /// Sensor depth in millimetres (0 = no reading).
    pub depth_mm: Vec<u16>,
}

/// The simulator's truth of the same view (for scoring only).
#[derive(Clone, Debug)]
pub struct ViewTruth {
    pub camera_to_world: Isometry3<f64>,
    /// Object id per pixel (0 = none).
    pub object: Vec<u16>,
}

/// The pre-set viewpoints of a trial: views from the robot's side at `elevation_deg`, 0.55 m
/// from a point 3 cm above the workspace centre, at `azimuths_deg` from the direction from the
/// workspace to the robot. Views the arm cannot reach are left out when observing (`cargo run
/// --release -p don-sim --example views` prints which and why).
#[derive(Clone, Debug, PartialEq)]
pub struct ViewPreset {
    pub azimuths_deg: Vec<f64>,
    pub elevation_deg: f64,
}

impl Default for ViewPreset {
    /// Four views at 55° elevation, ±17° and ±50° (grasp v1 on). The arm reaches the ±17° views
    /// rarely: a camera that close to its base looking away from it is out of its IK's reach.
    fn default() -> Self {
        ViewPreset { azimuths_deg: vec![-50.0, -17.0, 17.0, 50.0], elevation_deg: 55.0 }
    }
}

impl ViewPreset {
    pub fn viewpoints(&self, workspace_center: [f64; 2]) -> Vec<Viewpoint> {
        self.viewpoints_at(&Vector3::new(workspace_center[0], workspace_center[1], 0.03))
    }

    /// The same views aimed at `look` (world, metres): azimuths from the direction from `look`
    /// to the robot, 0.55 m from it (a second look at a point found in the first views).
    pub fn viewpoints_at(&self, look: &Vector3<f64>) -> Vec<Viewpoint> {
        let look = *look;
        let az0 = (-look.y).atan2(-look.x);
        self.azimuths_deg
            .iter()
            .map(|d| Viewpoint {
                look,
                az: az0 + d.to_radians(),
                el: self.elevation_deg.to_radians(),
                dist: 0.55,
                roll: 0.0,
            })
            .collect()
    }
}

/// A trial's world: the spec's objects at rest where they fell, the hand parked.
pub struct TrialWorld {
    pub world: World,
    pub spec: ScanSpec,
}

impl TrialWorld {
    /// Drops and settles the spec's objects (randomness from `spec.seed`, as a scan's).
    pub fn new(spec: &ScanSpec) -> anyhow::Result<TrialWorld> {
        crate::validate(spec)?;
        let mut world = World::with_objects_and_hand_of(spec, crate::hand::Hand::Compliant)?;
        let mut rng = ChaCha8Rng::seed_from_u64(World::seed_mix(spec.seed, "scene"));
        world.drop_and_settle(spec, &mut rng)?;
        Ok(TrialWorld { world, spec: spec.clone() })
    }

    /// Moves the arm to each viewpoint it can reach without touching anything (IK) and records
    /// a view; viewpoints it cannot reach are left out.
    pub fn observe(
        &mut self,
        viewpoints: &[Viewpoint],
    ) -> anyhow::Result<(Vec<Observation>, Vec<ViewTruth>)> {
        let spec = &self.spec;
        let k = spec.intrinsics();
        let sensor = SensorModel::carmine(spec.depth_min_m, spec.depth_max_m, spec.depth_noise);
        let recorded = recorded_flange_from_camera(
            spec.extrinsic_error_m,
            spec.extrinsic_error_deg,
            spec.calibration_seed,
        );
        let response = self.world.day.as_ref().map(|d| d.camera.tables());
        let model = self.world.data.model().clone();
        let geom_body: Vec<usize> = model.geom_bodyid().iter().map(|&b| b as usize).collect();
        let mut renderer = Renderer::new(&model, spec.width, spec.height)?;
        let mut frame = RenderedFrame::default();
        let (mut seen, mut truth) = (Vec::new(), Vec::new());
        let rest = self.world.arm();
        for (i, vp) in viewpoints.iter().enumerate() {
            let Some(sol) = ik::solve(
                &mut self.world,
                &vp.pose(),
                Q_REST,
                4,
                World::seed_mix(spec.seed, &format!("view-ik/{i}")),
            ) else {
                continue;
            };
            self.world.set_arm(&sol.q);
            if !self.world.arm_clear() {
                continue;
            }
            let pose = self.world.camera_pose();
            renderer.render(&mut self.world.data, &pose, &k, true, &mut frame)?;
            let mut depth_mm = Vec::new();
            sensor.apply(
                &frame.depth,
                &frame.rgb,
                &k,
                World::seed_mix(spec.seed, "sensor") ^ (i as u64) << 20,
                &mut depth_mm,
            );
            let mut rgb = frame.rgb.clone();
            if let Some(t) = &response {
                crate::variation::apply_tables(t, &mut rgb);
            }
            let object = frame
                .geom
                .iter()
                .map(|&g| if g >= 0 { self.world.body_object[geom_body[g as usize]] } else { 0 })
                .collect();
            seen.push(Observation {
                k,
                camera_to_world: self.world.flange_pose() * recorded,
                rgb,
                depth_mm,
            });
            truth.push(ViewTruth { camera_to_world: pose, object });
        }
        self.world.set_arm(&rest);
        Ok((seen, truth))
    }

    /// Whether a pinch can reach object `k`'s `keypoint` at all, decided from the scene's
    /// geometry as it settled, before any grasp (None: no such keypoint). Unreachable: the
    /// point's surface faces the table so closely that no pad fits against it: along its
    /// outward normal the table lies nearer than a pad is thick ([`PAD_THICKNESS_M`]; a mug
    /// lying on its side on its handle puts the handle's outermost point 4–6 mm above the table,
    /// facing 30° down). The views, the planner and the outcome play no part.
    pub fn target_reachable(&mut self, k: usize, keypoint: don_vocab::Keypoint) -> Option<bool> {
        let (p, n, _) = self.world.keypoint_in_world(k, keypoint)?;
        let to_table = if n.z < -1e-6 { (p.z - TABLE_Z) / -n.z } else { f64::INFINITY };
        Some(to_table >= PAD_THICKNESS_M)
    }
}

/// The table's height in trial worlds (metres).
const TABLE_Z: f64 = 0.0;
/// A pad's thickness, backing and rubber (metres).
pub const PAD_THICKNESS_M: f64 = 2.0 * crate::hand::PAD_HALF[0];
