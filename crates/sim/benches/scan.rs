//! View coverage and wall time of whole scans at collect's default ranges.
//!
//! `nice -n 15 cargo bench -j 1 -p don-sim --bench scan -- coverage [SCENES] [--v1]`: for every
//! object class, SCENES scenes (default 20) of 120 frames at 320×240; per scene the fraction of
//! frames whose ground-truth segmentation holds object pixels; prints each class's
//! distribution. `--v1`: collect v1's scenes (no variation, joint-space path);
//! `--class=NAME`: that class only.
//! `... -- time [SCENES]`: wall time of `scan_scene` (the whole scene folder) for SCENES
//! caterpillar scenes (default 4), each scanned as v1 and as now, alternately, one scan at a time.
use don_sim::render::{RenderedFrame, Renderer};
use don_sim::world::World;
use don_sim::{ScanSpec, Variation, scan, scan_scene};
use don_vocab::{Object, ObjectClass};
use rand::SeedableRng;
use std::time::Instant;

/// The scene `collect` declares by default (its params, not the sim's defaults); `v1`: as
/// collect v1 declared it.
fn collect_default(objects: &[Object], seed: u64, v1: bool) -> ScanSpec {
    let v1 = if v1 {
        ScanSpec { variation: Variation::None, keep_in_view: false, ..Default::default() }
    } else {
        ScanSpec::default()
    };
    ScanSpec {
        objects: objects.to_vec(),
        frames: 120,
        width: 320,
        height: 240,
        seed,
        scene_index: seed % 1000,
        azimuth_span_deg: 240.0,
        ..v1
    }
}

/// Fraction of the planned frames whose segmentation shows an object, and waypoints reached.
fn coverage(spec: &ScanSpec) -> anyhow::Result<(f64, usize)> {
    let mut world = World::with_objects(spec)?;
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(World::seed_mix(spec.seed, "scene"));
    world.drop_and_settle(spec, &mut rng)?;
    let traj = scan::plan(&mut world, spec, &mut rng)?;
    let model = world.data.model().clone();
    let mut ren = Renderer::new(&model, spec.width, spec.height)?;
    let k = spec.intrinsics();
    let mut frame = RenderedFrame::default();
    let body = model.geom_bodyid();
    let mut seen = 0;
    for q in &traj.frames {
        world.set_arm(q);
        let pose = world.camera_pose();
        ren.render(&mut world.data, &pose, &k, true, &mut frame)?;
        if frame.geom.iter().any(|&g| g >= 0 && world.body_object[body[g as usize] as usize] > 0) {
            seen += 1;
        }
    }
    Ok((seen as f64 / traj.frames.len() as f64, traj.waypoints.len()))
}

fn quantile(sorted: &[f64], q: f64) -> f64 {
    sorted[((sorted.len() - 1) as f64 * q).round() as usize]
}

fn main() -> anyhow::Result<()> {
    let v1 = std::env::args().any(|a| a == "--v1");
    let only = std::env::args().find_map(|a| a.strip_prefix("--class=").map(String::from));
    let args: Vec<String> = std::env::args().skip(1).filter(|a| !a.starts_with("--")).collect();
    let what = args.first().map(String::as_str).unwrap_or("coverage");
    let n: Option<usize> = args.get(1).and_then(|s| s.parse().ok());
    match what {
        "coverage" => {
            let n = n.unwrap_or(20);
            println!(
                "view coverage{}: frames with object pixels / 120, {n} scenes per class, 320x240, collect's default ranges",
                if v1 { " of v1 scenes" } else { "" }
            );
            println!(
                "{:<12} {:>6} {:>6} {:>6} {:>6} {:>6} {:>9} {:>10}",
                "class", "min", "p10", "median", "mean", "max", "≥95 %", "waypoints"
            );
            let mut all = Vec::new();
            for class in
                ObjectClass::ALL.iter().filter(|c| only.as_deref().is_none_or(|o| o == c.name()))
            {
                let names: Vec<Object> =
                    Object::ALL.iter().copied().filter(|o| o.class() == *class).collect();
                let mut cov = Vec::new();
                let mut wp = 0;
                for i in 0..n {
                    let seed = don_sim::texture::hash_str(&format!("coverage/{class}/{i}"));
                    let (c, w) = coverage(&collect_default(&[names[i % names.len()]], seed, v1))?;
                    cov.push(c);
                    wp += w;
                }
                all.extend(cov.iter().copied());
                cov.sort_by(f64::total_cmp);
                let mean = cov.iter().sum::<f64>() / n as f64;
                let ok = cov.iter().filter(|&&c| c >= 0.95).count();
                println!(
                    "{class:<12} {:>6.3} {:>6.3} {:>6.3} {mean:>6.3} {:>6.3} {:>6}/{n} {:>10.1}",
                    cov[0],
                    quantile(&cov, 0.1),
                    quantile(&cov, 0.5),
                    cov[n - 1],
                    ok,
                    wp as f64 / n as f64
                );
            }
            all.sort_by(f64::total_cmp);
            println!(
                "all: min {:.3}, p10 {:.3}, median {:.3}, {} of {} scenes ≥ 0.95",
                all[0],
                quantile(&all, 0.1),
                quantile(&all, 0.5),
                all.iter().filter(|&&c| c >= 0.95).count(),
                all.len()
            );
        }
        "time" => {
            let n = n.unwrap_or(4);
            let dir =
                std::env::temp_dir().join(format!("don-sim-bench-scan-{}", std::process::id()));
            let mut times = [Vec::new(), Vec::new()];
            for i in 0..n {
                // alternate which goes first, so a drifting load hits both alike
                for k in [i % 2, 1 - i % 2] {
                    let _ = std::fs::remove_dir_all(&dir);
                    let spec = collect_default(&[Object::Caterpillar], 7 + i as u64, k == 0);
                    let t = Instant::now();
                    let s = scan_scene(&spec, &dir, &mut |_, _| {})?;
                    let dt = t.elapsed().as_secs_f64();
                    println!(
                        "scene {i} {}: {dt:.2} s ({} frames, {}/{} waypoints)",
                        ["v1 ", "now"][k],
                        s.frames,
                        s.waypoints_reached,
                        s.waypoints_planned
                    );
                    times[k].push(dt);
                }
            }
            let _ = std::fs::remove_dir_all(&dir);
            for (k, t) in times.iter_mut().enumerate() {
                t.sort_by(f64::total_cmp);
                println!(
                    "120-frame 320x240 caterpillar scan, {}: median {:.2} s, min {:.2} s over {n} scenes",
                    ["v1 ", "now"][k],
                    quantile(t, 0.5),
                    t[0]
                );
            }
        }
        other => anyhow::bail!("unknown mode {other:?}: coverage or time"),
    }
    Ok(())
}
