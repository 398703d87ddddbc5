//! Which pre-set trial views the arm reaches, and why not: `cargo run --release -p don-sim --example views -- OBJECT FIRST_SCENE N [AZIMUTHS_DEG,… ELEVATION_DEG]`.
//! Per scene: where the object's first link lies and where its z axis points (a mug standing
//! has it up); per view: the IK's errors, or what the arm touches there.
use don_sim::trial::{TrialWorld, ViewPreset};

fn main() -> anyhow::Result<()> {
    let args: Vec<String> = std::env::args().collect();
    let arg = |i: usize, d: f64| args.get(i).and_then(|s| s.parse().ok()).unwrap_or(d);
    let object: don_vocab::Object =
        args.get(1).map_or(Ok(don_vocab::Object::Caterpillar), |s| s.parse())?;
    let (first, n) = (arg(2, 5000.0) as u64, arg(3, 4.0) as u64);
    let d = ViewPreset::default();
    let azimuths_deg = args
        .get(4)
        .map(|s| s.split(',').map(|a| a.parse()).collect::<Result<Vec<f64>, _>>())
        .transpose()?
        .unwrap_or(d.azimuths_deg);
    let preset = ViewPreset { azimuths_deg, elevation_deg: arg(5, d.elevation_deg) };
    for i in first..first + n {
        let spec = don_sim::ScanSpec::probe(&[object], i);
        let mut trial = TrialWorld::new(&spec)?;
        let pose = trial.world.link_poses()[0];
        println!(
            "scene {i}: {object} at {:.3?}, its z axis {:.2?}",
            pose.translation.vector.as_slice(),
            (pose.rotation * nalgebra::Vector3::z()).as_slice()
        );
        for (v, vp) in preset.viewpoints(spec.workspace_center).iter().enumerate() {
            let seed = don_sim::world::World::seed_mix(spec.seed, &format!("view-ik/{v}"));
            let line = match don_sim::ik::solve(
                &mut trial.world,
                &vp.pose(),
                don_sim::world::Q_REST,
                4,
                seed,
            ) {
                None => "IK did not converge".to_string(),
                Some(sol) => {
                    trial.world.set_arm(&sol.q);
                    match trial.world.arm_contacts().first() {
                        None => format!(
                            "reached (pos {:.1} mm, rot {:.2}°)",
                            sol.pos_err * 1e3,
                            sol.rot_err.to_degrees()
                        ),
                        Some((a, b)) => format!("touches: {a} / {b}"),
                    }
                }
            };
            println!(
                "scene {i} view {v} (az {:+.0}°): {line}",
                (vp.az - (-vp.look.y).atan2(-vp.look.x)).to_degrees()
            );
        }
    }
    Ok(())
}
