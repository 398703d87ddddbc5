//! Correspondences against independent truth: an analytic tabletop scene
//! (don_geometry::synthetic) whose depth is exact; the truth of a match is
//! found by ray casting the primitives, not by reading depth images.

use don_dataset::correspond::{
    Match, MatchParams, NonMatchParams, PixelSet, Regions, View, find_matches, sample_non_matches,
};
use don_dataset::pairs::{PairParams, differ_enough, pick_pair};
use don_dataset::rng::SplitMix64;
use don_geometry::camera::{Intrinsics, Pose, look_at};
use don_geometry::synthetic::{SyntheticScene, orbit_poses};
use nalgebra::{Point3, Vector3};

fn k() -> Intrinsics {
    Intrinsics::carmine_640x480().scaled(160, 120)
}

/// Where the surface point seen at pixel idx of A appears in B, by ray casting:
/// Some(pixel) when visible from B and inside its image, None when hidden or outside.
fn truth(
    scene: &SyntheticScene,
    k: &Intrinsics,
    a: &Pose,
    b: &Pose,
    idx: u32,
) -> Option<(f64, f64)> {
    let inside = |&(x, y): &(f64, f64)| {
        !(x < -0.5 || y < -0.5 || x >= k.width as f64 - 0.5 || y >= k.height as f64 - 0.5)
    };
    scene.true_match(k, a, b, idx).filter(inside)
}

fn two_views() -> (SyntheticScene, Pose, Pose) {
    let scene = SyntheticScene::tabletop();
    let a = look_at(&Point3::new(0.45, 0.1, 0.35), &Point3::new(0.0, 0.0, 0.04), &Vector3::z())
        .unwrap();
    let b = look_at(&Point3::new(-0.2, 0.45, 0.3), &Point3::new(0.0, 0.0, 0.04), &Vector3::z())
        .unwrap();
    (scene, a, b)
}

#[test]
fn matches_land_on_the_true_correspondence() {
    let (scene, pa, pb) = two_views();
    let k = k();
    let (da, ma) = scene.render(&k, &pa);
    let (db, _) = scene.render(&k, &pb);
    let on_objects = PixelSet::from_mask(&ma, |m| m > 0);
    let mut rng = SplitMix64::new(1);
    let matches = find_matches(
        View { k: &k, camera_to_world: &pa, depth: &da },
        View { k: &k, camera_to_world: &pb, depth: &db },
        &on_objects,
        &MatchParams::default(),
        &mut rng,
    );
    assert!(matches.len() > 2000, "only {} matches of 10000 attempts", matches.len());
    let mut within_2px = 0;
    for m in &matches {
        assert!(ma.data[m.a as usize] > 0, "match drawn off the mask");
        let t =
            truth(&scene, &k, &pa, &pb, m.a).expect("a match whose point is hidden or outside B");
        let (ub, vb) = ((m.b % k.width) as f64, (m.b / k.width) as f64);
        if (ub - t.0).hypot(vb - t.1) <= 2.0 {
            within_2px += 1;
        }
    }
    let frac = within_2px as f64 / matches.len() as f64;
    assert!(frac >= 0.99, "{:.4} of matches within 2 px of the truth", frac);
}

#[test]
fn no_match_survives_occlusion() {
    let (scene, pa, pb) = two_views();
    let k = k();
    let (da, _) = scene.render(&k, &pa);
    let (db, _) = scene.render(&k, &pb);
    let whole = PixelSet::whole(k.width, k.height);
    // The view pair must have pixels whose point is hidden in B but would
    // project inside it, or this test proves nothing.
    let hidden: Vec<u32> = (0..k.width * k.height)
        .filter(|&i| da.data[i as usize] > 0.0)
        .filter(|&i| {
            let z = da.data[i as usize] as f64;
            let x = pa * k.backproject((i % k.width) as f64, (i / k.width) as f64, z);
            k.pixel_of(&(pb.inverse() * x)).is_some() && truth(&scene, &k, &pa, &pb, i).is_none()
        })
        .collect();
    assert!(hidden.len() > 200, "only {} hidden pixels", hidden.len());
    let mut rng = SplitMix64::new(2);
    let params = MatchParams { attempts: 40_000, ..MatchParams::default() };
    let matches = find_matches(
        View { k: &k, camera_to_world: &pa, depth: &da },
        View { k: &k, camera_to_world: &pb, depth: &db },
        &whole,
        &params,
        &mut rng,
    );
    let hidden: std::collections::BTreeSet<u32> = hidden.into_iter().collect();
    let bad = matches.iter().filter(|m| hidden.contains(&m.a)).count();
    assert_eq!(bad, 0, "{bad} of {} matches are of points hidden in B", matches.len());
}

#[test]
fn non_matches_keep_their_distance_and_regions() {
    let (scene, pa, pb) = two_views();
    let k = k();
    let (da, ma) = scene.render(&k, &pa);
    let (db, mb) = scene.render(&k, &pb);
    let mut rng = SplitMix64::new(3);
    let matches = find_matches(
        View { k: &k, camera_to_world: &pa, depth: &da },
        View { k: &k, camera_to_world: &pb, depth: &db },
        &PixelSet::from_mask(&ma, |m| m > 0),
        &MatchParams { attempts: 500, ..MatchParams::default() },
        &mut rng,
    );
    let regions = Regions::from_mask(&mb);
    let p = NonMatchParams { per_match: 20, on_object: 0.5, min_distance_px: 4.0 };
    let nm = sample_non_matches(&matches, &regions, &p, &mut rng);
    assert_eq!(nm.object.len(), matches.len() * 10);
    assert_eq!(nm.background.len(), matches.len() * 10);
    assert_eq!(
        (nm.object.a.as_ref(), nm.background.a.as_ref()),
        (None, None),
        "every match got all its non-matches: A is implied"
    );
    let (object_a, background_a) = (nm.object.a_pixels(&matches), nm.background.a_pixels(&matches));
    let true_b: std::collections::BTreeMap<u32, Vec<u32>> =
        matches.iter().fold(Default::default(), |mut m, x| {
            m.entry(x.a).or_insert_with(Vec::new).push(x.b);
            m
        });
    for (a, b, on) in object_a
        .iter()
        .zip(&nm.object.b)
        .map(|(a, b)| (a, b, true))
        .chain(background_a.iter().zip(&nm.background.b).map(|(a, b)| (a, b, false)))
    {
        assert_eq!(mb.data[*b as usize] > 0, on, "non-match drawn from the wrong region");
        for tb in &true_b[a] {
            let (dx, dy) = (
                (b % k.width) as f64 - (tb % k.width) as f64,
                (b / k.width) as f64 - (tb / k.width) as f64,
            );
            assert!(dx.hypot(dy) >= 4.0, "non-match {b} within 4 px of its match {tb}");
        }
    }
}

#[test]
fn pairs_differ_by_the_thresholds() {
    let poses = orbit_poses(40, Point3::new(0.0, 0.0, 0.05), (0.5, 0.6), (30.0, 70.0), 5);
    let p = PairParams::default();
    let frames: Vec<usize> = (0..poses.len()).collect();
    let mut rng = SplitMix64::new(9);
    for _ in 0..50 {
        let (a, b) = pick_pair(&frames, &poses, &p, &mut rng).expect("a pair");
        assert!(differ_enough(&poses[a], &poses[b], &p));
    }
    // Hand-made: 0.1 m and 10° apart is too close; 0.25 m apart is enough.
    let base = Pose::identity();
    let near = Pose::new(Vector3::new(0.1, 0.0, 0.0), Vector3::new(0.0, 0.0, 10f64.to_radians()));
    let far = Pose::new(Vector3::new(0.25, 0.0, 0.0), Vector3::zeros());
    let turned = Pose::new(Vector3::zeros(), Vector3::new(0.0, 25f64.to_radians(), 0.0));
    assert!(!differ_enough(&base, &near, &p));
    assert!(differ_enough(&base, &far, &p) && differ_enough(&base, &turned, &p));
    assert_eq!(pick_pair(&[0, 1], &[base, near], &p, &mut rng), None);
}

#[test]
fn a_match_whose_region_lies_all_near_it_gets_fewer_non_matches_and_names_its_a_pixels() {
    // 20×20 image; the object is three pixels next to match 0's pixel in B (10, 10).
    let mut mask = don_geometry::image::Image::filled(20, 20, 0u16);
    for (x, y) in [(10, 11), (11, 10), (11, 11)] {
        mask.data[y * 20 + x] = 1;
    }
    let regions = Regions::from_mask(&mask);
    let matches = [Match { a: 5, b: 10 * 20 + 10 }, Match { a: 7, b: 2 * 20 + 2 }];
    let p = NonMatchParams { per_match: 8, on_object: 0.5, min_distance_px: 5.0 };
    let nm = sample_non_matches(&matches, &regions, &p, &mut SplitMix64::new(1));
    // Object: none for match 0 (every object pixel is within 5 px), four for match 1.
    assert_eq!(nm.object.a.as_deref(), Some(&[7, 7, 7, 7][..]));
    assert!(nm.object.b.iter().all(|&b| mask.data[b as usize] > 0));
    // Background: four each, A implied.
    assert_eq!(
        (nm.background.a.as_ref(), nm.background.len(), nm.background.per_match),
        (None, 8, 4)
    );
    assert_eq!(nm.background.a_pixels(&matches), vec![5, 5, 5, 5, 7, 7, 7, 7]);
}
