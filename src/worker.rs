//! The worker side of a stage: a process that runs exactly one job.
//!
//! `don` writes `BUILD/.don/job.json` and starts the worker command with its
//! path; the worker's stdout and stderr become the stage log, except marked
//! progress lines (see [`crate::kind::Progress`]). A cluster executor
//! submits the same command. Exit status 0 means the output folder is
//! complete; anything else (including a crash in native code) fails the
//! stage only.

use crate::kind::{InputArtifact, Registry, ReportCtx, StageCtx};
use serde::{Deserialize, Serialize};
use std::path::{Path, PathBuf};

#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct Job {
    pub kind: String,
    pub version: u32,
    /// The stage's name, for messages.
    pub stage: String,
    pub params: serde_json::Value,
    pub seed: u64,
    /// The pipeline's seed, for randomness that belongs to the experiment
    /// rather than the stage (a scene index's scene; a rig's miscalibration).
    pub pipeline_seed: u64,
    pub threads: usize,
    pub inputs: Vec<JobInput>,
    /// Where the stage writes (a build folder in the cache's tmp/).
    pub out: PathBuf,
    /// A folder that survives failed attempts at this key (checkpoints), removed once published.
    pub scratch: PathBuf,
    /// Why the kind's quality report is not written (an input without gt/); none: it is.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub no_report: Option<String>,
}

/// Beside `job.json`: the input artifacts' own paths, for the quality report
/// of a kind whose stage sees only views of them (without gt/). The worker
/// reads and deletes it before the stage runs.
pub const REPORT_INPUTS: &str = "report-inputs.json";

#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct JobInput {
    pub stage: String,
    pub kind: String,
    pub path: PathBuf,
}

/// Run the job in `job_path` with the kinds of `registry`; returns the exit code.
pub fn run_job_file(registry: &Registry, job_path: &Path) -> i32 {
    match run_job(registry, job_path) {
        Ok(()) => 0,
        Err(e) => {
            eprintln!("error: {e:#}");
            // A refusal of the input anywhere in the chain is the input's fault, not the computation's.
            if e.chain().any(|c| c.is::<crate::kind::BadInput>()) {
                crate::kind::BAD_INPUT_EXIT
            } else {
                1
            }
        }
    }
}

fn run_job(registry: &Registry, job_path: &Path) -> anyhow::Result<()> {
    let bytes = std::fs::read(job_path)
        .map_err(|e| anyhow::anyhow!("cannot read job {}: {e}", job_path.display()))?;
    let job: Job = serde_json::from_slice(&bytes)?;
    let def = registry
        .get(&job.kind)
        .ok_or_else(|| anyhow::anyhow!("this worker does not know stage kind `{}`", job.kind))?;
    anyhow::ensure!(
        def.version == job.version,
        "worker has kind `{}` version {}, job wants {}",
        job.kind,
        def.version,
        job.version
    );
    let run = def.run.clone().ok_or_else(|| {
        anyhow::anyhow!("stage kind `{}` has no run function in this binary", job.kind)
    })?;
    // The thread budget, for rayon's global pool, OpenMP and anything else reading the env.
    // SAFETY: no other thread exists yet in the worker.
    unsafe {
        std::env::set_var("RAYON_NUM_THREADS", job.threads.to_string());
        std::env::set_var("OMP_NUM_THREADS", job.threads.to_string());
    }
    let report_inputs = job_path.with_file_name(REPORT_INPUTS);
    let artifacts: Vec<JobInput> = match std::fs::read(&report_inputs) {
        Ok(bytes) => {
            std::fs::remove_file(&report_inputs)?;
            serde_json::from_slice(&bytes)?
        }
        Err(_) => job.inputs.clone(),
    };
    let open = |inputs: &[JobInput], gt: bool| -> Vec<InputArtifact> {
        inputs
            .iter()
            .map(|i| InputArtifact::new(i.stage.clone(), i.kind.clone(), i.path.clone(), gt))
            .collect()
    };
    let mut ctx = StageCtx::new(
        job.stage.clone(),
        open(&job.inputs, def.reads_ground_truth),
        job.out.clone(),
        job.seed,
        job.pipeline_seed,
        job.threads,
    )
    .with_scratch(job.scratch.clone());
    eprintln!(
        "don worker: stage `{}` kind `{}` v{} seed {} threads {}",
        job.stage, job.kind, job.version, job.seed, job.threads
    );
    // A kind that may not read ground truth runs on a thread the kernel keeps from it (firewall.rs).
    crate::firewall::run_stage(def, &job, || run(&job.params, &mut ctx))?;
    if let (Some(_), Some(why)) = (&def.report, &job.no_report) {
        eprintln!("don worker: no quality report: {why}");
    } else if let Some(report) = &def.report {
        // After the output is complete: the report may read ground truth, the run could not.
        let rctx = ReportCtx {
            inputs: open(&artifacts, true),
            output: job.out.clone(),
            threads: job.threads,
        };
        let value =
            report(&job.params, &rctx).map_err(|e| anyhow::anyhow!("quality report: {e:#}"))?;
        std::fs::write(job.out.join(crate::kind::REPORT), serde_json::to_vec_pretty(&value)?)?;
        eprintln!("don worker: wrote {}", crate::kind::REPORT);
    }
    Ok(())
}

/// Whether an executor's failure message (`worker exited with status N`,
/// locally or through Slurm) says the worker refused its input.
pub fn refused_input(why: &str) -> bool {
    const SAID: &str = "worker exited with status ";
    why.match_indices(SAID).any(|(i, _)| {
        let code: String =
            why[i + SAID.len()..].chars().take_while(|c| c.is_ascii_digit()).collect();
        code.parse() == Ok(crate::kind::BAD_INPUT_EXIT)
    })
}

/// `main` of a worker binary: `WORKER run-job JOB.json`.
pub fn main(registry: &Registry) -> ! {
    let args: Vec<String> = std::env::args().collect();
    let code = match args.get(1).map(String::as_str) {
        Some("run-job") if args.len() == 3 => run_job_file(registry, Path::new(&args[2])),
        _ => {
            eprintln!(
                "usage: {} run-job JOB.json\n(started by `don` for each stage; see ARCHITECTURE.md)",
                args.first().map_or("don-worker", |s| s.as_str())
            );
            2
        }
    };
    std::process::exit(code)
}
