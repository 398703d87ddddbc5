//! Correspondence search for one image pair at 640×480 (10 000 attempts) and
//! its non-matches (150 per match), timed, with precision against ray-cast
//! truth; beside it the authors' rule (truncate the projected coordinate,
//! read one pixel, accept any surface not in front by > 3 mm) on the same
//! input. Run: `cargo bench -p don-dataset --bench correspond`.
//!
//! Each search is timed three ways: one pair at a time called from outside
//! the thread pool (rayon hands the call to a pool thread and back), one pair
//! at a time from a pool thread (as the sample stage calls it), and many
//! pairs in parallel (as the sample stage runs them: time per pair).
//! The authors' CPU implementation measured 2.3 ms (search) and 40 ms
//! (non-matches) per pair on this kind of machine (issue 5).

use don_dataset::correspond::{
    Match, MatchParams, NonMatchParams, PixelSet, Regions, View, find_matches, sample_non_matches,
};
use don_dataset::rng::SplitMix64;
use don_geometry::camera::{Intrinsics, Pose, look_at};
use don_geometry::image::{DepthImage, MaskImage};
use don_geometry::synthetic::SyntheticScene;
use nalgebra::{Point3, Vector3};
use rayon::prelude::*;
use std::time::Instant;

/// The authors' rule, for comparison only.
fn authors_rule(
    a: View,
    b: View,
    from: &PixelSet,
    attempts: usize,
    rng: &mut SplitMix64,
) -> Vec<Match> {
    let a_to_b = b.camera_to_world.inverse() * a.camera_to_world;
    let mut out = Vec::new();
    for _ in 0..attempts {
        let j = rng.below(from.len());
        let px = from.get(j);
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
        .filter(|m| {
            scene.true_match(k, a, b, m.a).is_some_and(|t| {
                ((m.b % k.width) as f64 - t.0).hypot((m.b / k.width) as f64 - t.1) <= 2.0
            })
        })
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

/// One pair's search input, and where its non-matches are drawn.
#[derive(Clone, Copy)]
struct Input<'a> {
    a: View<'a>,
    b: View<'a>,
    from: &'a PixelSet,
    params: &'a MatchParams,
    regions: &'a Regions,
}

/// Search and non-matches for one pair `reps` times in a row on `pool`,
/// each timed: called from this (non-pool) thread, or from inside the pool
/// as the sample stage calls it. The non-matches between searches also push
/// the search's images out of cache, as other work does in a real run.
fn time_one_pair(
    pool: &rayon::ThreadPool,
    inside: bool,
    input: Input,
    reps: u64,
) -> (Vec<f64>, Vec<f64>, usize) {
    let Input { a, b, from, params, regions } = input;
    let mut search = Vec::new();
    let mut non = Vec::new();
    let mut nm_count = 0;
    let mut one = |rep: u64, search: &mut Vec<f64>| {
        let mut rng = SplitMix64::new(rep);
        let t = Instant::now();
        let matches = if inside {
            find_matches(a, b, from, params, &mut rng)
        } else {
            pool.install(|| find_matches(a, b, from, params, &mut rng))
        };
        search.push(t.elapsed().as_secs_f64() * 1e3);
        let t = Instant::now();
        let nm = pool.install(|| {
            sample_non_matches(&matches, regions, &NonMatchParams::default(), &mut rng)
        });
        non.push(t.elapsed().as_secs_f64() * 1e3);
        nm_count = nm.len();
    };
    if inside {
        pool.install(|| (0..reps).for_each(|rep| one(rep, &mut search)));
    } else {
        (0..reps).for_each(|rep| one(rep, &mut search));
    }
    (search, non, nm_count)
}

/// Eight views around the object, for the many-pairs run: 8 × 1.2 MB of
/// depth does not stay in cache, as a scene's frames do not in the stage.
fn ring_of_views(
    scene: &SyntheticScene,
    k: &Intrinsics,
    target: &Point3<f64>,
) -> Vec<(Pose, DepthImage, MaskImage)> {
    (0..8)
        .map(|i| {
            let phi = i as f64 * std::f64::consts::TAU / 8.0;
            let pose = look_at(
                &Point3::new(0.45 * phi.cos(), 0.45 * phi.sin(), 0.3 + 0.05 * (i % 2) as f64),
                target,
                &Vector3::z(),
            )
            .unwrap();
            let (d, m) = scene.render(k, &pose);
            (pose, d, m)
        })
        .collect()
}

/// Many pairs of the ring's views in parallel on `pool`, as the sample stage runs them
/// (each view with its next three), five rounds: how many pairs a round searches, and each
/// round's time per pair.
fn time_many_pairs(
    pool: &rayon::ThreadPool,
    k: &Intrinsics,
    ring: &[(Pose, DepthImage, MaskImage)],
    froms: &[PixelSet],
    params: &MatchParams,
) -> (usize, Vec<f64>) {
    let ring_pairs: Vec<(usize, usize)> =
        (0..8).flat_map(|i| [(i, (i + 1) % 8), (i, (i + 2) % 8), (i, (i + 3) % 8)]).collect();
    let mut per_pair = Vec::new();
    for round in 0..5u64 {
        let t = Instant::now();
        let n: usize = pool.install(|| {
            (0..ring_pairs.len() * 8)
                .into_par_iter()
                .map(|i| {
                    let (ia, ib) = ring_pairs[i % ring_pairs.len()];
                    let a = View { k, camera_to_world: &ring[ia].0, depth: &ring[ia].1 };
                    let b = View { k, camera_to_world: &ring[ib].0, depth: &ring[ib].1 };
                    find_matches(
                        a,
                        b,
                        &froms[ia],
                        params,
                        &mut SplitMix64::new(round * 1000 + i as u64),
                    )
                    .len()
                })
                .sum()
        });
        per_pair.push(t.elapsed().as_secs_f64() * 1e3 / (ring_pairs.len() * 8) as f64);
        std::hint::black_box(n);
    }
    (ring_pairs.len() * 8, per_pair)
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
    let ring = ring_of_views(&scene, &k, &target);
    let pools: Vec<(usize, rayon::ThreadPool)> = [rayon::current_num_threads(), 1]
        .into_iter()
        .map(|n| (n, rayon::ThreadPoolBuilder::new().num_threads(n).build().unwrap()))
        .collect();
    // The sample stage's default edge margin is 2 (`sample.edge_margin_px`); 1 is MatchParams' default.
    let configs = [("on mask A", true, 2), ("on mask A", true, 1), ("whole image", false, 2)];
    for (label, on_mask, margin) in configs {
        let from = if on_mask {
            PixelSet::from_mask(&ma, |m| m > 0)
        } else {
            PixelSet::whole(k.width, k.height)
        };
        let params = MatchParams { edge_margin_px: margin, ..MatchParams::default() };
        let regions = Regions::from_mask(&mb);
        let matches = find_matches(va, vb, &from, &params, &mut SplitMix64::new(0));
        println!(
            "{label}, edge margin {margin} px: 10000 attempts -> {} matches, precision {:.4} (within 2 px of ray-cast truth)",
            matches.len(),
            precision(&scene, &k, &pa, &pb, &matches)
        );
        let froms: Vec<PixelSet> = ring
            .iter()
            .map(|(_, _, m)| {
                if on_mask {
                    PixelSet::from_mask(m, |v| v > 0)
                } else {
                    PixelSet::whole(k.width, k.height)
                }
            })
            .collect();
        for (threads, pool) in &pools {
            for inside in [false, true] {
                let (search, non, nm_count) = time_one_pair(
                    pool,
                    inside,
                    Input { a: va, b: vb, from: &from, params: &params, regions: &regions },
                    1000,
                );
                let caller = if inside {
                    "from a pool worker, as `sample` calls it"
                } else {
                    "from outside the pool"
                };
                println!(
                    "  {threads} thread(s), one pair at a time, {caller}: search median {:.3} ms (min {:.3}); non-matches ({nm_count}, 150/match) median {:.3} ms (min {:.3})",
                    median_ms(search.clone()),
                    min_ms(&search),
                    median_ms(non.clone()),
                    min_ms(&non)
                );
            }
            let (pairs, per_pair) = time_many_pairs(pool, &k, &ring, &froms, &params);
            println!(
                "  {threads} thread(s), {pairs} pairs of 8 views in parallel, as `sample` runs them: search {:.3} ms per pair (median of 5 rounds; min {:.3})",
                median_ms(per_pair.clone()),
                min_ms(&per_pair)
            );
        }
        let mut rng = SplitMix64::new(0);
        let t = Instant::now();
        let theirs = authors_rule(va, vb, &from, 10_000, &mut rng);
        let t_theirs = t.elapsed().as_secs_f64() * 1e3;
        println!(
            "  the authors' rule on the same input: {} matches, precision {:.4} ({t_theirs:.3} ms in Rust)",
            theirs.len(),
            precision(&scene, &k, &pa, &pb, &theirs)
        );
    }
}
