//! What a hostile or unlucky week does to the cache (issue 15), each case as
//! a user would meet it: `don-testkit` run as real processes against a fresh
//! cache, checked against files read directly, not through `don`.

#[path = "support/project.rs"]
mod project;
use project::{Project, stderr};
use std::process::Stdio;
use std::time::{Duration, Instant};

fn read(path: &std::path::Path) -> String {
    std::fs::read_to_string(path).unwrap_or_else(|e| panic!("{}: {e}", path.display()))
}

#[test]
fn force_never_resumes_from_a_checkpoint_and_keeps_the_published_content() {
    let p = Project::new();
    p.write("pipelines/r.toml", "[pipeline]\nname = \"r\"\n[stages.r]\nkind = \"test.write\"\ntext = \"R\"\nresume = true\n");
    p.ok(&["run", "pipelines/r.toml"]);
    let dir = p.artifact_dir("pipelines/r.toml", "r");
    let key = dir.file_name().unwrap().to_string_lossy().into_owned();
    let provenance = read(&dir.join(".don/provenance.json"));
    assert_eq!(read(&dir.join("out.txt")), "R");
    // A checkpoint of an earlier killed attempt at this key.
    p.write(&format!("cache/scratch/{key}/state.txt"), "stale");
    p.ok(&["run", "pipelines/r.toml", "--force", "r"]);
    assert_eq!(read(&dir.join("out.txt")), "R", "the forced run resumed from the stale checkpoint");
    assert_eq!(
        read(&dir.join(".don/provenance.json")),
        provenance,
        "identical content keeps the published artifact"
    );
    assert_eq!(p.runs().len(), 2);
}

#[test]
fn a_recomputation_to_other_content_never_replaces_the_published_artifact() {
    let p = Project::new();
    p.write("pipelines/u.toml", "[pipeline]\nname = \"u\"\n[stages.u]\nkind = \"test.write\"\ntext = \"U\"\nunstable = true\n");
    p.ok(&["run", "pipelines/u.toml"]);
    let dir = p.artifact_dir("pipelines/u.toml", "u");
    let before = read(&dir.join("out.txt"));
    let out = p.don(&["run", "pipelines/u.toml", "--force", "u"]);
    assert_eq!(out.status.code(), Some(1), "{}", stderr(&out));
    assert!(stderr(&out).contains("other content than its published artifact"), "{}", stderr(&out));
    assert_eq!(read(&dir.join("out.txt")), before);
    let key = dir.file_name().unwrap().to_string_lossy().into_owned();
    let kept = p.path().join(format!("cache/failed/{key}.rerun/out.txt"));
    assert_ne!(read(&kept), before, "the differing build is kept to compare");
    assert!(p.ok(&["cache", "verify"]).contains("1 artifacts, all intact"));
}

#[test]
fn ctrl_c_while_waiting_for_another_process_s_lock_exits_promptly() {
    let p = Project::new();
    p.write(
        "pipelines/slow.toml",
        "[pipeline]\nname = \"slow\"\n[stages.slow]\nkind = \"test.write\"\nsleep_ms = 8000\n",
    );
    let holder = p
        .command(&["run", "pipelines/slow.toml"])
        .stdout(Stdio::null())
        .stderr(Stdio::null())
        .spawn()
        .unwrap();
    p.wait_for("pids/slow");
    let waiter = p
        .command(&["run", "pipelines/slow.toml"])
        .stdout(Stdio::null())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap();
    std::thread::sleep(Duration::from_millis(400)); // it is now blocked on the key's lock
    let t0 = Instant::now();
    assert_eq!(unsafe { libc::kill(waiter.id() as i32, libc::SIGINT) }, 0);
    let out = waiter.wait_with_output().unwrap();
    let waited = t0.elapsed();
    assert_eq!(out.status.code(), Some(130), "{}", stderr(&out));
    assert!(waited < Duration::from_secs(2), "took {waited:?} to stop");
    assert_eq!(unsafe { libc::kill(holder.id() as i32, libc::SIGINT) }, 0);
    assert_eq!(holder.wait_with_output().unwrap().status.code(), Some(130));
    assert_eq!(p.runs().len(), 1, "the waiter computed nothing");
}

/// `don ARGS` exits 2 with every one of `wants` in its message and writes no cache.
fn refused(p: &Project, args: &[&str], wants: &[&str]) {
    let out = p.don(args);
    let err = stderr(&out);
    assert_eq!(out.status.code(), Some(2), "{err}");
    for w in wants {
        assert!(err.contains(w), "expected {w:?} in:\n{err}");
    }
    assert!(!p.path().join("cache").exists(), "a rejected declaration wrote to the cache");
}

#[test]
fn suite_stage_and_variant_names_are_plain_names_not_paths() {
    let p = Project::new();
    p.write(
        "pipelines/chain.toml",
        "[pipeline]\nname = \"chain\"\n[stages.a]\nkind = \"test.write\"\n",
    );
    for (name, line) in [("../x", 2), ("/somewhere/else", 2)] {
        p.write(
            "experiments/s.toml",
            &format!(
                "[suite]\nname = \"{name}\"\nbase = \"../pipelines/chain.toml\"\n[variants.v]\n"
            ),
        );
        refused(
            &p,
            &["suite", "experiments/s.toml"],
            &[
                "suite name must start with a letter or digit",
                &format!("experiments/s.toml:{line}:8"),
            ],
        );
    }
    p.write(
        "experiments/s.toml",
        "[suite]\nname = \"s\"\nbase = \"../pipelines/chain.toml\"\n[variants.\"..\"]\n",
    );
    refused(
        &p,
        &["suite", "experiments/s.toml"],
        &["variant name `..` must start", "experiments/s.toml:4:11"],
    );
    p.write(
        "pipelines/dots.toml",
        "[pipeline]\nname = \"dots\"\n[stages.\"..\"]\nkind = \"test.write\"\n",
    );
    refused(
        &p,
        &["run", "pipelines/dots.toml"],
        &["stage name `..` must start", "pipelines/dots.toml:3:9"],
    );
    p.write(
        "pipelines/dots.toml",
        "[pipeline]\nname = \".hidden\"\n[stages.a]\nkind = \"test.write\"\n",
    );
    refused(
        &p,
        &["run", "pipelines/dots.toml"],
        &["pipeline name must start", "pipelines/dots.toml:2:8"],
    );
    assert!(!p.path().join("x").exists() && !p.path().join("results").exists());
}

#[test]
fn gc_refuses_a_symlinked_cache_folder_and_leaves_what_is_not_an_artifact() {
    let p = Project::new();
    let f = p.write(
        "pipelines/a.toml",
        "[pipeline]\nname = \"a\"\n[stages.a]\nkind = \"test.write\"\ntext = \"A\"\n",
    );
    p.ok(&["run", "pipelines/a.toml"]);
    // Something of the user's put in artifacts/ by hand has no provenance.
    p.write("cache/artifacts/notes/thesis.txt", "months of work");
    std::fs::write(
        &f,
        "[pipeline]\nname = \"a\"\n[stages.a]\nkind = \"test.write\"\ntext = \"A2\"\n",
    )
    .unwrap();
    p.ok(&["gc"]);
    assert_eq!(p.artifacts(), ["notes"], "the unreferenced artifact goes, the user's folder stays");
    assert_eq!(read(&p.path().join("cache/artifacts/notes/thesis.txt")), "months of work");
    // artifacts/ made a link to the user's folder: gc refuses to touch it.
    p.write("elsewhere/keep.txt", "precious");
    std::fs::rename(p.path().join("cache/artifacts"), p.path().join("old-artifacts")).unwrap();
    std::os::unix::fs::symlink(p.path().join("elsewhere"), p.path().join("cache/artifacts"))
        .unwrap();
    let out = p.don(&["gc"]);
    assert_eq!(out.status.code(), Some(3), "{}", stderr(&out));
    assert!(stderr(&out).contains("`artifacts` is a symlink"), "{}", stderr(&out));
    assert_eq!(read(&p.path().join("elsewhere/keep.txt")), "precious");
}

#[test]
fn a_full_disk_is_named_with_its_device_and_free_space_and_finished_stages_stay() {
    let p = Project::new();
    p.write("pipelines/f.toml", "[pipeline]\nname = \"f\"\n[stages.a]\nkind = \"test.write\"\n[stages.b]\nkind = \"test.write\"\ninputs = [\"a\"]\nfail_no_space = true\n");
    let out = p.don(&["run", "pipelines/f.toml"]);
    assert_eq!(out.status.code(), Some(1), "{}", stderr(&out));
    let err = stderr(&out);
    assert!(
        err.contains("stage `b` failed: no space left on ")
            && err.contains(" MB free, needed more than the "),
        "{err}"
    );
    assert!(err.contains("No space left on device"), "the worker's own words are kept: {err}");
    assert_eq!(p.artifacts().len(), 1, "the finished stage is kept");
}

#[test]
fn a_damaged_index_is_moved_aside_by_rebuild_and_verify_still_checks_the_store() {
    let p = Project::new();
    p.write("pipelines/a.toml", "[pipeline]\nname = \"a\"\n[stages.a]\nkind = \"test.write\"\n[stages.b]\nkind = \"test.write\"\ninputs = [\"a\"]\n");
    p.ok(&["run", "pipelines/a.toml"]);
    let junk: Vec<u8> = (0..5000u32).map(|i| (i.wrapping_mul(2654435761) >> 13) as u8).collect();
    std::fs::write(p.path().join("cache/index/conf"), &junk).unwrap();
    let out = p.don(&["cache", "verify"]);
    assert_eq!(out.status.code(), Some(0), "{}", stderr(&out));
    assert!(String::from_utf8_lossy(&out.stdout).contains("2 artifacts, all intact"));
    assert!(
        stderr(&out).contains("the index is not checked") && stderr(&out).contains("rebuild-index"),
        "{}",
        stderr(&out)
    );
    let rebuilt = p.ok(&["cache", "rebuild-index"]);
    assert!(
        rebuilt.contains("moved it to") && rebuilt.contains("index rebuilt from 2 artifacts"),
        "{rebuilt}"
    );
    let verify = p.don(&["cache", "verify"]);
    assert!(verify.status.success() && stderr(&verify).is_empty(), "{}", stderr(&verify));
    assert!(p.ok(&["status", "pipelines/a.toml"]).matches(" fresh ").count() == 2);
}

#[test]
fn a_stage_that_would_not_fit_in_memory_is_refused_before_anything_runs() {
    let p = Project::new();
    p.write("pipelines/m.toml", "[pipeline]\nname = \"m\"\n[stages.a]\nkind = \"test.write\"\n[stages.big]\nkind = \"test.write\"\ninputs = [\"a\"]\nmemory_gb = 1e9\n");
    let out = p.don(&["run", "pipelines/m.toml"]);
    let err = stderr(&out);
    assert_eq!(out.status.code(), Some(2), "{err}");
    assert!(err.contains("stage `big` (test.write) needs about 1000000000.0 GB of memory (as declared), this machine has ") && err.contains("pipelines/m.toml:5:"), "{err}");
    assert!(err.contains("`memory_gb` drives it"), "{err}");
    assert!(p.runs().is_empty() && p.artifacts().is_empty(), "nothing ran");
}

#[test]
fn a_consumer_of_a_damaged_input_names_it_and_the_fix() {
    let p = Project::new();
    p.write("pipelines/d.toml", "[pipeline]\nname = \"d\"\n[stages.a]\nkind = \"test.write\"\ntext = \"A\"\n[stages.b]\nkind = \"test.write\"\ninputs = [\"a\"]\nfail = true\n");
    let file = p.artifact_dir_after_run("pipelines/d.toml", "a").join("out.txt");
    project::tamper(&file);
    let out = p.don(&["run", "pipelines/d.toml"]);
    assert_eq!(out.status.code(), Some(3), "{}", stderr(&out));
    assert!(
        stderr(&out).contains("input `a` (artifact ")
            && stderr(&out).contains("is damaged: its files digest to")
            && stderr(&out).contains("`don cache verify --remove-damaged`"),
        "{}",
        stderr(&out)
    );
}

/// Issue 32's first failure: a bit flipped in an input, a consumer with a
/// new key. The consumer must not start, and after the repair every
/// artifact must be what an empty cache gives.
#[test]
fn a_damaged_input_is_never_used_and_the_repair_leaves_only_right_artifacts() {
    const DECL: &str = "[pipeline]\nname = \"d\"\n[stages.a]\nkind = \"test.write\"\ntext = \"A\"\n[stages.b]\nkind = \"test.write\"\ninputs = [\"a\"]\ntext = \"B\"\n";
    let p = Project::new();
    p.write("pipelines/d.toml", DECL);
    let a = p.artifact_dir_after_run("pipelines/d.toml", "a");
    project::flip_bit(&a.join("out.txt"), 0, false);
    p.write("pipelines/d.toml", &DECL.replace("\"B\"", "\"B2\""));
    let out = p.don(&["run", "pipelines/d.toml"]);
    assert_eq!(out.status.code(), Some(3), "{}", stderr(&out));
    assert!(
        stderr(&out).contains("input `a` (artifact ")
            && stderr(&out).contains("`don cache verify --remove-damaged`"),
        "{}",
        stderr(&out)
    );
    assert_eq!(p.runs(), ["a A", "b B"], "b started from a damaged input");
    let verify = p.don(&["cache", "verify"]);
    assert_eq!(verify.status.code(), Some(3));
    assert!(String::from_utf8_lossy(&verify.stdout).contains("corrupt"));
    p.ok(&["cache", "verify", "--remove-damaged"]);
    p.ok(&["run", "pipelines/d.toml"]);
    assert_eq!(read(&p.artifact_dir("pipelines/d.toml", "b").join("out.txt")), "B2|A");
    // The same declaration in an empty cache gives the same artifacts.
    let fresh = Project::new();
    fresh.write("pipelines/d.toml", &DECL.replace("\"B\"", "\"B2\""));
    fresh.ok(&["run", "pipelines/d.toml"]);
    for stage in ["a", "b"] {
        assert_eq!(
            p.artifact_dir("pipelines/d.toml", stage).file_name(),
            fresh.artifact_dir("pipelines/d.toml", stage).file_name()
        );
    }
    let (ours, theirs) = (digests(&p), digests(&fresh));
    assert!(theirs.iter().all(|d| ours.contains(d)), "{ours:?}\n{theirs:?}");
    // The third: `b` as first declared, built before the damage.
    assert!(p.ok(&["cache", "verify"]).contains("3 artifacts, all intact"));
}

/// Every artifact's key and digest, read from the provenance files.
fn digests(p: &Project) -> Vec<(String, String)> {
    let mut out: Vec<(String, String)> = p
        .artifacts()
        .iter()
        .filter_map(|k| {
            let prov: serde_json::Value = serde_json::from_str(
                &std::fs::read_to_string(
                    p.path().join(format!("cache/artifacts/{k}/.don/provenance.json")),
                )
                .ok()?,
            )
            .ok()?;
            Some((k.clone(), prov["digest"].as_str()?.to_string()))
        })
        .collect();
    out.sort();
    out
}

/// A flip that leaves size, mtime and inode as they were passes the cheap
/// check (as it would cargo's); the consumer's provenance records the
/// fingerprint its check saw, so verify knows it may have read the damage
/// and removes it with the input.
#[test]
fn damage_invisible_to_stat_is_removed_with_what_read_it() {
    const DECL: &str = "[pipeline]\nname = \"d\"\n[stages.a]\nkind = \"test.write\"\ntext = \"A\"\n[stages.b]\nkind = \"test.write\"\ninputs = [\"a\"]\ntext = \"B\"\n[stages.c]\nkind = \"test.write\"\ninputs = [\"b\"]\ntext = \"C\"\n";
    let p = Project::new();
    p.write(
        "pipelines/d.toml",
        "[pipeline]\nname = \"d\"\n[stages.a]\nkind = \"test.write\"\ntext = \"A\"\n",
    );
    let a = p.artifact_dir_after_run("pipelines/d.toml", "a");
    project::flip_bit(&a.join("out.txt"), 0, true);
    p.write("pipelines/d.toml", DECL);
    p.ok(&["run", "pipelines/d.toml"]);
    assert_eq!(
        read(&p.artifact_dir("pipelines/d.toml", "b").join("out.txt")),
        "B|@",
        "the flip went unseen, as planned"
    );
    let verify = String::from_utf8_lossy(&p.don(&["cache", "verify"]).stdout).into_owned();
    assert!(
        verify.contains("corrupt")
            && verify.contains("built from input `a`")
            && verify.contains("built from an artifact built from damaged content"),
        "{verify}"
    );
    let repaired = p.ok(&["cache", "verify", "--remove-damaged"]);
    assert_eq!(
        repaired.lines().filter(|l| l.starts_with("removed ") && l.len() == 20).count(),
        3,
        "{repaired}"
    );
    p.ok(&["run", "pipelines/d.toml"]);
    assert_eq!(read(&p.artifact_dir("pipelines/d.toml", "c").join("out.txt")), "C|B|A");
    assert!(p.ok(&["cache", "verify"]).contains("3 artifacts, all intact"));
}

/// An artifact whose provenance says it was built from other content than
/// its input holds goes with everything built from it; its input stays.
#[test]
fn an_artifact_built_from_other_input_content_goes_with_its_descendants() {
    let p = Project::new();
    p.write("pipelines/chain.toml", project::CHAIN);
    p.ok(&["run", "pipelines/chain.toml"]);
    let b = p.artifact_dir("pipelines/chain.toml", "b");
    let prov_path = b.join(".don/provenance.json");
    let mut prov: serde_json::Value = serde_json::from_str(&read(&prov_path)).unwrap();
    prov["inputs"][0]["digest"] = "0".repeat(64).into();
    project::tamper(&prov_path);
    std::fs::write(&prov_path, serde_json::to_vec_pretty(&prov).unwrap()).unwrap();
    let out = p.don(&["cache", "verify"]);
    assert_eq!(out.status.code(), Some(3));
    let said = String::from_utf8_lossy(&out.stdout).into_owned();
    assert!(
        said.contains("built from input `a`")
            && said.contains("which digests to")
            && said.matches("built from an artifact built from damaged content").count() == 1,
        "{said}"
    );
    p.ok(&["cache", "verify", "--remove-damaged"]);
    assert_eq!(p.artifacts().len(), 2, "a and d stay");
    p.ok(&["run", "pipelines/chain.toml"]);
    assert_eq!(p.runs().len(), 6, "b and c recomputed, nothing else");
}

/// Damage while a stage reads its input: the build is not published.
#[test]
fn an_input_damaged_while_the_stage_runs_drops_its_build() {
    let p = Project::new();
    p.write("pipelines/d.toml", "[pipeline]\nname = \"d\"\n[stages.a]\nkind = \"test.write\"\ntext = \"A\"\n[stages.b]\nkind = \"test.write\"\ninputs = [\"a\"]\nsleep_ms = 1500\n");
    p.don(&["run", "pipelines/d.toml", "--until", "a"]);
    let a = p.artifact_dir("pipelines/d.toml", "a");
    let run = p
        .command(&["run", "pipelines/d.toml"])
        .stdout(Stdio::null())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap();
    p.wait_for("pids/b");
    project::tamper(&a.join("out.txt"));
    let out = run.wait_with_output().unwrap();
    assert_eq!(out.status.code(), Some(3), "{}", stderr(&out));
    assert!(
        stderr(&out).contains("found after the stage ran; its build was dropped"),
        "{}",
        stderr(&out)
    );
    assert_eq!(p.artifacts().len(), 1, "b was not published");
}

/// A truncated provenance.json: the artifact is named as damaged with the
/// fix, before anything is built on top of it.
#[test]
fn a_truncated_provenance_is_named_with_remove_damaged() {
    let p = Project::new();
    p.write("pipelines/d.toml", "[pipeline]\nname = \"d\"\n[stages.a]\nkind = \"test.write\"\ntext = \"A\"\n[stages.b]\nkind = \"test.write\"\ninputs = [\"a\"]\n");
    let prov = p.artifact_dir_after_run("pipelines/d.toml", "a").join(".don/provenance.json");
    let text = read(&prov);
    project::tamper(&prov);
    std::fs::write(&prov, &text[..text.len() / 2]).unwrap();
    let out = p.don(&["run", "pipelines/d.toml"]);
    assert_eq!(out.status.code(), Some(3), "{}", stderr(&out));
    assert!(
        stderr(&out).contains("is published but damaged")
            && stderr(&out).contains("`don cache verify --remove-damaged`"),
        "{}",
        stderr(&out)
    );
    assert_eq!(p.runs().len(), 2, "nothing was recomputed");
    p.ok(&["cache", "verify", "--remove-damaged"]);
    p.ok(&["run", "pipelines/d.toml"]);
    assert!(p.ok(&["cache", "verify"]).contains("2 artifacts, all intact"));
}

#[test]
fn unreadable_huge_and_odd_declarations_get_a_location_and_a_short_message() {
    let p = Project::new();
    // Binary.
    std::fs::write(p.path().join("pipelines/bin.toml"), b"[pipeline]\nname = \"b\xff\xfe\"\n")
        .unwrap();
    refused(
        &p,
        &["run", "pipelines/bin.toml"],
        &["not UTF-8 text: byte 0xff", "pipelines/bin.toml:2:10", "binary file"],
    );
    // Too big to be a declaration: refused at once.
    p.write(
        "pipelines/big.toml",
        &format!("[pipeline]\nname = \"big\"\ndescription = \"{}\"\n", "x".repeat(3 << 20)),
    );
    let t0 = Instant::now();
    refused(&p, &["run", "pipelines/big.toml"], &["is 3.1 MB; a declaration is at most 1 MB"]);
    assert!(t0.elapsed() < Duration::from_secs(2));
    // A long bad value is quoted in part.
    p.write(
        "pipelines/long.toml",
        &format!("[pipeline]\nname = \"l\"\n[stages.a]\nkind = \"{}\"\n", "k".repeat(500_000)),
    );
    let out = p.don(&["run", "pipelines/long.toml"]);
    assert_eq!(out.status.code(), Some(2));
    assert!(
        out.stderr.len() < 4000 && stderr(&out).contains("pipelines/long.toml:4:8"),
        "{} bytes: {}",
        out.stderr.len(),
        &stderr(&out)[..300.min(out.stderr.len())]
    );
    // nan and inf are not numbers a param takes.
    p.write(
        "pipelines/nan.toml",
        "[pipeline]\nname = \"n\"\n[stages.t]\nkind = \"test.train\"\nlearning_rate = nan\n",
    );
    refused(
        &p,
        &["run", "pipelines/nan.toml"],
        &["`nan` is not a finite number", "pipelines/nan.toml:5:17"],
    );
    p.write(
        "pipelines/nan.toml",
        "[pipeline]\nname = \"n\"\n[stages.t]\nkind = \"test.train\"\nlearning_rate = -inf\n",
    );
    refused(&p, &["run", "pipelines/nan.toml"], &["`-inf` is not a finite number"]);
    // A base that is not a pipeline file is neither read nor quoted.
    p.write("experiments/s.toml", "[suite]\nname = \"s\"\nbase = \"/etc/passwd\"\n[variants.v]\n");
    refused(
        &p,
        &["suite", "experiments/s.toml"],
        &["`base` must name a pipeline's .toml file", "experiments/s.toml:3:8"],
    );
    assert!(!stderr(&p.don(&["suite", "experiments/s.toml"])).contains("root:"));
}

#[test]
fn a_pipeline_whose_description_mentions_suite_is_a_pipeline() {
    let p = Project::new();
    p.write("pipelines/desc.toml", "[pipeline]\nname = \"desc\"\ndescription = \"\"\"\nLike a\n[suite]\nbut not.\n\"\"\"\n[stages.a]\nkind = \"test.write\"\n");
    p.ok(&["run", "pipelines/desc.toml"]);
    assert_eq!(p.runs().len(), 1);
}

/// The five ways around the string check of issue 15 (a path joined after
/// the check, a listing, `job.json`'s paths, a symlink made in the stage's
/// own folder, a file param) all find no ground truth; a kind that declares
/// it does, and quality reports still see it.
#[test]
fn the_ground_truth_firewall_is_structural() {
    let p = Project::new();
    let mut decl = "[pipeline]\nname = \"fw\"\n[stages.sim]\nkind = \"test.truth\"\n[stages.judge]\nkind = \"test.judge\"\ninputs = [\"sim\"]\n[stages.copy]\nkind = \"test.reported\"\ninputs = [\"sim\"]\n".to_string();
    for how in ["join", "list", "job", "symlink"] {
        decl.push_str(&format!(
            "[stages.{how}]\nkind = \"test.sneak\"\ninputs = [\"sim\"]\nhow = \"{how}\"\n"
        ));
    }
    p.write("pipelines/fw.toml", &decl);
    p.ok(&["run", "pipelines/fw.toml", "--until", "judge", "--until", "copy"]);
    let report = read(&p.artifact_dir("pipelines/fw.toml", "copy").join("report.json"));
    assert!(report.contains("the answer"), "the report reads ground truth: {report}");
    assert!(
        read(&p.artifact_dir("pipelines/fw.toml", "judge").join("out.txt"))
            .starts_with("the answer")
    );
    for how in ["join", "list", "job", "symlink"] {
        let out = p.don(&["run", "pipelines/fw.toml", "--until", how]);
        assert_eq!(out.status.code(), Some(1), "{how} got through: {}", stderr(&out));
        assert!(!stderr(&out).contains("the answer"), "{how}: {}", stderr(&out));
    }
    // An absolute path into the cache as a param is refused before anything runs.
    let sim = p.artifact_dir("pipelines/fw.toml", "sim");
    p.write("pipelines/file.toml", &format!("[pipeline]\nname = \"file\"\n[stages.sim]\nkind = \"test.truth\"\n[stages.f]\nkind = \"test.sneak\"\ninputs = [\"sim\"]\nhow = \"file\"\nfile = \"{}\"\n", sim.join("gt/truth.txt").display()));
    let out = p.don(&["run", "pipelines/file.toml"]);
    assert_eq!(out.status.code(), Some(2), "{}", stderr(&out));
    assert!(
        stderr(&out).contains("param `file` of stage `f` (test.sneak) names ")
            && stderr(&out).contains("inside the cache"),
        "{}",
        stderr(&out)
    );
    // No view is left behind.
    assert!(std::fs::read_dir(p.path().join("cache/tmp")).unwrap().next().is_none());
}

/// A cache on shared storage: the lease of a process on another machine
/// (which this one cannot ask) holds while its heartbeat moves, and is
/// stolen once it has stood still for the stale period.
#[test]
fn another_machine_s_lease_holds_while_it_beats_and_is_stolen_once_stale() {
    let p = Project::new();
    p.write(
        "pipelines/a.toml",
        "[pipeline]\nname = \"a\"\n[stages.a]\nkind = \"test.write\"\ntext = \"A\"\n",
    );
    p.ok(&["run", "pipelines/a.toml"]);
    let key =
        p.artifact_dir("pipelines/a.toml", "a").file_name().unwrap().to_string_lossy().into_owned();
    let lease = p.path().join(format!("cache/locks/{key}.lock"));
    std::fs::write(&lease, r#"{"host":"elsewhere","pid":1,"started":1,"nonce":7}"#).unwrap();
    let beating = std::sync::Arc::new(std::sync::atomic::AtomicBool::new(true));
    let beat = {
        let (lease, beating) = (lease.clone(), beating.clone());
        std::thread::spawn(move || {
            while beating.load(std::sync::atomic::Ordering::SeqCst) {
                let _ = std::fs::File::options()
                    .write(true)
                    .open(&lease)
                    .and_then(|f| f.set_modified(std::time::SystemTime::now()));
                std::thread::sleep(Duration::from_millis(100));
            }
        })
    };
    let mut waiter = p.command(&["run", "pipelines/a.toml", "--force", "a"]);
    let waiter = waiter
        .env("DON_LEASE_STALE_S", "1")
        .stdout(Stdio::null())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap();
    std::thread::sleep(Duration::from_millis(2500));
    assert_eq!(p.runs().len(), 1, "a beating lease was stolen");
    beating.store(false, std::sync::atomic::Ordering::SeqCst);
    beat.join().unwrap();
    let t0 = Instant::now();
    let out = waiter.wait_with_output().unwrap();
    assert!(out.status.success(), "{}", stderr(&out));
    assert!(
        t0.elapsed() < Duration::from_secs(4),
        "took {:?} after the heartbeat stopped",
        t0.elapsed()
    );
    assert_eq!(p.runs().len(), 2, "computed once the lease was stale");
    assert!(!lease.exists(), "the thief's own lease is released");
}

/// Machines sharing a cache each keep their own index (`DON_INDEX`), a view
/// that the other's computations reach through the store.
#[test]
fn each_machine_s_index_is_its_own_view_of_the_shared_store() {
    let p = Project::new();
    p.write("pipelines/a.toml", "[pipeline]\nname = \"a\"\n[stages.a]\nkind = \"test.write\"\ntext = \"A\"\n[stages.b]\nkind = \"test.write\"\ninputs = [\"a\"]\n");
    let on = |machine: &str, args: &[&str]| {
        let out = p.command(args).env("DON_INDEX", p.path().join(machine)).output().unwrap();
        assert!(out.status.success(), "{}", stderr(&out));
        String::from_utf8_lossy(&out.stdout).into_owned()
    };
    on("index-one", &["run", "pipelines/a.toml"]);
    assert!(p.path().join("index-one/conf").exists() && !p.path().join("cache/index").exists());
    assert!(on("index-two", &["status", "pipelines/a.toml"]).matches(" fresh ").count() == 2);
    on("index-two", &["run", "pipelines/a.toml"]);
    assert_eq!(p.runs().len(), 2, "the second machine computed nothing");
    assert!(on("index-two", &["cache", "verify"]).contains("2 artifacts, all intact"));
}

/// Train's mixture with every weight 0 is refused where it is written, as
/// sample's is, not by the worker an hour later.
#[test]
fn a_mixture_of_zero_weights_is_refused_at_parse_time() {
    let quickstart =
        std::fs::read_to_string(concat!(env!("CARGO_MANIFEST_DIR"), "/pipelines/quickstart.toml"))
            .unwrap();
    let dir = tempfile::tempdir().unwrap();
    let f = dir.path().join("zero.toml");
    for stage in ["[stages.train]\n", "[stages.pairs]\n"] {
        let decl = quickstart.replace("mixture = { single_object_within_scene = 1.0 }\n", "").replace(stage, &format!("{stage}mixture = {{ single_object_within_scene = 0.0, synthetic_multi_object = 0 }}\n"));
        let at = 1 + decl.lines().position(|l| l.contains("= 0.0, synthetic")).unwrap();
        std::fs::write(&f, decl).unwrap();
        let err = don::spec::load_pipeline(&f, &don::stages::registry()).unwrap_err().to_string();
        assert!(
            err.contains("every weight is 0") && err.contains(&format!("zero.toml:{at}:")),
            "{err}"
        );
    }
}

/// The index cannot be written after every stage published (a full disk
/// under `$DON_INDEX`, here a file where its folder should be): a warning
/// with the fix, exit 0, and the store holds everything.
#[test]
fn an_index_that_cannot_be_written_after_publishing_is_a_warning() {
    let p = Project::new();
    p.write("pipelines/a.toml", "[pipeline]\nname = \"a\"\n[stages.a]\nkind = \"test.write\"\n[stages.b]\nkind = \"test.write\"\ninputs = [\"a\"]\n");
    let blocker = p.write("not-a-folder", "");
    let out = p
        .command(&["run", "pipelines/a.toml"])
        .env("DON_INDEX", blocker.join("index"))
        .output()
        .unwrap();
    assert_eq!(out.status.code(), Some(0), "{}", stderr(&out));
    assert!(
        stderr(&out).contains("warning: every stage is published, but the index was not updated")
            && stderr(&out).contains("`don cache rebuild-index`"),
        "{}",
        stderr(&out)
    );
    assert_eq!(p.artifacts().len(), 2);
    assert!(p.ok(&["status", "pipelines/a.toml"]).matches(" fresh ").count() == 2);
}

/// `results/SUITE` (or a file in it) as a symlink is refused before the
/// run, and nothing is written where it points.
#[test]
fn a_suite_s_results_are_never_written_through_a_symlink() {
    let p = Project::new();
    p.write(
        "pipelines/chain.toml",
        "[pipeline]\nname = \"chain\"\n[stages.a]\nkind = \"test.write\"\n",
    );
    p.write(
        "experiments/s.toml",
        "[suite]\nname = \"s\"\nbase = \"../pipelines/chain.toml\"\n[variants.v]\n",
    );
    std::fs::create_dir_all(p.path().join("elsewhere")).unwrap();
    std::fs::create_dir_all(p.path().join("results")).unwrap();
    std::os::unix::fs::symlink(p.path().join("elsewhere"), p.path().join("results/s")).unwrap();
    let out = p.don(&["suite", "experiments/s.toml"]);
    assert_eq!(out.status.code(), Some(2), "{}", stderr(&out));
    assert!(
        stderr(&out).contains("results/s is a symlink (to ")
            && stderr(&out).contains("remove the link"),
        "{}",
        stderr(&out)
    );
    assert!(p.runs().is_empty(), "refused before the run");
    std::fs::remove_file(p.path().join("results/s")).unwrap();
    std::fs::create_dir_all(p.path().join("results/s")).unwrap();
    std::os::unix::fs::symlink(
        p.path().join("elsewhere/summary.md"),
        p.path().join("results/s/summary.md"),
    )
    .unwrap();
    assert_eq!(p.don(&["suite", "experiments/s.toml"]).status.code(), Some(2));
    assert!(
        std::fs::read_dir(p.path().join("elsewhere")).unwrap().next().is_none(),
        "written through the link"
    );
    std::fs::remove_file(p.path().join("results/s/summary.md")).unwrap();
    p.ok(&["suite", "experiments/s.toml"]);
    assert!(p.path().join("results/s/summary.md").is_file());
}

/// A collect of 10 000 scenes at 1280×960 and its fuse would write terabytes:
/// refused before anything runs, each named with its estimate and the
/// cache's free space.
#[test]
fn collect_and_fuse_that_the_cache_s_disk_cannot_hold_are_refused() {
    let p = Project::new();
    p.write("pipelines/big.toml", "[pipeline]\nname = \"big\"\n[stages.scans]\nkind = \"collect\"\nscenes = 10000\nwidth = 1280\nheight = 960\n[stages.fuse]\nkind = \"fuse\"\ninputs = [\"scans\"]\n");
    let out = std::process::Command::new(env!("CARGO_BIN_EXE_don"))
        .args(["run", "pipelines/big.toml"])
        .current_dir(p.path())
        .env("DON_CACHE", p.path().join("cache"))
        .output()
        .unwrap();
    let err = stderr(&out);
    assert_eq!(out.status.code(), Some(2), "{err}");
    // 10 000 × 120 frames × 1280 × 960 pixels × 4.5 bytes: 6.6 TB.
    assert!(
        err.contains("stage `scans` (collect) writes about 6645.")
            && err.contains("(10000 scenes of 120 frames at 1280×960)")
            && err.contains("pipelines/big.toml:3:"),
        "{err}"
    );
    assert!(
        err.contains("stage `fuse` (fuse) writes about ")
            && err.contains("GB free")
            && err.contains("`scenes` drives it"),
        "{err}"
    );
    assert!(
        std::fs::read_dir(p.path().join("cache/artifacts"))
            .map_or(true, |mut d| d.next().is_none()),
        "nothing ran"
    );
}

/// Issue 32's ways around the firewall as preflight saw it (paths that do
/// not exist before the run, or lie outside this cache): each is refused
/// when the worker starts, before the stage runs, or denied by the kernel
/// (Landlock) when the stage opens it; none reads ground truth, and a file
/// of the user's is still read. Where the kernel offers no Landlock, the
/// worker says so.
#[test]
fn the_kernel_keeps_ground_truth_from_paths_named_or_formed_during_the_run() {
    const SIM: &str = "[pipeline]\nname = \"fw\"\n[stages.sim]\nkind = \"test.truth\"\n";
    // The sim's key is the same in every cache: known in advance.
    let other = Project::new();
    other.write("pipelines/fw.toml", SIM);
    let other_sim = other.artifact_dir_after_run("pipelines/fw.toml", "sim");
    let key = other_sim.file_name().unwrap().to_string_lossy().into_owned();
    let landlock = don::firewall::kernel_abi().is_some();
    let attempt = |how: &str, params: &dyn Fn(&Project) -> String, wants: &[&str]| {
        let p = Project::new();
        p.write(
            "pipelines/fw.toml",
            &format!(
                "{SIM}[stages.f]\nkind = \"test.sneak\"\ninputs = [\"sim\"]\nhow = \"{how}\"\n{}",
                params(&p)
            ),
        );
        let out = p.don(&["run", "pipelines/fw.toml"]);
        let err = stderr(&out);
        assert!(
            !out.status.success() && !err.contains("the answer"),
            "{how}: {params_} got through:\n{err}",
            params_ = params(&p)
        );
        if landlock {
            for w in wants {
                assert!(err.contains(w), "{how} {}: expected {w:?} in\n{err}", params(&p));
            }
        }
        assert_eq!(p.artifacts().len(), 1, "only the sim is published");
        (out.status.code(), err)
    };
    let future = |p: &Project| p.path().join(format!("cache/artifacts/{key}/gt/truth.txt"));
    let published_later = attempt(
        "file",
        &|p| format!("file = \"{}\"\n", future(p).display()),
        &["lies inside the artifact", "param `file` names"],
    );
    assert_eq!(published_later.0, Some(if landlock { 2 } else { 1 }), "{}", published_later.1);
    attempt(
        "file",
        &|p| {
            let link = p.path().join("link.txt");
            let _ = std::os::unix::fs::symlink(future(p), &link);
            format!("file = \"{}\"\n", link.display())
        },
        &["lies inside the artifact"],
    );
    attempt(
        "file",
        &|_| format!("file = \"{}\"\n", other_sim.join("gt/truth.txt").display()),
        &["lies inside the artifact"],
    );
    attempt(
        "file",
        &|p| {
            let linked = p.path().join("linked.txt");
            let _ = std::fs::hard_link(other_sim.join("gt/truth.txt"), &linked);
            format!("file = \"{}\"\n", linked.display())
        },
        &["has 2 names (hard links)"],
    );
    // Joined by the stage onto a folder of the user's, as import's depth_dir onto a log.
    let joined = attempt(
        "under",
        &|p| {
            std::fs::create_dir_all(p.path().join("logs/a")).unwrap();
            format!(
                "file = \"{}\"\nrel = \"../../cache/artifacts/{key}/gt/truth.txt\"\n",
                p.path().join("logs/a").display()
            )
        },
        &["Permission denied"],
    );
    assert_eq!(joined.0, Some(1));
    // A stage that walks up from its input to the cache's own folders.
    attempt("walk", &|_| String::new(), &["Permission denied"]);
    // A file of the user's is read as before.
    let p = Project::new();
    p.write("mine.txt", "my own notes");
    p.write("pipelines/fw.toml", &format!("{SIM}[stages.f]\nkind = \"test.sneak\"\ninputs = [\"sim\"]\nhow = \"file\"\nfile = \"{}\"\n", p.path().join("mine.txt").display()));
    p.ok(&["run", "pipelines/fw.toml"]);
    assert_eq!(read(&p.artifact_dir("pipelines/fw.toml", "f").join("out.txt")), "my own notes");
    let log = read(&p.artifact_dir("pipelines/fw.toml", "f").join(".don/log.txt"));
    assert!(
        log.contains(if landlock { "firewall: Landlock" } else { "the kernel offers no Landlock" }),
        "{log}"
    );
}

/// The files intact but the digest in the provenance changed (a flipped
/// bit): the cheap check does not vouch for it, so its reader does not
/// start, and the repair restores the true digest.
#[test]
fn a_changed_digest_in_a_provenance_stops_its_readers() {
    const DECL: &str = "[pipeline]\nname = \"d\"\n[stages.a]\nkind = \"test.write\"\ntext = \"A\"\n[stages.b]\nkind = \"test.write\"\ninputs = [\"a\"]\ntext = \"B\"\n";
    let p = Project::new();
    p.write("pipelines/d.toml", DECL);
    let prov_path = p.artifact_dir_after_run("pipelines/d.toml", "a").join(".don/provenance.json");
    let mut prov: serde_json::Value = serde_json::from_str(&read(&prov_path)).unwrap();
    let digest = prov["digest"].as_str().unwrap().to_string();
    prov["digest"] =
        format!("{}{}", if digest.starts_with('0') { '1' } else { '0' }, &digest[1..]).into();
    project::tamper(&prov_path);
    std::fs::write(&prov_path, serde_json::to_vec_pretty(&prov).unwrap()).unwrap();
    p.write("pipelines/d.toml", &DECL.replace("\"B\"", "\"B2\""));
    let out = p.don(&["run", "pipelines/d.toml"]);
    assert_eq!(out.status.code(), Some(3), "{}", stderr(&out));
    assert!(
        stderr(&out).contains("input `a` (artifact ")
            && stderr(&out).contains("its provenance says"),
        "{}",
        stderr(&out)
    );
    assert_eq!(p.runs().len(), 2, "b started");
    p.ok(&["cache", "verify", "--remove-damaged"]);
    p.ok(&["run", "pipelines/d.toml"]);
    let prov: serde_json::Value = serde_json::from_str(&read(
        &p.artifact_dir("pipelines/d.toml", "a").join(".don/provenance.json"),
    ))
    .unwrap();
    assert_eq!(prov["digest"].as_str(), Some(digest.as_str()));
}
