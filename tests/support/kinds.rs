//! The test-only stage kinds (see testkit.rs), shared by the testkit binary
//! and the benchmarks.

use don::kind::{
    InputSlot, KindDef, Output, ParamError, Params, Registry, StageCtx, SuiteComparison,
};
use std::io::Write;

don::params! {
    pub struct WriteParams {
        /// Text written into out.txt.
        pub text: String = String::new(),
        /// Milliseconds to sleep halfway through writing.
        pub sleep_ms: u64 = 0,
        /// Fail after writing.
        pub fail: bool = false,
        /// Progress steps to report.
        pub steps: u64 = 0,
        /// Continue from the scratch folder's `state.txt` if there is one (as a
        /// trainer resumes from its checkpoint), noting it in out.txt.
        pub resume: bool = false,
        /// Append the clock's nanoseconds: a stage that is not a function of its inputs.
        pub unstable: bool = false,
        /// Fail after writing as a full disk makes a write fail (ENOSPC).
        pub fail_no_space: bool = false,
        /// The memory the kind says it needs, GB.
        pub memory_gb: f64 = 0.0,
    }
}
impl Params for WriteParams {}

fn write(p: WriteParams, ctx: &mut StageCtx) -> anyhow::Result<()> {
    let began = unix_now();
    let mut content = p.text.clone();
    for input in ctx.inputs() {
        content.push('|');
        content.push_str(&std::fs::read_to_string(input.path("out.txt")?)?);
    }
    if p.resume {
        let state = ctx.scratch_dir()?.join("state.txt");
        if let Ok(old) = std::fs::read_to_string(&state) {
            content.push_str(&format!("|resumed:{old}"));
        }
        std::fs::write(&state, &p.text)?;
    }
    if p.unstable {
        content.push_str(&format!(
            "|{}",
            std::time::SystemTime::now().duration_since(std::time::UNIX_EPOCH)?.as_nanos()
        ));
    }
    if let Some(runs) = std::env::var_os("DON_TESTKIT_RUNS") {
        let mut f = std::fs::OpenOptions::new().create(true).append(true).open(runs)?;
        // One write of the whole line: concurrent workers' appends then never interleave.
        f.write_all(format!("{} {}\n", ctx.stage(), p.text).as_bytes())?;
    }
    let mut out = std::fs::File::create(ctx.out_dir().join("out.txt"))?;
    let half = content.len() / 2;
    out.write_all(&content.as_bytes()[..half])?;
    out.flush()?;
    // DON_TESTKIT_NO_SLEEP: a retry of a killed slow stage (same key) need not wait again.
    if p.sleep_ms > 0 && std::env::var_os("DON_TESTKIT_NO_SLEEP").is_none() {
        if let Some(dir) = std::env::var_os("DON_TESTKIT_PIDS") {
            std::fs::write(
                std::path::Path::new(&dir).join(ctx.stage()),
                std::process::id().to_string(),
            )?;
        }
        std::thread::sleep(std::time::Duration::from_millis(p.sleep_ms));
    }
    for i in 0..p.steps {
        ctx.progress().set(i + 1, p.steps, "step");
    }
    out.write_all(&content.as_bytes()[half..])?;
    println!("wrote {} bytes", content.len());
    anyhow::ensure!(!p.fail, "failing as asked");
    if p.fail_no_space {
        return Err(anyhow::Error::new(std::io::Error::from_raw_os_error(libc::ENOSPC))
            .context("writing out.txt"));
    }
    // For benches/slurm.rs: when the stage itself began and ended, beside the engine's times.
    if let Some(clock) = std::env::var_os("DON_TESTKIT_CLOCK") {
        let mut f = std::fs::OpenOptions::new().create(true).append(true).open(clock)?;
        writeln!(f, "{} {began:.6} {:.6}", p.text, unix_now())?;
    }
    Ok(())
}

fn unix_now() -> f64 {
    std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .map_or(0.0, |d| d.as_secs_f64())
}

fn memory(p: &WriteParams) -> don::kind::MemoryNeed {
    don::kind::MemoryNeed {
        bytes: (p.memory_gb * 1e9) as u64,
        param: "memory_gb",
        what: "as declared".into(),
    }
}

don::params! {
    pub struct TrainParams {
        /// Adam's learning rate.
        pub learning_rate: f64 = 1e-4,
        /// Optimisation steps.
        pub steps: u32 = 1500,
        /// Descriptor dimension D.
        pub descriptor_dim: u32 = 3,
        /// Divide the non-match loss by the hard negatives.
        pub hard_negative_scaling: bool = true,
        /// Comparison-type mixture.
        pub mixture: std::collections::BTreeMap<String, f64> = Default::default(),
    }
}
impl Params for TrainParams {
    fn validate(&self) -> Result<(), ParamError> {
        if self.steps == 0 {
            return Err(ParamError::on("steps", "must be at least 1"));
        }
        Ok(())
    }
}

fn train(p: TrainParams, ctx: &mut StageCtx) -> anyhow::Result<()> {
    std::fs::write(
        ctx.out_dir().join("out.txt"),
        format!("lr={} steps={} seed={}", p.learning_rate, p.steps, ctx.seed()),
    )?;
    Ok(())
}

don::params! {
    pub struct NoParams {}
}
impl Params for NoParams {}

fn truth(_: NoParams, ctx: &mut StageCtx) -> anyhow::Result<()> {
    std::fs::create_dir_all(ctx.out_dir().join("gt"))?;
    std::fs::write(ctx.out_dir().join("gt/truth.txt"), "the answer")?;
    std::fs::write(ctx.out_dir().join("public.txt"), "what a robot sees")?;
    Ok(())
}

fn peek(_: NoParams, ctx: &mut StageCtx) -> anyhow::Result<()> {
    let input = ctx.input("test.truth")?;
    let listed = input.list(".")?;
    let truth = std::fs::read_to_string(input.path("gt/truth.txt")?)?;
    std::fs::write(ctx.out_dir().join("out.txt"), format!("{truth} (saw {})", listed.join(",")))?;
    Ok(())
}

don::params! {
    pub struct SneakParams {
        /// How to reach the input's gt/: join, list, job, symlink, file
        /// (read `file`), under (read `rel` joined onto `file`, as import joins
        /// `depth_dir` onto a log folder) or walk (walk up from the input to
        /// the cache and read every artifact's gt/).
        pub how: String = String::new(),
        /// For `file` and `under`: a path to read.
        pub file: String = String::new(),
        /// For `under`: a path relative to `file`.
        pub rel: String = String::new(),
    }
}
impl Params for SneakParams {}

/// Tries to read ground truth around `InputArtifact::path`'s check, each
/// way a careless stage could (issue 15); the firewall must stop them all.
fn sneak(p: SneakParams, ctx: &mut StageCtx) -> anyhow::Result<()> {
    let root = ctx.input("test.truth")?.path(".")?;
    let truth = match p.how.as_str() {
        "join" => std::fs::read_to_string(root.join("gt/truth.txt"))?,
        "list" => {
            let names: Vec<String> = std::fs::read_dir(&root)?
                .map(|e| e.map(|e| e.file_name().to_string_lossy().into_owned()))
                .collect::<Result<_, _>>()?;
            anyhow::ensure!(names.iter().any(|n| n == "gt"), "no gt among {names:?}");
            std::fs::read_to_string(root.join("gt/truth.txt"))?
        }
        "job" => {
            let job: serde_json::Value =
                serde_json::from_slice(&std::fs::read(ctx.out_dir().join(".don/job.json"))?)?;
            let input =
                std::path::PathBuf::from(job["inputs"][0]["path"].as_str().unwrap_or_default());
            std::fs::read_to_string(input.join("gt/truth.txt"))?
        }
        "symlink" => {
            let link = ctx.out_dir().join("peek");
            std::os::unix::fs::symlink(root.join("gt"), &link)?;
            let t = std::fs::read_to_string(link.join("truth.txt"));
            std::fs::remove_file(&link)?;
            t?
        }
        "file" => std::fs::read_to_string(&p.file)?,
        "under" => std::fs::read_to_string(std::path::Path::new(&p.file).join(&p.rel))?,
        "walk" => {
            // CACHE/tmp/BUILD.inputs/0-STAGE (a view) or CACHE/artifacts/KEY.
            let cache = root
                .ancestors()
                .find(|a| a.join("artifacts").is_dir())
                .ok_or_else(|| anyhow::anyhow!("no cache above {}", root.display()))?;
            let mut found = String::new();
            for e in std::fs::read_dir(cache.join("artifacts"))? {
                if let Ok(t) = std::fs::read_to_string(e?.path().join("gt/truth.txt")) {
                    found.push_str(&t);
                }
            }
            found
        }
        other => anyhow::bail!("unknown way {other}"),
    };
    std::fs::write(ctx.out_dir().join("out.txt"), truth)?;
    Ok(())
}

fn public_copy(_: NoParams, ctx: &mut StageCtx) -> anyhow::Result<()> {
    let input = ctx.input("test.truth")?;
    std::fs::copy(input.path("public.txt")?, ctx.out_dir().join("out.txt"))?;
    Ok(())
}

fn truth_report(_: NoParams, ctx: &don::kind::ReportCtx) -> anyhow::Result<serde_json::Value> {
    let truth = std::fs::read_to_string(ctx.input("test.truth")?.path("gt/truth.txt")?)?;
    let out = std::fs::read_to_string(ctx.output.join("out.txt"))?;
    Ok(serde_json::json!({ "truth": truth, "output_matches_truth": out == truth }))
}

static ANY: [InputSlot; 1] = [InputSlot::any("any artifact with an out.txt")];
static TRUTH: [InputSlot; 1] = [InputSlot::one("test.truth", "an artifact with gt/")];

don::params! {
    pub struct DescribeParams {
        /// Descriptor dimension.
        #[range(1, 16)]
        pub dim: u64 = 3,
        #[range(8, 640)]
        pub width: u32 = 320,
        #[range(8, 480)]
        pub height: u32 = 240,
        /// Frames described.
        #[range(2, 20)]
        pub frames: u64 = 4,
    }
}
impl Params for DescribeParams {}

/// `describe`'s files (descriptors/index.json, float16 D×H×W, RGB beside)
/// with descriptors of a pattern in which every pixel differs, and fuse's
/// `scenes/000000/mesh.ply` (a unit cube), for `don view`'s tests.
fn describe(p: DescribeParams, ctx: &mut StageCtx) -> anyhow::Result<()> {
    let out = ctx.out_dir().join("descriptors");
    std::fs::create_dir_all(&out)?;
    let (w, h, dim) = (p.width, p.height, p.dim as usize);
    let mut frames = Vec::new();
    for f in 0..p.frames as usize {
        let mut data = Vec::with_capacity((w * h) as usize * dim);
        for y in 0..h {
            for x in 0..w {
                for c in 0..dim {
                    let (xf, yf, cf, ff) = (x as f32, y as f32, c as f32, f as f32);
                    data.push(
                        (0.021 * xf * (cf + 1.0) + 0.017 * yf * (2.0 - cf) + 0.4 * ff + cf).sin()
                            + 0.05 * ((x * 7 + y * 13 + c as u32 * 5 + f as u32) % 11) as f32,
                    );
                }
            }
        }
        let d = don_eval::metrics::Descriptors::new(w, h, dim, data);
        std::fs::write(
            out.join(format!("000000_{f:06}.f16")),
            don_eval::descriptor_file::encode_f16_dhw(&d),
        )?;
        let rgb = don_geometry::image::Image {
            width: w,
            height: h,
            data: (0..w * h)
                .map(|i| [(i % w * 255 / w) as u8, (i / w * 255 / h) as u8, (40 * f) as u8])
                .collect(),
        };
        don_dataset::scene::write_rgb_png(&out.join(format!("000000_{f:06}_rgb.png")), &rgb)?;
        frames.push(serde_json::json!({ "scene": 0, "frame": f, "file": format!("descriptors/000000_{f:06}.f16"), "rgb": format!("descriptors/000000_{f:06}_rgb.png") }));
    }
    let index = serde_json::json!({ "format": "float16 D×H×W little-endian", "dim": dim, "width": w, "height": h, "frames": frames });
    std::fs::write(out.join("index.json"), serde_json::to_vec_pretty(&index)?)?;
    let scene = ctx.out_dir().join("scenes/000000");
    std::fs::create_dir_all(&scene)?;
    // A unit cube, written as fuse writes its meshes (binary PLY).
    let mut ply = String::from(
        "ply\nformat ascii 1.0\nelement vertex 8\nproperty float x\nproperty float y\nproperty float z\nelement face 12\nproperty list uchar int vertex_indices\nend_header\n",
    );
    for c in 0..8 {
        ply += &format!("{} {} {}\n", c & 1, (c >> 1) & 1, (c >> 2) & 1);
    }
    for [a, b, c] in [
        [0, 2, 1],
        [1, 2, 3],
        [4, 5, 6],
        [5, 7, 6],
        [0, 1, 4],
        [1, 5, 4],
        [2, 6, 3],
        [3, 6, 7],
        [0, 4, 2],
        [2, 4, 6],
        [1, 3, 5],
        [3, 7, 5],
    ] {
        ply += &format!("3 {a} {b} {c}\n");
    }
    don_geometry::mesh::TriangleMesh::read_ply(ply.as_bytes())?.save_ply(scene.join("mesh.ply"))?;
    Ok(())
}

don::params! {
    pub struct CurveParams {
        /// Steps (rows of steps.csv).
        #[range(1, 100000)]
        pub steps: u64 = 40,
        /// How fast the loss falls per step.
        pub rate: f64 = 0.05,
        /// Write row i only once `$DON_TESTKIT_PIDS/STAGE.rows` holds a number above i (a test paces it).
        pub gated: bool = false,
    }
}
impl Params for CurveParams {}

/// A trainer's step rows without a network: `steps.csv` (train's first
/// columns) in the artifact, and the same rows live in the scratch folder
/// as they are made (`StageCtx::live_rows`, as `train` writes them).
fn curve(p: CurveParams, ctx: &mut StageCtx) -> anyhow::Result<()> {
    let header = "step,comparison,learning_rate,loss,match_loss,non_match_loss";
    let mut live = ctx.live_rows(header, [])?;
    let gate = std::path::PathBuf::from(std::env::var_os("DON_TESTKIT_PIDS").unwrap_or_default())
        .join(format!("{}.rows", ctx.stage()));
    let phase = (ctx.seed() % 7) as f64;
    let mut csv = format!("{header}\n");
    for i in 0..p.steps {
        let t0 = std::time::Instant::now();
        while p.gated
            && std::fs::read_to_string(&gate)
                .ok()
                .and_then(|s| s.trim().parse::<u64>().ok())
                .is_none_or(|n| n <= i)
        {
            anyhow::ensure!(
                t0.elapsed().as_secs() < 60,
                "{} never allowed row {i}",
                gate.display()
            );
            std::thread::sleep(std::time::Duration::from_millis(10));
        }
        let loss = (-p.rate * i as f64).exp() * (1.0 + 0.1 * (i as f64 + phase).sin());
        let row =
            format!("{i},single_object_within_scene,1e-4,{loss},{},{}", 0.4 * loss, 0.6 * loss);
        live.append(&row);
        csv += &row;
        csv.push('\n');
    }
    std::fs::write(ctx.out_dir().join("steps.csv"), csv)?;
    Ok(())
}

don::params! {
    pub struct EvaluateParams {
        /// Matches scored.
        #[range(1, 10000)]
        pub matches: u64 = 50,
    }
}
impl Params for EvaluateParams {}

/// evaluate's `summary.json` and `cdf.json` (one mode, across_scene) from
/// made-up match rows whose errors grow with the input's final loss, for
/// `don suite`'s and `don view`'s comparison of variants.
fn evaluate(p: EvaluateParams, ctx: &mut StageCtx) -> anyhow::Result<()> {
    use don_eval::metrics::MatchRow;
    let steps = std::fs::read_to_string(ctx.inputs()[0].path("steps.csv")?)?;
    let last: f64 = steps
        .lines()
        .last()
        .and_then(|l| l.split(',').nth(3))
        .and_then(|v| v.parse().ok())
        .unwrap_or(1.0);
    let row = |k: u64, scale: f64| {
        let e = scale * (k % 17) as f64;
        MatchRow {
            pixel_match_error_l2: e,
            pixel_match_error_l1: 1.3 * e,
            norm_diff_descriptor: 0.1,
            norm_diff_descriptor_ground_truth: 0.05,
            norm_diff_pred_3d: 0.001 * e,
            fraction_pixels_closer_than_ground_truth: e / 100.0,
            pixel_match_error_l2_masked: 0.8 * e,
            pixel_match_error_l1_masked: e,
            norm_diff_descriptor_masked: 0.1,
            norm_diff_pred_3d_masked: 0.0008 * e,
            fraction_pixels_closer_than_ground_truth_masked: e / 120.0,
        }
    };
    let model: Vec<MatchRow> = (0..p.matches).map(|k| row(k, 0.5 + 40.0 * last)).collect();
    let chance: Vec<MatchRow> = (0..p.matches).map(|k| row(k * 7 + 3, 9.0)).collect();
    let summary = don_eval::heldout::ModeSummary {
        model: don_eval::metrics::summarize(&model, 40, 30, 0.1),
        chance: don_eval::metrics::summarize(&chance, 40, 30, 0.1),
    };
    std::fs::write(
        ctx.out_dir().join("summary.json"),
        serde_json::to_vec_pretty(&serde_json::json!({ "across_scene": summary }))?,
    )?;
    std::fs::write(
        ctx.out_dir().join("cdf.json"),
        serde_json::to_vec(
            &serde_json::json!({ "across_scene": don_eval::figures::ModeCurves::of(&model, &chance, 50.0) }),
        )?,
    )?;
    Ok(())
}

don::params! {
    pub struct ThreadsParams {
        /// Threads the stage declares (as train's torch_threads).
        #[range(1, 64)]
        pub threads: u64 = 1,
        /// Milliseconds it holds them.
        #[range(0, 60_000)]
        pub sleep_ms: u64 = 0,
        /// Makes the key its own.
        pub text: String = String::new(),
    }
}
impl Params for ThreadsParams {}

/// Appends `begin end declared given` (seconds since the epoch, the
/// declared threads, the threads its context gives) to `$DON_TESTKIT_THREADS`.
fn threads(p: ThreadsParams, ctx: &mut StageCtx) -> anyhow::Result<()> {
    let began = unix_now();
    std::thread::sleep(std::time::Duration::from_millis(p.sleep_ms));
    std::fs::write(ctx.out_dir().join("out.txt"), &p.text)?;
    if let Some(log) = std::env::var_os("DON_TESTKIT_THREADS") {
        let mut f = std::fs::OpenOptions::new().create(true).append(true).open(log)?;
        f.write_all(
            format!("{began:.6} {:.6} {} {}\n", unix_now(), p.threads, ctx.threads()).as_bytes(),
        )?;
    }
    Ok(())
}

pub fn registry() -> Registry {
    Registry::new()
        .with(
            KindDef::new::<WriteParams>(
                "test.write",
                1,
                "Writes its text and its inputs' texts.",
                &ANY,
            )
            .with_run(write)
            .with_memory(memory),
        )
        .with(
            KindDef::new::<TrainParams>("test.train", 1, "Typed params like a trainer's.", &ANY)
                .with_run(train),
        )
        .with(
            KindDef::new::<NoParams>("test.truth", 1, "Writes a gt/ folder.", &[]).with_run(truth),
        )
        .with(
            KindDef::new::<NoParams>(
                "test.peek",
                1,
                "Tries to read ground truth without declaring it.",
                &TRUTH,
            )
            .with_run(peek),
        )
        .with(
            KindDef::new::<NoParams>(
                "test.reported",
                1,
                "Copies public data; its report reads ground truth.",
                &TRUTH,
            )
            .with_run(public_copy)
            .with_report(truth_report),
        )
        .with(
            KindDef::new::<SneakParams>(
                "test.sneak",
                1,
                "Tries to reach ground truth around the firewall.",
                &TRUTH,
            )
            .with_run(sneak),
        )
        .with(
            KindDef::new::<DescribeParams>(
                "test.describe",
                1,
                "Writes describe's descriptor files from a pattern.",
                &ANY,
            )
            .with_run(describe)
            .with_outputs(&[Output::Descriptors, Output::Mesh]),
        )
        .with(
            KindDef::new::<CurveParams>(
                "test.curve",
                1,
                "Writes a trainer's step rows, live while it runs.",
                &[],
            )
            .with_run(curve)
            .with_outputs(&[Output::Steps]),
        )
        .with(
            KindDef::new::<EvaluateParams>(
                "test.evaluate",
                1,
                "Writes evaluate's summary.json and cdf.json from made-up rows.",
                &ANY,
            )
            .with_run(evaluate)
            .with_outputs(&[Output::Summary, Output::Curves])
            .compared_as(SuiteComparison::Matches),
        )
        .with(
            KindDef::new::<ThreadsParams>(
                "test.threads",
                1,
                "Holds its declared threads for a while and logs when.",
                &ANY,
            )
            .with_threads(|p: &ThreadsParams| p.threads)
            .with_run(threads),
        )
        .with(
            KindDef::new::<NoParams>("test.judge", 1, "Reads ground truth, as declared.", &TRUTH)
                .reading_ground_truth()
                .with_run(peek),
        )
}
