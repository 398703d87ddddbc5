//! Every pipeline and suite shipped in the repo validates against the real
//! stage kinds, and collect's object names are checked at parse time.

use std::path::Path;

fn toml_files(dir: &str) -> Vec<std::path::PathBuf> {
    let dir = Path::new(env!("CARGO_MANIFEST_DIR")).join(dir);
    let mut v: Vec<_> = std::fs::read_dir(dir).map(|d| d.map(|e| e.unwrap().path()).filter(|p| p.extension().is_some_and(|x| x == "toml")).collect()).unwrap_or_default();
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
    std::fs::write(&f, "[pipeline]\nname = \"p\"\n[stages.s]\nkind = \"collect\"\nobjects = [\"mugg_1\"]\n").unwrap();
    let err = don::spec::load_pipeline(&f, &don::stages::registry()).unwrap_err().to_string();
    assert!(err.contains("unknown object `mugg_1` (did you mean `mug_1`?)") && err.contains("caterpillar") && err.contains("p.toml:5:11"), "{err}");
    std::fs::write(&f, "[pipeline]\nname = \"p\"\n[stages.s]\nkind = \"collect\"\nframes_per_scene = 0\n").unwrap();
    let err = don::spec::load_pipeline(&f, &don::stages::registry()).unwrap_err().to_string();
    assert!(err.contains("frames_per_scene") && err.contains("at least 1"), "{err}");
}

#[test]
fn figure3_computes_its_data_stages_once() {
    let registry = don::stages::registry();
    let suite = don::spec::load_suite(&Path::new(env!("CARGO_MANIFEST_DIR")).join("experiments/figure3.toml"), &registry).unwrap();
    let n = suite.variants.len();
    assert_eq!(n, 4);
    let graph = don::engine::Graph::build(suite.variants.into_iter().map(|v| v.pipeline).collect(), &registry);
    let distinct = |stage: &str| (0..n).map(|i| graph.by_stage[&(i, stage.to_string())]).collect::<std::collections::BTreeSet<_>>().len();
    for stage in ["scans", "heldout", "fuse", "mask", "frames"] {
        assert_eq!(distinct(stage), 1, "{stage} should be one computation for all variants");
    }
    assert_eq!(distinct("pairs"), 2, "pairs: masked and unmasked");
    assert_eq!(distinct("train"), 4);
    assert_eq!(distinct("evaluate"), 4);
}
