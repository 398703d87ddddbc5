//! Every pipeline and suite shipped in the repo validates against the real
//! stage kinds, and collect's object names are checked at parse time.

use std::path::Path;

fn toml_files(dir: &str) -> Vec<std::path::PathBuf> {
    let dir = Path::new(env!("CARGO_MANIFEST_DIR")).join(dir);
    let mut v: Vec<_> = std::fs::read_dir(dir)
        .map(|d| {
            d.map(|e| e.unwrap().path())
                .filter(|p| p.extension().is_some_and(|x| x == "toml"))
                .collect()
        })
        .unwrap_or_default();
    v.sort();
    v
}

#[test]
fn shipped_declarations_validate() {
    let registry = don::stages::registry();
    let pipelines = toml_files("pipelines");
    assert!(pipelines.iter().any(|p| p.ends_with("quickstart.toml")));
    for p in pipelines {
        don::spec::load_pipeline(&p, &registry).unwrap_or_else(|e| panic!("{}: {e}", p.display()));
    }
    for s in toml_files("experiments") {
        don::spec::load_suite(&s, &registry).unwrap_or_else(|e| panic!("{}: {e}", s.display()));
    }
}

#[test]
fn unknown_objects_are_rejected_with_the_list() {
    let dir = tempfile::tempdir().unwrap();
    let f = dir.path().join("p.toml");
    std::fs::write(
        &f,
        "[pipeline]\nname = \"p\"\n[stages.s]\nkind = \"collect\"\nobjects = [\"mugg_1\"]\n",
    )
    .unwrap();
    let err = don::spec::load_pipeline(&f, &don::stages::registry()).unwrap_err().to_string();
    assert!(
        err.contains("unknown object `mugg_1` (did you mean `mug_1`?)")
            && err.contains("caterpillar")
            && err.contains("p.toml:5:11"),
        "{err}"
    );
    std::fs::write(
        &f,
        "[pipeline]\nname = \"p\"\n[stages.s]\nkind = \"collect\"\nframes_per_scene = 0\n",
    )
    .unwrap();
    let err = don::spec::load_pipeline(&f, &don::stages::registry()).unwrap_err().to_string();
    assert!(
        err.contains("param `frames_per_scene` of kind `collect` must be within 1..=20000 (got 0)"),
        "{err}"
    );
}

/// Every number a declaration can set has a documented range, and every
/// default lies inside it.
#[test]
fn every_numeric_param_has_a_range_that_holds_its_default() {
    fn numeric(v: &serde_json::Value) -> bool {
        match v {
            serde_json::Value::Number(_) => true,
            serde_json::Value::Array(a) => a.first().is_some_and(numeric),
            _ => false,
        }
    }
    for def in don::stages::registry().iter() {
        for f in (def.params)() {
            let is_number = numeric(&f.default)
                || ["number", "integer"].iter().any(|t| f.ty.starts_with(t))
                || f.ty.starts_with("table of number");
            if !is_number {
                continue;
            }
            let range = f
                .range
                .unwrap_or_else(|| panic!("{}.{} ({}) has no range", def.name, f.name, f.ty));
            assert_eq!(
                range.violation(&f.default),
                None,
                "{}.{}: default {} outside {range}",
                def.name,
                f.name,
                f.default
            );
        }
    }
}

/// The values that reached the worker in issue 15 (a 56 GB allocation, a
/// hang, panics, a 61 GB network, a 1.2 GB artifact) are refused at parse
/// time, each at its line.
#[test]
fn values_that_reached_the_worker_are_refused_where_they_are_written() {
    let dir = tempfile::tempdir().unwrap();
    let f = dir.path().join("p.toml");
    let cases = [
        ("collect", "frames_per_scene = 1000000000"),
        ("collect", "frames_per_scene = 100000000"),
        ("collect", "scenes = 1000000000000"),
        ("collect", "width = 16"),
        ("collect", "height = 16"),
        ("collect", "depth_range_m = [0, 1e-9]"),
        ("collect", "placement_radius_m = 1e6"),
        ("train", "max_matches = 0"),
        ("train", "descriptor_dim = 100000"),
        ("train", "small_width = 0"),
        ("fuse", "voxel_size = 0.00051"),
        // Its caret pointed at `pairs`.
        ("evaluate", "matches_per_pair = 0"),
    ];
    for (kind, line) in cases {
        let inputs = if kind == "collect" { "" } else { "inputs = [\"s\"]\n" };
        let upstream = if kind == "collect" {
            String::new()
        } else {
            "[stages.s]\nkind = \"collect\"\n".to_string()
        };
        std::fs::write(&f, format!("[pipeline]\nname = \"p\"\n{upstream}[stages.x]\nkind = \"{kind}\"\n{inputs}{line}\n")).unwrap();
        let err = don::spec::load_pipeline(&f, &don::stages::registry()).unwrap_err();
        let at = if kind == "collect" { 5 } else { 8 };
        let key = line.split(' ').next().unwrap();
        let text = err.to_string();
        assert_eq!(err.exit_code(), 2, "{line}: {text}");
        assert!(
            text.contains(&format!("param `{key}` of kind `{kind}` must be within"))
                && text.contains(&format!("p.toml:{at}:")),
            "{line}: {text}"
        );
    }
}

/// A shipped suite's variants, and per stage name how many distinct computations its variants'
/// stages are in the suite's plan.
fn suite_plan(file: &str) -> (usize, impl Fn(&str) -> usize) {
    let registry = don::stages::registry();
    let suite = don::spec::load_suite(&Path::new(env!("CARGO_MANIFEST_DIR")).join(file), &registry)
        .unwrap();
    let n = suite.variants.len();
    let graph = don::engine::Graph::build(
        suite.variants.into_iter().map(|v| v.pipeline).collect(),
        &registry,
    );
    let distinct = move |stage: &str| {
        (0..n)
            .map(|i| graph.by_stage[&(i, stage.to_string())])
            .collect::<std::collections::BTreeSet<_>>()
            .len()
    };
    (n, distinct)
}

#[test]
fn figure3_computes_its_data_stages_once() {
    let (n, distinct) = suite_plan("experiments/figure3.toml");
    assert_eq!(n, 4);
    for stage in ["scans", "heldout", "fuse", "mask", "frames"] {
        assert_eq!(distinct(stage), 1, "{stage} should be one computation for all variants");
    }
    assert_eq!(distinct("pairs"), 2, "pairs: masked and unmasked");
    assert_eq!(distinct("train"), 4);
    assert_eq!(distinct("evaluate"), 4);
}

/// Round 19's pretraining is one computation however many trainings start from it: the
/// baseline's trainings and the pretrained variant's differ, the pretraining and its data do not.
#[test]
fn a_pretraining_is_computed_once_for_every_variant() {
    let (n, distinct) = suite_plan("experiments/learner-study-19.toml");
    assert_eq!(n, 2);
    for stage in ["pretrain_scans", "pretrain_pairs", "pretrain", "scans", "pairs"] {
        assert_eq!(distinct(stage), 1, "{stage} should be one computation for both variants");
    }
    for stage in ["train", "train_seed2", "train_seed3"] {
        assert_eq!(distinct(stage), 2, "{stage}: from scratch and from the pretraining");
    }
}

/// fuse's memory estimate against what its volumes really held: quickstart
/// scans' `tsdf.json` report 7.0–9.0 MB (2205–2877 bricks) at the defaults.
#[test]
fn fuse_estimates_its_volume_above_what_real_scans_held() {
    let registry = don::stages::registry();
    let fuse = registry.get("fuse").unwrap();
    let estimate = |given: serde_json::Value| {
        let params = fuse.canonical_params(given.as_object().unwrap());
        fuse.memory.as_ref().unwrap()(&params).unwrap().bytes as f64
    };
    let default = estimate(serde_json::json!({}));
    assert!((9.1e6..30e6).contains(&default), "{default}");
    // Eight times finer voxels: about 8² more surface bricks per layer.
    let fine = estimate(serde_json::json!({ "voxel_size": 0.0005 }));
    assert!(fine > 40.0 * default, "{fine}");
    let huge = estimate(
        serde_json::json!({ "voxel_size": 0.001, "workspace_min": [-2, -2, -2], "workspace_max": [2, 2, 2] }),
    );
    assert!(huge > 5e9, "{huge}");
}

#[test]
fn import_stands_for_collect_except_where_ground_truth_is_read() {
    let dir = tempfile::tempdir().unwrap();
    let f = dir.path().join("p.toml");
    let base = "[pipeline]\nname = \"p\"\n[stages.logs]\nkind = \"import\"\nlogs = [\"my-log\"]\n[stages.fuse]\nkind = \"fuse\"\ninputs = [\"logs\"]\n[stages.mask]\nkind = \"mask\"\ninputs = [\"logs\", \"fuse\"]\n";
    std::fs::write(&f, base).unwrap();
    let registry = don::stages::registry();
    don::spec::load_pipeline(&f, &registry).unwrap();
    let eval = "[stages.train]\nkind = \"train\"\ninputs = [\"logs\"]\n[stages.evaluate]\nkind = \"evaluate\"\ninputs = [\"train\", \"logs\"]\n";
    std::fs::write(&f, format!("{base}{eval}")).unwrap();
    let e = don::spec::load_pipeline(&f, &registry).unwrap_err().to_string();
    assert!(e.contains("stage `evaluate` (evaluate) reads ground truth from its `collect` input, and `logs` (import) has none"), "{e}");
    // The folder layout needs its depth units declared.
    std::fs::write(
        &f,
        base.replace("logs = [\"my-log\"]", "logs = [\"my-log\"]\nlayout = \"folder\""),
    )
    .unwrap();
    let e = don::spec::load_pipeline(&f, &registry).unwrap_err().to_string();
    assert!(e.contains("depth_scale") && e.contains("unknown depth units"), "{e}");
}
