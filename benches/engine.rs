//! Engine benchmarks (run with `cargo bench -p don --bench engine`):
//! 1. a no-op rerun of a 10-stage pipeline, whole process (target < 50 ms);
//! 2. planning a 50-variant suite: parse, expand, validate, build the shared
//!    graph and check freshness against a cache (target < 200 ms), in
//!    process and as a whole `status` process.
//! The processes are `don-testkit` (the `don` CLI with test kinds): the same
//! engine, with stages that do almost nothing, so the time is the engine's.

use std::path::Path;
use std::process::{Command, Stdio};
use std::time::{Duration, Instant};

fn testkit(dir: &Path, args: &[&str]) -> Duration {
    let t = Instant::now();
    let out = Command::new(env!("CARGO_BIN_EXE_don-testkit"))
        .args(args)
        .current_dir(dir)
        .env("DON_CACHE", dir.join("cache"))
        .stdin(Stdio::null())
        .output()
        .expect("don-testkit runs");
    let d = t.elapsed();
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    d
}

fn stats(mut v: Vec<Duration>) -> (f64, f64, f64) {
    v.sort();
    let ms = |d: Duration| d.as_secs_f64() * 1e3;
    (ms(v[0]), ms(v[v.len() / 2]), ms(v[v.len() - 1]))
}

fn ten_stage_pipeline() -> String {
    let mut s = String::from("[pipeline]\nname = \"ten\"\nseed = 1\n");
    for i in 0..10 {
        s.push_str(&format!("\n[stages.s{i}]\nkind = \"test.write\"\ntext = \"stage {i}\"\n"));
        let inputs: Vec<String> = match i {
            0 | 1 => vec![],
            _ => vec![format!("\"s{}\"", i - 1), format!("\"s{}\"", i - 2)],
        };
        if !inputs.is_empty() {
            s.push_str(&format!("inputs = [{}]\n", inputs.join(", ")));
        }
    }
    s
}

fn suite(variants: usize) -> String {
    let mut s = String::from("[suite]\nname = \"many\"\nbase = \"ten.toml\"\ncompare = \"s9\"\n");
    for v in 0..variants {
        s.push_str(&format!("\n[variants.v{v}]\ns{}.text = \"variant {v}\"\n", 5 + v % 5));
    }
    s
}

fn main() {
    let dir = tempfile::tempdir().expect("tempdir");
    let p = dir.path();
    std::fs::write(p.join("ten.toml"), ten_stage_pipeline()).unwrap();
    std::fs::write(p.join("many.toml"), suite(50)).unwrap();

    let first = testkit(p, &["run", "--quiet", "ten.toml"]);
    let runs: Vec<Duration> =
        (0..30).map(|_| testkit(p, &["run", "--quiet", "ten.toml"])).collect();
    let (min, med, max) = stats(runs);
    println!(
        "no-op rerun, 10 stages, whole process: min {min:.1} ms, median {med:.1} ms, max {max:.1} ms (first run {:.0} ms; target < 50 ms)",
        first.as_secs_f64() * 1e3
    );

    let statuses: Vec<Duration> = (0..10).map(|_| testkit(p, &["status", "many.toml"])).collect();
    let (min, med, max) = stats(statuses);
    println!(
        "status of a 50-variant suite (500 declared stages), whole process: min {min:.1} ms, median {med:.1} ms, max {max:.1} ms (target < 200 ms)"
    );

    // In process: the planning work alone.
    let registry = kinds::registry();
    let cache = don::cache::Cache::open(p.join("cache")).unwrap();
    let mut times = Vec::new();
    let mut nodes = 0;
    for _ in 0..10 {
        let t = Instant::now();
        let suite = don::spec::load_suite(&p.join("many.toml"), &registry).unwrap();
        let graph = don::engine::Graph::build(
            suite.variants.into_iter().map(|v| v.pipeline).collect(),
            &registry,
        );
        let fresh = don::engine::freshness(&graph, &cache);
        times.push(t.elapsed());
        nodes = fresh.len();
    }
    let (min, med, max) = stats(times);
    println!(
        "plan a 50-variant suite in process ({nodes} distinct nodes): min {min:.1} ms, median {med:.1} ms, max {max:.1} ms (target < 200 ms)"
    );
}

/// The testkit's kinds (their run functions are not needed to plan).
#[path = "../tests/support/kinds.rs"]
mod kinds;
