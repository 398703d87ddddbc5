//! What a running stage sees: read-only inputs (with the ground-truth
//! firewall), one output directory, a seeded RNG, a progress handle and a
//! thread budget. A stage should touch nothing else.

use crate::cache::{GROUND_TRUTH_DIR, META_DIR};
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use std::io::Write;
use std::path::{Component, Path, PathBuf};

/// One input artifact, opened through the firewall.
#[derive(Debug, Clone)]
pub struct InputArtifact {
    /// The producing stage's name in the pipeline.
    pub stage: String,
    /// The producing stage's kind.
    pub kind: String,
    root: PathBuf,
    ground_truth_allowed: bool,
}

impl InputArtifact {
    pub fn new(stage: String, kind: String, root: PathBuf, ground_truth_allowed: bool) -> Self {
        InputArtifact { stage, kind, root, ground_truth_allowed }
    }

    /// The same artifact as a stage that may not read ground truth sees it: for the parts of
    /// a truth-reading kind that must work as a robot would (grasp's descriptor path).
    pub fn without_ground_truth(&self) -> InputArtifact {
        InputArtifact { ground_truth_allowed: false, ..self.clone() }
    }

    /// The path of `rel` inside this artifact. Refuses paths that leave the
    /// artifact and, unless this stage's kind declares that it reads ground
    /// truth, any path through a `gt` folder.
    pub fn path(&self, rel: impl AsRef<Path>) -> anyhow::Result<PathBuf> {
        let rel = rel.as_ref();
        for c in rel.components() {
            match c {
                Component::Normal(n) if n == GROUND_TRUTH_DIR && !self.ground_truth_allowed => {
                    anyhow::bail!(
                        "ground truth is off limits to this stage: `{}` is inside a gt/ folder of input `{}`; only kinds that declare they read ground truth (evaluate, grasp) may open it, and grasp not on its descriptor path",
                        rel.display(),
                        self.stage
                    )
                }
                Component::Normal(_) | Component::CurDir => {}
                _ => {
                    anyhow::bail!("`{}` is not a path inside input `{}`", rel.display(), self.stage)
                }
            }
        }
        Ok(self.root.join(rel))
    }

    /// Names of the entries of a folder inside the artifact, sorted; `gt`
    /// folders are left out for stages that may not read ground truth.
    pub fn list(&self, rel: impl AsRef<Path>) -> anyhow::Result<Vec<String>> {
        let dir = self.path(rel)?;
        let mut names = Vec::new();
        for e in std::fs::read_dir(&dir)
            .map_err(|e| anyhow::anyhow!("cannot list {}: {e}", dir.display()))?
        {
            let name = e?.file_name().to_string_lossy().into_owned();
            if name == GROUND_TRUTH_DIR && !self.ground_truth_allowed {
                continue;
            }
            if name != META_DIR {
                names.push(name);
            }
        }
        names.sort();
        Ok(names)
    }
}

/// Progress reports go to the engine on stderr, one marked line each.
#[derive(Debug, Clone, Default)]
pub struct Progress {
    _private: (),
}

/// The marker that starts a progress line on a worker's stderr.
pub const PROGRESS_MARK: &str = "\u{1e}don-progress ";

impl Progress {
    /// Report `done` of `total` units (frames, steps) with a short message.
    pub fn set(&self, done: u64, total: u64, message: &str) {
        let line = serde_json::json!({ "done": done, "total": total, "message": message });
        let mut err = std::io::stderr().lock();
        let _ = writeln!(err, "{PROGRESS_MARK}{line}");
    }
}

pub struct StageCtx {
    pub(crate) stage: String,
    pub(crate) inputs: Vec<InputArtifact>,
    pub(crate) out: PathBuf,
    pub(crate) seed: u64,
    pub(crate) pipeline_seed: u64,
    pub(crate) threads: usize,
    pub(crate) progress: Progress,
    pub(crate) scratch: Option<PathBuf>,
}

impl StageCtx {
    pub fn new(
        stage: String,
        inputs: Vec<InputArtifact>,
        out: PathBuf,
        seed: u64,
        pipeline_seed: u64,
        threads: usize,
    ) -> Self {
        StageCtx {
            stage,
            inputs,
            out,
            seed,
            pipeline_seed,
            threads: threads.max(1),
            progress: Progress::default(),
            scratch: None,
        }
    }
    pub fn with_scratch(mut self, dir: PathBuf) -> Self {
        self.scratch = Some(dir);
        self
    }
    /// A folder private to this stage's key that survives a failed or killed
    /// attempt (for checkpoints, so the next run resumes) and is deleted once
    /// the artifact is published. Nothing in it is part of the artifact.
    pub fn scratch_dir(&self) -> anyhow::Result<&Path> {
        let dir = self
            .scratch
            .as_deref()
            .ok_or_else(|| anyhow::anyhow!("this executor gives the stage no scratch folder"))?;
        std::fs::create_dir_all(dir)?;
        Ok(dir)
    }
    /// The step rows of a run in progress, in the scratch folder's
    /// [`LIVE_STEPS`] (`don view` draws them while the stage runs): written
    /// with `header` and the `rows` done so far (a resumed run's), then one
    /// flushed line per [`LiveRows::append`]. Not part of the artifact; it
    /// goes with the scratch folder when the artifact is published.
    pub fn live_rows(
        &self,
        header: &str,
        rows: impl IntoIterator<Item = String>,
    ) -> anyhow::Result<LiveRows> {
        let path = self.scratch_dir()?.join(LIVE_STEPS);
        std::fs::create_dir_all(path.parent().expect("a folder"))?;
        let mut text = format!("{header}\n");
        for r in rows {
            text += &r;
            text.push('\n');
        }
        // Whole from the start: written aside, then renamed over an earlier attempt's.
        let tmp = path.with_extension("csv.tmp");
        std::fs::write(&tmp, text)?;
        std::fs::rename(&tmp, &path)?;
        Ok(LiveRows { file: std::fs::OpenOptions::new().append(true).open(&path)?, failed: false })
    }
    /// This stage's name in the pipeline (for messages only: it is not in the key).
    pub fn stage(&self) -> &str {
        &self.stage
    }
    /// The single input produced by a stage of `kind`.
    pub fn input(&self, kind: &str) -> anyhow::Result<&InputArtifact> {
        let mut it = self.inputs.iter().filter(|i| i.kind == kind);
        match (it.next(), it.next()) {
            (Some(i), None) => Ok(i),
            (None, _) => anyhow::bail!("stage `{}` has no input of kind `{kind}`", self.stage),
            (Some(_), Some(_)) => anyhow::bail!(
                "stage `{}` has several inputs of kind `{kind}`; use inputs_of",
                self.stage
            ),
        }
    }
    /// Every input produced by a stage of `kind`, in declaration order.
    pub fn inputs_of(&self, kind: &str) -> Vec<&InputArtifact> {
        self.inputs.iter().filter(|i| i.kind == kind).collect()
    }
    pub fn inputs(&self) -> &[InputArtifact] {
        &self.inputs
    }
    /// The only directory the stage writes into.
    pub fn out_dir(&self) -> &Path {
        &self.out
    }
    /// The stage's seed, derived from the pipeline seed and the stage name.
    pub fn seed(&self) -> u64 {
        self.seed
    }
    /// The pipeline's seed. Use it (through [`derive_seed`]) for randomness that
    /// must be the same whichever stage draws it, e.g. scene `i` of a dataset.
    pub fn pipeline_seed(&self) -> u64 {
        self.pipeline_seed
    }
    /// A seed for an independent stream (a scene, a worker) within this stage.
    pub fn seed_for(&self, stream: &str, index: u64) -> u64 {
        derive_seed(self.seed, &format!("{stream}/{index}"))
    }
    /// A deterministic generator for a named stream.
    pub fn rng(&self, stream: &str) -> ChaCha8Rng {
        ChaCha8Rng::seed_from_u64(derive_seed(self.seed, stream))
    }
    /// How many threads the stage may use.
    pub fn threads(&self) -> usize {
        self.threads
    }
    pub fn progress(&self) -> &Progress {
        &self.progress
    }
}

/// A 64-bit seed from a parent seed and a name (BLAKE3, so streams are independent).
pub fn derive_seed(parent: u64, name: &str) -> u64 {
    let mut h = blake3::Hasher::new();
    h.update(b"don-seed-v1\0");
    h.update(&parent.to_le_bytes());
    h.update(name.as_bytes());
    let bytes = h.finalize();
    u64::from_le_bytes(bytes.as_bytes()[..8].try_into().expect("8 bytes"))
}

/// Where in a stage's scratch folder [`StageCtx::live_rows`] writes.
pub const LIVE_STEPS: &str = "live/steps.csv";

/// A CSV file growing by one line per step (see [`StageCtx::live_rows`]).
pub struct LiveRows {
    file: std::fs::File,
    failed: bool,
}

impl LiveRows {
    /// Appends `row` and a newline in one write. A failure is said once in
    /// the log and does not fail the stage: the file only shows progress.
    pub fn append(&mut self, row: &str) {
        if self.failed {
            return;
        }
        if let Err(e) = self.file.write_all(format!("{row}\n").as_bytes()) {
            self.failed = true;
            eprintln!("the live step rows stop here (the artifact is not affected): {e}");
        }
    }
}

#[cfg(test)]
mod tests {
    use super::InputArtifact;

    /// A truth-reading kind's input opens gt/; its robot view (grasp's descriptor path) does
    /// not, by path or by listing.
    #[test]
    fn the_view_without_ground_truth_refuses_gt() {
        let dir = std::env::temp_dir().join(format!("don-ctx-gt-{}", std::process::id()));
        std::fs::create_dir_all(dir.join("scenes/000000/gt")).unwrap();
        std::fs::create_dir_all(dir.join("scenes/000000/images")).unwrap();
        let input = InputArtifact::new("scans".into(), "collect".into(), dir.clone(), true);
        assert!(input.path("scenes/000000/gt/links.json").is_ok());
        let robot = input.without_ground_truth();
        let err = robot.path("scenes/000000/gt/links.json").unwrap_err().to_string();
        assert!(err.contains("ground truth is off limits"), "{err}");
        assert!(robot.path("scenes/000000/images/000000_rgb.png").is_ok());
        assert_eq!(robot.list("scenes/000000").unwrap(), vec!["images".to_string()]);
        assert_eq!(
            input.list("scenes/000000").unwrap(),
            vec!["gt".to_string(), "images".to_string()]
        );
        std::fs::remove_dir_all(&dir).unwrap();
    }

    /// Live rows start from the rows given (a resumed run's), replacing an
    /// earlier attempt's file, and grow by one line per append.
    #[test]
    fn live_rows_restart_from_the_rows_given_and_grow_by_lines() {
        let dir = std::env::temp_dir().join(format!("don-ctx-live-{}", std::process::id()));
        let ctx = super::StageCtx::new("train".into(), Vec::new(), dir.join("out"), 1, 1, 1)
            .with_scratch(dir.join("scratch"));
        let file = dir.join("scratch").join(super::LIVE_STEPS);
        let mut live = ctx
            .live_rows("step,loss", ["0,1".to_string(), "1,0.5".to_string(), "2,0.4".to_string()])
            .unwrap();
        live.append("3,0.3");
        assert_eq!(
            std::fs::read_to_string(&file).unwrap(),
            "step,loss\n0,1\n1,0.5\n2,0.4\n3,0.3\n"
        );
        // Resumed from a checkpoint at step 2: the rows after it go.
        let mut live =
            ctx.live_rows("step,loss", ["0,1".to_string(), "1,0.5".to_string()]).unwrap();
        live.append("2,0.4");
        assert_eq!(std::fs::read_to_string(&file).unwrap(), "step,loss\n0,1\n1,0.5\n2,0.4\n");
        std::fs::remove_dir_all(&dir).unwrap();
    }
}
