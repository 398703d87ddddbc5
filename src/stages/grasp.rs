//! `grasp`: grasping a specified point with the descriptors (paper §5.4, Appendix C), in
//! simulation, measured.
//!
//! The target is a named keypoint of an object model, clicked (projected) in the frame of a
//! reference scene of the `collect` input that sees it best (or in several scenes,
//! `reference_clicks`, whose descriptors' mean is the target); in the trial scenes it is the
//! keypoint of that name on `trial_target` (the same object in a new configuration, another
//! instance of its class, or one object of a pile of `trial_objects`); the stored target is the model's
//! descriptor there plus a match threshold, as the authors' robot code keeps it. Each trial is
//! a new scene (indices from `first_scene`, held-out days): the arm records the pre-set views,
//! and, once each method has its point there, the same views aimed at that point (`second_look`);
//! three methods go to the same planner and hand: the best descriptor match (not found
//! when no view has one under the threshold), the oracle (the true point: what the grasping
//! machinery alone achieves) and a random point on the object (what descriptors must beat).
//! The kind reads ground truth for the target's click and for scoring only: the descriptor
//! path opens the reference scene through a view of the input without gt/. Output:
//! `trials.csv`, `summary.json`, `headline.txt`, `success.png`, and `sheets/trial_NNNN.png`
//! (the reference click, each view's best-match heatmap, the true target and every method's
//! grasp). The work is
//! `don_grasp::trials`.

use don::kind::{InputSlot, KindDef, Output, ParamError, Params, SuiteComparison};
use don::vocab::{Keypoint, MatchFusion, Object, SecondLook};

don::params! {
    pub struct GraspParams {
        /// The object whose keypoint is clicked in the reference scene (and, unless trial_objects says otherwise, the one object of every trial scene).
        pub object: Object = Object::Caterpillar,
        /// The objects of every trial scene, dropped together within 0.1·√n m of the workspace centre (a pile for clutter trials); empty: [object].
        pub trial_objects: Vec<Object> = Vec::new(),
        /// The object of the trial scenes whose keypoint is the target: another instance of object's class for class trials; unset: object.
        pub trial_target: Option<Object> = None,
        /// The target: a named keypoint of the object's class (don_vocab's Keypoint::class says whose; a keypoint of another class is refused, naming the class's).
        pub keypoint: Keypoint = Keypoint::Tail,
        /// Which scene of the collect input is clicked first (0: its first); a scene with no frame that sees the keypoint is passed over.
        #[range(0, 100000)]
        pub reference_scene: u64 = 0,
        /// How many scenes of the collect input are clicked, from reference_scene on, each in the frame that sees the keypoint best: the target descriptor is their clicks' mean, so no one configuration's view of the part decides it (learner study round 20: the pretrained learner with ten clicks of the tail held it in 15.0 of 50 validation trials, round 12's with one click in 7.3; the quickstart clicks ten: docs/learner-study.md).
        #[range(1, 1000)]
        #[added_in(19)]
        pub reference_clicks: u64 = 1,
        /// Trials (new scenes), each grasped by every method.
        #[range(1, 10000)]
        pub trials: u64 = 10,
        /// Scene index of the first trial (trial scenes draw held-out days from 1000 on).
        #[range(0, 1000000000)]
        pub first_scene: u64 = 3000,
        /// Largest descriptor distance of a match (the authors' threshold_norm_diff, 0.2–0.3).
        #[range(0.001, 10)]
        pub threshold: f64 = 0.25,
        /// How the views' matches make the descriptor's point: best_view (the authors': the best match of any view) or views_agree (the fused cloud's point whose descriptors in the views that see it are nearest the target on average).
        pub match_fusion: MatchFusion = MatchFusion::BestView,
        /// A contact this close to the true point counts as on target, metres.
        #[range(0.001, 0.5)]
        pub on_target_m: f64 = 0.02,
        /// The pre-set views' azimuths, degrees from the direction from the workspace to the robot (defaults: don_sim::trial::ViewPreset's; views the arm cannot reach are left out: `cargo run --release -p don-sim --example views` says which).
        #[range(-180, 180)]
        pub view_azimuths_deg: Vec<f64> = vec![-50.0, -17.0, 17.0, 50.0],
        /// The pre-set views' elevation above the table, degrees (0.55 m from the workspace centre).
        #[range(10, 90)]
        pub view_elevation_deg: f64 = 55.0,
        /// What follows each method's point in the pre-set views: none; cloud (the arm records the same views aimed at that point, not the workspace centre, and the planner's cloud fuses all views, as a robot looks closer at what it found: a target at a view's edge is then seen whole); or rematch (as cloud, and the descriptor is matched again over all views).
        pub second_look: SecondLook = SecondLook::Cloud,
        /// How much wider than the part between them the pads open on each side, as far as the stroke allows, metres (measured within noise on the caterpillar's tail and worse on a mug's handle, whose inner pad must fit inside the loop: docs/grasping.md).
        #[range(0, 0.05)]
        pub opening_margin_m: f64 = 0.0,
        /// The planner's score lost at the widest opening, in proportion below it: of the pinches that reach the target it prefers the narrower, which holds one part (a pinch along the caterpillar's chain buckles: docs/grasping.md); 0 scores antipodality and the distance to the target only.
        #[range(0, 5)]
        pub opening_weight: f64 = 0.2,
        /// Whether the planner reaches over rims (grasp v18): a palm that would strike what the pads reach over holds the hand back along the approach, and a wall under 1 cm thick seen from one side and over its top counts its unseen face as the seen one's other side, so the pads straddle an open shoe's heel counter from above (oracle 12 of 16 validation heels, every standing one, against 5 of 16 before; on the caterpillar the hold-back lets the pads pinch a segment's top: tail 10 and right ear 7 of 16 against 14 and 10 with it off, on the same scenes: docs/grasping.md).
        pub reach_over_rims: bool = false,
        /// Grasp candidates sampled per target.
        #[range(1, 1000000)]
        pub grasp_samples: u64 = 2000,
        /// libtorch threads (declared, as in train, so results are byte-identical); the stage holds this many, and runs as many trial scenes at once (the rows do not depend on it).
        #[range(1, 256)]
        pub torch_threads: u64 = 2,
    }
}

impl GraspParams {
    pub fn trial_objects(&self) -> Vec<Object> {
        if self.trial_objects.is_empty() { vec![self.object] } else { self.trial_objects.clone() }
    }

    pub fn trial_target(&self) -> Object {
        self.trial_target.unwrap_or(self.object)
    }
}

// Every number's bounds are its #[range].
impl Params for GraspParams {
    fn validate(&self) -> Result<(), ParamError> {
        if self.view_azimuths_deg.is_empty() {
            return Err(ParamError::on(
                "view_azimuths_deg",
                "needs at least one view, e.g. [-50, -17, 17, 50]",
            ));
        }
        let (target, objects) = (self.trial_target(), self.trial_objects());
        if !objects.contains(&target) {
            return Err(ParamError::on(
                "trial_target",
                format!(
                    "{target} is not among the trial objects {objects:?}: add it to trial_objects"
                ),
            ));
        }
        if objects.iter().filter(|o| **o == target).count() > 1 {
            return Err(ParamError::on(
                "trial_objects",
                format!("{target} appears twice, so the target is ambiguous"),
            ));
        }
        let class = self.object.class();
        if self.keypoint.class() != class {
            let names: Vec<&str> = class.keypoints().iter().map(|k| k.name()).collect();
            return Err(ParamError::on(
                "keypoint",
                format!(
                    "{} is a {}'s keypoint; {} ({class}) has {}",
                    self.keypoint,
                    self.keypoint.class(),
                    self.object,
                    if names.is_empty() { "none".to_string() } else { names.join(", ") }
                ),
            ));
        }
        if target.class() != self.object.class() {
            return Err(ParamError::on(
                "trial_target",
                format!(
                    "{target} is a {}, the clicked {} a {}: a keypoint carries over within a class only",
                    target.class(),
                    self.object,
                    self.object.class()
                ),
            ));
        }
        Ok(())
    }
}

static INPUTS: [InputSlot; 2] = [
    InputSlot::one("train", "the model"),
    InputSlot::one("collect", "the reference scene (its gt/ places the keypoint)"),
];

pub fn kind() -> KindDef {
    let def = KindDef::new::<GraspParams>("grasp", 22, "Grasp a named keypoint in new scenes (deformed, another instance of the class, or a pile): descriptor match, oracle and random points, one planner and hand.", &INPUTS).reading_ground_truth().with_threads(|p: &GraspParams| p.torch_threads).with_outputs(&[Output::Summary, Output::Sheets]).compared_as(SuiteComparison::Grasps);
    #[cfg(don_worker)]
    let def = def.with_run(run::run);
    def
}

#[cfg(don_worker)]
pub mod run {
    use super::GraspParams;
    use crate::stages::descriptor_image;
    use don::kind::{StageCtx, derive_seed};
    use don_dataset::scene::{Scene, names, read_rgb_png};
    use don_dataset::truth::SceneTruth;
    use don_geometry::image::RgbImage;
    use don_grasp::sheet::Marks;
    use don_grasp::trials::{TrialSetup, reference_pixel, run_trials, write_outputs};

    pub fn run(p: GraspParams, ctx: &mut StageCtx) -> anyhow::Result<()> {
        let (net, _) = crate::stages::open_model(ctx.input("train")?, p.torch_threads)?;
        let collect = ctx.input("collect")?;
        let indices = crate::stages::scene_indices(collect)?;
        if p.reference_scene as usize >= indices.len() {
            anyhow::bail!(
                "the collect input has {} scenes; reference_scene {} is not one",
                indices.len(),
                p.reference_scene
            );
        }
        let (object, kp) = (p.object, p.keypoint);
        let keypoint = don_sim::keypoints(object)
            .into_iter()
            .find(|k| k.name == kp.name())
            .ok_or_else(|| anyhow::anyhow!("the {object} model has no keypoint {kp}"))?;
        let (mut clicks, mut first_click, mut camera) = (Vec::new(), None, None);
        for &index in &indices[p.reference_scene as usize..] {
            if clicks.len() as u64 == p.reference_clicks {
                break;
            }
            let scene = Scene::open(collect.path(names::scene_dir(index))?)?;
            camera = Some(scene.camera);
            let Some((descriptor, tile)) = click(&net, collect, &scene, index, object, &keypoint)?
            else {
                eprintln!("reference: no frame of scene {index} sees {object}/{kp}; passed over");
                continue;
            };
            first_click.get_or_insert(tile);
            clicks.push(descriptor);
        }
        if (clicks.len() as u64) < p.reference_clicks {
            anyhow::bail!(
                "{} of the collect input's scenes from reference_scene {} on see {object}/{kp}; reference_clicks = {} asks for more: lower it or collect more scenes",
                clicks.len(),
                p.reference_scene,
                p.reference_clicks
            );
        }
        let reference = don_grasp::trials::mean_descriptor(clicks.iter().map(Vec::as_slice));
        let farthest = clicks
            .iter()
            .map(|c| c.iter().zip(&reference).map(|(a, b)| (a - b).powi(2)).sum::<f32>().sqrt())
            .fold(0f32, f32::max);
        let (image, click) = first_click.expect("at least one click");
        let camera = camera.expect("at least one scene");
        let caption = if clicks.len() == 1 {
            format!("reference: {click}")
        } else {
            eprintln!(
                "reference: the mean of {} clicks, descriptor {reference:?}; the farthest click {farthest:.3} from it",
                clicks.len()
            );
            format!(
                "reference: the mean of {} clicks' descriptors; the first, {click}",
                clicks.len()
            )
        };
        let reference_tile = don_chart::Tile { caption, image };
        let sheets = ctx.out_dir().join("sheets");
        std::fs::create_dir_all(&sheets)?;
        let specs = trial_specs(&p, camera.width, camera.height, ctx.pipeline_seed());
        let setup = trial_setup(&p, &reference, ctx.seed(), Some((sheets, reference_tile)));
        let mut describe = |data: &[u8], w: u32, h: u32| {
            descriptor_image(&net, &RgbImage::from_rgb_bytes(w, h, data)?)
        };
        let progress = ctx.progress().clone();
        let rows = run_trials(&specs, &setup, ctx.threads(), &mut describe, &mut |done, total| {
            progress.set(done, total, "trials")
        })?;
        write_outputs(&rows, ctx.out_dir(), &title(&p))
    }

    /// The keypoint clicked in scene `index` of the collect input, in the frame that sees it best
    /// (from the scene's truth: the user sees where the tail is), and the model's descriptor
    /// there (the image read through the view without gt/); with the clicked image and its
    /// caption. None: no frame sees it.
    fn click(
        net: &don_learn::DenseObjectNet,
        collect: &don::kind::InputArtifact,
        scene: &Scene,
        index: u64,
        object: don::vocab::Object,
        keypoint: &don_sim::Keypoint,
    ) -> anyhow::Result<Option<(Vec<f32>, (RgbImage, String))>> {
        let dir = names::scene_dir(index);
        let truth = SceneTruth::open(&collect.path(format!("{dir}/gt"))?, scene.camera)?;
        let Some((frame, u, v)) = reference_pixel(&truth, object.name(), keypoint)? else {
            return Ok(None);
        };
        let robot = collect.without_ground_truth();
        let png = read_rgb_png(&robot.path(format!("{dir}/{}", names::rgb(frame)))?)?;
        let desc = descriptor_image(net, &png)?;
        let (sx, sy) = (
            desc.width as f64 / scene.camera.width as f64,
            desc.height as f64 / scene.camera.height as f64,
        );
        let pixel = ((v as f64 + 0.5) * sy - 0.5).round() as u32 * desc.width
            + ((u as f64 + 0.5) * sx - 0.5).round() as u32;
        let descriptor = desc.at(pixel).to_vec();
        eprintln!(
            "reference: scene {index} frame {frame} pixel ({u}, {v}), descriptor {descriptor:?}"
        );
        let mut image = png;
        image.cross((u as f64, v as f64), 7, don_grasp::sheet::MATCH);
        let kp = &keypoint.name;
        Ok(Some((
            descriptor,
            (image, format!("scene {index}, frame {frame}, {kp} clicked at ({u}, {v})")),
        )))
    }

    /// The trial scenes: new scenes from first_scene (held-out days) of the trial objects at
    /// `width`×`height`, each seeded by the pipeline's seed and its index.
    pub fn trial_specs(
        p: &GraspParams,
        width: u32,
        height: u32,
        pipeline_seed: u64,
    ) -> Vec<don_sim::ScanSpec> {
        let objects = p.trial_objects();
        (p.first_scene..p.first_scene + p.trials)
            .map(|i| don_sim::ScanSpec {
                objects: objects.clone(),
                width,
                height,
                seed: derive_seed(pipeline_seed, &format!("scene/{i}")),
                scene_index: i,
                variation_split: don_sim::Split::of_scene(i),
                placement_radius_m: don_grasp::trials::pile_radius_m(objects.len()),
                ..don_sim::ScanSpec::default()
            })
            .collect()
    }

    /// What the trials take of the params, with the clicked descriptor, the stage's seed and
    /// where the sheets go.
    pub fn trial_setup<'a>(
        p: &GraspParams,
        reference: &'a [f32],
        seed: u64,
        sheets: Option<(std::path::PathBuf, don_chart::Tile)>,
    ) -> TrialSetup<'a> {
        let target = p.trial_target();
        TrialSetup {
            object_index: p
                .trial_objects()
                .iter()
                .position(|&o| o == target)
                .expect("validate: the target is a trial object"),
            keypoint: p.keypoint,
            reference,
            threshold: p.threshold as f32,
            fusion: p.match_fusion,
            views: don_sim::trial::ViewPreset {
                azimuths_deg: p.view_azimuths_deg.clone(),
                elevation_deg: p.view_elevation_deg,
            },
            second_look: p.second_look,
            plan: don_grasp::PlanParams {
                samples: p.grasp_samples as usize,
                opening_margin_m: p.opening_margin_m,
                opening_weight: p.opening_weight,
                palm_hold_back: p.reach_over_rims,
                thin_wall_m: if p.reach_over_rims { don_grasp::plan::RIM_WALL_M } else { 0.0 },
                ..Default::default()
            },
            gripper: don_grasp::trials::simulated_gripper(),
            on_target_m: p.on_target_m,
            seed,
            sheets,
        }
    }

    /// The headline's and chart's name of the trials.
    fn title(p: &GraspParams) -> String {
        let (object, target, kp) = (p.object, p.trial_target(), p.keypoint);
        let title = if target == object {
            format!("{object} {kp}")
        } else {
            format!("{target} {kp} (clicked on {object})")
        };
        match p.trial_objects().len() {
            1 => title,
            n => format!("{title} among {n} objects"),
        }
    }
}
