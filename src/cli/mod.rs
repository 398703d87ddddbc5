//! The command layer: clap definitions (which also produce `--help`) and one
//! file per command. Each command is a thin call into the library.

mod cache_cmd;
pub mod config;
mod export;
mod gc;
mod run;
mod show;
mod stages;
mod status;
pub mod suite;
mod view;

use crate::cache::Cache;
use crate::error::{Error, Result};
use crate::kind::Registry;
use crate::spec::Pipeline;
use clap::{Parser, Subcommand};
use std::path::{Path, PathBuf};

#[derive(Parser, Debug)]
#[command(name = "don", version, about = "Dense Object Nets as declared, cached pipelines", long_about = None)]
pub struct Cli {
    /// Cache folder (artifacts, index, locks).
    #[arg(long, global = true, env = "DON_CACHE", default_value = "cache", value_name = "DIR")]
    pub cache: PathBuf,
    /// Print only errors.
    #[arg(long, short, global = true)]
    pub quiet: bool,
    /// The config file ([executor] for `--executor slurm`) [default: ./don.toml if there is one].
    #[arg(long, global = true, env = "DON_CONFIG", value_name = "FILE")]
    pub config: Option<PathBuf>,
    #[command(subcommand)]
    pub command: Command,
}

/// How a run is scheduled; shared by `run` and `suite`.
#[derive(clap::Args, Debug, Clone)]
pub struct ScheduleArgs {
    /// Stages run at once (independent ones only) [default: 1; under Slurm, `max_jobs` of don.toml, 32].
    #[arg(long, short, value_name = "N")]
    pub jobs: Option<usize>,
    /// Where stages run: `local` processes, or one Slurm job each (`slurm`: sbatch from this
    /// machine, settings from don.toml's [executor]; the cache, worker and .deps must be on
    /// storage the compute nodes share).
    #[arg(long, value_enum, default_value_t = ExecutorKind::Local, value_name = "WHERE")]
    pub executor: ExecutorKind,
    /// Threads each stage may use [default: cores / jobs; under Slurm, a kind's `cpus` in don.toml
    /// when set: what its job is given]. A stage that declares its own (`torch_threads`) takes
    /// that many; locally, the stages running at once fit in jobs × threads (`-j 2` on two
    /// cores: one two-thread training, or two one-thread stages).
    #[arg(long, value_name = "N")]
    pub threads: Option<usize>,
    /// Recompute this stage even if it is fresh (repeatable).
    #[arg(long, value_name = "STAGE")]
    pub force: Vec<String>,
    /// Run only this stage and what it needs (repeatable).
    #[arg(long, value_name = "STAGE")]
    pub until: Vec<String>,
}

#[derive(clap::ValueEnum, Debug, Clone, Copy, PartialEq, Eq)]
pub enum ExecutorKind {
    Local,
    Slurm,
}

#[derive(Subcommand, Debug)]
pub enum Command {
    /// Run the stale stages of a pipeline (or of every variant of a suite).
    Run {
        /// A pipeline file (pipelines/*.toml) or a suite file (experiments/*.toml).
        file: PathBuf,
        #[command(flatten)]
        schedule: ScheduleArgs,
    },
    /// Show which stages are fresh or stale, and why.
    Status { file: PathBuf },
    /// Print a stage's artifact path and provenance.
    Show { file: PathBuf, stage: String },
    /// Run every variant of a suite, sharing unchanged stages, and summarise.
    Suite {
        file: PathBuf,
        #[command(flatten)]
        schedule: ScheduleArgs,
    },
    /// Remove artifacts that no declaration references.
    Gc {
        /// List what would be removed, remove nothing.
        #[arg(long)]
        dry_run: bool,
        /// Folders whose *.toml files count as references.
        #[arg(default_values = ["pipelines", "experiments"])]
        dirs: Vec<PathBuf>,
    },
    /// List the stage kinds with their inputs and params.
    Stages {
        /// Describe only this kind.
        kind: Option<String>,
    },
    /// Check or repair the cache.
    #[command(subcommand)]
    Cache(CacheCommand),
    /// Serve a local web page of a pipeline or suite: the DAG, artifacts, descriptor explorer.
    View {
        file: PathBuf,
        /// Port on 127.0.0.1 (0: any free one).
        #[arg(long, default_value_t = 0, value_name = "N")]
        port: u16,
    },
    /// Write a stage's scenes in another tool's layout.
    #[command(subcommand)]
    Export(ExportCommand),
}

#[derive(Subcommand, Debug)]
pub enum ExportCommand {
    /// The authors' layout (pytorch-dense-correspondence's processed/): images, poses,
    /// camera info, and rendered depth and masks from the stage's fuse and mask ancestors.
    Authors {
        /// The pipeline file.
        file: PathBuf,
        /// A collect, import, fuse or mask stage (what is above it is exported too).
        stage: String,
        /// A new or empty folder; one log folder per scene is written in it.
        dir: PathBuf,
    },
}

#[derive(Subcommand, Debug)]
pub enum CacheCommand {
    /// Recompute every artifact's digest; list corrupt or missing ones.
    Verify {
        /// Remove damaged artifacts (they will be recomputed when needed).
        #[arg(long)]
        remove_damaged: bool,
    },
    /// Rebuild the index from the artifact store.
    RebuildIndex,
}

/// The worker command stages run in.
#[derive(Debug, Clone)]
pub struct WorkerCommand {
    pub program: PathBuf,
    pub args: Vec<String>,
}

impl WorkerCommand {
    /// `don-worker` beside the current executable, or `$DON_WORKER`.
    pub fn beside_current_exe() -> WorkerCommand {
        let program = std::env::var_os("DON_WORKER").map(PathBuf::from).unwrap_or_else(|| {
            let exe = std::env::current_exe().unwrap_or_else(|_| PathBuf::from("don"));
            exe.with_file_name("don-worker")
        });
        WorkerCommand { program, args: Vec::new() }
    }
}

pub struct App {
    pub registry: Registry,
    pub worker: WorkerCommand,
    pub quiet: bool,
    cache_dir: PathBuf,
    config: Option<PathBuf>,
}

impl App {
    pub fn cache(&self) -> Result<Cache> {
        Cache::open(&self.cache_dir)
    }

    /// The executor `kind` names, with its `-j` default.
    pub fn executor(
        &self,
        kind: ExecutorKind,
    ) -> Result<(Box<dyn crate::engine::Executor>, usize)> {
        if !self.worker.program.exists() {
            return Err(Error::usage_with_help(
                format!("the worker binary {} does not exist", self.worker.program.display()),
                "build it with `cargo build --release -p don-worker` (scripts/quickstart does), or point DON_WORKER at it",
            ));
        }
        let (program, args) = (self.worker.program.clone(), self.worker.args.clone());
        Ok(match kind {
            ExecutorKind::Local => (Box::new(crate::engine::LocalProcess { program, args }), 1),
            ExecutorKind::Slurm => {
                let config = config::load(self.config.as_deref(), &self.registry)?;
                // A job on another machine starts the worker by this path.
                let program = std::fs::canonicalize(&program).unwrap_or(program);
                let jobs = config.max_jobs;
                (Box::new(crate::engine::Slurm::new(config, program, args)), jobs)
            }
        })
    }

    /// A pipeline file, or every variant of a suite file.
    pub fn load(&self, file: &Path) -> Result<Vec<Pipeline>> {
        load_file(&self.registry, file)
    }
}

/// A pipeline file, or every variant of a suite file.
pub fn load_file(registry: &Registry, file: &Path) -> Result<Vec<Pipeline>> {
    Ok(crate::spec::load(file, registry)?.pipelines())
}

/// Parse the command line, run, print any error; returns the exit code.
pub fn main(registry: Registry, worker: WorkerCommand) -> i32 {
    // `don stages | head` should end quietly, as other Unix tools do.
    // SAFETY: setting a signal disposition before any thread starts.
    unsafe {
        libc::signal(libc::SIGPIPE, libc::SIG_DFL);
    }
    let cli = Cli::parse();
    let app = App {
        registry,
        worker,
        quiet: cli.quiet,
        cache_dir: cli.cache.clone(),
        config: cli.config.clone(),
    };
    match dispatch(&app, cli.command) {
        Ok(()) => 0,
        Err(e) => {
            eprintln!(
                "{}",
                if matches!(e, Error::Spec(_)) { e.to_string() } else { format!("error: {e}") }
            );
            if let Some(h) = e.help() {
                eprintln!("  = help: {h}");
            }
            e.exit_code()
        }
    }
}

fn dispatch(app: &App, command: Command) -> Result<()> {
    match command {
        Command::Run { file, schedule } => run::run(app, &file, &schedule).map(|_| ()),
        Command::Status { file } => status::status(app, &file),
        Command::Show { file, stage } => show::show(app, &file, &stage),
        Command::Suite { file, schedule } => suite::suite(app, &file, &schedule),
        Command::Gc { dry_run, dirs } => gc::gc(app, &dirs, dry_run),
        Command::Stages { kind } => stages::stages(app, kind.as_deref()),
        Command::Cache(CacheCommand::Verify { remove_damaged }) => {
            cache_cmd::verify(app, remove_damaged)
        }
        Command::Cache(CacheCommand::RebuildIndex) => cache_cmd::rebuild(app),
        Command::View { file, port } => view::view(app, &file, port),
        Command::Export(ExportCommand::Authors { file, stage, dir }) => {
            export::authors(app, &file, &stage, &dir)
        }
    }
}

/// Interrupts (Ctrl-C, SIGTERM) set this; running workers are then killed.
pub(crate) fn cancel_flag() -> &'static std::sync::atomic::AtomicBool {
    use std::sync::OnceLock;
    use std::sync::atomic::AtomicBool;
    static FLAG: AtomicBool = AtomicBool::new(false);
    static INSTALLED: OnceLock<()> = OnceLock::new();
    INSTALLED.get_or_init(|| {
        let _ = ctrlc::set_handler(|| FLAG.store(true, std::sync::atomic::Ordering::SeqCst));
    });
    &FLAG
}
