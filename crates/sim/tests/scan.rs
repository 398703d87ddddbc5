//! Whole scans: the folder layout, determinism across threads, scene-to-scene variation.
use don_sim::{ScanSpec, scan_scene};
use don_vocab::Object;
use std::path::Path;

mod common;
use common::*;

fn small(objects: &[Object], seed: u64) -> ScanSpec {
    ScanSpec {
        objects: objects.to_vec(),
        frames: 4,
        width: 96,
        height: 72,
        seed,
        scene_index: seed,
        ..Default::default()
    }
}

#[test]
fn same_spec_gives_byte_identical_files_even_in_parallel() {
    let spec = ScanSpec {
        clutter: 2,
        extrinsic_error_m: 0.003,
        extrinsic_error_deg: 0.5,
        calibration_seed: 77,
        ..small(&[Object::Hat2, Object::Shoe1], 21)
    };
    let (a, b) = (tmp_dir("det_a"), tmp_dir("det_b"));
    // two scans of the same spec at once on two threads (each with its own GL context)
    let (ra, rb) = std::thread::scope(|s| {
        let ta = s.spawn(|| scan_scene(&spec, &a, &mut |_, _| {}).unwrap());
        let tb = s.spawn(|| scan_scene(&spec, &b, &mut |_, _| {}).unwrap());
        (ta.join().unwrap(), tb.join().unwrap())
    });
    assert_eq!(ra, rb);
    let (fa, fb) = (files(&a), files(&b));
    assert_eq!(fa, fb);
    assert_eq!(fa.len(), 2 * 4 + 3 * 4 + 4 + 3, "{fa:?}"); // images, gt images, 4 top-level, 3 gt json
    for f in &fa {
        assert_eq!(
            std::fs::read(a.join(f)).unwrap(),
            std::fs::read(b.join(f)).unwrap(),
            "{} differs",
            f.display()
        );
    }
    // a different seed gives a different scene
    let c = tmp_dir("det_c");
    scan_scene(&ScanSpec { seed: 22, ..spec.clone() }, &c, &mut |_, _| {}).unwrap();
    assert_ne!(
        std::fs::read(a.join("gt/links.json")).unwrap(),
        std::fs::read(c.join("gt/links.json")).unwrap()
    );
    // the calibration error shows up in poses.json only
    let rec = iso_from_json(&read_json(&a.join("poses.json"))["frames"][0]["camera_to_world"]);
    let tru = iso_from_json(&read_json(&a.join("gt/poses.json"))["frames"][0]["camera_to_world"]);
    let d = tru.inverse() * rec;
    assert!((d.translation.vector.norm() - 0.003).abs() < 1e-6, "{}", d.translation.vector.norm());
    assert!((d.rotation.angle().to_degrees() - 0.5).abs() < 1e-6);
    for d in [a, b, c] {
        let _ = std::fs::remove_dir_all(d);
    }
}

fn check_layout(dir: &Path, spec: &ScanSpec) {
    let (w, h) = (spec.width, spec.height);
    for i in 0..spec.frames {
        let (rw, rh, rgb) = read_png8(&dir.join(format!("images/{i:06}_rgb.png")));
        assert_eq!((rw, rh, rgb.len()), (w, h, (w * h * 3) as usize));
        let (_, _, d) = read_png16(&dir.join(format!("images/{i:06}_depth.png")));
        let (_, _, g) = read_png16(&dir.join(format!("gt/{i:06}_depth.png")));
        let (_, _, o) = read_png16(&dir.join(format!("gt/{i:06}_object.png")));
        let (_, _, l) = read_png16(&dir.join(format!("gt/{i:06}_link.png")));
        // sensor depth is in mm within range, gt depth in 0.1 mm; noisy depth is near the truth
        let mut close = 0;
        let mut valid = 0;
        for p in 0..d.len() {
            if d[p] > 0 {
                assert!((350..=1400).contains(&d[p]), "depth {} mm outside the sensor range", d[p]);
                valid += 1;
                if g[p] > 0 && (d[p] as f64 - g[p] as f64 / 10.0).abs() < 15.0 {
                    close += 1;
                }
            }
            assert_eq!(o[p] == 0, l[p] == 0);
        }
        assert!(valid > d.len() / 3, "frame {i}: only {valid} valid depth pixels");
        assert!(
            close as f64 > 0.9 * valid as f64,
            "frame {i}: {close} of {valid} readings within 15 mm of the truth"
        );
        assert!(d.iter().any(|&v| v == 0), "a sensor has holes");
        assert!(o.iter().any(|&v| v > 0), "frame {i} sees no object");
    }
    let cam = read_json(&dir.join("camera.json"));
    assert_eq!(cam["width"], w);
    assert_eq!(cam["depth_scale"], 0.001);
    let poses = read_json(&dir.join("poses.json"));
    assert_eq!(poses["frames"].as_array().unwrap().len(), spec.frames);
    assert_eq!(poses["frames"][3]["index"], 3);
    assert_eq!(poses["frames"][0]["camera_to_world"][3], serde_json::json!([0.0, 0.0, 0.0, 1.0]));
    let objs = read_json(&dir.join("objects.json"));
    assert_eq!(objs[0]["id"], 1);
    assert_eq!(objs[0]["name"], spec.objects[0].name());
    assert_eq!(read_json(&dir.join("gt/meta.json"))["depth_scale"], 0.0001);
    let (sw, sh, _) = read_png8(&dir.join("contact_sheet.png"));
    assert!(sw > w && sh > 0);
}

#[test]
fn caterpillar_settles_differently_in_two_scenes() {
    let (a, b) = (tmp_dir("cat_a"), tmp_dir("cat_b"));
    let (sa, sb) = (small(&[Object::Caterpillar], 1), small(&[Object::Caterpillar], 2));
    let mut calls = 0;
    let summary = scan_scene(&sa, &a, &mut |done, total| {
        calls += 1;
        assert_eq!(total, 4);
        assert_eq!(done, calls);
    })
    .unwrap();
    assert_eq!(calls, 4);
    assert_eq!(summary.links, 9);
    scan_scene(&sb, &b, &mut |_, _| {}).unwrap();
    check_layout(&a, &sa);
    // shape = each link's pose relative to the head; compare between scenes
    let shape = |dir: &Path| {
        let links = read_json(&dir.join("gt/links.json"));
        let l = links.as_array().unwrap();
        assert_eq!(l.len(), 9);
        assert_eq!(l[3]["name"], "caterpillar/seg_3");
        let head = iso_from_json(&l[0]["world_from_link"]);
        l.iter().map(|x| head.inverse() * iso_from_json(&x["world_from_link"])).collect::<Vec<_>>()
    };
    let (ka, kb) = (shape(&a), shape(&b));
    let tail_diff = (ka[8].translation.vector - kb[8].translation.vector).norm();
    assert!(tail_diff > 0.02, "tail moved only {tail_diff} m relative to the head between scenes");
    // resting on the table in both
    for dir in [&a, &b] {
        let links = read_json(&dir.join("gt/links.json"));
        for l in links.as_array().unwrap() {
            let z = l["world_from_link"][2][3].as_f64().unwrap();
            assert!(z > 0.0 && z < 0.08, "link at z = {z}");
        }
    }
    for d in [a, b] {
        let _ = std::fs::remove_dir_all(d);
    }
}

/// Three drops in four are drawn upright (tilted at most 0.25 rad about each axis): a mug drawn
/// so stands when it comes to rest. Before drops started just above the object's lowest point
/// and a mug's mass sat in its shell, 1 of 12 stood; a draw-by-draw count would need the rng's
/// internals, so this asks for well over half of 24 scenes.
#[test]
fn mugs_dropped_upright_stand() {
    use rand::SeedableRng;
    for mug in [Object::Mug0, Object::Mug3] {
        let standing = (0..24u64)
            .filter(|&i| {
                let spec = small(&[mug], 300 + i);
                let mut world = don_sim::world::World::with_objects(&spec).unwrap();
                let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(i);
                world.drop_and_settle(&spec, &mut rng).unwrap();
                (world.link_poses()[0].rotation * nalgebra::Vector3::z()).z > 0.95
            })
            .count();
        assert!(standing >= 14, "{mug}: {standing} of 24 stand");
    }
}
