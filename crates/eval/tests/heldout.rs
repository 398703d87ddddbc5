//! The `evaluate` stage's work (`don_eval::heldout::run`) and its keypoints mode on held-out
//! scene folders synthesised from `don_geometry::synthetic` (the analytic tabletop the
//! geometry and correspondence tests use): a stick (a box, one link) with a named keypoint at
//! each end, scanned from orbit poses, its exact depth and ids rendered by ray casting and
//! written as `gt/` (docs/scene-format.md). The descriptors are made from that truth, so what
//! each lookup must score is known by construction.

use don_dataset::scene::{Scene, names};
use don_dataset::truth::SceneTruth;
use don_eval::heldout::{EvalConfig, HeldOut, run};
use don_eval::keypoints::KeypointSources;
use don_eval::metrics::Descriptors;
use don_geometry::Keypoint;
use don_geometry::camera::{Intrinsics, Pose, pose_to_rows};
use don_geometry::image::{write_depth_png, write_mask_png};
use don_geometry::synthetic::{SceneObject, Shape, SyntheticScene, orbit_poses};
use don_vocab::EvalMode;
use nalgebra::{Point3, Translation3, UnitQuaternion, Vector3};
use serde_json::{Value, json};
use std::collections::{BTreeMap, BTreeSet};
use std::path::{Path, PathBuf};

const HALF: [f64; 3] = [0.06, 0.015, 0.015];

fn k() -> Intrinsics {
    Intrinsics::carmine_640x480().scaled(128, 96)
}

/// The stick's keypoints, on its top face 1 cm in from each end.
fn stick_keypoints() -> Vec<Keypoint> {
    [("head", 0.05), ("tail", -0.05)]
        .map(|(name, x)| Keypoint {
            name: name.into(),
            link: "body".into(),
            position: [x, 0.0, HALF[2]],
            normal: [0.0, 0.0, 1.0],
        })
        .to_vec()
}

/// (scene index, object name, centre on the table, yaw): two configurations of `stick_a`, one
/// of `stick_b` (another instance of class `stick`, the same shape).
const SCENES: [(u64, &str, [f64; 2], f64); 3] = [
    (0, "stick_a", [0.0, 0.0], 0.3),
    (1, "stick_a", [0.03, -0.02], 1.9),
    (2, "stick_b", [-0.02, 0.03], -0.8),
];

/// Writes the held-out scene folders under `root` and opens them.
fn write_scenes(root: &Path) -> Vec<HeldOut> {
    let k = k();
    let mut held = Vec::new();
    for (index, name, [x, y], yaw) in SCENES {
        let dir = root.join(names::scene_dir(index));
        std::fs::create_dir_all(dir.join("gt")).unwrap();
        std::fs::create_dir_all(dir.join("images")).unwrap();
        let center = Point3::new(x, y, HALF[2]);
        let world_from_link: Pose = Translation3::new(x, y, HALF[2])
            * UnitQuaternion::from_axis_angle(&Vector3::z_axis(), yaw);
        let scene = SyntheticScene::on_table([SceneObject {
            id: 1,
            shape: Shape::Cuboid { center, half: Vector3::from(HALF), yaw },
        }]);
        let poses = orbit_poses(6, Point3::new(x, y, 0.01), (0.3, 0.36), (55.0, 75.0), 11 + index);
        let poses_json = json!({ "frames": poses.iter().enumerate().map(|(i, p)| json!({ "index": i, "camera_to_world": pose_to_rows(p) })).collect::<Vec<_>>() });
        let write =
            |p: PathBuf, v: &Value| std::fs::write(p, serde_json::to_vec(v).unwrap()).unwrap();
        write(
            dir.join("camera.json"),
            &json!({ "width": k.width, "height": k.height, "fx": k.fx, "fy": k.fy, "cx": k.cx, "cy": k.cy, "depth_scale": 0.001 }),
        );
        write(dir.join("poses.json"), &poses_json);
        write(dir.join("objects.json"), &json!([{ "id": 1, "name": name, "class": "stick" }]));
        write(dir.join("gt/poses.json"), &poses_json);
        write(dir.join("gt/meta.json"), &json!({ "depth_scale": 0.0001 }));
        write(
            dir.join("gt/links.json"),
            &json!([{ "link": 1, "object": 1, "name": format!("{name}/body"), "world_from_link": pose_to_rows(&world_from_link) }]),
        );
        for (i, pose) in poses.iter().enumerate() {
            let (depth, ids) = scene.render(&k, pose);
            write_depth_png(dir.join(format!("gt/{i:06}_depth.png")), &depth, 0.0001).unwrap();
            // the sensor's depth: the same, in millimetres
            write_depth_png(dir.join(names::depth(i)), &depth, 0.001).unwrap();
            write_mask_png(dir.join(format!("gt/{i:06}_object.png")), &ids).unwrap();
            // one link per object: the link ids are the object ids
            write_mask_png(dir.join(format!("gt/{i:06}_link.png")), &ids).unwrap();
        }
        let scene = Scene::open(&dir).unwrap();
        let truth = SceneTruth::open(&dir.join("gt"), scene.camera).unwrap();
        held.push(HeldOut { index, scene, truth });
    }
    held
}

/// Descriptors from the truth: on the object, `object_frame(scene, point in the link's frame)`;
/// elsewhere the world point far off (10 m), so no lookup of the object prefers the table.
fn truth_descriptors(
    held: &[HeldOut],
    object_frame: impl Fn(u64, [f64; 3]) -> [f32; 3] + 'static,
) -> impl FnMut(&Path) -> anyhow::Result<Descriptors> {
    let scenes: BTreeMap<PathBuf, (u64, SceneTruth)> =
        held.iter().map(|h| (h.scene.root.clone(), (h.index, h.truth.clone()))).collect();
    move |path: &Path| {
        let root = path.parent().and_then(Path::parent).unwrap();
        let frame: usize = path.file_name().unwrap().to_str().unwrap()[..6].parse()?;
        let (index, truth) = &scenes[root];
        let t = truth.frame(frame)?;
        let k = truth.camera;
        let mut data = Vec::new();
        for p in 0..k.width * k.height {
            let z = t.depth.data[p as usize] as f64;
            let world =
                t.camera_to_world * k.backproject((p % k.width) as f64, (p / k.width) as f64, z);
            let link = t.link.data[p as usize];
            let d = if z <= 0.0 {
                [100.0; 3]
            } else if link == 0 {
                [10.0 + world.x as f32, 10.0 + world.y as f32, 10.0 + world.z as f32]
            } else {
                let q = truth.links[&link].world_from_link.inverse() * world;
                object_frame(*index, [q.x, q.y, q.z])
            };
            data.extend(d);
        }
        Ok(Descriptors::new(k.width, k.height, 3, data))
    }
}

fn oracle(_: u64, q: [f64; 3]) -> [f32; 3] {
    q.map(|x| x as f32)
}

fn config(modes: &[EvalMode], chance_seed: u64) -> EvalConfig {
    EvalConfig {
        pairs: 6,
        matches_per_pair: 30,
        lookups_per_keypoint: 12,
        modes: modes.to_vec(),
        min_translation_m: 0.05,
        area_limit_m: 0.1,
        scatter_pixels: 0,
        seed: 3,
        chance_seed,
        keypoints: KeypointSources {
            keypoints: ["stick_a", "stick_b"]
                .map(|o| (o.to_string(), stick_keypoints()))
                .into_iter()
                .collect(),
            trained_objects: Some(BTreeSet::from(["stick_a".to_string()])),
        },
    }
}

fn read(p: &Path) -> Value {
    serde_json::from_slice(&std::fs::read(p).unwrap()).unwrap()
}

/// keypoints.csv as rows of named cells.
fn csv_rows(p: &Path) -> Vec<BTreeMap<String, String>> {
    let text = std::fs::read_to_string(p).unwrap();
    let mut lines = text.lines();
    let header: Vec<String> = lines.next().unwrap().split(',').map(String::from).collect();
    lines.map(|l| header.iter().cloned().zip(l.split(',').map(String::from)).collect()).collect()
}

fn at(s: &Value, key: &str, keypoint: &str) -> Value {
    s[key]
        .as_array()
        .unwrap()
        .iter()
        .find(|k| k["keypoint"] == keypoint)
        .unwrap_or_else(|| panic!("no {keypoint} in {key}: {s}"))
        .clone()
}

/// Descriptors that are each pixel's true object-frame point: every mode scores as the truth
/// does (0 px, all under 13% of the diagonal, no pixel closer), and every keypoint of both
/// ends, balanced, within 2 cm, never swapped nor off the object, over the image and on it.
#[test]
fn oracle_descriptors_score_as_the_truth() {
    let dir = tempfile::tempdir().unwrap();
    let held = write_scenes(dir.path());
    let out = dir.path().join("out");
    std::fs::create_dir_all(&out).unwrap();
    let lines = run(
        &config(&[EvalMode::WithinScene, EvalMode::AcrossScene, EvalMode::Keypoints], 5),
        &held,
        &mut truth_descriptors(&held, oracle),
        &mut |_, _, _| {},
        &out,
    )
    .unwrap();
    let summary = read(&out.join("summary.json"));
    for mode in ["within_scene", "across_scene", "keypoints"] {
        let m = &summary[mode];
        let median = |key: &str| m[key].as_f64().unwrap();
        assert!(m["matches"].as_u64().unwrap() >= 12, "{mode}: {m}");
        if mode == "keypoints" {
            // The truth of a lookup is B's pixel of the keypoint, A's query the descriptor of
            // A's pixel of it: each a pixel centre up to half a pixel from the keypoint, so
            // the nearest descriptor in B may be the next pixel (a few of the object's closer).
            assert!(
                median("median_pixel_match_error_l2") <= 1.0
                    && median("median_pixel_match_error_l2_masked") <= 1.0,
                "{mode}: {m}"
            );
            assert!(
                median("median_fraction_pixels_closer_than_ground_truth_masked") < 0.01,
                "{mode}: {m}"
            );
        } else {
            assert_eq!(median("median_pixel_match_error_l2"), 0.0, "{mode}: {m}");
            assert_eq!(
                median("median_fraction_pixels_closer_than_ground_truth_masked"),
                0.0,
                "{mode}: {m}"
            );
        }
        let under = |key: &str| {
            m[key].as_array().unwrap().iter().find(|t| t[0] == 0.13).unwrap()[1].as_f64().unwrap()
        };
        assert_eq!(
            (
                under("fraction_below_normalised_error"),
                under("fraction_below_normalised_error_masked")
            ),
            (1.0, 1.0),
            "{mode}: {m}"
        );
        // chance is no oracle: a random pixel on the object errs by pixels
        assert!(
            m["chance"]["median_pixel_match_error_l2_masked"].as_f64().unwrap() > 3.0,
            "{mode}: {m}"
        );
    }
    let per = read(&out.join("keypoints_summary.json"));
    for name in ["head", "tail"] {
        let k = at(&per, "keypoints", name);
        assert_eq!(k["lookups"], 12, "{k}");
        for over in ["image", "above_table", "object"] {
            let (m, o) = (&k["model"][over], &k["oracle"][over]);
            assert_eq!(
                (m["within_2cm"].as_f64(), m["swapped"].as_f64(), m["off_object"].as_f64()),
                (Some(1.0), Some(0.0), Some(0.0)),
                "{name} {over}: {k}"
            );
            // about a pixel's footprint (3 mm at 30 cm) from the truth
            assert!(m["median_error_3d_m"].as_f64().unwrap() < 0.004, "{name} {over}: {k}");
            assert_eq!(
                (o["median_error_3d_m"].as_f64(), o["within_2cm"].as_f64(), o["swapped"].as_f64()),
                (Some(0.0), Some(1.0), Some(0.0)),
                "{k}"
            );
        }
        // chance on the object lands on the wrong half about half the time, and mostly off it over the image
        assert!(k["chance"]["object"]["swapped"].as_f64().unwrap() > 0.1, "{k}");
        assert!(k["chance"]["image"]["off_object"].as_f64().unwrap() > 0.5, "{k}");
        // the stick is all that stands on the table: above it, chance is on the stick
        assert!(k["chance"]["above_table"]["off_object"].as_f64().unwrap() < 0.1, "{k}");
    }
    let text = lines.join("\n");
    assert!(
        text.contains("| stick/tail | 12 | above the table | ")
            && text.contains("| stick/tail | 12 | object (truth's mask) | "),
        "the headline's table: {text}"
    );
}

/// Descriptors without information (every pixel the same): the model's numbers are chance's
/// on the same rows, up to sampling: ties are broken pseudo-randomly and count half, so the
/// truth's fraction of pixels closer is (n - 1) / 2n on every row, not the oracle's 0.
#[test]
fn constant_descriptors_score_as_the_summarys_own_chance() {
    let dir = tempfile::tempdir().unwrap();
    let held = write_scenes(dir.path());
    let out = dir.path().join("out");
    std::fs::create_dir_all(&out).unwrap();
    let mut cfg = config(&[EvalMode::WithinScene, EvalMode::Keypoints], 5);
    (cfg.pairs, cfg.matches_per_pair, cfg.lookups_per_keypoint) = (12, 40, 40);
    let mut constant = |_: &Path| {
        Ok(Descriptors::new(
            k().width,
            k().height,
            3,
            vec![0.5; (3 * k().width * k().height) as usize],
        ))
    };
    run(&cfg, &held, &mut constant, &mut |_, _, _| {}, &out).unwrap();
    let summary = read(&out.join("summary.json"));
    let w = &summary["within_scene"];
    let n = (k().width * k().height) as f64;
    assert_eq!(
        w["median_fraction_pixels_closer_than_ground_truth"].as_f64().unwrap(),
        (n - 1.0) / (2.0 * n),
        "{w}"
    );
    let chance_closer =
        w["chance"]["median_fraction_pixels_closer_than_ground_truth"].as_f64().unwrap();
    assert!((chance_closer - 0.5).abs() < 0.1, "{w}");
    // 480 rows: the medians of two draws of uniformly random pixels agree within a few per cent
    for key in ["median_pixel_match_error_l2", "median_pixel_match_error_l2_masked"] {
        let (m, c) = (w[key].as_f64().unwrap(), w["chance"][key].as_f64().unwrap());
        assert!((m - c).abs() <= 0.15 * c, "{key}: model {m}, chance {c}: {w}");
    }
    // Per keypoint (40 lookups: a proportion's spread about 0.08, of a difference 0.11), over
    // the image and on the object: found, swapped and off the object as often as chance.
    let per = read(&out.join("keypoints_summary.json"));
    for name in ["head", "tail"] {
        let k = at(&per, "keypoints", name);
        for over in ["image", "object"] {
            for key in ["within_2cm", "swapped", "off_object"] {
                let (m, c) = (
                    k["model"][over][key].as_f64().unwrap(),
                    k["chance"][over][key].as_f64().unwrap(),
                );
                assert!((m - c).abs() <= 0.3, "{name} {over} {key}: model {m}, chance {c}: {k}");
            }
        }
        assert!(
            k["model"]["image"]["off_object"].as_f64().unwrap() > 0.5,
            "a random pixel of the image is mostly not the stick: {k}"
        );
        assert_eq!(k["model"]["object"]["off_object"], 0.0, "{k}");
    }
}

/// Lookups whose B is `stick_b`, which the model did not train on, are the `keypoints_unseen`
/// group, and only they; those of `stick_a` are `keypoints_seen`.
#[test]
fn a_lookup_across_instances_lands_in_keypoints_unseen() {
    let dir = tempfile::tempdir().unwrap();
    let held = write_scenes(dir.path());
    let out = dir.path().join("out");
    std::fs::create_dir_all(&out).unwrap();
    run(
        &config(&[EvalMode::Keypoints], 5),
        &held,
        &mut truth_descriptors(&held, oracle),
        &mut |_, _, _| {},
        &out,
    )
    .unwrap();
    let rows = csv_rows(&out.join("keypoints.csv"));
    assert_eq!(rows.len(), 24, "12 lookups of each of two keypoints");
    let unseen: Vec<_> = rows.iter().filter(|r| r["object_b"] == "stick_b").collect();
    assert!(!unseen.is_empty() && unseen.len() < rows.len(), "both instances are looked up in");
    assert!(
        unseen
            .iter()
            .all(|r| r["seen"] == "0" && r["object_a"] == "stick_a" && r["scene_b"] == "2"),
        "across instances: {unseen:?}"
    );
    assert!(rows.iter().filter(|r| r["object_b"] == "stick_a").all(|r| r["seen"] == "1"));
    let summary = read(&out.join("summary.json"));
    assert_eq!(
        summary["keypoints_unseen"]["matches"].as_u64(),
        Some(unseen.len() as u64),
        "{summary}"
    );
    assert_eq!(
        summary["keypoints_seen"]["matches"].as_u64(),
        Some((rows.len() - unseen.len()) as u64),
        "{summary}"
    );
    let per = read(&out.join("keypoints_summary.json"));
    let lookups: u64 = per["keypoints_unseen"]
        .as_array()
        .unwrap()
        .iter()
        .map(|k| k["lookups"].as_u64().unwrap())
        .sum();
    assert_eq!(lookups, unseen.len() as u64, "{per}");
    // the same shape: the unseen instance is found as the seen one is
    for k in per["keypoints_unseen"].as_array().unwrap() {
        assert_eq!(k["model"]["object"]["within_2cm"], 1.0, "{k}");
    }
}

/// Chance's seed moves chance's numbers only: the model's rows (matches.csv, keypoints.csv)
/// and its summaries keep their bytes.
#[test]
fn another_chance_seed_leaves_the_models_rows_byte_identical() {
    let dir = tempfile::tempdir().unwrap();
    let held = write_scenes(dir.path());
    let mut outputs = Vec::new();
    for chance_seed in [5, 6] {
        let out = dir.path().join(format!("out{chance_seed}"));
        std::fs::create_dir_all(&out).unwrap();
        // descriptors that make mistakes (the ends swapped in odd scenes), so rows differ in what they hold
        run(
            &config(&[EvalMode::AcrossScene, EvalMode::Keypoints], chance_seed),
            &held,
            &mut truth_descriptors(&held, mirrored_in_odd_scenes),
            &mut |_, _, _| {},
            &out,
        )
        .unwrap();
        outputs.push(out);
    }
    let bytes = |i: usize, f: &str| std::fs::read(outputs[i].join(f)).unwrap();
    for f in ["matches.csv", "keypoints.csv"] {
        assert_eq!(bytes(0, f), bytes(1, f), "{f}");
    }
    let (a, b) = (read(&outputs[0].join("summary.json")), read(&outputs[1].join("summary.json")));
    let (ka, kb) = (
        read(&outputs[0].join("keypoints_summary.json")),
        read(&outputs[1].join("keypoints_summary.json")),
    );
    for mode in ["across_scene", "keypoints", "keypoints_seen", "keypoints_unseen"] {
        let model = |s: &Value| {
            s[mode]
                .as_object()
                .unwrap()
                .iter()
                .filter(|(k, _)| *k != "chance")
                .map(|(k, v)| (k.clone(), v.clone()))
                .collect::<Vec<_>>()
        };
        assert_eq!(model(&a), model(&b), "{mode}");
        assert_ne!(
            a[mode]["chance"], b[mode]["chance"],
            "{mode}: chance's draws did not move with its seed"
        );
    }
    for group in ["keypoints", "keypoints_seen", "keypoints_unseen"] {
        for (x, y) in ka[group].as_array().unwrap().iter().zip(kb[group].as_array().unwrap()) {
            assert_eq!(
                (&x["model"], &x["oracle"], &x["lookups"]),
                (&y["model"], &y["oracle"], &y["lookups"]),
                "{group}"
            );
        }
    }
    assert_ne!(ka["keypoints"], kb["keypoints"], "chance's per-keypoint numbers moved");
}

/// Descriptors of a symmetric two-ended object that confuse its ends: in odd scenes each point
/// is described as its mirror image through the stick's middle (x → −x). A lookup between
/// scenes of the same parity finds its end; between scenes of different parity the match
/// lies at the other end, nearer the other keypoint: swapped, 10 cm off.
fn mirrored_in_odd_scenes(scene: u64, q: [f64; 3]) -> [f32; 3] {
    let x = if scene % 2 == 1 { -q[0] } else { q[0] };
    [x as f32, q[1] as f32, q[2] as f32]
}

#[test]
fn the_swap_is_counted_where_the_ends_are_confused() {
    let dir = tempfile::tempdir().unwrap();
    let held = write_scenes(dir.path());
    let out = dir.path().join("out");
    std::fs::create_dir_all(&out).unwrap();
    run(
        &config(&[EvalMode::Keypoints], 5),
        &held,
        &mut truth_descriptors(&held, mirrored_in_odd_scenes),
        &mut |_, _, _| {},
        &out,
    )
    .unwrap();
    let rows = csv_rows(&out.join("keypoints.csv"));
    let num = |r: &BTreeMap<String, String>, c: &str| r[c].parse::<f64>().unwrap();
    let mut swaps = BTreeMap::<String, usize>::new();
    for r in &rows {
        let crossed = (num(r, "scene_a") as u64 % 2) != (num(r, "scene_b") as u64 % 2);
        let want = if crossed { "1" } else { "0" };
        assert_eq!(
            (r["swapped"].as_str(), r["swapped_masked"].as_str(), r["on_object"].as_str()),
            (want, want, "1"),
            "{r:?}"
        );
        // the ends are 10 cm apart
        let e = num(r, "norm_diff_pred_3d_masked");
        assert!(if crossed { (0.08..0.12).contains(&e) } else { e < 0.005 }, "{e}: {r:?}");
        *swaps.entry(r["keypoint"].clone()).or_default() += crossed as usize;
    }
    assert!(
        swaps.values().all(|&n| n > 0),
        "no crossed lookups, the test proves nothing: {swaps:?}"
    );
    let per = read(&out.join("keypoints_summary.json"));
    for (name, n) in &swaps {
        let k = at(&per, "keypoints", name);
        let rate = *n as f64 / 12.0;
        let got = |over: &str, key: &str| k["model"][over][key].as_f64().unwrap();
        assert!(
            (got("image", "swapped") - rate).abs() < 1e-12
                && (got("object", "swapped") - rate).abs() < 1e-12,
            "{k}"
        );
        assert!((got("object", "within_2cm") - (1.0 - rate)).abs() < 1e-12, "{k}");
        assert_eq!(k["oracle"]["object"]["swapped"], 0.0, "{k}");
    }
}

/// The swap rule on hand-made points: a stick from x = −5 to 5 cm, the target keypoint at the
/// tail (−5), the head at +5.
#[test]
fn a_match_is_swapped_when_nearer_another_keypoint_of_the_object() {
    use don_eval::keypoints::{Landing, landing};
    let (tail, head) = ([-0.05, 0.0, 0.0], [0.05, 0.0, 0.0]);
    let at = |x: f64| Some([x, 0.0, 0.0]);
    assert_eq!(
        landing(true, at(-0.04), tail, &[head]),
        Landing { on_object: true, swapped: false }
    );
    assert_eq!(
        landing(true, at(-0.001), tail, &[head]),
        Landing { on_object: true, swapped: false },
        "nearer the tail, however little"
    );
    assert_eq!(landing(true, at(0.001), tail, &[head]), Landing { on_object: true, swapped: true });
    assert_eq!(landing(true, at(0.05), tail, &[head]), Landing { on_object: true, swapped: true });
    // off the object nothing is swapped, though this table point lies by the head
    assert_eq!(
        landing(false, at(0.06), tail, &[head]),
        Landing { on_object: false, swapped: false }
    );
    // without a true depth a match cannot be placed: not swapped
    assert_eq!(landing(true, None, tail, &[head]), Landing { on_object: true, swapped: false });
    // a keypoint without others (one-keypoint objects) is never swapped
    assert_eq!(landing(true, at(0.05), tail, &[]), Landing { on_object: true, swapped: false });
}
