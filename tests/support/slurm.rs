//! The one-node Slurm of `scripts/slurm-test-env`, started (once per test
//! binary, and only if it is not already answering) for the tests that
//! submit jobs. If it cannot be started, every such test fails with the
//! script's words: a Slurm test never passes without Slurm.

#![allow(dead_code)]

use std::path::PathBuf;
use std::process::Command;
use std::sync::OnceLock;

/// The slurm.conf of the test cluster (for `SLURM_CONF`), starting it if needed.
pub fn conf() -> PathBuf {
    static CONF: OnceLock<Result<PathBuf, String>> = OnceLock::new();
    CONF.get_or_init(|| {
        let script = concat!(env!("CARGO_MANIFEST_DIR"), "/scripts/slurm-test-env");
        let out = Command::new(script)
            .arg("start")
            .output()
            .map_err(|e| format!("cannot run {script}: {e}"))?;
        if !out.status.success() {
            return Err(format!(
                "{script} start failed ({}):\n{}{}",
                out.status,
                String::from_utf8_lossy(&out.stdout),
                String::from_utf8_lossy(&out.stderr)
            ));
        }
        Ok(PathBuf::from(String::from_utf8_lossy(&out.stdout).trim()))
    })
    .clone()
    .unwrap_or_else(|e| panic!("the test Slurm is not available, so this Slurm test fails:\n{e}"))
}

/// A Slurm client command (squeue, scontrol, scancel) against the test cluster.
pub fn client(program: &str, args: &[&str]) -> String {
    let out = Command::new(program)
        .args(args)
        .env("SLURM_CONF", conf())
        .output()
        .unwrap_or_else(|e| panic!("{program}: {e}"));
    assert!(out.status.success(), "{program} {args:?}: {}", String::from_utf8_lossy(&out.stderr));
    String::from_utf8_lossy(&out.stdout).into_owned()
}

/// Every job the controller remembers: (id, state, command) per line of squeue.
pub fn jobs() -> Vec<(String, String, String)> {
    client("squeue", &["-h", "-t", "all", "-o", "%i|%T|%o"])
        .lines()
        .filter_map(|l| {
            let mut f = l.trim().splitn(3, '|');
            Some((f.next()?.to_string(), f.next()?.to_string(), f.next()?.to_string()))
        })
        .collect()
}
