//! IK accuracy, FK × extrinsic consistency, and spec validation errors (no rendering).
use don_sim::world::{Q_REST, World, flange_from_camera, joint_limits};
use don_sim::{ScanSpec, SimError, ik, scan_scene, validate};
use don_vocab::Object;
use nalgebra::Vector3;
use rand::{Rng, SeedableRng};

mod common;

#[test]
fn ik_reaches_sampled_targets_within_1mm_and_half_degree() {
    let mut world = World::rig(64, 48).unwrap();
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(42);
    let lim = joint_limits();
    let mut solved = 0;
    for trial in 0..25 {
        // a reachable target: forward kinematics of a random posture near the scanning postures
        // (within the limits less 2°: the solver keeps a 0.5° safety margin)
        let m = 2f64.to_radians();
        let q_true: [f64; 7] = std::array::from_fn(|k| {
            (Q_REST[k] + rng.random_range(-0.7..0.7)).clamp(lim[k].0 + m, lim[k].1 - m)
        });
        world.set_arm(&q_true);
        let target = world.camera_pose();
        let start = Q_REST;
        let sol = ik::solve(&mut world, &target, start, 4, trial)
            .expect("IK failed on a reachable target");
        // independent check: FK at the returned joints
        world.set_arm(&sol.q);
        let reached = world.camera_pose();
        let pos = (reached.translation.vector - target.translation.vector).norm();
        let ang = (reached.rotation.inverse() * target.rotation).angle().to_degrees();
        assert!(pos < 1e-3, "trial {trial}: position error {pos} m");
        assert!(ang < 0.5, "trial {trial}: rotation error {ang}°");
        for k in 0..7 {
            assert!(sol.q[k] >= lim[k].0 && sol.q[k] <= lim[k].1, "joint {k} outside its limits");
        }
        solved += 1;
    }
    assert_eq!(solved, 25);
}

#[test]
fn ik_reaches_gaze_targets_over_the_table() {
    // targets as the scanner makes them: looking at a point on the table from 0.5 m, from the
    // left and right of the objects, 40°–85° from the robot's side (views from the robot's side
    // at 0.5 m need the elbow folded past J4's 120°, views from the far side put the wrist
    // beyond the 0.82 m reach: both are correctly unreachable and the scanner skips them)
    let mut world = World::rig(64, 48).unwrap();
    let gaze = Vector3::new(0.62, 0.0, 0.04);
    let mut reached = 0;
    let n = 12;
    for i in 0..n {
        let side = if i % 2 == 0 { 1.0 } else { -1.0 };
        let az = std::f64::consts::PI + side * (40.0 + 45.0 * (i / 2) as f64 / 5.0).to_radians();
        let el = 55f64.to_radians();
        let eye = gaze + 0.5 * Vector3::new(el.cos() * az.cos(), el.cos() * az.sin(), el.sin());
        let target = don_sim::scan::look_at(eye, gaze, 0.15 * i as f64 - 0.8);
        if let Some(sol) = ik::solve(&mut world, &target, Q_REST, 4, i as u64) {
            world.set_arm(&sol.q);
            let p = world.camera_pose();
            assert!((p.translation.vector - target.translation.vector).norm() < 1e-3);
            assert!((p.rotation.inverse() * target.rotation).angle().to_degrees() < 0.5);
            // the optical axis passes through the gaze point
            let ray = p.rotation * Vector3::z();
            let to = gaze - p.translation.vector;
            assert!((to - ray * ray.dot(&to)).norm() < 1e-3);
            reached += 1;
        }
    }
    assert_eq!(reached, n, "only {reached} of {n} gaze targets reached");
}

#[test]
fn recorded_pose_is_forward_kinematics_times_extrinsic() {
    let mut world = World::rig(64, 48).unwrap();
    world.set_arm(&[0.3, 0.5, -0.2, -1.2, 0.4, 0.9, 1.0]);
    let site = world.camera_pose();
    let composed = world.flange_pose() * flange_from_camera();
    assert!((site.translation.vector - composed.translation.vector).norm() < 1e-9);
    assert!((site.rotation.inverse() * composed.rotation).angle() < 1e-9);
    // a declared calibration error perturbs the recorded extrinsic by exactly its magnitudes
    let rec = don_sim::world::recorded_flange_from_camera(0.004, 0.7, 9);
    let d = flange_from_camera().inverse() * rec;
    assert!((d.translation.vector.norm() - 0.004).abs() < 1e-12);
    assert!((d.rotation.angle().to_degrees() - 0.7).abs() < 1e-9);
}

#[test]
fn bad_specs_give_clear_errors() {
    // an unknown object cannot be declared: a spec's objects are the vocabulary's words
    let e = serde_json::from_str::<ScanSpec>(r#"{"objects": ["mug_9"]}"#).unwrap_err();
    let msg = e.to_string();
    assert!(msg.contains("mug_9") && msg.contains("mug_0") && msg.contains("cereal_box"), "{msg}");
    let zero = ScanSpec { frames: 0, ..Default::default() };
    assert_eq!(validate(&zero).unwrap_err(), SimError::ZeroFrames);
    assert!(validate(&zero).unwrap_err().to_string().contains("frames"));
    // scan_scene refuses a bad spec before touching the folder
    let dir = common::tmp_dir("bad");
    let err = scan_scene(&zero, &dir.join("scene"), &mut |_, _| {}).unwrap_err();
    assert!(err.to_string().contains("frames"), "{err}");
    assert!(!dir.join("scene").exists());

    let far = ScanSpec { workspace_center: [2.0, 0.0], ..Default::default() };
    let e = validate(&far).unwrap_err();
    assert!(matches!(e, SimError::UnreachableWorkspace(_)), "{e:?}");
    assert!(e.to_string().contains("reach"), "{e}");

    let under_base = ScanSpec { workspace_center: [0.1, 0.0], ..Default::default() };
    assert!(matches!(validate(&under_base).unwrap_err(), SimError::UnreachableWorkspace(_)));

    let ranges =
        ScanSpec { camera_distance_min_m: 0.8, camera_distance_max_m: 0.5, ..Default::default() };
    assert!(matches!(validate(&ranges).unwrap_err(), SimError::InvalidParam { .. }));
    let depth = ScanSpec { depth_min_m: 1.5, depth_max_m: 1.4, ..Default::default() };
    assert!(validate(&depth).unwrap_err().to_string().contains("depth_min_m"));
    assert!(matches!(
        validate(&ScanSpec { objects: vec![], ..Default::default() }).unwrap_err(),
        SimError::NoObjects
    ));
    assert!(matches!(
        validate(&ScanSpec { width: 0, ..Default::default() }).unwrap_err(),
        SimError::BadResolution { .. }
    ));
    assert!(validate(&ScanSpec::default()).is_ok());
    for &object in don_vocab::Object::ALL {
        assert!(validate(&ScanSpec::new(&[object])).is_ok(), "{object}");
    }
}

#[test]
fn workspace_that_passes_the_reach_bound_but_has_no_ik_solution_errors() {
    // at the edge of reach and seen only from far away: validate's geometric bound passes,
    // but no viewpoint is reachable without collision → a clear error, no scene written
    let spec = ScanSpec {
        objects: vec![Object::PlainBlock],
        frames: 4,
        width: 64,
        height: 48,
        workspace_center: [1.0, 0.0],
        camera_distance_min_m: 0.55,
        camera_distance_max_m: 0.6,
        elevation_min_deg: 5.0,
        elevation_max_deg: 10.0,
        azimuth_span_deg: 40.0,
        ..Default::default()
    };
    validate(&spec).expect("the geometric reach bound lets this one through");
    let dir = common::tmp_dir("unreachable");
    let err = scan_scene(&spec, &dir, &mut |_, _| {}).unwrap_err();
    assert!(err.to_string().contains("unreachable workspace"), "{err}");
    let sim = err.downcast_ref::<SimError>().expect("a SimError");
    assert!(matches!(sim, SimError::NoReachableViewpoints { reached: 0 | 1, .. }), "{sim:?}");
    assert!(!dir.join("poses.json").exists());
}
