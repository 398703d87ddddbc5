//! `don-testkit`: the `don` command line with test-only stage kinds, acting
//! as its own worker. The engine tests and benchmarks drive it as a real
//! process; it links nothing heavy.
//!
//! Test kinds:
//! - `test.write`: writes `out.txt` = `text` + every input's `out.txt`;
//!   appends one line per computation to `$DON_TESTKIT_RUNS` (and its start
//!   and end times to `$DON_TESTKIT_CLOCK`); can sleep
//!   (after writing half its output, with its pid in `$DON_TESTKIT_PIDS/STAGE`)
//!   and fail on request.
//! - `test.train`: typed params like a real kind's, for validation tests.
//! - `test.truth`: writes `gt/truth.txt` beside `public.txt`.
//! - `test.peek`: reads an input's `gt/`; `test.judge`, which declares that it
//!   reads ground truth, does the same. The firewall must stop the first.
//! - `test.describe`, `test.curve`, `test.evaluate`: describe's descriptor
//!   files, a trainer's step rows (live in the scratch folder, paced by the
//!   test if `gated`) and evaluate's summaries, for `don view`'s tests.

#[path = "kinds.rs"]
mod kinds;

fn main() {
    let registry = kinds::registry();
    if std::env::args().nth(1).as_deref() == Some("run-job") {
        // The kinds' records of what ran are written outside the cache; the firewall lets them.
        let mut records = Vec::new();
        for var in
            ["DON_TESTKIT_RUNS", "DON_TESTKIT_CLOCK", "DON_TESTKIT_THREADS", "DON_TESTKIT_PIDS"]
        {
            let Some(p) = std::env::var_os(var).map(std::path::PathBuf::from) else { continue };
            if var != "DON_TESTKIT_PIDS" {
                let _ = std::fs::OpenOptions::new().create(true).append(true).open(&p);
            }
            records.push(p);
        }
        don::firewall::allow_writing(records);
        don::worker::main(&registry);
    }
    let exe = std::env::current_exe().expect("current exe");
    std::process::exit(don::cli::main(
        registry,
        don::cli::WorkerCommand { program: exe, args: Vec::new() },
    ));
}
