//! Correspondence search for one image pair at 640×480 (10 000 attempts) and
//! its non-matches (150 per match), timed, with precision against ray-cast
//! truth; beside it the authors' rule (truncate the projected coordinate,
//! read one pixel, accept any surface not in front by > 3 mm) on the same
//! input. Run: `cargo bench -p don-dataset --bench correspond`.
//! The authors' CPU implementation measured 2.3 ms (search) and 40 ms
//! (non-matches) per pair on this kind of machine (issue 5).

use don_dataset::correspond::{Match, MatchParams, NonMatchParams, PixelSet, Regions, View, find_matches, sample_non_matches};
use don_dataset::rng::SplitMix64;
use don_geometry::camera::{Intrinsics, Pose, look_at};
use don_geometry::image::DepthImage;
use don_geometry::synthetic::SyntheticScene;
use nalgebra::{Point3, Vector3};
use std::time::Instant;

fn visible_truth(scene: &SyntheticScene, k: &Intrinsics, a: &Pose, b: &Pose, idx: u32) -> Option<(f64, f64)> {
    let o = Point3::from(a.translation.vector);
    let d = a.rotation * k.ray((idx % k.width) as f64, (idx / k.width) as f64);
    let (t, _) = scene.intersect(&o, &d)?;
    let x = o + d * t;
    let q = k.project(&(b.inverse() * x))?;
    let ob = Point3::from(b.translation.vector);
    let (tb, _) = scene.intersect(&ob, &(x - ob))?;
    ((1.0 - tb) * (x - ob).norm() < 1e-3).then_some((q.x, q.y))
}

/// The authors' rule, for comparison only.
fn authors_rule(a: View, b: View, from: &PixelSet, attempts: usize, rng: &mut SplitMix64) -> Vec<Match> {
    let a_to_b = b.camera_to_world.inverse() * a.camera_to_world;
    let mut out = Vec::new();
    for _ in 0..attempts {
        let j = rng.below(from.len());
        let px = from.pixels[j];
        let idx = px.index;
        let z = a.depth.data[idx as usize] as f64;
        if z <= 0.0 {
            continue;
        }
        let p = a_to_b * a.k.backproject(px.x as f64, px.y as f64, z);
        let Some(q) = b.k.project(&p) else { continue };
        let (ub, vb) = (q.x as i64, q.y as i64); // truncation
        if ub < 0 || vb < 0 || ub >= b.k.width as i64 || vb >= b.k.height as i64 {
            continue;
        }
        let bi = (vb * b.k.width as i64 + ub) as usize;
        let seen = b.depth.data[bi] as f64;
        if seen > 0.0 && seen >= p.z - 0.003 {
            out.push(Match { a: idx, b: bi as u32 });
        }
    }
    out
}

fn precision(scene: &SyntheticScene, k: &Intrinsics, a: &Pose, b: &Pose, m: &[Match]) -> f64 {
    let ok = m
        .iter()
        .filter(|m| visible_truth(scene, k, a, b, m.a).is_some_and(|t| ((m.b % k.width) as f64 - t.0).hypot((m.b / k.width) as f64 - t.1) <= 2.0))
        .count();
    ok as f64 / m.len().max(1) as f64
}

fn median_ms(mut v: Vec<f64>) -> f64 {
    v.sort_by(f64::total_cmp);
    v[v.len() / 2]
}

fn min_ms(v: &[f64]) -> f64 {
    v.iter().copied().fold(f64::INFINITY, f64::min)
}

fn main() {
    let scene = SyntheticScene::tabletop();
    let k = Intrinsics::carmine_640x480();
    let target = Point3::new(0.0, 0.0, 0.04);
    let pa = look_at(&Point3::new(0.45, 0.1, 0.35), &target, &Vector3::z()).unwrap();
    let pb = look_at(&Point3::new(-0.2, 0.45, 0.3), &target, &Vector3::z()).unwrap();
    let (da, ma): (DepthImage, _) = scene.render(&k, &pa);
    let (db, mb) = scene.render(&k, &pb);
    let va = View { k: &k, camera_to_world: &pa, depth: &da };
    let vb = View { k: &k, camera_to_world: &pb, depth: &db };
    for (label, from) in [("on mask A", PixelSet::from_mask(&ma, |m| m > 0)), ("whole image", PixelSet::whole(k.width, k.height))] {
        let regions = Regions::from_mask(&mb);
        let mut search = Vec::new();
        let mut non = Vec::new();
        let mut matches = Vec::new();
        let mut nm_count = 0;
        for rep in 0..200 {
            let mut rng = SplitMix64::new(rep);
            let t = Instant::now();
            matches = find_matches(va, vb, &from, &MatchParams::default(), &mut rng);
            search.push(t.elapsed().as_secs_f64() * 1e3);
            let t = Instant::now();
            let nm = sample_non_matches(&matches, &regions, &NonMatchParams::default(), &mut rng);
            non.push(t.elapsed().as_secs_f64() * 1e3);
            nm_count = nm.len();
        }
        let mut rng = SplitMix64::new(0);
        let t = Instant::now();
        let theirs = authors_rule(va, vb, &from, 10_000, &mut rng);
        let t_theirs = t.elapsed().as_secs_f64() * 1e3;
        println!(
            "{label}: search (10000 attempts) median {:.3} ms (min {:.3}) -> {} matches, precision {:.4} (within 2 px of ray-cast truth); non-matches ({nm_count}, 150/match) median {:.3} ms (min {:.3})",
            median_ms(search.clone()),
            min_ms(&search),
            matches.len(),
            precision(&scene, &k, &pa, &pb, &matches),
            median_ms(non.clone()),
            min_ms(&non)
        );
        println!("{label}: the authors' rule on the same input: {} matches, precision {:.4} ({t_theirs:.3} ms in Rust)", theirs.len(), precision(&scene, &k, &pa, &pb, &theirs));
    }
}
