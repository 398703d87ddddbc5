//! The planner on simulated views of the 200 g block (don-sim), judged by the simulator: the
//! truth picks targets and scores; the planner only gets the robot's views.
use don_chart::RgbImage;
use don_eval::metrics::Descriptors;
use don_grasp::plan::RIM_WALL_M;
use don_grasp::trials::{TrialSetup, run_trials};
use don_grasp::{
    DepthView, Gripper, Located, PlanParams, SearchRegion, fuse, locate, locate_across_views,
    plan_grasp,
};
use don_sim::ScanSpec;
use don_sim::trial::{Observation, TrialWorld, ViewPreset, ViewTruth};
use don_vocab::{GraspMethod, Keypoint, Object};
use nalgebra::{Point3, Vector3};
use rand::SeedableRng;

fn gripper() -> Gripper {
    don_grasp::trials::simulated_gripper()
}

fn depth_view(o: &Observation) -> DepthView {
    DepthView {
        k: o.k,
        camera_to_world: o.camera_to_world,
        depth_m: o.depth_mm.iter().map(|&d| d as f32 * 1e-3).collect(),
    }
}

fn block_trial(seed: u64) -> (TrialWorld, Vec<Observation>, Vec<ViewTruth>) {
    let spec = ScanSpec {
        objects: vec![Object::PlainBlock],
        width: 320,
        height: 240,
        seed,
        ..Default::default()
    };
    let mut trial = TrialWorld::new(&spec).unwrap();
    let (seen, truth) =
        trial.observe(&ViewPreset::default().viewpoints(spec.workspace_center)).unwrap();
    assert!(seen.len() >= 3, "only {} preset views reachable", seen.len());
    (trial, seen, truth)
}

/// The block's face centres (block frame) and their world points, lowest first.
fn face_centres(trial: &TrialWorld) -> Vec<(Vector3<f64>, Point3<f64>)> {
    let h = don_sim::object_info(Object::PlainBlock).half_extents;
    let pose = trial.world.link_poses()[0];
    let mut faces: Vec<(Vector3<f64>, Point3<f64>)> = (0..6)
        .map(|i| {
            let mut v = Vector3::zeros();
            v[i / 2] = if i % 2 == 0 { h[i / 2] } else { -h[i / 2] };
            (v, pose * Point3::from(v))
        })
        .collect();
    faces.sort_by(|a, b| a.1.z.total_cmp(&b.1.z));
    faces
}

/// The centre of a side face of the block across its narrowest horizontal extent (a point a
/// pinch can touch), the one facing the robot (where the views come from), in the world.
fn side_face_target(trial: &TrialWorld) -> Point3<f64> {
    let h = don_sim::object_info(Object::PlainBlock).half_extents;
    let pose = trial.world.link_poses()[0];
    let axis = (0..3)
        .filter(|&i| (pose.rotation * Vector3::ith(i, 1.0)).z.abs() < 0.3)
        .min_by(|&a, &b| h[a].total_cmp(&h[b]))
        .unwrap();
    let out = pose.rotation * Vector3::ith(axis, 1.0);
    let toward_robot = -pose.translation.vector.xy();
    let sign = if out.xy().dot(&toward_robot) > 0.0 { 1.0 } else { -1.0 };
    pose * Point3::from(Vector3::ith(axis, sign * h[axis]))
}

/// Oracle grasps (the true centre of a side face handed to the planner) hold the block
/// through the lift with a contact within 2 cm of the point, with the pads opened just clear
/// of it and 1 cm wider on each side (`opening_margin_m`, within the stroke). Of three drops, one
/// leaves only the 90 mm pinch, which the 110 mm stroke cannot clear with sensor noise and
/// clearance: the planner must decline it rather than plan a grasp that fails.
#[test]
fn oracle_grasps_of_the_block_hold_it_on_target() {
    for margin in [0.0, 0.01] {
        oracle_grasps_of_the_block(&PlanParams { opening_margin_m: margin, ..Default::default() });
    }
}

fn oracle_grasps_of_the_block(params: &PlanParams) {
    let mut planned = 0;
    for seed in [1, 2, 3] {
        let (mut trial, seen, _) = block_trial(seed);
        let target = side_face_target(&trial);
        let views: Vec<DepthView> = seen.iter().map(depth_view).collect();
        let cloud = fuse(&views, &Point3::new(0.62, 0.0, 0.0), 0.3, 0.4, 0.004);
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(seed);
        let Some(g) = plan_grasp(&cloud, &target, &gripper(), params, &mut rng) else {
            let h = don_sim::object_info(Object::PlainBlock).half_extents;
            let pose = trial.world.link_poses()[0];
            let pinch = (0..3)
                .filter(|&i| (pose.rotation * Vector3::ith(i, 1.0)).z.abs() < 0.3)
                .map(|i| 2.0 * h[i])
                .fold(f64::INFINITY, f64::min);
            assert!(
                pinch > 0.085,
                "seed {seed}: no grasp of a block {pinch:.3} m across ({params:?})"
            );
            continue;
        };
        planned += 1;
        assert!(g.antipodal > 0.5, "seed {seed}: {g:?}");
        assert!(
            g.opening_m <= 2.0 * gripper().stroke,
            "seed {seed}: opening {:.3} m beyond the stroke",
            g.opening_m
        );
        let out = trial.world.execute_grasp(&g.tcp, g.opening_m, 1);
        let near = out.distance_to_patch(&[target.x, target.y, target.z]);
        assert!(out.held, "seed {seed}, margin {}: {out:?} for {g:?}", params.opening_margin_m);
        assert!(
            near < 0.02,
            "seed {seed}, margin {}: nearest contact {near:.3} m from the target",
            params.opening_margin_m
        );
    }
    assert!(planned >= 2, "only {planned} of 3 drops got a grasp ({params:?})");
}

/// With perfect descriptors (each pixel's point in the block's frame, from the truth), the
/// centre of the face the block rests on, which no view sees, is not found; the top face's
/// centre is found within 1.5 cm (the 11×11 window's minimum depth pulls the point toward the
/// camera on a surface seen obliquely: 1.0 cm here); so does the views' agreement on the
/// fused cloud, within a voxel.
#[test]
fn a_target_hidden_in_every_view_is_not_found() {
    let (trial, seen, truth) = block_trial(4);
    let world_from_block = trial.world.link_poses()[0];
    let views: Vec<DepthView> = seen.iter().map(depth_view).collect();
    let descriptors: Vec<Descriptors> = views
        .iter()
        .zip(&truth)
        .map(|(v, t)| {
            let (w, h) = (v.k.width, v.k.height);
            let mut data = Vec::with_capacity((w * h * 3) as usize);
            for i in 0..(w * h) {
                let z = v.depth_m[i as usize];
                let d = if t.object[i as usize] == 1 && z > 0.0 {
                    let p = world_from_block.inverse()
                        * t.camera_to_world
                        * v.k.backproject((i % w) as f64, (i / w) as f64, z as f64);
                    [p.x as f32, p.y as f32, p.z as f32]
                } else {
                    [1.0; 3]
                };
                data.extend(d);
            }
            Descriptors::new(w, h, 3, data)
        })
        .collect();
    let faces = face_centres(&trial);
    let as_desc = |v: &Vector3<f64>| [v.x as f32, v.y as f32, v.z as f32];
    let region = SearchRegion::workspace(ScanSpec::default().workspace_center, 0.0);
    let hidden = locate(&views, &descriptors, &as_desc(&faces[0].0), 0.01, 11, &region);
    assert!(matches!(hidden, Located::NotFound { .. }), "{hidden:?}");
    assert!(hidden.best_distance() > 0.01);
    match locate(&views, &descriptors, &as_desc(&faces[5].0), 0.01, 11, &region) {
        Located::Found { point, .. } => {
            assert!((point - faces[5].1).norm() < 0.015, "found {point} for {}", faces[5].1)
        }
        other => panic!("top face centre not found: {other:?}"),
    }
    // the views' agreement on the fused cloud: the same answers, the top face's centre within
    // one 4 mm voxel
    let cloud = fuse(&views, &Point3::new(0.62, 0.0, 0.0), 0.3, 0.4, 0.004);
    assert!(matches!(
        locate_across_views(&views, &descriptors, &cloud, &as_desc(&faces[0].0), 0.01, &region),
        Located::NotFound { .. }
    ));
    match locate_across_views(&views, &descriptors, &cloud, &as_desc(&faces[5].0), 0.01, &region) {
        Located::Found { point, .. } => assert!(
            (point - faces[5].1).norm() < 0.006,
            "views agree on {point} for {}",
            faces[5].1
        ),
        other => panic!("top face centre not found by the views' agreement: {other:?}"),
    }
}

/// Trials of `keypoint` on object `object_index` in which the "descriptor" is the views' own
/// colour (its method matches a colour; the oracle and random points are what these tests
/// judge), with the stage's defaults otherwise and no sheets.
fn colour_trials(object_index: usize, keypoint: Keypoint) -> TrialSetup<'static> {
    TrialSetup {
        object_index,
        keypoint,
        reference: &[0.5, 0.2, 0.1],
        threshold: 0.05,
        fusion: don_vocab::MatchFusion::BestView,
        views: ViewPreset::default(),
        second_look: don_vocab::SecondLook::None,
        plan: PlanParams::default(),
        gripper: gripper(),
        on_target_m: 0.02,
        seed: 1,
        sheets: None,
    }
}

fn colour_descriptors(rgb: &[u8], w: u32, h: u32) -> anyhow::Result<Descriptors> {
    Ok(Descriptors::new(w, h, 3, rgb.iter().map(|&c| c as f32 / 255.0).collect()))
}

/// A pile trial: the target is the second object's keypoint, every method is scored against
/// that object's true keypoint (recomputed here from a second, identical world), the random
/// point lies on the target object, and the trial's contact sheet is written.
#[test]
fn a_pile_trial_scores_the_target_object_s_keypoint_and_draws_its_sheet() {
    let spec = ScanSpec {
        objects: vec![Object::Mug1, Object::Shoe0],
        width: 320,
        height: 240,
        seed: 11,
        scene_index: 3001,
        ..Default::default()
    };
    let expected = {
        let t = TrialWorld::new(&spec).unwrap();
        let (p, _, _) = t.world.keypoint_in_world(1, Keypoint::Heel).unwrap();
        (Point3::from(p), t.world.link_poses())
    };
    let dir = tempfile::tempdir().unwrap();
    let reference_tile =
        don_chart::Tile { caption: "reference".into(), image: RgbImage::filled(4, 3, [200; 3]) };
    let setup = TrialSetup {
        seed: 3,
        sheets: Some((dir.path().to_path_buf(), reference_tile)),
        ..colour_trials(1, Keypoint::Heel)
    };
    let rows =
        run_trials(std::slice::from_ref(&spec), &setup, 1, &mut colour_descriptors, &mut |_, _| {})
            .unwrap();
    assert_eq!(rows.len(), 3);
    for r in &rows {
        assert!(
            (Point3::from(r.truth) - expected.0).norm() < 1e-9,
            "{}: truth {:?}, the shoe's heel is at {}",
            r.method,
            r.truth,
            expected.0
        );
    }
    let oracle = rows.iter().find(|r| r.method == GraspMethod::Oracle).unwrap();
    assert_eq!(oracle.error_m, 0.0);
    // The random point is on the shoe: inside its bounding box (shoe_0 is one link), 5 mm slack.
    let random = rows.iter().find(|r| r.method == GraspMethod::Random).unwrap();
    let info = don_sim::object_info(Object::Shoe0);
    assert_eq!(info.links.len(), 1);
    let shoe = expected.1[link_index(&spec, Object::Shoe0)];
    let q = shoe.inverse() * Point3::from(random.predicted) - Vector3::from(info.center);
    assert!(
        (0..3).all(|i| q[i].abs() <= info.half_extents[i] + 0.005),
        "the random point is {q} from the shoe's box centre, half extents {:?}",
        info.half_extents
    );
    let sheet = dir.path().join("trial_0000.png");
    let decoder = png::Decoder::new(std::io::BufReader::new(std::fs::File::open(&sheet).unwrap()));
    let info = decoder.read_info().unwrap().info().clone();
    assert!(
        info.width >= 3 * 320 && info.height >= 2 * 240,
        "sheet {}×{}: the reference and the views in rows of three",
        info.width,
        info.height
    );
}

/// Index into `link_poses()` of the root link of `object` in the spec's world.
fn link_index(spec: &ScanSpec, object: Object) -> usize {
    let t = TrialWorld::new(spec).unwrap();
    t.world.links.iter().position(|l| l.name.starts_with(&format!("{object}/"))).unwrap()
}

/// Rearranging between scenes (collect's `rearrange`): the robot picks the block up where the
/// first scene's drop left it and puts it down elsewhere in the placement disc, judged by the
/// simulator: the next scene's block lies on the table at least 3 cm from where it was, and
/// inside the disc (its centre within the disc's radius plus the block's half diagonal).
#[test]
fn the_robot_moves_the_block_between_scenes() {
    let specs: Vec<ScanSpec> = (0..3)
        .map(|i| ScanSpec {
            objects: vec![Object::PlainBlock],
            width: 320,
            height: 240,
            seed: 11 + i,
            scene_index: i,
            ..Default::default()
        })
        .collect();
    let (chained, moves) = don_grasp::rearrange::chain(&specs, &mut |_, _| {}).unwrap();
    assert_eq!(moves.len(), 2);
    assert!(chained[0].start_configuration.is_none(), "the first scene is a drop");
    let h = don_sim::object_info(Object::PlainBlock).half_extents;
    let mut before = don_sim::scan::settled_configuration(&chained[0]).unwrap();
    for (spec, m) in chained[1..].iter().zip(&moves) {
        assert!(m.moved && !m.dropped_instead, "scene {}: {m:?}", spec.scene_index);
        let mut world = don_sim::world::World::with_objects(spec).unwrap();
        world.set_object_configuration(spec.start_configuration.as_ref().unwrap()).unwrap();
        assert!(world.objects_on_table(spec));
        let at = world.link_poses()[0].translation.vector;
        let moved = (at - Vector3::new(before[0], before[1], before[2])).norm();
        assert!(moved > 0.03, "scene {}: the block moved only {moved:.3} m", spec.scene_index);
        let off_centre = (at.x - spec.workspace_center[0]).hypot(at.y - spec.workspace_center[1]);
        assert!(
            off_centre <= spec.placement_radius_m + h[0].hypot(h[1]),
            "scene {}: put down {off_centre:.3} m from the centre",
            spec.scene_index
        );
        before = spec.start_configuration.clone().unwrap();
    }
}

/// Oracle grasps of a mug's handle: in the first twelve scenes (from 5000) where mug_0 stands
/// with its handle turned toward the robot (whose side every view is on), the true handle point
/// handed to the planner gets a grasp that lifts the mug with a pad on the handle (within 4 cm
/// of its outermost point: the loop is 5–6 cm tall) in at least nine, and succeeds (a pad
/// within the 2 cm) in at least six. Measured over five of the planner's random
/// streams (trial seeds 1–5) at grasp v13: lifted by the handle in 11, 10, 12, 12 and 12 of 12,
/// within 2 cm in 8, 7, 8, 9 and 6 (v10's planner: 8, 9, 11, 12, 11 and 6, 6, 6, 8, 5); where it
/// misses 2 cm the first pad to arrive pushed the handle along and the mug turned before the
/// second closed (docs/grasping.md). Scenes are picked by the truth; the planner only sees the
/// views.
#[test]
fn oracle_grasps_of_a_mug_handle_lift_it_by_the_handle() {
    let spec = |i: u64| ScanSpec::probe(&[Object::Mug0], i);
    let facing = |s: &ScanSpec| {
        let t = TrialWorld::new(s).unwrap();
        let pose = t.world.link_poses()[0];
        let (handle, _, _) = t.world.keypoint_in_world(0, Keypoint::Handle).unwrap();
        let out = (handle - pose.translation.vector).xy().normalize();
        let standing = (pose.rotation * Vector3::z()).z > 0.95;
        standing && out.dot(&-pose.translation.vector.xy().normalize()) > 0.3
    };
    let specs: Vec<ScanSpec> = (5000..).map(spec).filter(facing).take(12).collect();
    let rows = run_trials(
        &specs,
        &colour_trials(0, Keypoint::Handle),
        2,
        &mut colour_descriptors,
        &mut |_, _| {},
    )
    .unwrap();
    let oracle: Vec<_> = rows.iter().filter(|r| r.method == GraspMethod::Oracle).collect();
    let by_handle = oracle.iter().filter(|r| r.held == 1 && r.contact_distance_m < 0.04).count();
    let succeeded = oracle.iter().filter(|r| r.success == 1).count();
    let scenes: Vec<u64> = specs.iter().map(|s| s.scene_index).collect();
    let outcomes: Vec<_> = oracle.iter().map(|r| (r.held, r.contact_distance_m)).collect();
    assert!(
        by_handle >= 9,
        "lifted by the handle in {by_handle} of 12 scenes {scenes:?}: (held, contact m) {outcomes:?}"
    );
    assert!(
        succeeded >= 6,
        "a pad within 2 cm of the handle point in {succeeded} of 12 scenes {scenes:?}: (held, contact m) {outcomes:?}"
    );
}

/// The second look: in scene 5014 the caterpillar's tail lies beyond every pre-set view (aimed
/// at the workspace centre; the caterpillar stretches 30 cm from it), and the same views aimed
/// at the tail see it near their centre, unoccluded: a sensor reading within 1 cm of its depth
/// beside its pixel. Judged by the simulator's true camera poses.
#[test]
fn views_aimed_at_a_point_beyond_the_preset_views_see_it() {
    let i = 5014;
    let spec = ScanSpec::probe(&[Object::Caterpillar], i);
    let mut trial = TrialWorld::new(&spec).unwrap();
    let tail = Point3::from(trial.world.keypoint_in_world(0, Keypoint::Tail).unwrap().0);
    // the tail's pixel where a reading within 1 cm of its depth lies within 2 px of it
    let sees = |o: &Observation, t: &ViewTruth| {
        let c = t.camera_to_world.inverse() * tail;
        let q = o.k.project(&c)?;
        let (u, v) = (q.x.round() as i64, q.y.round() as i64);
        let (w, h) = (o.k.width as i64, o.k.height as i64);
        let mut near = (-2..=2)
            .flat_map(|dv| (-2..=2).map(move |du| (u + du, v + dv)))
            .filter(|&(x, y)| x >= 0 && y >= 0 && x < w && y < h);
        let visible = near.any(|(x, y)| {
            let d = o.depth_mm[(y * w + x) as usize];
            d > 0 && (d as f64 * 1e-3 - c.z).abs() < 0.01
        });
        visible.then_some((q.x, q.y))
    };
    let (first, first_truth) =
        trial.observe(&ViewPreset::default().viewpoints(spec.workspace_center)).unwrap();
    assert!(!first.is_empty());
    for (v, (o, t)) in first.iter().zip(&first_truth).enumerate() {
        assert!(
            sees(o, t).is_none(),
            "pre-set view {v} sees the tail at {:?}: pick a scene where none does",
            sees(o, t)
        );
    }
    let (again, again_truth) =
        trial.observe(&ViewPreset::default().viewpoints_at(&tail.coords)).unwrap();
    assert!(!again.is_empty(), "the arm reaches no view aimed at the tail");
    for (v, (o, t)) in again.iter().zip(&again_truth).enumerate() {
        let (u, y) =
            sees(o, t).unwrap_or_else(|| panic!("view {v} aimed at the tail does not see it"));
        assert!(
            (u - 160.0).abs() < 30.0 && (y - 120.0).abs() < 30.0,
            "view {v} sees the tail at ({u:.0}, {y:.0}), not near its centre"
        );
    }
}

fn scene(object: Object, i: u64) -> ScanSpec {
    ScanSpec::probe(&[object], i)
}

/// The caterpillar's right ear (its antenna's ball), handed to the planner as the oracle's
/// point with the stage's second look, is held within 2 cm in at least 4 of 6 fixed scenes
/// (5000–5005, all reachable; today all 6). The oracle held it in 15 of 16 validation scenes
/// (5000–5015) and in 34 of the 45 reachable test scenes (3000–3049, 0.76): at that rate a
/// hand as good fails this bound (3 or fewer of 6) with probability about 15 % when a change
/// reshuffles which candidates win (0.3 % at the validation rate). Before the antennae
/// collided in grasp worlds the pads closed through them: 0 of 16.
#[test]
fn oracle_grasps_of_the_caterpillar_s_right_ear_hold_it_on_target() {
    let specs: Vec<ScanSpec> = (5000..5006).map(|i| scene(Object::Caterpillar, i)).collect();
    let setup = TrialSetup {
        second_look: don_vocab::SecondLook::Cloud,
        ..colour_trials(0, Keypoint::RightEar)
    };
    let rows = run_trials(&specs, &setup, 2, &mut colour_descriptors, &mut |_, _| {}).unwrap();
    let oracle: Vec<_> = rows.iter().filter(|r| r.method == GraspMethod::Oracle).collect();
    let held = oracle.iter().filter(|r| r.success == 1).count();
    let outcomes: Vec<_> =
        oracle.iter().map(|r| (r.scene, r.planned, r.held, r.contact_distance_m)).collect();
    assert!(
        oracle.iter().all(|r| r.reachable == 1),
        "a fixed scene's ear is marked unreachable: {outcomes:?}"
    );
    assert!(
        held >= 4,
        "the ear held on target in {held} of 6: (scene, planned, held, contact m) {outcomes:?}"
    );
}

/// Oracle grasps of an open shoe's heel (grasp v18: a 5 mm heel counter with the foot's
/// opening behind it): in the first six scenes from 5000 where shoe_0 stands (the truth picks
/// them; the planner only sees the views, with the stage's second look), the true heel point
/// handed to the planner is held within 2 cm in at least four, with the planner reaching over
/// rims (`palm_hold_back`, `thin_wall_m`: the stage's `reach_over_rims`). The oracle held the
/// standing shoes' heels in 12 of 12 validation scenes (5000–5015) and 38 of 39 test scenes
/// (3000–3049), 50 of 51 (95 % Wilson interval 0.90–1.00): a hand as good fails this bound (3
/// or fewer of 6) with probability 0.03 % at 0.98 and 1.6 % at 0.90, when a change reshuffles
/// which candidates win (10 % at 0.8). Shoes not standing (a quarter of the drops) are left out: the
/// oracle held 1 of their 15 (docs/grasping.md).
#[test]
fn oracle_grasps_of_a_standing_shoe_s_heel_hold_it_on_target() {
    let standing = |s: &ScanSpec| {
        let t = TrialWorld::new(s).unwrap();
        (t.world.link_poses()[0].rotation * Vector3::z()).z > 0.95
    };
    let specs: Vec<ScanSpec> =
        (5000..).map(|i| scene(Object::Shoe0, i)).filter(standing).take(6).collect();
    let setup = TrialSetup {
        second_look: don_vocab::SecondLook::Cloud,
        plan: PlanParams { palm_hold_back: true, thin_wall_m: RIM_WALL_M, ..Default::default() },
        ..colour_trials(0, Keypoint::Heel)
    };
    let rows = run_trials(&specs, &setup, 2, &mut colour_descriptors, &mut |_, _| {}).unwrap();
    let oracle: Vec<_> = rows.iter().filter(|r| r.method == GraspMethod::Oracle).collect();
    let held = oracle.iter().filter(|r| r.success == 1).count();
    let outcomes: Vec<_> = oracle
        .iter()
        .map(|r| (r.scene, r.planned, r.held, r.opening_m, r.contact_distance_m))
        .collect();
    assert!(
        held >= 4,
        "the heel held on target in {held} of 6: (scene, planned, held, opening m, contact m) {outcomes:?}"
    );
}

/// Scene 5002 drops mug_0 on its side onto its handle (the simulator's pose: the mug's axis
/// within 60° of horizontal, the handle's outermost point under 1 cm above the table): its
/// target is marked unreachable from the settled scene, before any view or grasp; a standing
/// mug's handle (the first such scene from 5000) is reachable.
#[test]
fn a_handle_under_a_lying_mug_is_unreachable_before_any_grasp() {
    let mut lying = TrialWorld::new(&scene(Object::Mug0, 5002)).unwrap();
    let axis = lying.world.link_poses()[0].rotation * Vector3::z();
    let (handle, _, _) = lying.world.keypoint_in_world(0, Keypoint::Handle).unwrap();
    assert!(
        axis.z.abs() < 0.5 && handle.z < 0.01,
        "scene 5002's mug: axis {axis:?}, handle at {handle:?}: pick a scene with the handle under a lying mug"
    );
    assert_eq!(lying.target_reachable(0, Keypoint::Handle), Some(false));
    let mut standing = (5000..)
        .map(|i| TrialWorld::new(&scene(Object::Mug0, i)).unwrap())
        .find(|t| (t.world.link_poses()[0].rotation * Vector3::z()).z > 0.95)
        .unwrap();
    assert_eq!(standing.target_reachable(0, Keypoint::Handle), Some(true));
}

/// Trials on two threads give the rows one thread gives, in trial order: each trial has its own
/// world and random streams, and the descriptors (here the views' colour, matched again after
/// the second look) are computed on the calling thread for both.
#[test]
fn trials_on_two_threads_give_one_thread_s_rows() {
    let specs: Vec<ScanSpec> = (5000..5003).map(|i| scene(Object::Caterpillar, i)).collect();
    let setup = TrialSetup {
        second_look: don_vocab::SecondLook::Rematch,
        ..colour_trials(0, Keypoint::Tail)
    };
    let on = |threads| {
        let mut describe_calls = 0;
        let mut describe = |rgb: &[u8], w: u32, h: u32| {
            describe_calls += 1;
            colour_descriptors(rgb, w, h)
        };
        let rows = run_trials(&specs, &setup, threads, &mut describe, &mut |_, _| {}).unwrap();
        (format!("{rows:?}"), describe_calls)
    };
    let (one, one_calls) = on(1);
    let (two, two_calls) = on(2);
    assert!(one_calls > specs.len(), "the second look matched nothing again: {one_calls} calls");
    assert_eq!(one_calls, two_calls);
    assert_eq!(one, two, "two threads changed the rows");
}

/// The baselines do not move with the descriptor's point: the oracle's and random's rows are
/// the same to the bit whatever the descriptor matched (the methods grasp in turn in one
/// world, restored exactly between them). Before grasp v21 the restore left out the solver's
/// warm start, and this test failed on these scenes (the baselines' floats differed); in the
/// grasp stage's scenes 5000–5007 (`examples/grasp_trials`, the same two colours) a random
/// grasp's lift slip moved by 2 cm with the reference.
#[test]
fn the_baselines_rows_do_not_depend_on_the_descriptor_s_point() {
    let specs: Vec<ScanSpec> = (5000..5005).map(|i| scene(Object::Caterpillar, i)).collect();
    let baselines = |reference: &[f32]| {
        let setup = TrialSetup { reference, threshold: 0.25, ..colour_trials(0, Keypoint::Tail) };
        let rows = run_trials(&specs, &setup, 2, &mut colour_descriptors, &mut |_, _| {}).unwrap();
        let descriptor: Vec<String> = rows
            .iter()
            .filter(|r| r.method == GraspMethod::Descriptor)
            .map(|r| format!("{r:?}"))
            .collect();
        let rest: Vec<String> = rows
            .iter()
            .filter(|r| r.method != GraspMethod::Descriptor)
            .map(|r| format!("{r:?}"))
            .collect();
        (descriptor, rest)
    };
    let (orange, orange_baselines) = baselines(&[0.5, 0.2, 0.1]);
    let (blue, blue_baselines) = baselines(&[0.1, 0.3, 0.8]);
    assert_ne!(orange, blue, "the two references matched the same points: nothing is tested");
    assert_eq!(orange_baselines, blue_baselines, "the descriptor's grasp moved the baselines");
}
