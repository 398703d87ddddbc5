//! Execution: run stale nodes in dependency order, independent ones in
//! parallel (up to `jobs` at once), each in a worker process with a thread
//! budget, publishing each artifact as soon as it is done.
//!
//! Per node: compute its key from the inputs' digests → if the store has it,
//! it is fresh → else take the key's lock (another process may be computing
//! it: wait, then look again) → build in tmp/ → publish by rename. A failure
//! or interrupt never publishes; finished nodes stay published.

use super::plan::{Graph, NodeId};
use super::report::Reporter;
use crate::cache::{Cache, Index, InputRecord, Provenance};
use crate::error::{Error, Result, short};
use crate::kind::PROGRESS_MARK;
use crate::worker::{Job, JobInput};
use std::collections::{BTreeMap, BTreeSet};
use std::io::{BufRead, BufReader, Write};
use std::path::{Path, PathBuf};
use std::process::{Command, Stdio};
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::mpsc;
use std::time::{Duration, Instant, SystemTime};

/// Lines of a worker's output kept in memory for the failure message.
const KEPT_LINES: usize = 20;

/// Runs one job file to completion. Implementations: [`LocalProcess`] (a
/// child process) and [`super::slurm::Slurm`] (an sbatch job running the
/// same worker command).
pub trait Executor: Send + Sync {
    /// `log` receives the worker's output; `progress(done, total, message)`.
    fn execute(
        &self,
        job: &Path,
        log: &Path,
        progress: &mut dyn FnMut(u64, u64, &str),
        cancel: &AtomicBool,
    ) -> std::result::Result<(), String>;
    /// The thread budget of a stage of `kind` when the executor decides it
    /// (a cluster job's CPUs); None: the run's `--threads`.
    fn threads_for(&self, _kind: &str) -> Option<usize> {
        None
    }
    /// Whether stages run on this machine's cores, so that their threads
    /// together must fit the run's budget (a cluster's jobs each get theirs).
    fn shares_cores(&self) -> bool {
        true
    }
}

/// Starts `program args.. run-job JOB` as a child process.
pub struct LocalProcess {
    pub program: PathBuf,
    pub args: Vec<String>,
}

impl Executor for LocalProcess {
    fn execute(
        &self,
        job: &Path,
        log: &Path,
        progress: &mut dyn FnMut(u64, u64, &str),
        cancel: &AtomicBool,
    ) -> std::result::Result<(), String> {
        let log_out = std::fs::OpenOptions::new()
            .create(true)
            .append(true)
            .open(log)
            .map_err(|e| e.to_string())?;
        let mut cmd = Command::new(&self.program);
        cmd.args(&self.args)
            .arg("run-job")
            .arg(job)
            .stdin(Stdio::null())
            .stdout(log_out)
            .stderr(Stdio::piped());
        #[cfg(target_os = "linux")]
        {
            use std::os::unix::process::CommandExt;
            // The worker dies with `don` (even on SIGKILL), so nothing keeps
            // writing into a build folder nobody will publish.
            unsafe {
                cmd.pre_exec(|| {
                    libc::prctl(libc::PR_SET_PDEATHSIG, libc::SIGKILL);
                    Ok(())
                });
            }
        }
        let mut child = cmd
            .spawn()
            .map_err(|e| format!("cannot start worker {}: {e}", self.program.display()))?;
        let stderr = child.stderr.take().expect("piped");
        let (tx, rx) = mpsc::channel::<(u64, u64, String)>();
        let log_path = log.to_path_buf();
        // The last lines are also kept here: on a full disk the log is empty,
        // and they say why the worker failed.
        let reader = std::thread::spawn(move || {
            let mut log = std::fs::OpenOptions::new().append(true).open(&log_path).ok();
            let mut last: std::collections::VecDeque<String> = Default::default();
            for line in BufReader::new(stderr).lines().map_while(|l| l.ok()) {
                if let Some(rest) = line.strip_prefix(PROGRESS_MARK) {
                    if let Ok(v) = serde_json::from_str::<serde_json::Value>(rest) {
                        let _ = tx.send((
                            v["done"].as_u64().unwrap_or(0),
                            v["total"].as_u64().unwrap_or(0),
                            v["message"].as_str().unwrap_or("").to_string(),
                        ));
                    }
                    continue;
                }
                if let Some(f) = log.as_mut() {
                    let _ = writeln!(f, "{line}");
                }
                if !line.trim().is_empty() {
                    if last.len() == KEPT_LINES {
                        last.pop_front();
                    }
                    last.push_back(line);
                }
            }
            last.into_iter().collect::<Vec<_>>()
        });
        let status = loop {
            while let Ok((d, t, m)) = rx.try_recv() {
                progress(d, t, &m);
            }
            if cancel.load(Ordering::SeqCst) {
                let _ = child.kill();
            }
            match child.try_wait() {
                Ok(Some(s)) => break s,
                Ok(None) => std::thread::sleep(Duration::from_millis(20)),
                Err(e) => return Err(e.to_string()),
            }
        };
        let last_lines = reader.join().unwrap_or_default();
        while let Ok((d, t, m)) = rx.try_recv() {
            progress(d, t, &m);
        }
        if cancel.load(Ordering::SeqCst) {
            return Err("interrupted".into());
        }
        if status.success() {
            return Ok(());
        }
        use std::os::unix::process::ExitStatusExt;
        let how = match (status.code(), status.signal()) {
            (Some(c), _) => format!("worker exited with status {c}"),
            (None, Some(s)) => {
                format!("worker killed by signal {s}{}", if s == 9 { " (SIGKILL)" } else { "" })
            }
            _ => "worker failed".into(),
        };
        Err(match last_lines.last() {
            Some(l) if crate::cache::space::mentions_no_space(l) => format!("{how}: {l}"),
            _ => how,
        })
    }
}

#[derive(Debug, Clone, Default)]
pub struct RunOptions {
    pub jobs: usize,
    /// Threads of a stage whose kind declares none; `jobs × threads` is the
    /// budget that the threads of the stages running at once must fit
    /// (a stage declaring more than the budget runs alone).
    pub threads: usize,
    /// Let the executor set a kind's threads ([`Executor::threads_for`]);
    /// false when `threads` was asked for.
    pub threads_from_executor: bool,
    /// Recompute these even if fresh.
    pub force: BTreeSet<NodeId>,
    /// Only these and their ancestors (all when empty).
    pub until: Vec<NodeId>,
    /// Refuse stages estimated to need more bytes than this; none: this machine's memory.
    pub memory_limit: Option<u64>,
}

#[derive(Debug, Default)]
pub struct RunSummary {
    pub computed: Vec<NodeId>,
    pub cached: Vec<NodeId>,
    pub failed: Vec<(NodeId, String)>,
    /// Stages that did not start (or publish) because an input is damaged.
    pub damaged: Vec<(NodeId, String)>,
    pub provenance: BTreeMap<NodeId, Provenance>,
}

enum Outcome {
    Done {
        prov: Provenance,
        computed: bool,
    },
    Failed(String),
    /// An input (or the key's own published artifact) is damaged: exit 3, nothing built from it.
    Damaged(String),
}

/// Run what is stale. Returns an error if any stage failed or on interrupt,
/// after recording every finished stage.
pub fn run(
    graph: &Graph,
    cache: &Cache,
    exec: &dyn Executor,
    opts: &RunOptions,
    reporter: &Reporter,
    cancel: &AtomicBool,
) -> Result<RunSummary> {
    let selected: Vec<bool> = if opts.until.is_empty() {
        vec![true; graph.nodes.len()]
    } else {
        graph.ancestors_of(&opts.until)
    };
    super::preflight::check(
        graph,
        cache,
        &selected,
        &opts.force,
        opts.memory_limit.or_else(super::preflight::machine_memory),
    )?;
    let jobs = opts.jobs.max(1);
    // Threads as slots: `-j 2` on two cores runs one two-thread training or
    // two one-thread stages, never two two-thread ones.
    let budget = if exec.shares_cores() { jobs * opts.threads.max(1) } else { usize::MAX };
    let threads_of = |node: &super::plan::Node| -> usize {
        let declared = node.def.threads.as_ref().and_then(|t| t(&node.params));
        let given = opts.threads_from_executor.then(|| exec.threads_for(node.def.name)).flatten();
        declared.or(given).unwrap_or(opts.threads).max(1)
    };
    let mut threads_running = 0usize;
    let mut summary = RunSummary::default();
    let mut done: BTreeMap<NodeId, Provenance> = BTreeMap::new();
    let mut started: BTreeSet<NodeId> = BTreeSet::new();
    let mut failed_any = false;
    let total = selected.iter().filter(|s| **s).count();
    let overall = reporter.overall(total as u64);

    std::thread::scope(|scope| {
        let (tx, rx) = mpsc::channel::<(NodeId, Outcome)>();
        let mut running = 0usize;
        let mut slots_of: BTreeMap<NodeId, usize> = BTreeMap::new();
        loop {
            // Dispatch until nothing more is ready: a cache hit can make its dependents ready at once.
            let mut progressed = true;
            while progressed && !failed_any && !cancel.load(Ordering::SeqCst) {
                progressed = false;
                for id in ready(graph, &selected, &started, &done) {
                    let node = &graph.nodes[id];
                    let key = graph.key_of(node, &done).expect("inputs done");
                    let forced = opts.force.contains(&id);
                    if !forced && let Some(p) = cache.lookup(&key) {
                        started.insert(id);
                        reporter.cached(&node.label(graph), &key);
                        overall.inc(1);
                        summary.cached.push(id);
                        done.insert(id, p);
                        progressed = true;
                        continue;
                    }
                    if running >= jobs {
                        break;
                    }
                    let threads = threads_of(node);
                    let slots = threads.min(budget);
                    if running > 0 && threads_running + slots > budget {
                        continue;
                    }
                    started.insert(id);
                    running += 1;
                    threads_running += slots;
                    slots_of.insert(id, slots);
                    let inputs = inputs_of(graph, node, &done);
                    let tx = tx.clone();
                    scope.spawn(move || {
                        let outcome = compute(
                            graph, id, &key, inputs, forced, cache, exec, reporter, threads, cancel,
                        );
                        let _ = tx.send((id, outcome));
                    });
                }
            }
            if running == 0 {
                break;
            }
            let (id, outcome) = rx.recv().expect("a running stage reports");
            running -= 1;
            threads_running -= slots_of.remove(&id).unwrap_or(0);
            overall.inc(1);
            failed_any |= !settle(id, outcome, cache, &mut summary, &mut done);
        }
    });
    overall.finish_and_clear();
    conclude(graph, cache, summary, done, cancel)
}

/// The selected nodes not started yet whose inputs are all done.
fn ready(
    graph: &Graph,
    selected: &[bool],
    started: &BTreeSet<NodeId>,
    done: &BTreeMap<NodeId, Provenance>,
) -> Vec<NodeId> {
    graph
        .nodes
        .iter()
        .filter(|n| {
            selected[n.id]
                && !started.contains(&n.id)
                && n.inputs.iter().all(|i| done.contains_key(i))
        })
        .map(|n| n.id)
        .collect()
}

/// A node's inputs as its job lists them: the name it gives each, the input's kind and its
/// provenance.
fn inputs_of(
    graph: &Graph,
    node: &super::plan::Node,
    done: &BTreeMap<NodeId, Provenance>,
) -> Vec<(String, String, Provenance)> {
    graph
        .input_names(node)
        .into_iter()
        .zip(&node.inputs)
        .map(|(n, i)| (n, graph.nodes[*i].def.name.to_string(), done[i].clone()))
        .collect()
}

/// Files a finished stage's outcome in the summary (a done stage's provenance in `done`,
/// where its dependents look for it); false if it failed or found an input damaged.
fn settle(
    id: NodeId,
    outcome: Outcome,
    cache: &Cache,
    summary: &mut RunSummary,
    done: &mut BTreeMap<NodeId, Provenance>,
) -> bool {
    match outcome {
        Outcome::Done { prov, computed } => {
            if computed {
                summary.computed.push(id)
            } else {
                summary.cached.push(id)
            }
            done.insert(id, prov);
            true
        }
        Outcome::Failed(mut why) => {
            if crate::cache::space::mentions_no_space(&why)
                && !why.starts_with(crate::cache::space::NO_SPACE)
            {
                why = format!(
                    "{} ({why})",
                    crate::cache::space::no_space_message(&cache.root.join("tmp"), None)
                );
            }
            summary.failed.push((id, why));
            false
        }
        Outcome::Damaged(why) => {
            summary.damaged.push((id, why));
            false
        }
    }
}

/// After the last stage: the index updated with every finished stage, then the run's
/// summary or why it failed.
fn conclude(
    graph: &Graph,
    cache: &Cache,
    mut summary: RunSummary,
    done: BTreeMap<NodeId, Provenance>,
    cancel: &AtomicBool,
) -> Result<RunSummary> {
    summary.provenance = done.clone();
    // The index is a view of the store: failing to update it (a full disk)
    // must not hide why the run failed, and every finished stage is
    // published whatever happens here.
    let recorded = record(graph, cache, &summary, &done);
    if let Err(e) = &recorded
        && (cancel.load(Ordering::SeqCst) || !summary.failed.is_empty())
    {
        eprintln!("warning: the index was not updated: {e}");
    }
    if cancel.load(Ordering::SeqCst) {
        return Err(Error::Interrupted);
    }
    run_result(graph, cache, summary, &done, recorded)
}

/// The run's summary, or the error that says why it failed: a damaged input,
/// one stage's failure with its log, or several stages'.
fn run_result(
    graph: &Graph,
    cache: &Cache,
    summary: RunSummary,
    done: &BTreeMap<NodeId, Provenance>,
    recorded: Result<()>,
) -> Result<RunSummary> {
    if let Some((_, why)) = summary.damaged.first() {
        return Err(Error::cache(&cache.root, why.clone()));
    }
    match summary.failed.as_slice() {
        [] => {
            // Everything is published: the index (a view of the store) can be made again.
            if let Err(e) = recorded {
                eprintln!(
                    "warning: every stage is published, but the index was not updated: {e}\n  (`don status` explains less until `don cache rebuild-index` makes a new one from the store)"
                );
            }
            Ok(summary)
        }
        [(id, why)] => {
            let node = &graph.nodes[*id];
            let log = cache
                .root
                .join("failed")
                .join(format!("{}.log", graph.key_of(node, done).unwrap_or_default()));
            // An empty log (the disk was full) is not worth pointing at.
            let log = std::fs::metadata(&log).is_ok_and(|m| m.len() > 0).then_some(log);
            Err(Error::StageFailed {
                stage: node.label(graph),
                reason: why.clone(),
                log,
                bad_input: crate::worker::refused_input(why),
            })
        }
        many => Err(Error::StagesFailed(
            many.iter()
                .map(|(id, why)| format!("{} ({why})", graph.nodes[*id].label(graph)))
                .collect(),
            many.iter().all(|(_, why)| crate::worker::refused_input(why)),
        )),
    }
}

/// Write records of computed artifacts and the heads of every finished stage.
fn record(
    graph: &Graph,
    cache: &Cache,
    summary: &RunSummary,
    done: &BTreeMap<NodeId, Provenance>,
) -> Result<()> {
    let index = Index::open(cache)?;
    let mut changed = false;
    for id in &summary.computed {
        index.put_record(&done[id])?;
        changed = true;
    }
    for (id, prov) in done {
        let node = &graph.nodes[*id];
        let head = graph.head_for(node, &prov.key, done);
        for (p, s) in &node.uses {
            let name = &graph.pipelines[*p].name;
            if index.head(name, s)?.as_ref() != Some(&head) {
                index.put_head(name, s, &head)?;
                changed = true;
            }
        }
    }
    if changed {
        index.flush()?;
    }
    Ok(())
}

#[allow(clippy::too_many_arguments)]
fn compute(
    graph: &Graph,
    id: NodeId,
    key: &str,
    inputs: Vec<(String, String, Provenance)>,
    forced: bool,
    cache: &Cache,
    exec: &dyn Executor,
    reporter: &Reporter,
    threads: usize,
    cancel: &AtomicBool,
) -> Outcome {
    let node = &graph.nodes[id];
    let label = node.label(graph);
    let bar = reporter.stage(&label);
    let lock = match cache.lock(
        key,
        || bar.set_message("waiting: another process is computing this"),
        cancel,
    ) {
        Ok(l) => l,
        Err(e) => return Outcome::Failed(e.to_string()),
    };
    if !forced && let Some(p) = cache.lookup(key) {
        reporter.finish_cached(bar, &label, key);
        return Outcome::Done { prov: p, computed: false };
    }
    // Nothing is built from an input whose files are not the ones it published (cache::integrity).
    if let Err(why) = crate::cache::integrity::unreadable_published(cache, key)
        .map_or_else(|| crate::cache::integrity::check_inputs(cache, &inputs), Err)
    {
        reporter.failed(bar, &label, &why, None);
        return Outcome::Damaged(why);
    }
    if forced {
        // A forced run computes from nothing: a checkpoint left by an
        // earlier attempt could carry another run's state.
        if let Err(e) = crate::cache::remove_tree(&cache.scratch_path(key)) {
            return Outcome::Failed(e.to_string());
        }
    }
    let build = match cache.begin(key, &lock) {
        Ok(b) => b,
        Err(e) => return Outcome::Failed(e.to_string()),
    };
    let artifacts = job_inputs(graph, node, &inputs, cache);
    let no_truth = recorded_inputs(graph, node);
    let views = crate::cache::views_dir(&build.path);
    let written = input_views(node, &artifacts, &views).and_then(|given| {
        Ok(write_job(node, key, given, &artifacts, &no_truth, &build.path, cache, threads)?)
    });
    let (job_path, log) = match written {
        Ok(paths) => paths,
        Err(e) => {
            let _ = crate::cache::remove_tree(&views);
            cache.abandon(build);
            return Outcome::Failed(e.to_string());
        }
    };
    let started_unix = unix_now();
    let t0 = Instant::now();
    let result = exec.execute(&job_path, &log, &mut |d, t, m| bar.update(d, t, m), cancel);
    let _ = crate::cache::remove_tree(&views);
    if let Err(why) = result {
        let why = explain_failure(why, &build.path, &inputs, cache, cancel);
        let kept = cache.abandon(build);
        reporter.failed(bar, &label, &why, kept.as_deref());
        return Outcome::Failed(why);
    }
    let duration = t0.elapsed().as_secs_f64();
    // Damaged while the stage read them: its build is dropped (cheap when nothing changed).
    let checked = match crate::cache::integrity::check_inputs(cache, &inputs) {
        Ok(again) => again,
        Err(why) => {
            cache.abandon(build);
            let why = format!("{why} (found after the stage ran; its build was dropped)");
            reporter.failed(bar, &label, &why, None);
            return Outcome::Damaged(why);
        }
    };
    let ran = Ran { inputs: &inputs, checked: &checked, started_unix, duration, threads };
    let published = cache.publish(build, &lock, |digest| provenance(graph, node, key, digest, ran));
    match published {
        Ok(p) => {
            let _ = crate::cache::remove_tree(&cache.scratch_path(key));
            reporter.finish_computed(bar, &label, &p.key, duration);
            Outcome::Done { prov: p, computed: true }
        }
        Err(e) => {
            reporter.failed(bar, &label, &e.to_string(), None);
            Outcome::Failed(format!("cannot publish {}: {e}", short(key)))
        }
    }
}

/// The artifacts a node's job reads, each named by the slot it fills: the worker sees an
/// input by that slot (an import's scenes as `collect`'s).
fn job_inputs(
    graph: &Graph,
    node: &super::plan::Node,
    inputs: &[(String, String, Provenance)],
    cache: &Cache,
) -> Vec<JobInput> {
    let fills = |kind: &str| {
        node.inputs
            .iter()
            .map(|i| &graph.nodes[*i].def)
            .find(|d| d.name == kind)
            .map_or(kind.to_string(), |d| d.fills().to_string())
    };
    inputs
        .iter()
        .map(|(stage, kind, p)| JobInput {
            stage: stage.clone(),
            kind: fills(kind),
            path: cache.artifact_path(&p.key),
        })
        .collect()
}

/// A node's recorded inputs (imports), named for the job's `no_report`: they hold no gt/ for
/// a quality report to compare with.
fn recorded_inputs(graph: &Graph, node: &super::plan::Node) -> Vec<String> {
    node.inputs
        .iter()
        .map(|i| &graph.nodes[*i])
        .filter(|n| n.def.stands_for.is_some())
        .map(|n| format!("`{}` ({})", n.uses[0].1, n.def.name))
        .collect()
}

/// How a stage ran, for its provenance: its inputs as given and as checked after it ran,
/// when it started, how long it took and on how many threads.
#[derive(Clone, Copy)]
struct Ran<'a> {
    inputs: &'a [(String, String, Provenance)],
    checked: &'a [crate::cache::integrity::Checked],
    started_unix: f64,
    duration: f64,
    threads: usize,
}

/// The provenance a computed artifact is published with (`digest`: its files').
fn provenance(
    graph: &Graph,
    node: &super::plan::Node,
    key: &str,
    digest: String,
    ran: Ran<'_>,
) -> Provenance {
    let (pipeline, stage) = (&graph.pipelines[node.uses[0].0].name, &node.uses[0].1);
    Provenance {
        key: key.to_string(),
        digest,
        kind: node.def.name.to_string(),
        version: node.def.version,
        params: node.params.clone(),
        seed: node.seed,
        inputs: ran
            .inputs
            .iter()
            .zip(ran.checked)
            .map(|((stage, kind, p), c)| InputRecord {
                stage: stage.clone(),
                kind: kind.clone(),
                key: p.key.clone(),
                digest: p.digest.clone(),
                fingerprint: Some(c.fingerprint().to_string()),
            })
            .collect(),
        pipeline: pipeline.clone(),
        stage: stage.clone(),
        started_unix: ran.started_unix,
        finished_unix: unix_now(),
        duration_s: ran.duration,
        threads: ran.threads,
        don_version: env!("CARGO_PKG_VERSION").to_string(),
        log: format!("{}/log.txt", crate::cache::META_DIR),
    }
}

/// What a stage that may not read ground truth is given: views of its inputs
/// without gt/ (the firewall by construction); a kind that reads it, the artifacts.
fn input_views(
    node: &super::plan::Node,
    artifacts: &[JobInput],
    views: &Path,
) -> Result<Vec<JobInput>> {
    if node.def.reads_ground_truth {
        return Ok(artifacts.to_vec());
    }
    artifacts
        .iter()
        .enumerate()
        .map(|(i, a)| {
            let path = views.join(format!("{i}-{}", a.stage));
            crate::cache::make_view(&a.path, &path).map(|()| JobInput { path, ..a.clone() })
        })
        .collect()
}

/// Writes the stage's `job.json` into the build's `.don/` and, for a kind
/// that may not read ground truth, the artifacts' own paths for its quality
/// report (which its worker reads and deletes before the stage runs);
/// returns the job file's and the log's paths.
#[allow(clippy::too_many_arguments)]
fn write_job(
    node: &super::plan::Node,
    key: &str,
    given: Vec<JobInput>,
    artifacts: &[JobInput],
    no_truth: &[String],
    build: &Path,
    cache: &Cache,
    threads: usize,
) -> std::io::Result<(PathBuf, PathBuf)> {
    let job = Job {
        kind: node.def.name.to_string(),
        version: node.def.version,
        stage: node.uses[0].1.clone(),
        params: node.params.clone(),
        seed: node.seed,
        pipeline_seed: node.pipeline_seed,
        threads,
        inputs: given,
        out: build.to_path_buf(),
        scratch: cache.scratch_path(key),
        no_report: (!no_truth.is_empty())
            .then(|| format!("input {} is recorded, without ground truth", no_truth.join(", "))),
    };
    let meta = build.join(crate::cache::META_DIR);
    let job_path = meta.join("job.json");
    std::fs::write(&job_path, serde_json::to_vec_pretty(&job).expect("json"))?;
    if !node.def.reads_ground_truth {
        std::fs::write(
            meta.join(crate::worker::REPORT_INPUTS),
            serde_json::to_vec(artifacts).expect("json"),
        )?;
    }
    Ok((job_path, meta.join("log.txt")))
}

/// A failed stage's reason, with a full disk named, or which of its inputs is damaged.
fn explain_failure(
    mut why: String,
    build: &Path,
    inputs: &[(String, String, Provenance)],
    cache: &Cache,
    cancel: &AtomicBool,
) -> String {
    if crate::cache::space::mentions_no_space(&why)
        || crate::cache::space::free_bytes(build) == Some(0)
    {
        why = format!(
            "{} ({why})",
            crate::cache::space::no_space_message(
                build,
                Some(crate::cache::space::size_of_tree(build))
            )
        );
    } else if !cancel.load(Ordering::SeqCst) {
        // A damaged input makes its consumer fail in its own words
        // ("brick outside grid"); say which input it was.
        for (stage, _, p) in inputs {
            if let Ok(d) = crate::cache::digest_dir(&cache.artifact_path(&p.key))
                && d != p.digest
            {
                why.push_str(&format!("; its input `{stage}` ({}) is damaged: `don cache verify --remove-damaged` removes it, then run again", short(&p.key)));
            }
        }
    }
    why
}

fn unix_now() -> f64 {
    SystemTime::now().duration_since(SystemTime::UNIX_EPOCH).map_or(0.0, |d| d.as_secs_f64())
}
