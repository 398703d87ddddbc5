//! The Slurm executor: each stale stage is one `sbatch` job running the same
//! `WORKER run-job JOB` command as [`super::LocalProcess`], against a cache
//! on storage the submit host and the compute nodes share.
//!
//! `don` holds the dependencies: a stage is submitted only once its inputs
//! are published, because its key (and so its build folder and job file)
//! depends on its inputs' *digests*, which exist only after they ran; an
//! `--dependency=afterok` chain could not name the job to submit. It also
//! keeps per-key leases and early cutoff (an input recomputed to the same
//! content leaves its dependents fresh) exactly as in a local run.
//!
//! Job states come from `squeue` (one call for every job in flight, with
//! backoff from [`POLL_MIN`] to [`POLL_MAX`]); the exit code of an ended job
//! from `scontrol show job`, or `sacct` once the controller has forgotten it.
//! The job's output (stdout and stderr, one file, written by Slurm) is read
//! as it grows for the worker's progress lines; at the end, the rest becomes
//! the stage's `.don/log.txt`, as a local run's.

use super::execute::Executor;
use crate::kind::PROGRESS_MARK;
use crate::worker::Job;
use std::collections::{BTreeMap, BTreeSet, HashMap};
use std::io::{Read, Seek, SeekFrom, Write};
use std::path::{Path, PathBuf};
use std::process::Command;
use std::sync::Mutex;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::{Duration, Instant};

pub const POLL_MIN: Duration = Duration::from_millis(100);
pub const POLL_MAX: Duration = Duration::from_secs(2);
/// How often a job's output file is read for progress and the end mark.
const TAIL: Duration = Duration::from_millis(50);
/// The job script prints this with the worker's exit status, so `don` asks
/// Slurm at once rather than at the next backoff step.
const EXIT_MARK: &str = "\x1e don-exit ";

/// What a job asks Slurm for; unset fields are left to the cluster's defaults.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct Resources {
    /// A Slurm time limit (`MM`, `HH:MM:SS`, `D-HH:MM`, …).
    pub time: Option<String>,
    pub cpus: Option<u32>,
    /// A Slurm memory size (`4G`, `500M`).
    pub memory: Option<String>,
    pub gpus: Option<u32>,
}

impl Resources {
    /// `self` with `over`'s set fields on top.
    pub fn with(&self, over: &Resources) -> Resources {
        Resources {
            time: over.time.clone().or_else(|| self.time.clone()),
            cpus: over.cpus.or(self.cpus),
            memory: over.memory.clone().or_else(|| self.memory.clone()),
            gpus: over.gpus.or(self.gpus),
        }
    }
}

/// The `[executor]` table of `don.toml` (parsed in `cli::config`).
#[derive(Debug, Clone, PartialEq)]
pub struct SlurmConfig {
    pub partition: Option<String>,
    pub account: Option<String>,
    /// For every kind, unless `kinds` says otherwise.
    pub resources: Resources,
    pub kinds: BTreeMap<String, Resources>,
    /// Jobs in flight at once (the `-j` default under Slurm).
    pub max_jobs: usize,
    /// Passed to sbatch as they are (`--qos=…`, `--constraint=…`).
    pub sbatch_args: Vec<String>,
}

impl Default for SlurmConfig {
    fn default() -> Self {
        SlurmConfig {
            partition: None,
            account: None,
            resources: Resources::default(),
            kinds: BTreeMap::new(),
            max_jobs: 32,
            sbatch_args: Vec::new(),
        }
    }
}

impl SlurmConfig {
    pub fn resources_for(&self, kind: &str) -> Resources {
        self.kinds.get(kind).map_or_else(|| self.resources.clone(), |k| self.resources.with(k))
    }
}

pub struct Slurm {
    pub config: SlurmConfig,
    pub program: PathBuf,
    pub args: Vec<String>,
    poller: Poller,
}

impl Slurm {
    pub fn new(config: SlurmConfig, program: PathBuf, args: Vec<String>) -> Slurm {
        Slurm { config, program, args, poller: Poller::default() }
    }

    /// The sbatch command for one job (without the script's path).
    fn sbatch(&self, job: &Job, meta: &Path, output: &Path) -> Command {
        let r = self.config.resources_for(&job.kind);
        let mut c = Command::new("sbatch");
        c.arg("--parsable")
            .arg(format!("--job-name=don-{}", job.stage))
            .arg(format!("--output={}", output.display()))
            .arg("--open-mode=append")
            .arg(format!("--chdir={}", meta.display()));
        if let Some(p) = &self.config.partition {
            c.arg(format!("--partition={p}"));
        }
        if let Some(a) = &self.config.account {
            c.arg(format!("--account={a}"));
        }
        if let Some(t) = &r.time {
            c.arg(format!("--time={t}"));
        }
        if let Some(n) = r.cpus {
            c.arg(format!("--cpus-per-task={n}"));
        }
        if let Some(m) = &r.memory {
            c.arg(format!("--mem={m}"));
        }
        if let Some(g) = r.gpus.filter(|g| *g > 0) {
            c.arg(format!("--gres=gpu:{g}"));
        }
        c.args(&self.config.sbatch_args);
        c
    }
}

/// One line of a job script, shell-quoted.
fn quote(s: &str) -> String {
    format!("'{}'", s.replace('\'', "'\\''"))
}

fn run_text(cmd: &mut Command) -> Result<String, String> {
    let name = cmd.get_program().to_string_lossy().into_owned();
    let out = cmd.output().map_err(|e| {
        format!(
            "cannot run `{name}` ({e}); is Slurm's client installed on this machine and on PATH?"
        )
    })?;
    if out.status.success() {
        Ok(String::from_utf8_lossy(&out.stdout).into_owned())
    } else {
        Err(format!(
            "`{name}` failed ({}): {}",
            out.status,
            String::from_utf8_lossy(&out.stderr).trim()
        ))
    }
}

impl Executor for Slurm {
    fn threads_for(&self, kind: &str) -> Option<usize> {
        self.config.resources_for(kind).cpus.map(|c| c as usize)
    }

    fn shares_cores(&self) -> bool {
        false
    }

    fn execute(
        &self,
        job_path: &Path,
        log: &Path,
        progress: &mut dyn FnMut(u64, u64, &str),
        cancel: &AtomicBool,
    ) -> Result<(), String> {
        let job: Job = serde_json::from_slice(
            &std::fs::read(job_path)
                .map_err(|e| format!("cannot read {}: {e}", job_path.display()))?,
        )
        .map_err(|e| e.to_string())?;
        let meta = job_path.parent().expect("job.json is in .don/");
        let script = meta.join("job.sh");
        let output = meta.join("slurm-output.txt");
        let mut text = format!(
            "#!/bin/sh\n# don: stage `{}` ({}), submitted by `don --executor slurm`\n",
            job.stage, job.kind
        );
        text.push_str(&quote(&self.program.to_string_lossy()));
        for a in
            self.args.iter().map(String::as_str).chain(["run-job", &job_path.to_string_lossy()])
        {
            text.push(' ');
            text.push_str(&quote(a));
        }
        // The end mark (EXIT_MARK: \036 is \x1e) after the worker, whatever its status.
        text.push_str("\ncode=$?\nprintf '\\036 don-exit %d\\n' \"$code\" >&2\nexit $code\n");
        std::fs::write(&script, text)
            .map_err(|e| format!("cannot write {}: {e}", script.display()))?;
        std::fs::File::create(&output)
            .map_err(|e| format!("cannot create {}: {e}", output.display()))?;
        let submitted = run_text(self.sbatch(&job, meta, &output).arg(&script))?;
        // `--parsable` prints `ID` or `ID;CLUSTER`.
        let id = submitted.trim().split(';').next().unwrap_or("").to_string();
        if id.is_empty() || !id.bytes().all(|b| b.is_ascii_digit()) {
            return Err(format!("sbatch printed `{}`, not a job id", submitted.trim()));
        }
        self.poller.watch(&id);
        let result = self.follow(&id, &output, log, progress, cancel);
        self.poller.forget(&id);
        result
    }
}

impl Slurm {
    fn follow(
        &self,
        id: &str,
        output: &Path,
        log: &Path,
        progress: &mut dyn FnMut(u64, u64, &str),
        cancel: &AtomicBool,
    ) -> Result<(), String> {
        let mut tail = Tail::new(output, log);
        let mut shown = String::new();
        let mut asked: Option<Instant> = None;
        loop {
            if tail.read(progress) {
                self.poller.hurry();
            }
            if cancel.load(Ordering::SeqCst) {
                let _ = run_text(Command::new("scancel").arg(id));
                // Wait (briefly) for its processes to stop writing into the build folder.
                let t0 = Instant::now();
                while t0.elapsed() < Duration::from_secs(10)
                    && !self.poller.state(id).is_some_and(|s| s.ended())
                {
                    std::thread::sleep(TAIL);
                }
                tail.finish(progress);
                return Err("interrupted".into());
            }
            match self.poller.state(id) {
                Some(s) if s.ended() => break,
                Some(s) => {
                    let now = match s.state.as_str() {
                        "PENDING" if s.reason.is_empty() || s.reason == "None" => {
                            format!("pending in Slurm (job {id})")
                        }
                        "PENDING" => format!("pending in Slurm (job {id}: {})", s.reason),
                        "RUNNING" => format!("running in Slurm (job {id} on {})", s.nodes),
                        other => format!("{} in Slurm (job {id})", other.to_lowercase()),
                    };
                    if now != shown {
                        progress(0, 0, &now);
                        shown = now;
                    }
                }
                // Not listed (squeue failed, or the job is already forgotten):
                // scontrol or sacct tells, asked at most once a second.
                None if asked.is_none_or(|t| t.elapsed() >= Duration::from_secs(1)) => {
                    if ended_state(id).is_some() {
                        break;
                    }
                    asked = Some(Instant::now());
                }
                None => {}
            }
            std::thread::sleep(TAIL);
        }
        tail.finish(progress);
        let (state, code) = ended_state(id).ok_or_else(|| {
            format!("Slurm job {id} ended but neither scontrol nor sacct knows how")
        })?;
        match (state.as_str(), code) {
            ("COMPLETED", 0) => Ok(()),
            ("COMPLETED" | "FAILED", c) => {
                Err(format!("Slurm job {id} {state}, worker exited with status {c}"))
            }
            ("CANCELLED", _) => {
                Err(format!("Slurm job {id} CANCELLED (scancel, or an administrator)"))
            }
            ("TIMEOUT", _) => Err(format!(
                "Slurm job {id} ran past its time limit (TIMEOUT); raise `time` in don.toml's [executor]"
            )),
            ("OUT_OF_MEMORY", _) => Err(format!(
                "Slurm job {id} ran out of memory (OUT_OF_MEMORY); raise `memory` in don.toml's [executor]"
            )),
            (s, c) => Err(format!("Slurm job {id} {s}, exit code {c}")),
        }
    }
}

/// A job's state as `squeue` lists it.
#[derive(Debug, Clone, PartialEq)]
struct JobState {
    state: String,
    reason: String,
    nodes: String,
}

impl JobState {
    fn ended(&self) -> bool {
        !matches!(
            self.state.as_str(),
            "PENDING"
                | "RUNNING"
                | "CONFIGURING"
                | "COMPLETING"
                | "SUSPENDED"
                | "REQUEUED"
                | "RESIZING"
                | "SIGNALING"
                | "STAGE_OUT"
        )
    }
}

/// The final state and exit status of an ended job: `scontrol` while the
/// controller remembers it (MinJobAge), then `sacct` (accounting).
fn ended_state(id: &str) -> Option<(String, i32)> {
    let field = |line: &str, name: &str| {
        line.split_whitespace().find_map(|w| w.strip_prefix(name)).map(str::to_string)
    };
    if let Ok(line) = run_text(Command::new("scontrol").args(["-o", "show", "job", id])) {
        let state = field(&line, "JobState=")?;
        let code = field(&line, "ExitCode=")?.split(':').next()?.parse().ok()?;
        return JobState { state: state.clone(), reason: String::new(), nodes: String::new() }
            .ended()
            .then_some((state, code));
    }
    let line =
        run_text(Command::new("sacct").args(["-j", id, "-X", "-n", "-P", "-o", "State,ExitCode"]))
            .ok()?;
    let (state, code) = line.lines().next()?.split_once('|')?;
    // sacct writes `CANCELLED by 0`.
    Some((state.split_whitespace().next()?.to_string(), code.split(':').next()?.parse().ok()?))
}

/// One `squeue` for every job in flight, at most every `interval`, which
/// grows while nothing changes and shrinks when something does.
struct Poller {
    inner: Mutex<PollState>,
}

struct PollState {
    watched: BTreeSet<String>,
    states: HashMap<String, JobState>,
    last: Option<Instant>,
    interval: Duration,
}

impl Default for Poller {
    fn default() -> Self {
        Poller {
            inner: Mutex::new(PollState {
                watched: BTreeSet::new(),
                states: HashMap::new(),
                last: None,
                interval: POLL_MIN,
            }),
        }
    }
}

impl Poller {
    fn watch(&self, id: &str) {
        let mut s = self.inner.lock().expect("poller");
        s.watched.insert(id.to_string());
        s.interval = POLL_MIN;
        s.last = None;
    }
    fn forget(&self, id: &str) {
        let mut s = self.inner.lock().expect("poller");
        s.watched.remove(id);
        s.states.remove(id);
    }
    fn hurry(&self) {
        let mut s = self.inner.lock().expect("poller");
        s.interval = POLL_MIN;
        s.last = None;
    }
    fn state(&self, id: &str) -> Option<JobState> {
        let mut s = self.inner.lock().expect("poller");
        if s.last.is_none_or(|t| t.elapsed() >= s.interval) && !s.watched.is_empty() {
            let ids: Vec<&str> = s.watched.iter().map(String::as_str).collect();
            let listed = run_text(Command::new("squeue").args([
                "-h",
                "-t",
                "all",
                "-o",
                "%i|%T|%r|%N",
                "-j",
                &ids.join(","),
            ]))
            .unwrap_or_default();
            let mut changed = false;
            for line in listed.lines() {
                let f: Vec<&str> = line.trim().splitn(4, '|').collect();
                if let [jid, state, reason, nodes] = f[..] {
                    let new = JobState {
                        state: state.into(),
                        reason: reason.into(),
                        nodes: nodes.into(),
                    };
                    if s.states.get(jid) != Some(&new) {
                        changed = true;
                        s.states.insert(jid.to_string(), new);
                    }
                }
            }
            s.interval = if changed { POLL_MIN } else { (s.interval.mul_f64(1.5)).min(POLL_MAX) };
            s.last = Some(Instant::now());
        }
        s.states.get(id).cloned()
    }
}

/// Reads a job's output file as Slurm appends to it: progress lines go to
/// the bar, the others to the stage's log.
struct Tail {
    path: PathBuf,
    log: PathBuf,
    offset: u64,
    partial: Vec<u8>,
    lines: Vec<String>,
}

impl Tail {
    fn new(path: &Path, log: &Path) -> Tail {
        Tail {
            path: path.to_path_buf(),
            log: log.to_path_buf(),
            offset: 0,
            partial: Vec::new(),
            lines: Vec::new(),
        }
    }

    /// Reads what is new; true when the job script's end mark was among it.
    fn read(&mut self, progress: &mut dyn FnMut(u64, u64, &str)) -> bool {
        let Ok(mut f) = std::fs::File::open(&self.path) else { return false };
        let mut buf = Vec::new();
        if f.seek(SeekFrom::Start(self.offset)).is_err() || f.read_to_end(&mut buf).is_err() {
            return false;
        }
        self.offset += buf.len() as u64;
        self.partial.extend_from_slice(&buf);
        let mut ended = false;
        while let Some(i) = self.partial.iter().position(|b| *b == b'\n') {
            let line = String::from_utf8_lossy(&self.partial[..i]).into_owned();
            self.partial.drain(..=i);
            if let Some(rest) = line.strip_prefix(PROGRESS_MARK) {
                if let Ok(v) = serde_json::from_str::<serde_json::Value>(rest) {
                    progress(
                        v["done"].as_u64().unwrap_or(0),
                        v["total"].as_u64().unwrap_or(0),
                        v["message"].as_str().unwrap_or(""),
                    );
                }
            } else if line.starts_with(EXIT_MARK) {
                ended = true;
            } else {
                self.lines.push(line);
            }
        }
        ended
    }

    /// Reads the rest, writes the log, removes the raw output.
    fn finish(&mut self, progress: &mut dyn FnMut(u64, u64, &str)) {
        self.read(progress);
        if !self.partial.is_empty() {
            self.lines.push(String::from_utf8_lossy(&self.partial).into_owned());
            self.partial.clear();
        }
        if let Ok(mut f) = std::fs::OpenOptions::new().create(true).append(true).open(&self.log) {
            for l in &self.lines {
                let _ = writeln!(f, "{l}");
            }
        }
        self.lines.clear();
        let _ = std::fs::remove_file(&self.path);
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn kind_resources_override_the_defaults_field_by_field() {
        let mut c = SlurmConfig {
            resources: Resources {
                time: Some("1:00:00".into()),
                cpus: Some(2),
                memory: Some("4G".into()),
                gpus: None,
            },
            ..Default::default()
        };
        c.kinds.insert(
            "train".into(),
            Resources { cpus: Some(8), gpus: Some(1), ..Default::default() },
        );
        assert_eq!(
            c.resources_for("train"),
            Resources {
                time: Some("1:00:00".into()),
                cpus: Some(8),
                memory: Some("4G".into()),
                gpus: Some(1)
            }
        );
        assert_eq!(c.resources_for("fuse"), c.resources);
    }

    #[test]
    fn job_script_arguments_survive_quotes_and_spaces() {
        let q = quote("/a b/it's");
        let out = Command::new("sh").arg("-c").arg(format!("printf %s {q}")).output().unwrap();
        assert_eq!(String::from_utf8_lossy(&out.stdout), "/a b/it's");
    }
}
