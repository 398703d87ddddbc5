//! `collect`: simulated robot scans of tabletop scenes (paper §4, App. A–B).
//!
//! Each scene `i` (indices `scene_offset .. scene_offset + scenes`) drops the
//! declared objects, lets them settle, and scans them with the wrist RGBD
//! camera along an IK trajectory; see `don-sim` for the rig and the sensor.
//! Scene randomness comes from the pipeline seed and the scene index only, so
//! scene 1003 is the same scene in every collect stage of a pipeline seed
//! (with `rearrange`, a scene after the first also depends on the scenes
//! before it: the robot moved the object there, `don_grasp::rearrange`).
//! Output: `scenes/NNNNNN/` per docs/scene-format.md, `summary.json`, and with
//! `rearrange` `rearrangement.json` (per moved scene: grasps tried, moved or
//! dropped instead, how far the object went).

use don::kind::{InputSlot, KindDef, Output, ParamError, Params};
use don::vocab::{Object, Variation, VariationSplit};

don::params! {
    pub struct CollectParams {
        /// Objects placed in every scene, by name: caterpillar (a non-rigid plush), plain_block (low texture), cereal_box (richly textured), mug_0..mug_5, shoe_0..shoe_5, hat_0..hat_5 (a name may repeat).
        pub objects: Vec<Object> = vec![Object::Caterpillar],
        /// Objects per scene, cycling (scene i uses entry i mod length); when set, `objects` is ignored. For datasets of several single-object scenes: [["mug_0"], ["shoe_0"], ["hat_0"]].
        pub scene_objects: Vec<Vec<Object>> = Vec::new(),
        /// Number of scenes (configurations) scanned.
        #[range(1, 10_000)]
        pub scenes: u64 = 4,
        /// Index of the first scene; held-out sets use a distinct range (e.g. 1000).
        #[range(0, 1_000_000)]
        pub scene_offset: u64 = 0,
        /// Frames per scan (the paper records ~2100; downsample thins them).
        #[range(1, 20_000)]
        pub frames_per_scene: u64 = 120,
        /// Image width in pixels; the Carmine intrinsics scale with it.
        #[range(64, 1280)]
        pub width: u32 = 320,
        /// Image height in pixels.
        #[range(48, 960)]
        pub height: u32 = 240,
        /// Translation error of the recorded camera extrinsic, metres (a miscalibrated rig).
        #[range(0, 0.1)]
        pub extrinsic_error_m: f64 = 0.0,
        /// Rotation error of the recorded camera extrinsic, degrees.
        #[range(0, 10)]
        pub extrinsic_error_deg: f64 = 0.0,
        /// Sensor noise, holes and quantization on (off: depth is truth rounded to mm).
        pub depth_noise: bool = true,
        /// Sensor range, metres: [closest, farthest]; outside reads 0.
        #[range(0.1, 6.5)]
        pub depth_range_m: (f64, f64) = (0.35, 1.4),
        /// Camera distance to the gaze point, metres: [min, max].
        #[range(0.15, 1.5)]
        pub camera_distance_m: (f64, f64) = (0.45, 0.75),
        /// Camera elevation above the table seen from the objects, degrees: [min, max].
        #[range(0, 89)]
        pub elevation_deg: (f64, f64) = (30.0, 80.0),
        /// Azimuth span of the viewpoints around the objects, degrees.
        #[range(0, 360)]
        pub azimuth_span_deg: f64 = 240.0,
        /// Largest roll about the optical axis, degrees.
        #[range(0, 180)]
        pub roll_max_deg: f64 = 90.0,
        /// IK waypoints of the trajectory (0: automatic).
        #[range(0, 1000)]
        pub waypoints: u64 = 0,
        /// Radius of the disc on the table where objects are dropped, metres.
        #[range(0, 0.3)]
        pub placement_radius_m: f64 = 0.1,
        /// Extra distractor objects per scene (clutter).
        #[range(0, 30)]
        pub clutter: u64 = 0,
        /// Lighting variation between scenes: 0 none, 1 the default range (the spread of the light rigs).
        #[range(0, 2)]
        pub lighting_variation: f64 = 1.0,
        /// Variation between scenes as between days in a lab: "lab" draws each scene's table cover (wood, laminate, cloth, paper, plain), 2–6 things at the table's edges (boxes, books, cables, a monitor on its stand, bottles; never objects, never masked), a light rig, and camera exposure (−0.5…+0.4 EV) and white balance; "none": collect v1's constant world (don_sim::variation has the ranges).
        pub variation: Variation = Variation::Lab,
        /// Which days a scene's cover, things and lights come from: "auto" (scene index ≥ 1000 held out), "train" or "heldout"; held-out days never show what a training day can.
        pub variation_split: VariationSplit = VariationSplit::Auto,
        /// Plan the scan so that every frame sees the objects (gaze-constrained); false: collect v1's joint-space path, which may look away.
        pub keep_in_view: bool = true,
        /// Scenes after the first start where the robot put the object (the paper's autonomous collection): from the grasp stage's pre-set views it grasps a random point of what it sees with the grasp planner, lifts, carries it to a random spot of the placement disc turned by a random yaw, and lets go; after 5 failed grasps the scene starts from a random drop (rearrangement.json says which). One object per scene. false: every scene a fresh random drop.
        pub rearrange: bool = false,
    }
}

impl Params for CollectParams {
    fn validate(&self) -> Result<(), ParamError> {
        let field = if self.scene_objects.is_empty() { "objects" } else { "scene_objects" };
        let lists: Vec<&Vec<Object>> = if self.scene_objects.is_empty() {
            vec![&self.objects]
        } else {
            self.scene_objects.iter().collect()
        };
        if lists.iter().any(|l| l.is_empty()) {
            return Err(ParamError::on(field, "a scene needs at least one object"));
        }
        if let Some((name, _)) =
            [("scenes", self.scenes), ("frames_per_scene", self.frames_per_scene)]
                .into_iter()
                .find(|(_, n)| *n == 0)
        {
            return Err(ParamError::on(name, "must be at least 1"));
        }
        if let Some((name, _)) = [("width", self.width), ("height", self.height)]
            .into_iter()
            .find(|(_, v)| !(16..=4096).contains(v))
        {
            return Err(ParamError::on(name, "must be within 16..=4096 pixels"));
        }
        if self.rearrange && (!self.scene_objects.is_empty() || self.objects.len() != 1) {
            return Err(ParamError::on(
                "rearrange",
                "the robot rearranges one object: declare exactly one in `objects` (and no scene_objects)",
            ));
        }
        let ranges = [
            ("depth_range_m", self.depth_range_m),
            ("camera_distance_m", self.camera_distance_m),
            ("elevation_deg", self.elevation_deg),
        ];
        if let Some((name, (lo, hi))) = ranges.into_iter().find(|(_, (lo, hi))| !(lo < hi)) {
            return Err(ParamError::on(
                name,
                format!("the first value must be below the second (got [{lo}, {hi}])"),
            ));
        }
        Ok(())
    }
}

static INPUTS: [InputSlot; 0] = [];

/// Per frame RGB, depth and gt/'s depth, object and link images as PNG: the
/// quickstart's scans hold 4.2 bytes per pixel (39 MB for 120 frames at
/// 320×240), taken as 4.5; a scene's contact sheet and JSON as 1 MB.
pub fn disk(
    p: &CollectParams,
    _inputs: &[(&str, &serde_json::Value)],
) -> Option<don::kind::MemoryNeed> {
    let frame = 4.5 * p.width as f64 * p.height as f64;
    let bytes = p.scenes as f64 * (p.frames_per_scene as f64 * frame + 1e6);
    Some(don::kind::MemoryNeed {
        bytes: bytes as u64,
        param: "scenes",
        what: format!(
            "{} scenes of {} frames at {}×{}",
            p.scenes, p.frames_per_scene, p.width, p.height
        ),
    })
}

pub fn kind() -> KindDef {
    // v6: `rearrange` plans its grasps with grasp v19's planner (the pads' 3 mm contact band);
    // scenes without it keep their bytes, so what was trained on them stays fresh by digest
    let def = KindDef::new::<CollectParams>(
        "collect",
        6,
        "Simulated robot scans: RGB, noisy depth, forward-kinematics camera poses; gt/ beside.",
        &INPUTS,
    )
    .with_disk(disk)
    .with_outputs(&[Output::Scenes, Output::Summary]);
    #[cfg(don_worker)]
    let def = def.with_run(run::run);
    def
}

#[cfg(don_worker)]
mod run {
    use super::CollectParams;
    use don::kind::{StageCtx, derive_seed};

    pub fn run(p: CollectParams, ctx: &mut StageCtx) -> anyhow::Result<()> {
        let specs: Vec<don_sim::ScanSpec> = (p.scene_offset..p.scene_offset + p.scenes)
            .map(|i| spec(&p, ctx.pipeline_seed(), i))
            .collect();
        for s in &specs {
            don_sim::validate(s).map_err(|e| anyhow::anyhow!("{e}"))?;
        }
        let progress = ctx.progress().clone();
        // each scene's start depends on the one before, so the moves come first, one by one
        let specs = if p.rearrange {
            let (specs, moves) = don_grasp::rearrange::chain(&specs, &mut |done, total| {
                progress.set(done as u64, total as u64, "rearranging")
            })?;
            std::fs::write(
                ctx.out_dir().join("rearrangement.json"),
                serde_json::to_vec_pretty(&moves)?,
            )?;
            specs
        } else {
            specs
        };
        let dir = |s: &don_sim::ScanSpec| {
            ctx.out_dir().join(don_dataset::scene::names::scene_dir(s.scene_index))
        };
        let summaries = don_sim::scan_scenes(&specs, &dir, ctx.threads(), &|done, total| {
            progress.set(done, total, "frames")
        })?;
        std::fs::write(ctx.out_dir().join("summary.json"), serde_json::to_vec_pretty(&summaries)?)?;
        Ok(())
    }

    /// The sim's spec of scene `index`: its seed from the pipeline seed and index alone.
    pub fn spec(p: &CollectParams, pipeline_seed: u64, index: u64) -> don_sim::ScanSpec {
        let objects = if p.scene_objects.is_empty() {
            &p.objects
        } else {
            &p.scene_objects[((index - p.scene_offset) % p.scene_objects.len() as u64) as usize]
        };
        don_sim::ScanSpec {
            objects: objects.clone(),
            frames: p.frames_per_scene as usize,
            width: p.width,
            height: p.height,
            seed: derive_seed(pipeline_seed, &format!("scene/{index}")),
            scene_index: index,
            extrinsic_error_m: p.extrinsic_error_m,
            extrinsic_error_deg: p.extrinsic_error_deg,
            calibration_seed: derive_seed(pipeline_seed, "rig-calibration"),
            depth_noise: p.depth_noise,
            depth_min_m: p.depth_range_m.0,
            depth_max_m: p.depth_range_m.1,
            camera_distance_min_m: p.camera_distance_m.0,
            camera_distance_max_m: p.camera_distance_m.1,
            elevation_min_deg: p.elevation_deg.0,
            elevation_max_deg: p.elevation_deg.1,
            azimuth_span_deg: p.azimuth_span_deg,
            roll_max_deg: p.roll_max_deg,
            waypoints: p.waypoints as usize,
            placement_radius_m: p.placement_radius_m,
            clutter: p.clutter as usize,
            lighting_variation: p.lighting_variation,
            variation: p.variation.into(),
            variation_split: don_sim::Split::declared(p.variation_split, index),
            keep_in_view: p.keep_in_view,
            ..don_sim::ScanSpec::default()
        }
    }
}
