//! The whole chain on a small scene, through the real engine and the real
//! worker binary: every stage runs; the quality reports, computed against
//! the simulator's truth, meet the issues' targets (fused depth, masks,
//! matches); an interrupted training resumes from its checkpoint instead of
//! starting over; and three runs give the same bytes.

use don::engine::{Graph, LocalProcess, Reporter, RunOptions};
use std::path::Path;
use std::sync::atomic::AtomicBool;

const PIPELINE: &str = r#"
[pipeline]
name = "tiny"
seed = 5

[stages.scans]
kind = "collect"
objects = ["mug_1"]
scenes = 2
frames_per_scene = 40

[stages.heldout]
kind = "collect"
objects = ["mug_1"]
scenes = 2
scene_offset = 1000
frames_per_scene = 8
width = 160
height = 120

[stages.fuse]
kind = "fuse"
inputs = ["scans"]

[stages.mask]
kind = "mask"
inputs = ["scans", "fuse"]

[stages.frames]
kind = "downsample"
inputs = ["scans"]

[stages.pairs]
kind = "sample"
inputs = ["scans", "fuse", "mask", "frames"]
mixture = { single_object_within_scene = 1.0, synthetic_multi_object = 0.5 }
pairs_per_type = 12
match_attempts = 2000
min_translation_m = 0.1

[stages.train]
kind = "train"
inputs = ["pairs", "scans", "mask"]
backbone = "small"
small_width = 8
steps = 12
checkpoint_every = 3
max_matches = 500
non_matches_per_match = 20
device = "cpu"

[stages.evaluate]
kind = "evaluate"
inputs = ["train", "heldout"]
pairs = 4
matches_per_pair = 20
modes = ["within_scene", "across_scene", "keypoints"]
lookups_per_keypoint = 3

[stages.describe]
kind = "describe"
inputs = ["train", "heldout"]
frames_per_scene = 3
"#;

fn json(p: &Path) -> serde_json::Value {
    serde_json::from_slice(&std::fs::read(p).unwrap_or_else(|e| panic!("{}: {e}", p.display())))
        .unwrap()
}

#[test]
fn the_chain_runs_and_training_resumes() {
    let dir = tempfile::tempdir().unwrap();
    let file = dir.path().join("tiny.toml");
    std::fs::write(&file, PIPELINE).unwrap();
    let registry = stages_registry();
    let pipeline = don::spec::load_pipeline(&file, &registry).unwrap();
    let graph = Graph::build(vec![pipeline], &registry);
    let cache = don::cache::Cache::open(dir.path().join("cache")).unwrap();
    let exec = LocalProcess { program: env!("CARGO_BIN_EXE_don-worker").into(), args: vec![] };
    let reporter = Reporter::new(true);
    let node = |s: &str| graph.by_stage[&(0, s.to_string())];
    let opts = |until: &str| RunOptions {
        jobs: 2,
        threads: 1,
        until: vec![node(until)],
        ..Default::default()
    };
    let cancel = AtomicBool::new(false);

    // Everything up to the training data.
    don::engine::run(&graph, &cache, &exec, &opts("pairs"), &reporter, &cancel).unwrap();

    // Train in the background and kill it after its second checkpoint.
    let train_key = {
        let fresh = don::engine::freshness(&graph, &cache);
        match &fresh[node("train")] {
            don::engine::Freshness::Stale(k) => k.clone(),
            _ => panic!("train should be stale"),
        }
    };
    let scratch = cache.scratch_path(&train_key);
    std::thread::scope(|s| {
        let runner =
            s.spawn(|| don::engine::run(&graph, &cache, &exec, &opts("train"), &reporter, &cancel));
        let t0 = std::time::Instant::now();
        loop {
            let steps = checkpoint_step(&scratch);
            if steps >= 6 {
                break;
            }
            assert!(t0.elapsed().as_secs() < 300, "training made no checkpoint");
            assert!(!runner.is_finished(), "training finished before it could be interrupted");
            std::thread::sleep(std::time::Duration::from_millis(20));
        }
        cancel.store(true, std::sync::atomic::Ordering::SeqCst);
        assert!(runner.join().unwrap().is_err(), "an interrupted run reports it");
    });
    assert!(cache.lookup(&train_key).is_none(), "an interrupted training published an artifact");
    cancel.store(false, std::sync::atomic::Ordering::SeqCst);

    let summary = don::engine::run(
        &graph,
        &cache,
        &exec,
        &RunOptions { jobs: 2, threads: 1, ..Default::default() },
        &reporter,
        &cancel,
    )
    .unwrap();
    let train = cache.artifact_path(&summary.provenance[&node("train")].key);
    let log = std::fs::read_to_string(train.join(".don/log.txt")).unwrap();
    assert!(log.contains("resuming from the checkpoint at step"), "{log}");
    let csv = std::fs::read_to_string(train.join("steps.csv")).unwrap();
    assert_eq!(csv.lines().count(), 1 + 12, "every step recorded once:\n{csv}");
    assert!(!scratch.exists(), "checkpoints are removed once the model is published");
    for f in ["model.safetensors", "curves.png", "config.json"] {
        assert!(train.join(f).exists(), "{f}");
    }

    // Quality against the simulator's truth on a small scene (a mug, 2 scans
    // of 40 frames at 320×240). The issues' exact targets (p95 < 5 mm, IoU ≥
    // 0.95, 99% of matches) are asserted on analytic scenes in don-geometry
    // and don-dataset; here, with few views, the tails are looser.
    let at = |s: &str| cache.artifact_path(&summary.provenance[&node(s)].key);
    let fuse = json(&at("fuse").join("report.json"));
    let (rendered, raw) =
        (&fuse["rendered_depth_error_on_object_m"], &fuse["raw_depth_error_on_object_m"]);
    assert!(rendered["median"].as_f64().unwrap() < 0.002, "{fuse}");
    assert!(rendered["p95"].as_f64().unwrap() < 0.015, "{fuse}");
    assert!(fuse["hole_fraction_on_visible_object"].as_f64().unwrap() < 0.005, "{fuse}");
    assert!(
        rendered["median"].as_f64().unwrap() < raw["median"].as_f64().unwrap(),
        "fused depth is not better than raw: {fuse}"
    );
    let mask = json(&at("mask").join("report.json"));
    assert!(mask["mask_iou"]["median"].as_f64().unwrap() >= 0.9, "{mask}");
    let pairs = json(&at("pairs").join("report.json"));
    assert!(
        pairs["single_object_within_scene"]["fraction_within_2px_of_truth"].as_f64().unwrap()
            >= 0.97,
        "{pairs}"
    );
    // Synthetic multi-object pairs: both layers' matches hold against their
    // own scene's truth, and (almost) no base match survives under the
    // overlay's true silhouette (the masks come from the reconstruction, so
    // a silhouette pixel or two may differ).
    let synthetic = &pairs["synthetic_multi_object"];
    assert!(synthetic["fraction_within_2px_of_truth"].as_f64().unwrap() >= 0.97, "{pairs}");
    assert!(synthetic["fraction_under_overlay_in_truth"].as_f64().unwrap() < 0.01, "{pairs}");
    let eval = json(&at("evaluate").join("summary.json"));
    assert!(eval["within_scene"]["matches"].as_u64().unwrap() > 0, "{eval}");
    assert!(at("evaluate").join("matches.csv").exists());
    keypoint_rows_are_where_the_object_model_puts_them(&at("evaluate"), &at("heldout"), &eval);

    // describe: 3 frames of each held-out scene (8 frames: 0, 2, 5), the
    // network's D×H×W descriptors as float16, the frame's RGB beside.
    let described = at("describe");
    let index = json(&described.join("descriptors/index.json"));
    let dim = json(&train.join("config.json"))["network"]["descriptor_dim"].as_u64().unwrap();
    assert_eq!(
        (index["dim"].as_u64(), index["width"].as_u64(), index["height"].as_u64()),
        (Some(dim), Some(160), Some(120)),
        "{index}"
    );
    let frames = index["frames"].as_array().unwrap();
    let which: Vec<(u64, u64)> = frames
        .iter()
        .map(|f| (f["scene"].as_u64().unwrap(), f["frame"].as_u64().unwrap()))
        .collect();
    assert_eq!(which, [(1000, 0), (1000, 2), (1000, 5), (1001, 0), (1001, 2), (1001, 5)]);
    let heldout = at("heldout");
    for f in frames {
        let bytes = std::fs::read(described.join(f["file"].as_str().unwrap())).unwrap();
        let d = don_eval::descriptor_file::decode_f16_dhw(&bytes, dim as usize, 160, 120).unwrap();
        assert!(
            d.data.iter().all(|x| x.is_finite()) && d.data.iter().any(|x| *x != d.data[0]),
            "descriptors are constant or not finite"
        );
        let rgb = heldout.join(format!(
            "scenes/{:06}/images/{:06}_rgb.png",
            f["scene"].as_u64().unwrap(),
            f["frame"].as_u64().unwrap()
        ));
        assert_eq!(
            std::fs::read(described.join(f["rgb"].as_str().unwrap())).unwrap(),
            std::fs::read(rgb).unwrap()
        );
    }
    assert!(!described.join("gt").exists());
    // `don view`'s true match of a click (described frame 0 → 1: scene 1000's frames 0 and 2) is the
    // exact correspondence of the held-out scene's gt/.
    let root = heldout.join("scenes/001000");
    let truth = don_dataset::truth::SceneTruth::open(
        &root.join("gt"),
        don_dataset::scene::Scene::open(&root).unwrap().camera,
    )
    .unwrap();
    let (f0, f2) = (truth.frame(0).unwrap(), truth.frame(2).unwrap());
    let key = &summary.provenance[&node("describe")].key;
    let mut seen = 0;
    // about 40 object pixels, however much of frame 0 the mug covers
    let on_object: Vec<u32> =
        (0..f0.object.data.len() as u32).filter(|&p| f0.object.data[p as usize] > 0).collect();
    for &p in on_object.iter().step_by((on_object.len() / 40).max(1)) {
        let shown = don::view::true_match(&registry, &cache, key, 0, 1, p % 160, p / 160).unwrap();
        match don_dataset::truth::exact_match(&truth, &f0, p, &truth, &f2, 0.003) {
            Some(q) => {
                assert_eq!(
                    (shown["x"].as_u64(), shown["y"].as_u64()),
                    (Some(q as u64 % 160), Some(q as u64 / 160))
                );
                seen += 1;
            }
            None => assert!(shown["x"].is_null()),
        }
    }
    assert!(seen > 3, "too few object pixels with a true match ({seen})");

    // The same declaration gives the same bytes: two more caches, other
    // schedules and thread budgets, no interruption; the first run's
    // resumed training among them (checkpoints keep floats as bits).
    let run_in = |name: &str, jobs: usize, threads: usize| {
        let c = don::cache::Cache::open(dir.path().join(name)).unwrap();
        don::engine::run(
            &graph,
            &c,
            &exec,
            &RunOptions { jobs, threads, ..Default::default() },
            &reporter,
            &cancel,
        )
        .unwrap()
    };
    let (second, third) = (run_in("cache2", 1, 1), run_in("cache3", 2, 2));
    for (id, p) in &summary.provenance {
        let label = graph.nodes[*id].label(&graph);
        assert_eq!(
            second.provenance[id].digest, third.provenance[id].digest,
            "stage {label} differs between two runs"
        );
        assert_eq!(
            second.provenance[id].digest, p.digest,
            "stage {label} differs between a resumed and an uninterrupted run"
        );
    }
}

/// Every keypoint lookup's pixels are the projection of the object model's keypoint through
/// the link's pose in that scene and the frame's camera pose (within 2 px, the search radius,
/// and half a pixel of rounding); B's object, trained on, is seen.
fn keypoint_rows_are_where_the_object_model_puts_them(
    evaluate: &Path,
    heldout: &Path,
    summary: &serde_json::Value,
) {
    use don_dataset::scene::{Scene, names};
    let text = std::fs::read_to_string(evaluate.join("keypoints.csv")).unwrap();
    let mut lines = text.lines();
    let header: Vec<&str> = lines.next().unwrap().split(',').collect();
    let col = |row: &[&str], name: &str| {
        row[header.iter().position(|h| *h == name).unwrap_or_else(|| panic!("no column {name}"))]
            .to_string()
    };
    let models = don_sim::keypoints(don::vocab::Object::Mug1);
    let mut n = 0;
    for line in lines {
        let row: Vec<&str> = line.split(',').collect();
        assert_eq!(col(&row, "seen"), "1", "mug_1 was trained on: {line}");
        let k = models.iter().find(|k| k.name == col(&row, "keypoint")).unwrap();
        for side in ["a", "b"] {
            let scene: u64 = col(&row, &format!("scene_{side}")).parse().unwrap();
            let frame: usize = col(&row, &format!("frame_{side}")).parse().unwrap();
            let (u, v): (f64, f64) = (
                col(&row, &format!("u_{side}")).parse().unwrap(),
                col(&row, &format!("v_{side}")).parse().unwrap(),
            );
            let s = Scene::open(heldout.join(names::scene_dir(scene))).unwrap();
            let truth = don_dataset::truth::SceneTruth::open(
                &heldout.join(names::scene_dir(scene)).join("gt"),
                s.camera,
            )
            .unwrap();
            let (_, link) = truth.link_named(&format!("mug_1/{}", k.link)).unwrap();
            let p = truth.poses[frame].inverse()
                * (link.world_from_link * nalgebra::Point3::from(k.position));
            let uv = s.camera.project(&p).unwrap();
            assert!(
                (uv.x - u).hypot(uv.y - v) <= 2.0 * 2f64.sqrt() + 0.5,
                "{} of side {side} at ({u}, {v}), projects to {uv}: {line}",
                k.name
            );
            if side == "a" {
                // the click: of the frames that see the keypoint, the one showing its surface
                // largest (cosine toward the camera over squared distance)
                let kp = truth.keypoint("mug_1", k).unwrap();
                let size = |i: usize| {
                    let to_camera = truth.poses[i].translation.vector - kp.point.coords;
                    kp.normal.dot(&to_camera.normalize()) / to_camera.norm_squared()
                };
                for i in 0..truth.poses.len() {
                    if truth.keypoint_pixel(&truth.frame(i).unwrap(), i, &kp).is_some() {
                        assert!(
                            size(i) <= size(frame) + 1e-12,
                            "frame {i} shows {} larger than the clicked frame {frame}: {line}",
                            k.name
                        );
                    }
                }
            }
        }
        n += 1;
    }
    assert!(n > 0, "no keypoint lookups");
    assert_eq!(summary["keypoints_seen"]["matches"].as_u64(), Some(n), "{summary}");
    assert!(summary.get("keypoints_unseen").is_none(), "{summary}");
    // The declared lookups of each keypoint (fewer only where no frame of the other scene shows
    // it), tabulated per keypoint beside chance and the oracle.
    let per = json(&evaluate.join("keypoints_summary.json"));
    let per = per["keypoints"].as_array().unwrap();
    let csv_count = |name: &str| {
        text.lines()
            .skip(1)
            .filter(|l| col(&l.split(',').collect::<Vec<_>>(), "keypoint") == name)
            .count() as u64
    };
    for k in per {
        let name = k["keypoint"].as_str().unwrap();
        assert_eq!(k["lookups"].as_u64(), Some(csv_count(name)), "{k}");
        assert!(k["lookups"].as_u64().unwrap() <= 3, "{k}");
        assert_eq!(k["oracle"]["object"]["within_2cm"], 1.0, "{k}");
    }
    assert!(
        per.iter().any(|k| k["lookups"] == 3),
        "no keypoint got the declared 3 lookups: {per:?}"
    );
}

/// The step of the checkpoint in `scratch`, 0 if none yet.
fn checkpoint_step(scratch: &Path) -> u64 {
    let Ok(entries) = std::fs::read_dir(scratch.join("checkpoints")) else { return 0 };
    entries
        .flatten()
        .filter_map(|e| {
            e.file_name().to_string_lossy().strip_prefix("step-").and_then(|d| d.parse().ok())
        })
        .max()
        .unwrap_or(0)
}

#[path = "../../../src/stages/mod.rs"]
#[allow(dead_code)]
mod stages;

fn stages_registry() -> don::kind::Registry {
    stages::registry()
}
