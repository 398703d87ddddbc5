//! The kind definitions `don` validates with agree with the libraries the
//! worker runs.

#[path = "../../../src/stages/mod.rs"]
#[allow(dead_code)]
mod stages;

#[test]
fn the_vocabulary_names_exactly_the_simulated_objects_and_their_classes() {
    // The simulator builds its library from its own procedures; the declared
    // vocabulary must name every object it builds, and no other.
    let mut sim: Vec<String> = don_sim::object_names();
    sim.sort();
    let mut declared: Vec<String> =
        don::vocab::Object::ALL.iter().map(|o| o.name().to_string()).collect();
    declared.sort();
    assert_eq!(declared, sim);
    for o in don::vocab::Object::ALL {
        assert_eq!(don_sim::objects::class_of(o.name()), Some(o.class().name()), "{o}");
    }
}

#[test]
fn every_kind_has_a_run_in_the_worker() {
    let r = stages::registry();
    for def in r.iter() {
        assert!(def.run.is_some(), "kind {} has no run in the worker build", def.name);
    }
}
