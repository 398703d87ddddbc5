//! Keypoints against the renderer's ground truth, and the grasping hand against physics.
use don_sim::ScanSpec;
use don_sim::render::{RenderedFrame, Renderer};
use don_sim::scan::look_at;
use don_sim::world::{Q_REST, World};
use don_vocab::Object;
use nalgebra::{Isometry3, Matrix3, Point3, Rotation3, Translation3, UnitQuaternion, Vector3};

/// Each named keypoint, seen by a camera 0.4 m out along its normal, projects onto a pixel
/// whose ground-truth link is the keypoint's and whose true depth is the keypoint's (so the
/// point lies on the visible surface of the right part, not inside it or on another link).
#[test]
fn keypoints_project_onto_their_surface_in_ground_truth() {
    use Object::*;
    for object in [Caterpillar, Shoe0, Shoe5, Mug0, Mug3, Hat0, Hat4] {
        // the model has exactly the keypoints the vocabulary gives its class
        let kps = object.class().keypoints();
        let mut names: Vec<String> =
            don_sim::keypoints(object).into_iter().map(|k| k.name).collect();
        names.sort();
        let mut want: Vec<&str> = kps.iter().map(|k| k.name()).collect();
        want.sort();
        assert_eq!(names, want, "{object}");
        let spec =
            ScanSpec { objects: vec![object], width: 320, height: 240, ..Default::default() };
        let mut world = World::with_objects(&spec).unwrap();
        // floating, turned, the arm swung away so nothing but the object is near the rays
        let pose = Isometry3::from_parts(
            Translation3::new(0.7, 0.1, 0.2),
            UnitQuaternion::from_euler_angles(0.2, -0.15, 0.7),
        );
        world.set_object_pose(0, &pose);
        let mut q = Q_REST;
        q[0] = -2.8;
        world.set_arm(&q);
        let model = world.data.model().clone();
        let mut ren = Renderer::new(&model, spec.width, spec.height).unwrap();
        let k = spec.intrinsics();
        let geom_body: Vec<usize> = model.geom_bodyid().iter().map(|&b| b as usize).collect();
        let mut frame = RenderedFrame::default();
        for kp in kps {
            let (p, n, link) = world.keypoint_in_world(0, kp).unwrap();
            let cam = look_at(p + 0.4 * n, p, 0.3);
            ren.render(&mut world.data, &cam, &k, true, &mut frame).unwrap();
            let pc = cam.inverse() * Point3::from(p);
            let (u, v) = k.pixel_of(&pc).unwrap();
            let i = (v * spec.width + u) as usize;
            let g = frame.geom[i];
            assert!(g >= 0, "{object}/{kp}: nothing rendered at its pixel");
            assert_eq!(
                world.body_link[geom_body[g as usize]], link,
                "{object}/{kp}: another link at its pixel"
            );
            let dz = frame.depth[i] as f64 - pc.z;
            assert!(
                dz.abs() < 0.002,
                "{object}/{kp}: true depth {:.4} m, keypoint at {:.4} m",
                frame.depth[i],
                pc.z
            );
        }
    }
}

/// Top-down grasp across the 90 mm width of the 200 g block: the pads stop 90 mm apart, the
/// block rises with the 10 cm lift and stays through the 1 s hold, and falls back to the
/// table once the fingers open.
#[test]
fn hand_holds_a_200_g_block_through_the_lift_and_releases_it() {
    let info = don_sim::object_info(Object::PlainBlock);
    assert_eq!(info.half_extents.map(|h| (h * 1000.0).round()), [70.0, 45.0, 34.0]);
    let spec =
        ScanSpec { objects: vec![Object::PlainBlock], width: 64, height: 48, ..Default::default() };
    let mut world = World::with_objects_and_hand(&spec).unwrap();
    assert_eq!(world.model().body_mass()[world.links[0].body], 0.2);
    world.set_object_pose(0, &Isometry3::translation(0.62, 0.0, 0.036));
    world.settle(1.0);
    let z_rest = world.link_poses()[0].translation.z;
    assert!((z_rest - 0.034).abs() < 0.003, "block rests at z = {z_rest}");
    // hand frame: z (approach) down, x (closing) along world y
    let rot = Rotation3::from_matrix_unchecked(Matrix3::from_columns(&[
        Vector3::y(),
        Vector3::x(),
        -Vector3::z(),
    ]));
    let tcp = Isometry3::from_parts(
        Translation3::new(0.62, 0.0, z_rest),
        UnitQuaternion::from_rotation_matrix(&rot),
    );
    let out = world.execute_grasp(&tcp, 0.105, 1);
    assert!(out.pinched, "{out:?}");
    assert!(
        (out.closed_width_m - 0.09).abs() < 0.004,
        "pads closed to {:.4} m on a 90 mm block",
        out.closed_width_m
    );
    assert!(out.held && (out.rise_m - 0.10).abs() < 0.01, "{out:?}");
    let z_lifted = world.link_poses()[0].translation.z;
    assert!(z_lifted > z_rest + 0.09, "block at {z_lifted} after the lift");
    world.release_hand(1.0);
    let z_after = world.link_poses()[0].translation.z;
    assert!(z_after < z_rest + 0.01, "block at {z_after} after release (rested at {z_rest})");
}

/// A mug is hollow to the hand as it is to the eye: pads lowered 5 cm into a standing mug's
/// opening, clear of its wall by what the mesh shows, touch nothing and leave it where it
/// stood. (MuJoCo collides a mesh as its convex hull, a solid cup: the pad used to stop on
/// the opening and tip the mug.)
#[test]
fn pads_in_a_mug_s_opening_touch_nothing() {
    let info = don_sim::object_info(Object::Mug0);
    let spec =
        ScanSpec { objects: vec![Object::Mug0], width: 64, height: 48, ..Default::default() };
    let mut world = World::with_objects_and_hand(&spec).unwrap();
    world.set_object_pose(0, &Isometry3::translation(0.62, 0.0, 0.001));
    world.settle(1.0);
    let before = world.link_poses()[0];
    assert!((before.rotation * Vector3::z()).z > 0.999, "the mug stands");
    let top = before.translation.z + info.center[2] + info.half_extents[2];
    // hand frame: approach straight down, closing along world y; pads nearly closed span
    // ±20 mm by ±12 mm, inside the opening of a mug at least 60 mm across
    assert!(info.half_extents[1] > 0.03, "mug_0 is {:.3} m across", 2.0 * info.half_extents[1]);
    let rot = Rotation3::from_matrix_unchecked(Matrix3::from_columns(&[
        Vector3::y(),
        Vector3::x(),
        -Vector3::z(),
    ]));
    let tcp = Isometry3::from_parts(
        Translation3::new(before.translation.x, before.translation.y, top - 0.02),
        UnitQuaternion::from_rotation_matrix(&rot),
    );
    let out = world.execute_grasp(&tcp, 0.004, 1);
    assert!(out.pad_contacts.iter().all(|c| c.is_empty()), "the pads touched the mug: {out:?}");
    let after = world.link_poses()[0];
    let moved = (after.translation.vector - before.translation.vector).norm();
    let turned = after.rotation.angle_to(&before.rotation).to_degrees();
    assert!(moved < 0.002 && turned < 1.0, "the mug moved {moved:.4} m and turned {turned:.2}°");
}

/// An open shoe's heel counter is a wall the hand can straddle (grasp v18): shoe_0 standing,
/// the pads lowered from above 4 cm apart astride the counter's back (the closing axis along
/// the heel's normal, the pads' centre line in the 5 mm wall's middle, the TCP 2 cm above the
/// heel point, so the inner pad goes down into the foot's opening and the palm clears the
/// collar), close on the wall to its thickness and what the rubber gives, and lift the shoe
/// by it through the hold, both pads within 2 cm of the heel point. On the closed shoe (collect
/// v1's) the inner pad's place is inside the solid heel.
#[test]
fn a_pinch_straddling_an_open_shoe_s_heel_counter_lifts_it() {
    use don_sim::hand::Hand;
    use don_vocab::Keypoint;
    let spec =
        ScanSpec { objects: vec![Object::Shoe0], width: 64, height: 48, ..Default::default() };
    for yaw in [0.4f64, 2.5] {
        let mut world = World::with_objects_and_hand_of(&spec, Hand::Compliant).unwrap();
        let pose = Isometry3::from_parts(
            Translation3::new(0.62, 0.0, 0.002),
            UnitQuaternion::from_euler_angles(0.0, 0.0, yaw),
        );
        world.set_object_pose(0, &pose);
        world.settle(1.0);
        assert!((world.link_poses()[0].rotation * Vector3::z()).z > 0.99, "the shoe stands");
        let (p, n, _) = world.keypoint_in_world(0, Keypoint::Heel).unwrap();
        let x = Vector3::new(n.x, n.y, 0.0).normalize();
        let a = -Vector3::z();
        let rot = Rotation3::from_matrix_unchecked(Matrix3::from_columns(&[x, a.cross(&x), a]));
        let c = p - x * don_sim::objects::SHOE_WALL_M / 2.0;
        let tcp = Isometry3::from_parts(
            Translation3::new(c.x, c.y, p.z + 0.02),
            UnitQuaternion::from_rotation_matrix(&rot),
        );
        let out = world.execute_grasp(&tcp, 0.04, 1);
        let wall = don_sim::objects::SHOE_WALL_M;
        assert!(
            out.pinched && out.closed_width_m > wall && out.closed_width_m < wall + 0.004,
            "yaw {yaw}: closed to {:.4} m on a {wall} m wall: {out:?}",
            out.closed_width_m
        );
        assert!(out.held, "yaw {yaw}: {out:?}");
        let d = out.pad_distance_to(&[p.x, p.y, p.z]);
        assert!(d.iter().all(|d| *d < 0.02), "yaw {yaw}: pads {d:?} m from the heel point");
    }
}
