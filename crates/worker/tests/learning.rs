//! The first rung of the learning ladder (issue 18): trained on one pair of
//! one object, through the real chain (sim scan, fusion, masks, sampled
//! matches, train), the network must fit that pair. Judged against the
//! simulator's exact correspondences, with the fraction of object pixels
//! closer than the truth computed here from the descriptors (not by
//! `evaluate`), beside what an untrained network of the same shape scores.
//! The quickstart's learner and resolution: 320×240 images, which the
//! network sees at 160×120 (`input_scale = 0.5`). At 160×120 images the
//! same learner fits to about 0.02 (13 of 650 object pixels closer: a
//! radius of two pixels), so the resolution, not the fit, sets the floor.

use don::engine::{Graph, LocalProcess, Reporter, RunOptions};
use don_dataset::scene::{Scene, names, read_rgb_png};
use don_dataset::truth::{SceneTruth, exact_match};
use don_geometry::image::RgbImage;
use don_learn::{DenseObjectNet, TrainConfig};
use std::sync::atomic::AtomicBool;
use tch::Tensor;

const PIPELINE: &str = r#"
[pipeline]
name = "one-pair"
seed = 3

[stages.scans]
kind = "collect"
objects = ["caterpillar"]
scenes = 1
frames_per_scene = 12
width = 320
height = 240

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
mixture = { single_object_within_scene = 1.0 }
pairs_per_type = 1

[stages.train]
kind = "train"
inputs = ["pairs", "scans", "mask"]
backbone = "unet"
small_width = 32
input_scale = 0.5
steps = 400
learning_rate = 1e-3
lr_decay_every = 0
rotate_180 = false
domain_randomization = false
max_matches = 2000
non_matches_per_match = 50
device = "cpu"
checkpoint_every = 0
preview_frames = 0
"#;

fn rgb(scene: &Scene, frame: usize) -> RgbImage {
    read_rgb_png(&scene.path(&names::rgb(frame))).unwrap()
}

/// Median over true matches (a, b) of the fraction of B's object pixels
/// whose descriptor is closer to A's than B's true match is.
fn median_fraction_closer(
    da: &Tensor,
    db: &Tensor,
    mask_b: &[bool],
    matches: &[(u32, u32)],
) -> f64 {
    let dim = da.size()[0];
    let (fa, fb) = (da.reshape([dim, -1]), db.reshape([dim, -1]));
    let on: Vec<i64> = (0..mask_b.len() as i64).filter(|&i| mask_b[i as usize]).collect();
    let object_b = fb.index_select(1, &Tensor::from_slice(&on));
    let mut fractions: Vec<f64> = matches
        .iter()
        .map(|&(a, b)| {
            let query = fa.select(1, a as i64).unsqueeze(1);
            let to_all = (&object_b - &query).square().sum_dim_intlist(
                [0i64].as_slice(),
                false,
                tch::Kind::Float,
            );
            let to_truth =
                (fb.select(1, b as i64).unsqueeze(1) - &query).square().sum(tch::Kind::Float);
            to_all.lt_tensor(&to_truth).sum(tch::Kind::Int64).int64_value(&[]) as f64
                / on.len() as f64
        })
        .collect();
    fractions.sort_by(f64::total_cmp);
    fractions[fractions.len() / 2]
}

#[test]
fn one_pair_of_one_object_is_fitted() {
    let dir = tempfile::tempdir().unwrap();
    let file = dir.path().join("one-pair.toml");
    std::fs::write(&file, PIPELINE).unwrap();
    let registry = stages::registry();
    let pipeline = don::spec::load_pipeline(&file, &registry).unwrap();
    let graph = Graph::build(vec![pipeline], &registry);
    let cache = don::cache::Cache::open(dir.path().join("cache")).unwrap();
    let exec = LocalProcess { program: env!("CARGO_BIN_EXE_don-worker").into(), args: vec![] };
    let summary = don::engine::run(
        &graph,
        &cache,
        &exec,
        &RunOptions { jobs: 1, threads: 2, ..Default::default() },
        &Reporter::new(true),
        &AtomicBool::new(false),
    )
    .unwrap();
    let at = |s: &str| {
        cache.artifact_path(&summary.provenance[&graph.by_stage[&(0, s.to_string())]].key)
    };

    let pools = don_dataset::pools::read_pools(&at("pairs")).unwrap();
    let pool = &pools.pools[&don::vocab::Comparison::SingleObjectWithinScene];
    assert_eq!(pool.len(), 1, "one training pair");
    let pair = &pool[0];
    assert!(pair.matches > 100, "the pair has matches: {pair:?}");

    let scans = at("scans");
    let scene = Scene::open(scans.join(names::scene_dir(pair.scene_a))).unwrap();
    let truth =
        SceneTruth::open(&scans.join(names::scene_dir(pair.scene_a)).join("gt"), scene.camera)
            .unwrap();
    let (ta, tb) = (truth.frame(pair.frame_a).unwrap(), truth.frame(pair.frame_b).unwrap());
    // Exact correspondences of every 7th object pixel of A that B sees.
    let matches: Vec<(u32, u32)> = (0..ta.object.data.len() as u32)
        .filter(|&i| ta.object.data[i as usize] > 0)
        .step_by(7)
        .filter_map(|a| exact_match(&truth, &ta, a, &truth, &tb, 0.003).map(|b| (a, b)))
        .collect();
    assert!(matches.len() > 50, "{} exact matches", matches.len());
    let mask_b: Vec<bool> = tb.object.data.iter().map(|&o| o > 0).collect();

    let model = at("train");
    let cfg: TrainConfig =
        serde_json::from_slice(&std::fs::read(model.join("config.json")).unwrap()).unwrap();
    tch::manual_seed(0);
    let mut net = DenseObjectNet::new(&cfg.network, tch::Device::Cpu).unwrap();
    let untrained = median_fraction_closer(
        &don_learn::train::descriptors(&net, &rgb(&scene, pair.frame_a)),
        &don_learn::train::descriptors(&net, &rgb(&scene, pair.frame_b)),
        &mask_b,
        &matches,
    );
    net.load(&model.join("model.safetensors")).unwrap();
    let trained = median_fraction_closer(
        &don_learn::train::descriptors(&net, &rgb(&scene, pair.frame_a)),
        &don_learn::train::descriptors(&net, &rgb(&scene, pair.frame_b)),
        &mask_b,
        &matches,
    );
    println!("B's object: {} pixels", mask_b.iter().filter(|&&m| m).count());
    println!(
        "one pair, {} exact matches: median fraction of object pixels closer than the truth {trained:.4} trained, {untrained:.4} untrained",
        matches.len()
    );
    assert!(
        trained < 0.01,
        "the network did not fit its one training pair: median fraction closer {trained:.4} (untrained {untrained:.4})"
    );
    assert!(untrained > 0.05, "an untrained network should not already match: {untrained:.4}");
}

#[path = "../../../src/stages/mod.rs"]
#[allow(dead_code)]
mod stages;
