//! Overhead per stage through the one-node Slurm of scripts/slurm-test-env,
//! beside the local executor (run with `cargo bench -p don --bench slurm`;
//! it starts the test Slurm if it is not running, as root).
//!
//! A chain of stages that do almost nothing, each submitted when the one
//! before is published, so no job waits for a CPU. Per stage, from the
//! engine's provenance (`started_unix`: just before the job is handed to
//! the executor; `finished_unix`: published) and the stage's own clock
//! (`DON_TESTKIT_CLOCK`):
//! - submit → start: `started_unix` to the stage's first line;
//! - end → publish: the stage's return to `finished_unix`.
//!
//! Target: their sum ≤ 2 s under Slurm.

use std::path::Path;
use std::process::{Command, Stdio};

const STAGES: usize = 12;

#[path = "../tests/support/slurm.rs"]
mod slurm;

fn chain() -> String {
    let mut s = String::from("[pipeline]\nname = \"bench\"\n");
    for i in 0..STAGES {
        s.push_str(&format!("[stages.s{i}]\nkind = \"test.write\"\ntext = \"s{i}\"\n"));
        if i > 0 {
            s.push_str(&format!("inputs = [\"s{}\"]\n", i - 1));
        }
    }
    s
}

/// Runs the chain in a fresh cache; per stage (submit → start, end → publish) in seconds.
fn measure(dir: &Path, executor: &str) -> Vec<(f64, f64)> {
    let cache = dir.join(format!("cache-{executor}"));
    let clock = dir.join(format!("clock-{executor}.txt"));
    let out = Command::new(env!("CARGO_BIN_EXE_don-testkit"))
        .args(["run", "--quiet", "--executor", executor, "bench.toml"])
        .current_dir(dir)
        .env("DON_CACHE", &cache)
        .env("DON_TESTKIT_CLOCK", &clock)
        .env("SLURM_CONF", slurm::conf())
        .stdin(Stdio::null())
        .output()
        .expect("don-testkit runs");
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    let clock = std::fs::read_to_string(&clock).unwrap();
    let mut rows = Vec::new();
    for e in std::fs::read_dir(cache.join("artifacts")).unwrap() {
        let prov: serde_json::Value = serde_json::from_slice(
            &std::fs::read(e.unwrap().path().join(".don/provenance.json")).unwrap(),
        )
        .unwrap();
        let text = prov["params"]["text"].as_str().unwrap();
        let line = clock
            .lines()
            .find(|l| l.split(' ').next() == Some(text))
            .expect("the stage's clock line");
        let t: Vec<f64> = line.split(' ').skip(1).map(|x| x.parse().unwrap()).collect();
        rows.push((
            t[0] - prov["started_unix"].as_f64().unwrap(),
            prov["finished_unix"].as_f64().unwrap() - t[1],
        ));
    }
    assert_eq!(rows.len(), STAGES);
    rows
}

fn report(executor: &str, rows: &[(f64, f64)]) {
    let stat = |mut v: Vec<f64>| {
        v.sort_by(f64::total_cmp);
        (v[v.len() / 2] * 1e3, v[v.len() - 1] * 1e3)
    };
    let (start_med, start_max) = stat(rows.iter().map(|r| r.0).collect());
    let (end_med, end_max) = stat(rows.iter().map(|r| r.1).collect());
    let (sum_med, sum_max) = stat(rows.iter().map(|r| r.0 + r.1).collect());
    println!(
        "{executor:>5}: {STAGES} stages; submit→start median {start_med:.0} ms, max {start_max:.0} ms; end→publish median {end_med:.0} ms, max {end_max:.0} ms; overhead per stage median {sum_med:.0} ms, max {sum_max:.0} ms{}",
        if executor == "slurm" { " (target ≤ 2000 ms)" } else { "" }
    );
}

fn main() {
    let dir = tempfile::tempdir().expect("tempdir");
    std::fs::write(dir.path().join("bench.toml"), chain()).unwrap();
    for executor in ["local", "slurm"] {
        report(executor, &measure(dir.path(), executor));
    }
}
