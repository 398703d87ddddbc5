//! The kind definitions `don` validates with agree with the libraries the
//! worker runs, and a param declared in a pipeline file reaches the library's
//! config. (Which objects the simulator builds needs no test here: don-sim
//! builds the vocabulary's `Object`s by an exhaustive match.)

#[path = "../../../src/stages/mod.rs"]
#[allow(dead_code)]
mod stages;

#[test]
fn every_kind_has_a_run_in_the_worker() {
    let r = stages::registry();
    for def in r.iter() {
        assert!(def.run.is_some(), "kind {} has no run in the worker build", def.name);
    }
}

/// Train's `non_match_combine`, as a pipeline file declares it, reaches the loss the worker
/// trains with (`don_learn::LossConfig`) and the `config.json` the stage saves: `separate`
/// where declared, `pooled` where not.
#[test]
fn trains_non_match_combine_reaches_the_loss() {
    use don::vocab::{Comparison, NonMatchCombine};
    let dir = tempfile::tempdir().unwrap();
    // Every comparison type's pool (empty: train_config only checks that the mixture's exist).
    let pools = don_dataset::pools::Pools {
        format: 1,
        width: 64,
        height: 48,
        mask_matches: true,
        mixture: [(Comparison::SingleObjectWithinScene, 1.0)].into_iter().collect(),
        pools: Comparison::ALL.iter().map(|&c| (c, Vec::new())).collect(),
    };
    for (declared, combine) in [
        ("non_match_combine = \"separate\"", NonMatchCombine::Separate),
        ("", NonMatchCombine::Pooled),
    ] {
        let file = dir.path().join("train.toml");
        std::fs::write(&file, format!("{PIPELINE}{declared}\n")).unwrap();
        let pipeline = don::spec::load_pipeline(&file, &stages::registry()).unwrap();
        // As the worker reads a job's params (`KindDef::with_run`).
        let params: stages::train::TrainParams =
            serde_json::from_value(pipeline.require_stage("train").unwrap().params.clone())
                .unwrap();
        let cfg = stages::train::run::train_config(&params, &pools, 7).unwrap();
        assert_eq!(cfg.loss.non_match_combine, combine, "declared: `{declared}`");
        let saved = serde_json::to_value(&cfg).unwrap();
        assert_eq!(saved["loss"]["non_match_combine"], combine.name(), "declared: `{declared}`");
    }
}

/// A pipeline whose train stage is declared last, so a test can add to its params.
const PIPELINE: &str = r#"
[pipeline]
name = "train-params"
seed = 3

[stages.scans]
kind = "collect"
objects = ["caterpillar"]
scenes = 1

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

[stages.train]
kind = "train"
inputs = ["pairs", "scans", "mask"]
"#;
