//! `don-worker run-job JOB.json`: runs one stage (see `don::worker`).
//!
//! The stage kinds are the same source files `don` compiles
//! (`src/stages/`), here with `cfg(don_worker)` set by this crate's build
//! script, which adds their `run` functions and links the heavy parts
//! (libtorch through tch, MuJoCo through don-sim).

#[path = "../../../src/stages/mod.rs"]
mod stages;

fn main() {
    don::worker::main(&stages::registry())
}
