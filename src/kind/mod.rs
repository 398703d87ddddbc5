//! What a stage kind is: typed params (with defaults and docs), a version,
//! the inputs it expects, whether it may read ground truth, and its `run`.
//!
//! A kind's definition is compiled into both binaries: `don` uses it to
//! validate declarations, compute keys and list kinds (`don stages`); the
//! worker also compiles its `run` (under `cfg(don_worker)`) and is the only
//! process that executes it. The parser, the key and the help text all come
//! from this one definition, so they cannot disagree.

mod ctx;
mod outputs;
mod params;

pub use ctx::{
    InputArtifact, LIVE_STEPS, LiveRows, PROGRESS_MARK, Progress, StageCtx, derive_seed,
};
pub use outputs::{HEADLINE, Output, REPORT, SuiteComparison};
pub use params::{ParamError, ParamField, ParamFields, ParamRange, ParamType, Params, check_as};

use std::collections::BTreeMap;
use std::sync::Arc;

/// The function a worker calls: canonical params (defaults filled in) and the context.
pub type RunFn = Arc<dyn Fn(&serde_json::Value, &mut StageCtx) -> anyhow::Result<()> + Send + Sync>;

/// A quality report of a finished output against ground truth: called by the
/// worker after `run` succeeded, with inputs opened *with* ground truth, the
/// stage's output folder, and the canonical params; its JSON becomes the
/// artifact's `report.json`. `run` itself never sees ground truth.
pub type ReportFn =
    Arc<dyn Fn(&serde_json::Value, &ReportCtx) -> anyhow::Result<serde_json::Value> + Send + Sync>;

/// Peak memory a stage needs, estimated from its canonical params before it
/// starts, so that what cannot fit is refused instead of aborting a worker.
pub type MemoryFn = Arc<dyn Fn(&serde_json::Value) -> Option<MemoryNeed> + Send + Sync>;

/// The threads a stage keeps busy, from its canonical params (a declared
/// `torch_threads`): what it takes of the run's thread budget.
pub type ThreadsFn = Arc<dyn Fn(&serde_json::Value) -> Option<usize> + Send + Sync>;

/// Bytes a stage writes, estimated before it starts from its canonical
/// params and its inputs' (kind, params) in slot order (a fuse's scene count
/// is its collect's), so a cache's file system that cannot hold them is
/// refused in a second rather than filled an hour in. The estimate is a
/// [`MemoryNeed`] of disk bytes.
pub type DiskFn = Arc<
    dyn Fn(&serde_json::Value, &[(&str, &serde_json::Value)]) -> Option<MemoryNeed> + Send + Sync,
>;

/// A memory (or disk, [`DiskFn`]) estimate and what drives it.
#[derive(Debug, Clone, PartialEq)]
pub struct MemoryNeed {
    pub bytes: u64,
    /// The param that drives it most (the refusal points at it).
    pub param: &'static str,
    /// How it is made up, for the message ("the TSDF bricks of a 0.64 × 0.64 m box at 0.5 mm").
    pub what: String,
}

/// A stage's refusal of what it was given (the data, or a declared param):
/// the worker exits with [`BAD_INPUT_EXIT`] and `don` with 2, as for a bad
/// declaration; any other error of `run` is a failed computation (1).
/// The message says what to check (depth units, the up axis, the box).
#[derive(Debug)]
pub struct BadInput(pub String);

impl std::fmt::Display for BadInput {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(&self.0)
    }
}

impl std::error::Error for BadInput {}

/// The worker's exit status for a [`BadInput`] (and for its own usage errors).
pub const BAD_INPUT_EXIT: i32 = 2;

/// A [`BadInput`] as the error a stage's `run` returns.
pub fn bad_input(message: impl Into<String>) -> anyhow::Error {
    anyhow::Error::new(BadInput(message.into()))
}

/// What a quality report sees.
pub struct ReportCtx {
    pub inputs: Vec<InputArtifact>,
    pub output: std::path::PathBuf,
    pub threads: usize,
}

impl ReportCtx {
    pub fn input(&self, kind: &str) -> anyhow::Result<&InputArtifact> {
        self.inputs
            .iter()
            .find(|i| i.kind == kind)
            .ok_or_else(|| anyhow::anyhow!("no input of kind `{kind}`"))
    }
}

/// The files outside the cache a stage reads, from its canonical params
/// (an `import`'s recorded logs): their content enters the stage key, so a
/// log re-recorded in place makes the stage stale.
pub type SourcesFn = fn(&serde_json::Value) -> Vec<std::path::PathBuf>;

/// The slot kind of [`InputSlot::any`].
const ANY_KIND: &str = "*";

/// An input a kind expects, matched by the kind of the stage named in `inputs`.
#[derive(Debug, Clone, Copy)]
pub struct InputSlot {
    /// Kind of the producing stage; [`InputSlot::any`]'s accepts any kind.
    pub kind: &'static str,
    /// Whether a pipeline must supply it.
    pub required: bool,
    /// Whether several inputs may fill this slot.
    pub many: bool,
    pub doc: &'static str,
}

impl InputSlot {
    pub const fn one(kind: &'static str, doc: &'static str) -> Self {
        InputSlot { kind, required: true, many: false, doc }
    }
    /// One input of `kind` that a pipeline may leave out.
    pub const fn optional(kind: &'static str, doc: &'static str) -> Self {
        InputSlot { kind, required: false, many: false, doc }
    }
    pub const fn any(doc: &'static str) -> Self {
        InputSlot { kind: ANY_KIND, required: false, many: true, doc }
    }
    /// Whether any kind fills it ([`InputSlot::any`]).
    pub fn takes_any_kind(&self) -> bool {
        self.kind == ANY_KIND
    }
}

/// A stage kind, as the engine and the worker see it.
#[derive(Clone)]
pub struct KindDef {
    pub name: &'static str,
    /// Bump when the implementation changes what it writes: it enters every key.
    pub version: u32,
    pub doc: &'static str,
    pub inputs: &'static [InputSlot],
    /// Only kinds that evaluate (evaluate, grasp) may open an input's `gt/`.
    pub reads_ground_truth: bool,
    pub params: fn() -> Vec<ParamField>,
    /// Checks on the whole, typed params (after each field's type check).
    pub validate: fn(&serde_json::Value) -> Result<(), ParamError>,
    /// Present only in the worker build.
    pub run: Option<RunFn>,
    /// Quality against ground truth, written as `report.json` (worker build only).
    pub report: Option<ReportFn>,
    /// Peak memory from the params (see [`MemoryFn`]); none: small.
    pub memory: Option<MemoryFn>,
    /// Bytes written, from the params and the inputs' (see [`DiskFn`]); none: small.
    pub disk: Option<DiskFn>,
    /// Threads declared by the params (see [`ThreadsFn`]); none: the
    /// run's per-stage `--threads`.
    pub threads: Option<ThreadsFn>,
    /// A kind whose artifacts are laid out as this kind's but recorded, not
    /// simulated (`import` stands for `collect`): they fill that kind's input
    /// slots, hold no gt/, so stages reading them write no quality report,
    /// and kinds that read ground truth refuse them.
    pub stands_for: Option<&'static str>,
    /// Files outside the cache it reads (see [`SourcesFn`]).
    pub sources: Option<SourcesFn>,
    /// What it writes that others read (see [`Output`]).
    pub outputs: &'static [Output],
    /// How a suite compares its artifacts; none: they are not compared.
    pub comparison: Option<SuiteComparison>,
}

impl KindDef {
    /// A definition from a params type; add `run` with [`KindDef::with_run`].
    pub fn new<P: Params>(
        name: &'static str,
        version: u32,
        doc: &'static str,
        inputs: &'static [InputSlot],
    ) -> Self {
        KindDef {
            name,
            version,
            doc,
            inputs,
            reads_ground_truth: false,
            params: P::fields,
            validate: params::validate_as::<P>,
            run: None,
            report: None,
            memory: None,
            disk: None,
            threads: None,
            stands_for: None,
            sources: None,
            outputs: &[],
            comparison: None,
        }
    }

    pub fn reading_ground_truth(mut self) -> Self {
        self.reads_ground_truth = true;
        self
    }

    /// Attach the typed run function (worker build only, by convention).
    pub fn with_run<P: Params + 'static>(
        mut self,
        run: fn(P, &mut StageCtx) -> anyhow::Result<()>,
    ) -> Self {
        self.run = Some(Arc::new(move |json, ctx| {
            let p: P = serde_json::from_value(json.clone())
                .map_err(|e| anyhow::anyhow!("params do not match kind: {e}"))?;
            run(p, ctx)
        }));
        self
    }

    /// Attach a quality report (see [`ReportFn`]).
    pub fn with_report<P: Params + 'static>(
        mut self,
        report: fn(P, &ReportCtx) -> anyhow::Result<serde_json::Value>,
    ) -> Self {
        self.report = Some(Arc::new(move |json, ctx| {
            let p: P = serde_json::from_value(json.clone())
                .map_err(|e| anyhow::anyhow!("params do not match kind: {e}"))?;
            report(p, ctx)
        }));
        self
    }

    /// Artifacts laid out as `kind`'s, without ground truth (see [`KindDef::stands_for`]).
    pub fn standing_for(mut self, kind: &'static str) -> Self {
        self.stands_for = Some(kind);
        self
    }

    /// Files outside the cache whose content enters the key (see [`SourcesFn`]).
    pub fn with_sources(mut self, sources: SourcesFn) -> Self {
        self.sources = Some(sources);
        self
    }

    /// Declare what it writes that others read (see [`Output`]).
    pub fn with_outputs(mut self, outputs: &'static [Output]) -> Self {
        self.outputs = outputs;
        self
    }

    /// Declare how a suite compares its artifacts; they must hold what it reads.
    pub fn compared_as(mut self, comparison: SuiteComparison) -> Self {
        assert!(
            self.writes(comparison.reads()),
            "kind `{}` is compared by {}, which it does not write",
            self.name,
            comparison.reads().path()
        );
        self.comparison = Some(comparison);
        self
    }

    /// Whether its artifacts hold `output`.
    pub fn writes(&self, output: Output) -> bool {
        self.outputs.contains(&output)
    }

    /// The input slot kind an artifact of this kind fills.
    pub fn fills(&self) -> &'static str {
        self.stands_for.unwrap_or(self.name)
    }

    /// Attach a disk estimate (see [`DiskFn`]); `don` uses it before anything runs.
    pub fn with_disk<P: Params + 'static>(
        mut self,
        estimate: fn(&P, &[(&str, &serde_json::Value)]) -> Option<MemoryNeed>,
    ) -> Self {
        self.disk = Some(Arc::new(move |json, inputs| {
            serde_json::from_value::<P>(json.clone()).ok().and_then(|p| estimate(&p, inputs))
        }));
        self
    }

    /// Attach a memory estimate (see [`MemoryFn`]); both builds use it.
    pub fn with_memory<P: Params + 'static>(mut self, estimate: fn(&P) -> MemoryNeed) -> Self {
        self.memory = Some(Arc::new(move |json| {
            serde_json::from_value::<P>(json.clone()).ok().map(|p| estimate(&p))
        }));
        self
    }

    /// Declare the threads a stage of this kind uses (see [`ThreadsFn`]).
    pub fn with_threads<P: Params + 'static>(mut self, threads: fn(&P) -> u64) -> Self {
        self.threads = Some(Arc::new(move |json| {
            serde_json::from_value::<P>(json.clone()).ok().map(|p| threads(&p).max(1) as usize)
        }));
        self
    }

    /// Canonical params: every field present, defaults filled in, keys sorted,
    /// but a field that is not keyed at its default ([`ParamField::keyed_at_default`])
    /// only when it differs from it. `given` has been type-checked field by field.
    pub fn canonical_params(
        &self,
        given: &serde_json::Map<String, serde_json::Value>,
    ) -> serde_json::Value {
        let mut out = serde_json::Map::new();
        for f in (self.params)() {
            let value = given.get(f.name).cloned().unwrap_or(f.default.clone());
            if f.keyed_at_default || value != f.default {
                out.insert(f.name.to_string(), value);
            }
        }
        serde_json::Value::Object(out)
    }
}

/// Every kind a binary knows, by name.
#[derive(Clone, Default)]
pub struct Registry {
    kinds: BTreeMap<&'static str, KindDef>,
}

impl Registry {
    pub fn new() -> Self {
        Self::default()
    }
    pub fn add(&mut self, def: KindDef) -> &mut Self {
        assert!(self.kinds.insert(def.name, def).is_none(), "stage kind registered twice");
        self
    }
    pub fn with(mut self, def: KindDef) -> Self {
        self.add(def);
        self
    }
    pub fn get(&self, name: &str) -> Option<&KindDef> {
        self.kinds.get(name)
    }
    pub fn names(&self) -> impl Iterator<Item = &'static str> + '_ {
        self.kinds.keys().copied()
    }
    pub fn iter(&self) -> impl Iterator<Item = &KindDef> {
        self.kinds.values()
    }
}
