//! The kind definitions `don` validates with agree with the libraries the
//! worker runs. (Which objects the simulator builds needs no test here:
//! don-sim builds the vocabulary's `Object`s by an exhaustive match.)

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
