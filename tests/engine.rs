//! The engine as a user meets it: `don-testkit` (the `don` CLI plus test
//! stage kinds) run as real processes against a fresh cache. Computations
//! are counted independently of the engine: each `test.write` computation
//! appends a line to a file outside the cache.

#[path = "support/project.rs"]
mod project;
use project::{CHAIN, Project, stderr};
use std::path::PathBuf;
use std::process::Stdio;
use std::time::{Duration, Instant};

#[test]
fn rerun_is_a_cache_hit_and_outputs_compose() {
    let p = Project::new();
    p.write("pipelines/chain.toml", CHAIN);
    p.ok(&["run", "pipelines/chain.toml"]);
    assert_eq!(p.runs().len(), 4);
    p.ok(&["run", "pipelines/chain.toml"]);
    assert_eq!(p.runs().len(), 4, "second run computed again: {:?}", p.runs());
    let status = p.ok(&["status", "pipelines/chain.toml"]);
    assert_eq!(status.matches(" fresh ").count(), 4, "{status}");
    // c read b which read a: its artifact holds all three texts.
    let show = p.ok(&["show", "pipelines/chain.toml", "c"]);
    let dir = PathBuf::from(show.lines().next().unwrap());
    assert_eq!(std::fs::read_to_string(dir.join("out.txt")).unwrap(), "C|B|A");
    assert!(dir.join(".don/log.txt").exists() && show.contains("\"digest\""));
    // Artifacts are read-only.
    assert!(std::fs::metadata(dir.join("out.txt")).unwrap().permissions().readonly());
}

#[test]
fn editing_a_param_reruns_that_stage_and_its_descendants_only() {
    let p = Project::new();
    let f = p.write("pipelines/chain.toml", CHAIN);
    p.ok(&["run", "pipelines/chain.toml"]);
    std::fs::write(&f, CHAIN.replace("text = \"B\"", "text = \"B2\"")).unwrap();
    let status = p.ok(&["status", "pipelines/chain.toml"]);
    assert!(status.contains("b  stale  param text \"B\" -> \"B2\""), "{status}");
    assert!(status.contains("c  stale  input b is stale"), "{status}");
    assert!(status.contains("a  fresh") && status.contains("d  fresh"), "{status}");
    p.ok(&["run", "pipelines/chain.toml"]);
    assert_eq!(p.runs()[4..], ["b B2".to_string(), "c C".to_string()]);
}

#[test]
fn force_and_until_select_stages() {
    let p = Project::new();
    p.write("pipelines/chain.toml", CHAIN);
    p.ok(&["run", "pipelines/chain.toml", "--until", "b"]);
    assert_eq!(p.runs(), ["a A", "b B"]);
    p.ok(&["run", "pipelines/chain.toml", "--force", "a"]);
    // a is recomputed to identical content, so b stays fresh (its key uses a's digest).
    let mut later = p.runs()[2..].to_vec();
    later.sort();
    assert_eq!(later, ["a A", "c C", "d D"]);
    let out = p.don(&["run", "pipelines/chain.toml", "--until", "bb"]);
    assert_eq!(out.status.code(), Some(2));
    assert!(stderr(&out).contains("did you mean `b`?"), "{}", stderr(&out));
}

#[test]
fn suite_variants_share_unchanged_stages() {
    let p = Project::new();
    p.write("pipelines/chain.toml", CHAIN);
    p.write(
        "experiments/ablate.toml",
        r#"
[suite]
name = "ablate"
base = "../pipelines/chain.toml"
compare = "c"

[variants.base]

[variants.other-c]
c.text = "C2"

[variants.other-b]
b.text = "B3"
"#,
    );
    p.ok(&["suite", "experiments/ablate.toml"]);
    let mut runs = p.runs();
    runs.sort();
    // a and d once for all; b twice (B, B3); c three times (C, C2, and C over B3).
    assert_eq!(runs, ["a A", "b B", "b B3", "c C", "c C", "c C2", "d D"]);
    let status = p.ok(&["status", "experiments/ablate.toml"]);
    assert!(status.contains("shared by 3 variants"), "{status}");
    assert!(p.path().join("results/ablate/summary.md").exists());
    // Running the base pipeline alone now computes nothing.
    p.ok(&["run", "pipelines/chain.toml"]);
    assert_eq!(p.runs().len(), 7);
}

#[test]
fn a_stage_killed_mid_write_leaves_nothing_valid_and_is_redone() {
    let p = Project::new();
    p.write(
        "pipelines/slow.toml",
        "[pipeline]\nname = \"slow\"\n[stages.a]\nkind = \"test.write\"\ntext = \"first\"\n[stages.slow]\nkind = \"test.write\"\ninputs = [\"a\"]\ntext = \"0123456789\"\nsleep_ms = 1500\n",
    );
    let mut child = p
        .command(&["run", "pipelines/slow.toml"])
        .stdout(Stdio::null())
        .stderr(Stdio::null())
        .spawn()
        .unwrap();
    let pid_file = p.path().join("pids/slow");
    let t0 = Instant::now();
    while !pid_file.exists() {
        assert!(t0.elapsed() < Duration::from_secs(20), "stage never started");
        std::thread::sleep(Duration::from_millis(10));
    }
    std::thread::sleep(Duration::from_millis(50));
    let pid: i32 = std::fs::read_to_string(&pid_file).unwrap().trim().parse().unwrap();
    assert_eq!(unsafe { libc::kill(pid, libc::SIGKILL) }, 0);
    let status = child.wait().unwrap();
    assert_eq!(status.code(), Some(1), "a failed stage fails the run");
    // `a` finished and is kept; `slow` left no artifact and no build folder.
    assert_eq!(p.artifacts().len(), 1);
    let tmp: Vec<_> = std::fs::read_dir(p.path().join("cache/tmp")).unwrap().collect();
    assert!(tmp.is_empty(), "build folder left behind");
    let verify = p.ok(&["cache", "verify"]);
    assert!(verify.contains("1 artifacts, all intact"), "{verify}");
    std::fs::remove_file(&pid_file).unwrap();
    p.ok(&["run", "pipelines/slow.toml"]);
    assert_eq!(p.runs(), ["a first", "slow 0123456789", "slow 0123456789"]);
    let show = p.ok(&["show", "pipelines/slow.toml", "slow"]);
    let dir = PathBuf::from(show.lines().next().unwrap());
    assert_eq!(std::fs::read_to_string(dir.join("out.txt")).unwrap(), "0123456789|first");
}

#[test]
fn killing_don_itself_kills_the_worker_and_loses_no_finished_stage() {
    let p = Project::new();
    p.write("pipelines/slow.toml", "[pipeline]\nname = \"slow\"\n[stages.a]\nkind = \"test.write\"\n[stages.slow]\nkind = \"test.write\"\ninputs = [\"a\"]\nsleep_ms = 1000\n");
    let mut child = p
        .command(&["run", "pipelines/slow.toml"])
        .stdout(Stdio::null())
        .stderr(Stdio::null())
        .spawn()
        .unwrap();
    let pid_file = p.path().join("pids/slow");
    while !pid_file.exists() {
        std::thread::sleep(Duration::from_millis(10));
    }
    child.kill().unwrap(); // SIGKILL to don
    child.wait().unwrap();
    std::thread::sleep(Duration::from_millis(1500)); // past the worker's sleep
    assert_eq!(p.runs().len(), 2);
    assert_eq!(p.artifacts().len(), 1, "only the finished stage is published");
    p.ok(&["run", "pipelines/slow.toml"]);
    assert_eq!(p.runs().len(), 3, "the killed stage is redone, the finished one is not");
}

#[test]
fn concurrent_runs_compute_each_key_once() {
    let p = Project::new();
    p.write(
        "pipelines/par.toml",
        "[pipeline]\nname = \"par\"\n[stages.a]\nkind = \"test.write\"\ntext = \"a\"\nsleep_ms = 400\n[stages.b]\nkind = \"test.write\"\ntext = \"b\"\nsleep_ms = 400\n[stages.c]\nkind = \"test.write\"\ninputs = [\"a\", \"b\"]\ntext = \"c\"\n",
    );
    let spawn = || {
        p.command(&["run", "pipelines/par.toml", "--jobs", "2"])
            .stdout(Stdio::null())
            .stderr(Stdio::piped())
            .spawn()
            .unwrap()
    };
    let (x, y) = (spawn(), spawn());
    for c in [x, y] {
        let out = c.wait_with_output().unwrap();
        assert!(out.status.success(), "{}", stderr(&out));
    }
    let mut runs = p.runs();
    runs.sort();
    assert_eq!(runs, ["a a", "b b", "c c"]);
    assert!(p.ok(&["cache", "verify"]).contains("3 artifacts, all intact"));
}

#[test]
fn gc_removes_only_unreferenced_artifacts() {
    let p = Project::new();
    let f = p.write("pipelines/chain.toml", CHAIN);
    p.ok(&["run", "pipelines/chain.toml"]);
    std::fs::write(&f, CHAIN.replace("text = \"D\"", "text = \"D2\"")).unwrap();
    p.ok(&["run", "pipelines/chain.toml"]);
    assert_eq!(p.artifacts().len(), 5);
    let dry = p.ok(&["gc", "--dry-run"]);
    assert!(dry.contains("would remove") && dry.contains("(d of chain)"), "{dry}");
    assert_eq!(p.artifacts().len(), 5);
    p.ok(&["gc"]);
    assert_eq!(p.artifacts().len(), 4);
    let status = p.ok(&["status", "pipelines/chain.toml"]);
    assert_eq!(status.matches(" fresh ").count(), 4, "{status}");
}

#[test]
fn index_is_rebuilt_from_the_store() {
    let p = Project::new();
    let f = p.write("pipelines/chain.toml", CHAIN);
    p.ok(&["run", "pipelines/chain.toml"]);
    std::fs::remove_dir_all(p.path().join("cache/index")).unwrap();
    std::fs::write(&f, CHAIN.replace("text = \"C\"", "text = \"C9\"")).unwrap();
    // Heads come back from provenance, so status still explains in words.
    let status = p.ok(&["status", "pipelines/chain.toml"]);
    assert!(status.contains("c  stale  param text \"C\" -> \"C9\""), "{status}");
    assert!(p.ok(&["cache", "verify"]).contains("4 artifacts, all intact"));
    assert!(p.path().join("cache/index").exists());
}

#[test]
fn verify_finds_a_corrupted_artifact() {
    let p = Project::new();
    p.write("pipelines/chain.toml", CHAIN);
    p.ok(&["run", "pipelines/chain.toml"]);
    let show = p.ok(&["show", "pipelines/chain.toml", "b"]);
    let file = PathBuf::from(show.lines().next().unwrap()).join("out.txt");
    project::tamper(&file);
    let out = p.don(&["cache", "verify"]);
    assert_eq!(out.status.code(), Some(3));
    assert!(String::from_utf8_lossy(&out.stdout).contains("corrupt"));
    p.ok(&["cache", "verify", "--remove-damaged"]);
    p.ok(&["run", "pipelines/chain.toml"]);
    assert_eq!(p.runs().len(), 5, "only the damaged stage is recomputed");
}

#[test]
fn a_failing_stage_fails_alone_and_keeps_its_log() {
    let p = Project::new();
    p.write("pipelines/f.toml", "[pipeline]\nname = \"f\"\n[stages.good]\nkind = \"test.write\"\n[stages.bad]\nkind = \"test.write\"\ninputs = [\"good\"]\nfail = true\n");
    let out = p.don(&["run", "pipelines/f.toml"]);
    assert_eq!(out.status.code(), Some(1));
    let err = stderr(&out);
    assert!(err.contains("stage `bad` failed") && err.contains("failing as asked"), "{err}");
    assert_eq!(p.artifacts().len(), 1);
    let logs: Vec<_> = std::fs::read_dir(p.path().join("cache/failed")).unwrap().collect();
    assert_eq!(logs.len(), 1);
}

#[test]
fn ground_truth_is_refused_to_stages_that_do_not_declare_it() {
    let p = Project::new();
    p.write(
        "pipelines/gt.toml",
        "[pipeline]\nname = \"gt\"\n[stages.sim]\nkind = \"test.truth\"\n[stages.peek]\nkind = \"test.peek\"\ninputs = [\"sim\"]\n[stages.judge]\nkind = \"test.judge\"\ninputs = [\"sim\"]\n",
    );
    p.ok(&["run", "pipelines/gt.toml", "--until", "judge"]);
    let out = p.don(&["run", "pipelines/gt.toml", "--until", "peek"]);
    assert_eq!(out.status.code(), Some(1));
    assert!(stderr(&out).contains("ground truth is off limits"), "{}", stderr(&out));
}

#[test]
fn quality_reports_see_ground_truth_but_the_stage_does_not() {
    let p = Project::new();
    p.write("pipelines/r.toml", "[pipeline]\nname = \"r\"\n[stages.sim]\nkind = \"test.truth\"\n[stages.copy]\nkind = \"test.reported\"\ninputs = [\"sim\"]\n");
    p.ok(&["run", "pipelines/r.toml"]);
    let dir = PathBuf::from(
        p.ok(&["show", "pipelines/r.toml", "copy"]).lines().next().unwrap().to_string(),
    );
    assert_eq!(std::fs::read_to_string(dir.join("out.txt")).unwrap(), "what a robot sees");
    let report: serde_json::Value =
        serde_json::from_slice(&std::fs::read(dir.join("report.json")).unwrap()).unwrap();
    assert_eq!(report["truth"], "the answer");
    assert_eq!(report["output_matches_truth"], false);
}

fn expect_spec_error(p: &Project, text: &str, wants: &[&str]) {
    p.write("pipelines/bad.toml", text);
    let out = p.don(&["run", "pipelines/bad.toml"]);
    let err = stderr(&out);
    assert_eq!(out.status.code(), Some(2), "{err}");
    for w in wants {
        assert!(err.contains(w), "expected {w:?} in:\n{err}");
    }
    assert!(!p.path().join("cache").exists(), "a rejected declaration wrote to the cache");
}

const HEAD: &str = "[pipeline]\nname = \"bad\"\nseed = 1\n";

#[test]
fn validation_errors_name_file_line_col_and_a_fix() {
    let p = Project::new();
    expect_spec_error(
        &p,
        &format!("{HEAD}[stages.t]\nkind = \"test.trian\"\n"),
        &["unknown stage kind `test.trian`", "bad.toml:5:8", "did you mean `test.train`?"],
    );
    expect_spec_error(
        &p,
        &format!("{HEAD}[stages.t]\nkind = \"test.train\"\nlearning_rat = 1e-4\n"),
        &["unknown param `learning_rat`", "bad.toml:6:1", "did you mean `learning_rate`?"],
    );
    expect_spec_error(
        &p,
        &format!("{HEAD}[stages.t]\nkind = \"test.train\"\nsteps = \"many\"\n"),
        &["param `steps` of kind `test.train` must be integer ≥ 0", "bad.toml:6:9"],
    );
    expect_spec_error(
        &p,
        &format!("{HEAD}[stages.t]\nkind = \"test.train\"\nsteps = 2.5\n"),
        &["must be integer ≥ 0", "bad.toml:6:9"],
    );
    expect_spec_error(
        &p,
        &format!("{HEAD}[stages.t]\nkind = \"test.train\"\nsteps = 0\n"),
        &["param `steps`: must be at least 1", "bad.toml:6:9"],
    );
    expect_spec_error(
        &p,
        &format!(
            "{HEAD}[stages.t]\nkind = \"test.train\"\ninputs = [\"scan\"]\n[stages.scans]\nkind = \"test.write\"\n"
        ),
        &["input `scan` of stage `t` is not a stage", "bad.toml:6:11", "did you mean `scans`?"],
    );
    expect_spec_error(
        &p,
        &format!(
            "{HEAD}[stages.x]\nkind = \"test.write\"\ninputs = [\"y\"]\n[stages.y]\nkind = \"test.write\"\ninputs = [\"x\"]\n"
        ),
        &["cycle: x → y → x", "bad.toml:"],
    );
    expect_spec_error(
        &p,
        &format!("{HEAD}[stages.x]\nkind = \"test.write\"\n[stages.x]\nkind = \"test.write\"\n"),
        &["duplicate key", "bad.toml:6:9"],
    );
    expect_spec_error(
        &p,
        &format!("{HEAD}[stages.p]\nkind = \"test.peek\"\n"),
        &["needs an input of kind `test.truth`", "bad.toml:4:9"],
    );
    expect_spec_error(
        &p,
        &format!("{HEAD}sed = 2\n[stages.p]\nkind = \"test.write\"\n"),
        &["unknown key `sed` in [pipeline]", "bad.toml:4:1", "did you mean `seed`?"],
    );
    expect_spec_error(
        &p,
        &format!("{HEAD}[stages.t]\nkind = \"test.write\"\ntext = \n"),
        &["invalid TOML", "bad.toml:6:"],
    );
}

#[test]
fn suite_override_errors_point_into_the_suite_file() {
    let p = Project::new();
    p.write("pipelines/chain.toml", CHAIN);
    p.write("experiments/s.toml", "[suite]\nname = \"s\"\nbase = \"../pipelines/chain.toml\"\n[variants.v]\nc.txt = \"x\"\n[variants.w]\ncc.text = \"y\"\n");
    let out = p.don(&["suite", "experiments/s.toml"]);
    let err = stderr(&out);
    assert_eq!(out.status.code(), Some(2), "{err}");
    assert!(
        err.contains("experiments/s.toml:5:3") && err.contains("did you mean `text`?"),
        "{err}"
    );
    assert!(err.contains("experiments/s.toml:7:1") && err.contains("did you mean `c`?"), "{err}");
}

#[test]
fn stages_lists_kinds_from_their_definitions() {
    let p = Project::new();
    let out = p.ok(&["stages", "test.train"]);
    assert!(
        out.contains("learning_rate")
            && out.contains("number = 0.0001")
            && out.contains("Adam's learning rate."),
        "{out}"
    );
    let out = p.don(&["stages", "test.trian"]);
    assert_eq!(out.status.code(), Some(2));
}

#[test]
fn independent_stages_run_in_parallel_with_jobs() {
    let p = Project::new();
    p.write("pipelines/two.toml", "[pipeline]\nname = \"two\"\n[stages.a]\nkind = \"test.write\"\nsleep_ms = 1500\n[stages.b]\nkind = \"test.write\"\nsleep_ms = 1500\n");
    let child = p
        .command(&["run", "pipelines/two.toml", "--jobs", "2"])
        .stdout(Stdio::null())
        .stderr(Stdio::null())
        .spawn()
        .unwrap();
    let t0 = Instant::now();
    // Both stages are mid-sleep at once before either is published.
    while !(p.path().join("pids/a").exists() && p.path().join("pids/b").exists()) {
        assert!(t0.elapsed() < Duration::from_secs(20), "stages did not overlap");
        std::thread::sleep(Duration::from_millis(10));
    }
    assert_eq!(p.artifacts().len(), 0, "one stage finished before the other started");
    assert!(child.wait_with_output().unwrap().status.success());
    assert_eq!(p.artifacts().len(), 2);
}

#[test]
fn interrupt_stops_cleanly_and_keeps_finished_stages() {
    let p = Project::new();
    p.write("pipelines/slow.toml", "[pipeline]\nname = \"slow\"\n[stages.a]\nkind = \"test.write\"\n[stages.slow]\nkind = \"test.write\"\ninputs = [\"a\"]\nsleep_ms = 5000\n");
    let child = p
        .command(&["run", "pipelines/slow.toml"])
        .stdout(Stdio::null())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap();
    while !p.path().join("pids/slow").exists() {
        std::thread::sleep(Duration::from_millis(10));
    }
    let t0 = Instant::now();
    assert_eq!(unsafe { libc::kill(child.id() as i32, libc::SIGINT) }, 0);
    let out = child.wait_with_output().unwrap();
    assert_eq!(out.status.code(), Some(130), "{}", stderr(&out));
    assert!(t0.elapsed() < Duration::from_secs(3), "did not stop promptly");
    assert!(stderr(&out).contains("interrupted"));
    assert_eq!(p.artifacts().len(), 1, "the finished stage is kept");
    assert!(std::fs::read_dir(p.path().join("cache/tmp")).unwrap().next().is_none());
}

#[test]
fn declared_threads_count_against_the_budget() {
    // Six independent stages declaring 2, 1, 1, 2, 1 and 4 threads, run with
    // `-j 2 --threads 1`: a budget of two threads on what could be two cores.
    let p = Project::new();
    let threads = [2, 1, 1, 2, 1, 4];
    let mut toml = String::from("[pipeline]\nname = \"slots\"\n");
    for (i, t) in threads.iter().enumerate() {
        toml.push_str(&format!("\n[stages.s{i}]\nkind = \"test.threads\"\nthreads = {t}\nsleep_ms = 300\ntext = \"{i}\"\n"));
    }
    p.write("pipelines/slots.toml", &toml);
    let log = p.path().join("threads.txt");
    let out = p
        .command(&["run", "pipelines/slots.toml", "-j", "2", "--threads", "1"])
        .env("DON_TESTKIT_THREADS", &log)
        .output()
        .unwrap();
    assert!(out.status.success(), "{}", stderr(&out));
    let rows: Vec<(f64, f64, usize, usize)> = std::fs::read_to_string(&log)
        .unwrap()
        .lines()
        .map(|l| {
            let f: Vec<&str> = l.split_whitespace().collect();
            (
                f[0].parse().unwrap(),
                f[1].parse().unwrap(),
                f[2].parse().unwrap(),
                f[3].parse().unwrap(),
            )
        })
        .collect();
    assert_eq!(rows.len(), threads.len());
    // Each stage is given the threads it declares.
    assert!(rows.iter().all(|r| r.2 == r.3), "{rows:?}");
    // At every stage's start, the threads running then (a stage declaring
    // more than the budget takes the whole budget) fit the budget of 2.
    let mut overlapped_singles = false;
    for &(t, ..) in &rows {
        let running: Vec<usize> =
            rows.iter().filter(|r| r.0 <= t && t < r.1).map(|r| r.2.min(2)).collect();
        assert!(running.iter().sum::<usize>() <= 2, "at {t}: {running:?} in {rows:?}");
        overlapped_singles |= running == [1, 1];
    }
    // ... and two one-thread stages did share it.
    assert!(overlapped_singles, "no two one-thread stages ran at once: {rows:?}");
}
