//! `--executor slurm` against a real one-node Slurm (scripts/slurm-test-env;
//! no mock): `don-testkit` submits each stale stage as an sbatch job. What
//! Slurm did is checked with Slurm's own clients (squeue, scontrol), what
//! was computed with the testkit's run log, what was published by reading
//! the cache's folders.

#[path = "support/project.rs"]
mod project;
#[path = "support/slurm.rs"]
mod slurm;
use project::{CHAIN, Project, stderr};
use std::process::{Command, Output, Stdio};
use std::time::{Duration, Instant};

/// The engine tests' chain, with progress reported by `a`.
fn chain() -> String {
    CHAIN.replace("text = \"A\"\n", "text = \"A\"\nsteps = 4\n")
}

/// `don-testkit SUB --executor slurm REST..` against the test cluster.
fn on_slurm(p: &Project, args: &[&str]) -> Command {
    let mut a = vec![args[0], "--executor", "slurm"];
    a.extend(&args[1..]);
    let mut c = p.command(&a);
    c.env("SLURM_CONF", slurm::conf());
    c
}

fn run(mut c: Command) -> Output {
    c.output().expect("don-testkit runs")
}

fn ok(c: Command) -> String {
    let out = run(c);
    assert!(
        out.status.success(),
        "failed:\n{}\n{}",
        String::from_utf8_lossy(&out.stdout),
        stderr(&out)
    );
    stderr(&out)
}

/// (stage, key, digest) of every stage of `file`, from `don show`.
fn published(p: &Project, file: &str, stages: &[&str]) -> Vec<(String, String, String)> {
    stages
        .iter()
        .map(|s| {
            let dir = p.artifact_dir(file, s);
            let prov: serde_json::Value =
                serde_json::from_slice(&std::fs::read(dir.join(".don/provenance.json")).unwrap())
                    .unwrap();
            (
                s.to_string(),
                prov["key"].as_str().unwrap().to_string(),
                prov["digest"].as_str().unwrap().to_string(),
            )
        })
        .collect()
}

/// The jobs whose scripts lay in this project's cache (keys are the same
/// in every project; cache folders are not): (id, state, command).
fn jobs_of(p: &Project) -> Vec<(String, String, String)> {
    let cache = p.path().join("cache").canonicalize().unwrap();
    slurm::jobs()
        .into_iter()
        .filter(|(_, _, cmd)| cmd.starts_with(&*cache.to_string_lossy()))
        .collect()
}

/// This project's job in `state`, waiting (20 s at most) for it.
fn job_of(p: &Project, state: &str) -> String {
    let t0 = Instant::now();
    loop {
        if let Some((id, _, _)) = jobs_of(p).into_iter().find(|(_, s, _)| s == state) {
            return id;
        }
        assert!(t0.elapsed() < Duration::from_secs(20), "no {state} job of this project");
        std::thread::sleep(Duration::from_millis(50));
    }
}

#[test]
fn the_pipeline_through_slurm_gives_the_local_digests() {
    let local = Project::new();
    local.write("pipelines/chain.toml", &chain());
    local.ok(&["run", "pipelines/chain.toml"]);
    let cluster = Project::new();
    cluster.write("pipelines/chain.toml", &chain());
    ok(on_slurm(&cluster, &["run", "pipelines/chain.toml", "-j", "2"]));
    let stages = ["a", "b", "c", "d"];
    assert_eq!(
        published(&cluster, "pipelines/chain.toml", &stages),
        published(&local, "pipelines/chain.toml", &stages)
    );
    let mut runs = cluster.runs();
    runs.sort();
    assert_eq!(runs, ["a A", "b B", "c C", "d D"]);
    // Each was a Slurm job that completed: its script sat in that key's build folder.
    let jobs = jobs_of(&cluster);
    for (_, key, _) in published(&cluster, "pipelines/chain.toml", &stages) {
        let mine: Vec<_> =
            jobs.iter().filter(|(_, _, cmd)| cmd.contains(&format!("/tmp/{key}."))).collect();
        assert!(mine.len() == 1 && mine[0].1 == "COMPLETED", "jobs of {key}: {mine:?}");
    }
    // The log is the worker's, as in a local run, without progress lines.
    let log = std::fs::read_to_string(
        cluster.artifact_dir("pipelines/chain.toml", "a").join(".don/log.txt"),
    )
    .unwrap();
    assert!(log.contains("stage `a` kind `test.write`") && log.contains("wrote 1 bytes"), "{log}");
    assert!(!log.contains('\x1e'), "{log:?}");
    assert!(
        !cluster.artifact_dir("pipelines/chain.toml", "a").join(".don/slurm-output.txt").exists()
    );
    // A second run is fresh without submitting anything.
    let before = slurm::jobs().len();
    ok(on_slurm(&cluster, &["run", "pipelines/chain.toml"]));
    assert_eq!(cluster.runs().len(), 4);
    assert_eq!(slurm::jobs().len(), before);
}

#[test]
fn a_job_killed_by_scancel_leaves_nothing_valid_looking_and_is_redone() {
    let p = Project::new();
    p.write("pipelines/s.toml", "[pipeline]\nname = \"s\"\n[stages.slow]\nkind = \"test.write\"\ntext = \"slow stage output\"\nsleep_ms = 60000\n");
    let don = on_slurm(&p, &["run", "pipelines/s.toml"])
        .stdout(Stdio::null())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap();
    p.wait_for("pids/slow"); // the worker has written half of out.txt
    let id = job_of(&p, "RUNNING");
    slurm::client("scancel", &[&id]);
    let out = don.wait_with_output().unwrap();
    assert_eq!(out.status.code(), Some(1), "{}", stderr(&out));
    assert!(stderr(&out).contains(&format!("Slurm job {id} CANCELLED")), "{}", stderr(&out));
    assert!(p.artifacts().is_empty(), "a cancelled job published {:?}", p.artifacts());
    let tmp: Vec<_> = std::fs::read_dir(p.path().join("cache/tmp")).unwrap().collect();
    assert!(tmp.is_empty(), "left in tmp/: {tmp:?}");
    assert!(
        std::fs::read_dir(p.path().join("cache/locks")).unwrap().next().is_none(),
        "a lease was left"
    );
    // Redone from nothing: the same key, the whole output.
    let mut again = on_slurm(&p, &["run", "pipelines/s.toml"]);
    again.env("DON_TESTKIT_NO_SLEEP", "1");
    ok(again);
    assert_eq!(p.runs(), ["slow slow stage output", "slow slow stage output"]);
    assert_eq!(
        std::fs::read_to_string(p.artifact_dir("pipelines/s.toml", "slow").join("out.txt"))
            .unwrap(),
        "slow stage output"
    );
}

#[test]
fn sigterm_cancels_the_submitted_jobs_and_keeps_finished_stages() {
    let p = Project::new();
    p.write("pipelines/t.toml", "[pipeline]\nname = \"t\"\n[stages.a]\nkind = \"test.write\"\ntext = \"A\"\n[stages.b]\nkind = \"test.write\"\ninputs = [\"a\"]\nsleep_ms = 60000\n");
    let don = on_slurm(&p, &["run", "pipelines/t.toml"])
        .stdout(Stdio::null())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap();
    p.wait_for("pids/b");
    let id = job_of(&p, "RUNNING");
    assert_eq!(unsafe { libc::kill(don.id() as i32, libc::SIGTERM) }, 0);
    let out = don.wait_with_output().unwrap();
    assert_eq!(out.status.code(), Some(130), "{}", stderr(&out));
    let state = slurm::client("scontrol", &["-o", "show", "job", &id]);
    assert!(state.contains("JobState=CANCELLED"), "{state}");
    assert_eq!(p.artifacts().len(), 1, "a is kept");
    assert!(std::fs::read_dir(p.path().join("cache/tmp")).unwrap().next().is_none());
}

#[test]
fn a_failing_stage_reports_its_log_and_exit_code_from_slurm() {
    let p = Project::new();
    p.write("pipelines/f.toml", "[pipeline]\nname = \"f\"\n[stages.a]\nkind = \"test.write\"\ntext = \"A\"\n[stages.bad]\nkind = \"test.write\"\ninputs = [\"a\"]\nfail = true\n");
    let out = run(on_slurm(&p, &["run", "pipelines/f.toml"]));
    let err = stderr(&out);
    assert_eq!(out.status.code(), Some(1), "{err}");
    let id = err
        .split("Slurm job ")
        .nth(1)
        .and_then(|r| r.split_whitespace().next())
        .unwrap_or_else(|| panic!("no job id in {err}"))
        .to_string();
    assert!(
        err.contains(&format!(
            "stage `bad` failed: Slurm job {id} FAILED, worker exited with status 1"
        )),
        "{err}"
    );
    // Slurm itself says so.
    assert!(slurm::client("scontrol", &["-o", "show", "job", &id]).contains("ExitCode=1:0"));
    assert!(err.contains("| error: failing as asked"), "the log's tail is shown: {err}");
    let log = std::fs::read_dir(p.path().join("cache/failed"))
        .unwrap()
        .map(|e| e.unwrap().path())
        .find(|f| f.extension().is_some_and(|e| e == "log"))
        .expect("failed/KEY.log");
    assert!(std::fs::read_to_string(&log).unwrap().contains("wrote 2 bytes"));
    assert!(err.contains(&log.display().to_string()), "{err}");
    assert_eq!(p.artifacts().len(), 1, "a is kept");
}

/// A base of two stages and `n` variants of the second.
fn variants(p: &Project, n: usize, sleep_ms: u64) {
    p.write("pipelines/base.toml", &format!("[pipeline]\nname = \"base\"\n[stages.a]\nkind = \"test.write\"\ntext = \"A\"\nsleep_ms = {sleep_ms}\n[stages.b]\nkind = \"test.write\"\ninputs = [\"a\"]\ntext = \"B\"\n"));
    let mut s = String::from(
        "[suite]\nname = \"many\"\nbase = \"../pipelines/base.toml\"\ncompare = \"b\"\n",
    );
    for v in 0..n {
        s.push_str(&format!("[variants.v{v}]\nb.text = \"B{v}\"\n"));
    }
    p.write("experiments/many.toml", &s);
}

#[test]
fn two_suites_at_once_through_slurm_compute_each_key_once() {
    let p = Project::new();
    variants(&p, 6, 1500);
    let spawn = || {
        on_slurm(&p, &["suite", "experiments/many.toml"])
            .stdout(Stdio::null())
            .stderr(Stdio::piped())
            .spawn()
            .unwrap()
    };
    let (one, two) = (spawn(), spawn());
    for c in [one, two] {
        let out = c.wait_with_output().unwrap();
        assert!(out.status.success(), "{}", stderr(&out));
    }
    let mut runs = p.runs();
    runs.sort();
    let mut want: Vec<String> =
        (0..6).map(|v| format!("b B{v}")).chain(["a A".to_string()]).collect();
    want.sort();
    assert_eq!(runs, want, "each key once");
    assert_eq!(p.artifacts().len(), 7);
}

#[test]
fn a_fifty_variant_suite_through_slurm_computes_every_key_once() {
    let p = Project::new();
    variants(&p, 50, 0);
    let t0 = Instant::now();
    ok(on_slurm(&p, &["suite", "experiments/many.toml"]));
    eprintln!("50 variants (51 jobs) through Slurm in {:.1} s", t0.elapsed().as_secs_f64());
    let runs = p.runs();
    let unique: std::collections::BTreeSet<&String> = runs.iter().collect();
    assert_eq!((runs.len(), unique.len()), (51, 51), "{runs:?}");
    assert_eq!(p.artifacts().len(), 51);
    let summary = std::fs::read_to_string(p.path().join("results/many/summary.md")).unwrap();
    assert!(
        summary.contains("100 declared stages over 50 variants ran as 51 distinct computations"),
        "{summary}"
    );
}

#[test]
fn the_executor_table_of_don_toml_reaches_sbatch() {
    let p = Project::new();
    p.write(
        "pipelines/one.toml",
        "[pipeline]\nname = \"one\"\n[stages.a]\nkind = \"test.write\"\ntext = \"A\"\n",
    );
    p.write("don.toml", "[executor]\ntime = \"7\"\nmemory = \"300M\"\nsbatch_args = [\"--comment=from-don-toml\"]\n[executor.\"test.write\"]\ncpus = 2\n");
    ok(on_slurm(&p, &["run", "pipelines/one.toml"]));
    let dir = p.artifact_dir("pipelines/one.toml", "a");
    let key = dir.file_name().unwrap().to_string_lossy().into_owned();
    let (id, _, _) = jobs_of(&p)
        .into_iter()
        .find(|(_, _, cmd)| cmd.contains(&format!("/tmp/{key}.")))
        .expect("the job");
    let job = slurm::client("scontrol", &["-o", "show", "job", &id]);
    for want in ["TimeLimit=00:07:00", "NumCPUs=2", "MinMemoryNode=300M", "Comment=from-don-toml"] {
        assert!(job.contains(want), "{want} not in {job}");
    }
    // The kind's CPUs are its thread budget.
    assert!(std::fs::read_to_string(dir.join(".don/log.txt")).unwrap().contains("threads 2"));
    // Unless --threads says otherwise.
    p.write(
        "pipelines/two.toml",
        "[pipeline]\nname = \"two\"\n[stages.t]\nkind = \"test.write\"\ntext = \"T\"\n",
    );
    ok(on_slurm(&p, &["run", "pipelines/two.toml", "--threads", "3"]));
    assert!(
        std::fs::read_to_string(p.artifact_dir("pipelines/two.toml", "t").join(".don/log.txt"))
            .unwrap()
            .contains("threads 3")
    );
    // A partition the cluster does not have: sbatch's own words.
    p.write("don.toml", "[executor]\npartition = \"nosuch\"\n");
    let out = run(on_slurm(&p, &["run", "pipelines/one.toml", "--force", "a"]));
    assert_eq!(out.status.code(), Some(1), "{}", stderr(&out));
    assert!(
        stderr(&out).contains("`sbatch` failed") && stderr(&out).contains("invalid partition"),
        "{}",
        stderr(&out)
    );
}

#[test]
fn a_bad_executor_config_is_refused_with_its_locations_before_anything_runs() {
    let p = Project::new();
    p.write("pipelines/chain.toml", CHAIN);
    p.write("don.toml", "[executor]\npartition = \"debug\"\ncpu = 2\nmemory = \"16GB\"\n[executor.\"test.wirte\"]\ngpus = 1\n");
    let out = p.don(&["run", "--executor", "slurm", "pipelines/chain.toml"]);
    let err = stderr(&out);
    assert_eq!(out.status.code(), Some(2), "{err}");
    for want in [
        "don.toml:3:1",
        "unknown key `cpu` in [executor]",
        "did you mean `cpus`?",
        "don.toml:4:10",
        "`memory` is not a Slurm memory size",
        "\"16G\"",
        "don.toml:5:11",
        "no stage kind `test.wirte`",
        "did you mean `test.write`?",
    ] {
        assert!(err.contains(want), "{want:?} not in:\n{err}");
    }
    assert!(!p.path().join("cache").exists() && p.runs().is_empty());
    // Named but missing.
    let out =
        p.don(&["run", "--executor", "slurm", "--config", "nowhere.toml", "pipelines/chain.toml"]);
    assert_eq!(out.status.code(), Some(2));
    assert!(
        stderr(&out).contains("the config file nowhere.toml does not exist"),
        "{}",
        stderr(&out)
    );
    // The local executor does not read it.
    p.ok(&["run", "pipelines/chain.toml"]);
}
