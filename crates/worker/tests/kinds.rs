//! The kind definitions `don` validates with agree with the libraries the
//! worker runs.

#[path = "../../../src/stages/mod.rs"]
#[allow(dead_code)]
mod stages;

#[test]
fn collect_knows_exactly_the_simulated_objects() {
    let mut sim: Vec<String> = don_sim::object_names();
    sim.sort();
    let mut declared: Vec<String> = stages::collect::OBJECTS.iter().map(|s| s.to_string()).collect();
    declared.sort();
    assert_eq!(declared, sim);
}

#[test]
fn every_kind_has_a_run_in_the_worker() {
    let r = stages::registry();
    for def in r.iter() {
        assert!(def.run.is_some(), "kind {} has no run in the worker build", def.name);
    }
}

#[test]
fn sample_and_train_know_exactly_the_dataset_comparison_types() {
    assert_eq!(stages::COMPARISON_TYPES, don_dataset::pools::COMPARISON_TYPES);
    let learn: Vec<&str> = don_learn::Comparison::ALL.iter().map(|c| c.name()).collect();
    assert_eq!(stages::COMPARISON_TYPES, &learn[..]);
}
