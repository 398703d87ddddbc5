//! Rendering throughput and whole-scene wall time.
//!
//! `CARGO_TARGET_DIR=/work/target-sim cargo bench -p don-sim --bench render`
//! (optional args: frames of the full scene, default 300).
use don_sim::render::{RenderedFrame, Renderer};
use don_sim::world::World;
use don_sim::{ScanSpec, scan, scan_scene};
use don_vocab::Object;
use rand::SeedableRng;
use std::time::Instant;

fn main() -> anyhow::Result<()> {
    let frames: usize = std::env::args().skip(1).find_map(|a| a.parse().ok()).unwrap_or(300);
    let spec = ScanSpec {
        objects: vec![Object::Mug2, Object::Shoe0, Object::Caterpillar],
        frames: 120,
        seed: 1,
        ..Default::default()
    };
    let mut world = World::with_objects(&spec)?;
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(1);
    world.drop_and_settle(&spec, &mut rng)?;
    let traj = scan::plan(&mut world, &spec, &mut rng)?;
    let model = world.data.model().clone();
    let mut ren = Renderer::new(&model, spec.width, spec.height)?;
    let k = spec.intrinsics();
    let mut frame = RenderedFrame::default();
    for (label, seg) in [("RGB+depth", false), ("RGB+depth+segmentation", true)] {
        // warm up
        for q in traj.frames.iter().take(5) {
            world.set_arm(q);
            let p = world.camera_pose();
            ren.render(&mut world.data, &p, &k, seg, &mut frame)?;
        }
        let t = Instant::now();
        for q in &traj.frames {
            world.set_arm(q);
            let p = world.camera_pose();
            ren.render(&mut world.data, &p, &k, seg, &mut frame)?;
        }
        let dt = t.elapsed().as_secs_f64();
        println!(
            "{label} at {}x{}: {:.1} frames/s ({} frames, {:.2} s)",
            spec.width,
            spec.height,
            traj.frames.len() as f64 / dt,
            traj.frames.len(),
            dt
        );
    }
    // sensor model and PNG encoding of one frame, alone
    let sensor = don_sim::sensor::SensorModel::carmine(0.35, 1.4, true);
    let mut mm = Vec::new();
    let t = Instant::now();
    for i in 0..20 {
        sensor.apply(&frame.depth, &frame.rgb, &k, i, &mut mm);
    }
    println!(
        "sensor model at {}x{}: {:.1} ms/frame",
        spec.width,
        spec.height,
        t.elapsed().as_secs_f64() * 1e3 / 20.0
    );
    let dir = std::env::temp_dir().join(format!("don-sim-bench-png-{}", std::process::id()));
    std::fs::create_dir_all(&dir)?;
    let t = Instant::now();
    for _ in 0..10 {
        don_sim::output::write_rgb8(&dir.join("a.png"), spec.width, spec.height, &frame.rgb)?;
        don_sim::output::write_gray16(&dir.join("b.png"), spec.width, spec.height, &mm)?;
    }
    println!(
        "PNG encode+write RGB8 + gray16: {:.1} ms per pair",
        t.elapsed().as_secs_f64() * 1e3 / 10.0
    );
    let _ = std::fs::remove_dir_all(&dir);
    drop(ren);

    let dir = std::env::temp_dir().join(format!("don-sim-bench-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    let full = ScanSpec { frames, ..spec.clone() };
    let t = Instant::now();
    let s = scan_scene(&full, &dir, &mut |_, _| {})?;
    let dt = t.elapsed().as_secs_f64();
    let bytes: u64 = walk(&dir);
    println!(
        "full scene ({} frames at {}x{}, {} objects, noise on): {:.2} s wall = {:.1} frames/s; {:.0} MB written; waypoints {}/{} reached",
        s.frames,
        full.width,
        full.height,
        s.objects.len(),
        dt,
        s.frames as f64 / dt,
        bytes as f64 / 1e6,
        s.waypoints_reached,
        s.waypoints_planned
    );
    let _ = std::fs::remove_dir_all(&dir);
    Ok(())
}

fn walk(d: &std::path::Path) -> u64 {
    std::fs::read_dir(d)
        .map(|it| {
            it.flatten()
                .map(|e| {
                    let p = e.path();
                    if p.is_dir() { walk(&p) } else { e.metadata().map(|m| m.len()).unwrap_or(0) }
                })
                .sum()
        })
        .unwrap_or(0)
}
