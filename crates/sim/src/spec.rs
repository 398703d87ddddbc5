//! Typed inputs and outputs of a scan: [`ScanSpec`], [`SceneSummary`], [`SimError`],
//! [`Intrinsics`].

use crate::variation::{Split, Variation};
use don_vocab::Object;
use serde::{Deserialize, Serialize};

/// Everything that defines one scanned scene. The same spec gives byte-identical files.
///
/// Field defaults ([`ScanSpec::default`]) suit a 2-core CPU: 300 frames at 640×480.
/// With `#[serde(default)]`, a partial JSON/TOML table fills the rest from the defaults.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct ScanSpec {
    /// Objects of the library (the vocabulary's, serialised by name: `["mug_2", "shoe_0"]`).
    /// One may repeat (two copies of one object).
    pub objects: Vec<Object>,
    /// Frames in the scan (the paper records ~2100 at 30 Hz; a downsample stage thins them).
    pub frames: usize,
    /// Image width in pixels; intrinsics scale from the 640×480 Carmine calibration.
    pub width: u32,
    /// Image height in pixels.
    pub height: u32,
    /// Randomness of this scene (placement, settling, trajectory, lighting, sensor noise).
    /// The caller derives it from the pipeline seed and the scene index.
    pub seed: u64,
    /// Scene index, recorded in `gt/meta.json` (the folder name is the caller's business).
    pub scene_index: u64,
    /// Magnitude of the translation error of the *recorded* camera extrinsic (metres).
    pub extrinsic_error_m: f64,
    /// Magnitude of the rotation error of the recorded camera extrinsic (degrees).
    pub extrinsic_error_deg: f64,
    /// Seed of the calibration error's direction. A miscalibration belongs to the rig, not the
    /// scene: pass the same value (e.g. the pipeline seed) for every scene of one rig.
    pub calibration_seed: u64,
    /// Sensor model on (noise, holes, quantization) or off (depth = truth rounded to mm, still
    /// range-limited).
    pub depth_noise: bool,
    /// Closest depth the sensor reports (metres); nearer reads 0.
    pub depth_min_m: f64,
    /// Farthest depth the sensor reports (metres); farther reads 0.
    pub depth_max_m: f64,
    /// Closest camera distance to the gaze point (metres).
    pub camera_distance_min_m: f64,
    /// Farthest camera distance to the gaze point (metres).
    pub camera_distance_max_m: f64,
    /// Lowest camera elevation above the table plane, seen from the gaze point (degrees).
    pub elevation_min_deg: f64,
    /// Highest camera elevation (degrees, ≤ 89).
    pub elevation_max_deg: f64,
    /// Total azimuth span of the viewpoints around the objects, centred on the robot's side
    /// (degrees, ≤ 360).
    pub azimuth_span_deg: f64,
    /// Largest roll of the camera about its optical axis (degrees); rolls follow a random walk
    /// within ±this.
    pub roll_max_deg: f64,
    /// IK viewpoints the planner tries (0: automatic, frames/10 clamped to 12..=40). Roughly a
    /// third to a half are reachable without collision for the default ranges; the rest are
    /// skipped.
    pub waypoints: usize,
    /// World x, y (metres) of the centre of the placement disc on the table.
    pub workspace_center: [f64; 2],
    /// Radius of the placement disc (metres).
    pub placement_radius_m: f64,
    /// Extra procedurally generated distractor objects (class "clutter") added to the scene.
    pub clutter: usize,
    /// Lighting variation: 0 = the same lights every scene, 1 = the default range (spread of
    /// the light rigs under [`Variation::Lab`], of each scene's lights under `None`).
    pub lighting_variation: f64,
    /// Variation between scenes as between days in a lab: table cover, things at the table's
    /// edges, light rig, camera exposure and white balance ([`crate::variation`]). `None` is
    /// collect v1's constant world.
    pub variation: Variation,
    /// The catalogue entries this scene draws from: held-out days never show what a training
    /// day can ([`Split::of_scene`] gives the default by scene index).
    pub variation_split: Split,
    /// Gaze-constrained planning: every frame sees the objects ([`crate::scan::plan_in_view`]);
    /// false: collect v1's joint-space spline ([`crate::scan::plan_joint_spline`]).
    pub keep_in_view: bool,
    /// Longest simulated settling time after the drop (seconds); settling stops earlier once
    /// everything is at rest.
    pub settle_seconds: f64,
    /// Where the objects lie at the start instead of a random drop
    /// ([`crate::world::World::object_configuration`]: e.g. where the robot put them after the
    /// previous scene). Left out of `gt/meta.json` when unset, so other scenes' files keep their bytes.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub start_configuration: Option<Vec<f64>>,
}

impl Default for ScanSpec {
    fn default() -> Self {
        ScanSpec {
            objects: vec![Object::Caterpillar],
            frames: 300,
            width: 640,
            height: 480,
            seed: 0,
            scene_index: 0,
            extrinsic_error_m: 0.0,
            extrinsic_error_deg: 0.0,
            calibration_seed: 0,
            depth_noise: true,
            depth_min_m: 0.35,
            depth_max_m: 1.4,
            camera_distance_min_m: 0.45,
            camera_distance_max_m: 0.75,
            elevation_min_deg: 30.0,
            elevation_max_deg: 80.0,
            azimuth_span_deg: 200.0,
            roll_max_deg: 90.0,
            waypoints: 0,
            workspace_center: [0.62, 0.0],
            placement_radius_m: 0.1,
            clutter: 0,
            lighting_variation: 1.0,
            variation: Variation::Lab,
            variation_split: Split::Train,
            keep_in_view: true,
            settle_seconds: 3.0,
            start_configuration: None,
        }
    }
}

impl ScanSpec {
    /// A default spec for these objects.
    pub fn new(objects: &[Object]) -> Self {
        ScanSpec { objects: objects.to_vec(), ..Default::default() }
    }

    /// Scene `scene_index` of `objects` at 320×240, seeded by its index alone (the day of
    /// its split): the scenes the hand and the views are probed in outside a pipeline (the
    /// examples, the grasp tests), which a grasp stage's scenes (seeded from the pipeline)
    /// are not.
    pub fn probe(objects: &[Object], scene_index: u64) -> Self {
        ScanSpec {
            width: 320,
            height: 240,
            seed: scene_index * 7919,
            scene_index,
            variation_split: Split::of_scene(scene_index),
            ..ScanSpec::new(objects)
        }
    }

    /// Waypoint count the planner will try.
    pub fn waypoint_count(&self) -> usize {
        if self.waypoints > 0 { self.waypoints } else { (self.frames / 10).clamp(12, 40) }
    }

    /// Collect v1's scene: constant world, joint-space path.
    pub fn is_v1(&self) -> bool {
        self.variation == Variation::None && !self.keep_in_view
    }

    /// Intrinsics of this spec's resolution.
    pub fn intrinsics(&self) -> Intrinsics {
        Intrinsics::carmine_640x480().scaled(self.width, self.height)
    }
}

/// The camera model is geometry's (pixel centres at integer coordinates,
/// top-left pixel (0, 0)); the sensor is the Carmine 1.09, scaled to the
/// spec's resolution.
pub use don_geometry::camera::Intrinsics;

/// One placed object, as in `objects.json`.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct ObjectEntry {
    pub id: u32,
    pub name: String,
    pub class: String,
}

/// What [`crate::scan_scene`] did. Deterministic (no timings), so it may go into artifacts.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct SceneSummary {
    pub scene_index: u64,
    pub frames: usize,
    pub width: u32,
    pub height: u32,
    pub objects: Vec<ObjectEntry>,
    /// Rigid links of all objects (rows of `gt/links.json`).
    pub links: usize,
    /// IK waypoints tried, reached (and collision free), skipped.
    pub waypoints_planned: usize,
    pub waypoints_reached: usize,
    pub waypoints_skipped: usize,
    /// Drops that had to be repeated because an object left the table.
    pub drop_retries: usize,
    /// Length of the camera path over the scan (metres).
    pub camera_path_m: f64,
    /// Frames whose arm configuration came closer than the safety margin to the table or an
    /// object (0 unless interpolation could not avoid it).
    pub frames_near_contact: usize,
    /// Mean fraction of pixels with a depth reading (noisy depth).
    pub valid_depth_fraction: f64,
    /// Mean fraction of pixels covered by objects.
    pub object_pixel_fraction: f64,
}

/// A spec that cannot be scanned, with a message a user can act on.
#[derive(Debug, Clone, PartialEq)]
pub enum SimError {
    NoObjects,
    ZeroFrames,
    BadResolution { width: u32, height: u32 },
    InvalidParam { name: &'static str, message: String },
    UnreachableWorkspace(String),
    NoReachableViewpoints { planned: usize, reached: usize },
    ObjectsLeftTable { tries: usize },
}

impl std::fmt::Display for SimError {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            SimError::NoObjects => {
                write!(f, "a scene needs at least one object (see the object list)")
            }
            SimError::ZeroFrames => write!(f, "frames must be at least 1 (got 0)"),
            SimError::BadResolution { width, height } => write!(
                f,
                "image size {width}x{height} is not usable: width and height must be 16..=4096"
            ),
            SimError::InvalidParam { name, message } => write!(f, "parameter {name}: {message}"),
            SimError::UnreachableWorkspace(m) => write!(f, "unreachable workspace: {m}"),
            SimError::NoReachableViewpoints { planned, reached } => write!(
                f,
                "unreachable workspace: only {reached} of {planned} camera viewpoints are reachable \
                 without collision (need 2; move workspace_center closer to the robot or widen the \
                 camera distance/elevation ranges)"
            ),
            SimError::ObjectsLeftTable { tries } => write!(
                f,
                "objects kept leaving the table after {tries} drops; enlarge placement_radius_m or \
                 use fewer objects"
            ),
        }
    }
}

impl std::error::Error for SimError {}
