//! One hand-made pinch of an end keypoint (a shoe's heel or toe), no views or planner: what the
//! hand alone holds there. `cargo run --release -p don-sim --example heel_probe -- OBJECT
//! FIRST_SCENE N [INSET_M [KEYPOINT]]`: per trial scene (seeded as the grasp trials example's
//! were before it took the stage's scenes, issue 34), a vertical approach with the closing axis across the end
//! (perpendicular to the keypoint's outward normal, level), the pads' centre line set back
//! INSET_M (default 0.012) from the keypoint along that normal, the pads' lower ends 4 mm above
//! the table or at the keypoint's height; it prints the pinch width, the rise, whether it held
//! and each pad's distance to the keypoint (docs/grasping.md, grasp v17), then where each pad
//! touched (how far behind the keypoint, how high). With a sixth argument
//! `straddle DZ_M OPENING_M` the pinch straddles the open shoe's heel counter instead (grasp
//! v18): the closing axis along the keypoint's normal, the pads' centre line INSET_M behind it
//! (the wall's middle: half of `don_sim::objects::SHOE_WALL_M`), the TCP DZ_M above the keypoint, the
//! pads OPENING_M apart. `side DZ_M OPENING_M [TILT_DEG]` straddles it on a shoe lying on its
//! side (session 23, docs/grasping.md): the approach tilted TILT_DEG (default 90) from straight down
//! toward the opening, which faces sideways, the TCP DZ_M back along it; scenes where the
//! opening does not face sideways are skipped.
use don_sim::trial::TrialWorld;
use nalgebra::{Isometry3, Matrix3, Rotation3, Translation3, UnitQuaternion, Vector3};

fn main() -> anyhow::Result<()> {
    let args: Vec<String> = std::env::args().collect();
    let object: don_vocab::Object =
        args.get(1).map_or(Ok(don_vocab::Object::Shoe0), |s| s.parse())?;
    let first: u64 = args.get(2).and_then(|s| s.parse().ok()).unwrap_or(5000);
    let n: u64 = args.get(3).and_then(|s| s.parse().ok()).unwrap_or(4);
    let inset: f64 = args.get(4).and_then(|s| s.parse().ok()).unwrap_or(0.012);
    let kp: don_vocab::Keypoint =
        args.get(5).map_or(Ok(don_vocab::Keypoint::Heel), |s| s.parse())?;
    let side = args.get(6).is_some_and(|s| s == "side");
    let straddle = side || args.get(6).is_some_and(|s| s == "straddle");
    let dz: f64 = args.get(7).and_then(|s| s.parse().ok()).unwrap_or(0.02);
    let opening: f64 = args.get(8).and_then(|s| s.parse().ok()).unwrap_or(0.04);
    let tilt_deg: f64 = args.get(9).and_then(|s| s.parse().ok()).unwrap_or(90.0);
    for i in first..first + n {
        let spec = don_sim::ScanSpec::probe(&[object], i);
        let mut trial = TrialWorld::new(&spec)?;
        let (p, nrm, _) = trial.world.keypoint_in_world(0, kp).unwrap();
        let pose = trial.world.link_poses()[0];
        let up = pose.rotation * Vector3::z();
        // side: the approach tilted TILT_DEG from straight down toward the opening's level
        // facing (a shoe on its side), the closing axis along the keypoint's normal made square
        // to it
        let a = if side {
            let h = Vector3::new(up.x, up.y, 0.0);
            if h.norm() < 0.5 {
                println!(
                    "scene {i}: the opening faces {:.2?}, not sideways: skipped",
                    up.as_slice()
                );
                continue;
            }
            let t = tilt_deg.to_radians();
            -(h.normalize() * t.sin() + Vector3::z() * t.cos())
        } else {
            -Vector3::z()
        };
        let nh = (nrm - a * a.dot(&nrm)).normalize();
        let x = if straddle { nh } else { Vector3::new(-nh.y, nh.x, 0.0) };
        let y = a.cross(&x);
        let r = Rotation3::from_matrix_unchecked(Matrix3::from_columns(&[x, y, a]));
        let c = p - nh * inset;
        let c = if straddle { c - a * dz } else { c };
        let z = if straddle { c.z } else { c.z.max(don_sim::hand::PAD_HALF[2] + 0.004) };
        let tcp = Isometry3::from_parts(
            Translation3::new(c.x, c.y, z),
            UnitQuaternion::from_rotation_matrix(&r),
        );
        let out = trial.world.execute_grasp(&tcp, if straddle { opening } else { 0.10 }, 1);
        println!(
            "scene {i}: {kp} at {:.3?} normal {:.2?} up {:.2?}: pinched {} width {:.3} rise {:.3} held {} pads {:.3?} moved close {:.3} lift {:.3}",
            p.as_slice(),
            nrm.as_slice(),
            up.as_slice(),
            out.pinched,
            out.closed_width_m,
            out.rise_m,
            out.held,
            out.pad_distance_to(&[p.x, p.y, p.z]),
            out.close_shift_m,
            out.lift_slip_m
        );
        // where each pad touched once closed: how far behind the keypoint along its level
        // normal, and how high
        let span = |v: Vec<f64>| {
            v.into_iter().fold((f64::INFINITY, f64::NEG_INFINITY), |(a, b), x| (a.min(x), b.max(x)))
        };
        for (k, pad) in out.pad_contacts.iter().enumerate() {
            let behind = span(pad.iter().map(|q| (p - Vector3::from(*q)).dot(&nh)).collect());
            let height = span(pad.iter().map(|q| q[2]).collect());
            println!(
                "  pad {k}: {} contacts, {:.3?} m behind the keypoint, {:.3?} m high",
                pad.len(),
                behind,
                height
            );
        }
    }
    Ok(())
}
