//! The silent mistakes of recorded data (issue 33), each through the real
//! engine and worker on a simulated scan written as a log: depth in
//! centimetres in the authors' layout, poses relative to the first camera
//! (SLAM's, z not up), 0.1 mm depth declared as millimetres. Each stops at
//! import with exit 2 and a message naming depth units or the up axis; with
//! import's checks relaxed, the next stage that can know refuses in the same
//! words, and nothing downstream panics. A blank first frame does not refuse
//! a log, and the log's own frame ids are kept. A fuse box beside the scene
//! is refused naming the box.

use don::engine::{Graph, LocalProcess, Reporter, RunOptions};
use don_dataset::scene::{Scene, names};
use don_geometry::camera::Pose;
use don_geometry::image::{read_png_u16, write_png_u16};
use std::fmt::Write as _;
use std::path::{Path, PathBuf};
use std::sync::atomic::AtomicBool;

const SIM: &str = r#"
[pipeline]
name = "sim"
seed = 3

[stages.scans]
kind = "collect"
objects = ["mug_2"]
scenes = 1
frames_per_scene = 24
width = 160
height = 120
"#;

/// import → fuse → mask → downsample → sample → train (two steps), with the params given per stage.
fn pipeline(name: &str, import: &str, fuse: &str) -> String {
    pipeline_with(name, import, fuse, "", "")
}

fn pipeline_with(name: &str, import: &str, fuse: &str, mask: &str, sample: &str) -> String {
    format!(
        r#"
[pipeline]
name = "{name}"
seed = 3

[stages.logs]
kind = "import"
objects = ["mug"]
{import}

[stages.fuse]
kind = "fuse"
inputs = ["logs"]
{fuse}

[stages.mask]
kind = "mask"
inputs = ["logs", "fuse"]
{mask}

[stages.frames]
kind = "downsample"
inputs = ["logs"]

[stages.pairs]
kind = "sample"
inputs = ["logs", "fuse", "mask", "frames"]
pairs_per_type = 8
match_attempts = 300
{sample}

[stages.train]
kind = "train"
inputs = ["pairs", "logs", "mask"]
backbone = "small"
small_width = 4
steps = 2
checkpoint_every = 0
preview_frames = 0
torch_threads = 1
device = "cpu"
"#
    )
}

/// The scan as the authors' layout with frame numbers from `first`, depth through `depth`.
fn write_authors_log(scene: &Scene, root: &Path, first: usize, depth: impl Fn(usize, u16) -> u16) {
    let dir = root.join("processed/images");
    std::fs::create_dir_all(&dir).unwrap();
    let mut yaml = String::new();
    for (i, p) in scene.poses.iter().enumerate() {
        let n = first + i;
        std::fs::copy(scene.path(&names::rgb(i)), dir.join(format!("{n:06}_rgb.png"))).unwrap();
        let mm = read_png_u16(scene.path(&names::depth(i))).unwrap();
        write_png_u16(dir.join(format!("{n:06}_depth.png")), &mm.map(|v| depth(i, v))).unwrap();
        let (q, t) = (p.rotation.quaternion(), p.translation.vector);
        write!(yaml, "{n}:\n  camera_to_world:\n    quaternion: {{w: {:?}, x: {:?}, y: {:?}, z: {:?}}}\n    translation: {{x: {:?}, y: {:?}, z: {:?}}}\n", q.w, q.i, q.j, q.k, t.x, t.y, t.z).unwrap();
        write!(
            yaml,
            "  depth_image_filename: {n:06}_depth.png\n  rgb_image_filename: {n:06}_rgb.png\n"
        )
        .unwrap();
    }
    std::fs::write(dir.join("pose_data.yaml"), yaml).unwrap();
    let c = scene.camera;
    let info = format!(
        "camera_matrix:\n  cols: 3\n  data: [{:?}, 0, {:?}, 0, {:?}, {:?}, 0, 0, 1]\n  rows: 3\nimage_height: {}\nimage_width: {}\n",
        c.fx, c.cx, c.fy, c.cy, c.height, c.width
    );
    std::fs::write(dir.join("camera_info.yaml"), info).unwrap();
}

/// The scan as a plain folder: matrix poses through `pose`, depth (millimetres) through `depth`.
fn write_folder_log(
    scene: &Scene,
    root: &Path,
    pose: impl Fn(&Pose) -> Pose,
    depth: impl Fn(u16) -> u16,
) {
    std::fs::create_dir_all(root.join("rgb")).unwrap();
    std::fs::create_dir_all(root.join("depth")).unwrap();
    let mut lines = String::new();
    for (i, p) in scene.poses.iter().enumerate() {
        let name = format!("frame-{i:04}.png");
        std::fs::copy(scene.path(&names::rgb(i)), root.join("rgb").join(&name)).unwrap();
        let mm = read_png_u16(scene.path(&names::depth(i))).unwrap();
        write_png_u16(root.join("depth").join(&name), &mm.map(&depth)).unwrap();
        let m = pose(p).to_homogeneous();
        let row: Vec<String> = (0..4)
            .flat_map(|r| (0..4).map(move |c| (r, c)))
            .map(|(r, c)| format!("{:?}", m[(r, c)]))
            .collect();
        writeln!(lines, "{}", row.join(" ")).unwrap();
    }
    std::fs::write(root.join("poses.txt"), lines).unwrap();
    let c = scene.camera;
    std::fs::write(
        root.join("intrinsics.json"),
        format!(
            r#"{{"width": {}, "height": {}, "fx": {:?}, "fy": {:?}, "cx": {:?}, "cy": {:?}}}"#,
            c.width, c.height, c.fx, c.fy, c.cx, c.cy
        ),
    )
    .unwrap();
}

struct Project {
    dir: tempfile::TempDir,
    cache: don::cache::Cache,
    registry: don::kind::Registry,
}

/// How a run ended: `don`'s exit status, the failed stage's name and its log (empty on success).
struct Ended {
    code: i32,
    stage: String,
    log: String,
}

impl Project {
    fn graph(&self, name: &str, text: &str) -> Graph {
        let file = self.dir.path().join(format!("{name}.toml"));
        std::fs::write(&file, text).unwrap();
        Graph::build(vec![don::spec::load_pipeline(&file, &self.registry).unwrap()], &self.registry)
    }
    fn run(&self, graph: &Graph) -> Result<don::engine::RunSummary, Ended> {
        let exec = LocalProcess { program: env!("CARGO_BIN_EXE_don-worker").into(), args: vec![] };
        don::engine::run(
            graph,
            &self.cache,
            &exec,
            &RunOptions { jobs: 1, threads: 2, ..Default::default() },
            &Reporter::new(true),
            &AtomicBool::new(false),
        )
        .map_err(|e| {
            let code = e.exit_code();
            match e {
                don::Error::StageFailed { stage, reason, log, .. } => Ended {
                    code,
                    stage,
                    log: format!(
                        "{reason}\n{}",
                        log.map(|l| std::fs::read_to_string(l).unwrap()).unwrap_or_default()
                    ),
                },
                other => panic!("not a stage failure: {other}"),
            }
        })
    }
    fn fails(&self, name: &str, text: &str) -> Ended {
        match self.run(&self.graph(name, text)) {
            Ok(_) => panic!("{name}: ran to the end"),
            Err(e) => {
                println!(
                    "--- {name}: exit {}, stage {}\n{}",
                    e.code,
                    e.stage,
                    e.log.lines().filter(|l| l.starts_with("error")).collect::<Vec<_>>().join("\n")
                );
                e
            }
        }
    }
}

fn artifact(p: &Project, graph: &Graph, s: &don::engine::RunSummary, stage: &str) -> PathBuf {
    p.cache.artifact_path(&s.provenance[&graph.by_stage[&(0, stage.to_string())]].key)
}

#[test]
fn each_silent_mistake_stops_at_the_first_stage_that_can_know() {
    let p = Project {
        dir: tempfile::tempdir().unwrap(),
        cache: don::cache::Cache::open(tempfile::tempdir().unwrap().keep()).unwrap(),
        registry: stages::registry(),
    };
    let g = p.graph("sim", SIM);
    let s = p.run(&g).unwrap_or_else(|e| panic!("{}", e.log));
    let scene = Scene::open(artifact(&p, &g, &s, "scans").join(names::scene_dir(0))).unwrap();
    let root = p.dir.path();
    let relaxed = "check_table = false";

    // Centimetres in the authors' layout (millimetres ÷ 10): a 6 cm median passes the 5 cm–20 m range.
    let cm = root.join("log-cm");
    write_authors_log(&scene, &cm, 0, |_, v| v / 10);
    let e = p.fails("cm", &pipeline("cm", &format!("logs = [{:?}]", cm), ""));
    assert_eq!((e.code, e.stage.as_str()), (2, "logs"), "{}", e.log);
    assert!(
        e.log.contains("the depth units are wrong") && e.log.contains("above the table plane"),
        "{}",
        e.log
    );
    let e = p
        .fails("cm-relaxed", &pipeline("cm_relaxed", &format!("logs = [{:?}]\n{relaxed}", cm), ""));
    assert_eq!(e.code, 2, "{}: {}", e.stage, e.log);
    assert!(e.log.contains("Check the depth units"), "{}", e.log);

    // Poses relative to the first camera (SLAM's world: z is its optical axis, not up).
    let slam = root.join("log-slam");
    let first = scene.poses[0].inverse();
    write_folder_log(&scene, &slam, |q| first * q, |v| v);
    let folder = |log: &Path, scale: &str| {
        format!("logs = [{log:?}]\nlayout = \"folder\"\ndepth_scale = {scale}")
    };
    let e = p.fails("slam", &pipeline("slam", &folder(&slam, "0.001"), ""));
    assert_eq!((e.code, e.stage.as_str()), (2, "logs"), "{}", e.log);
    assert!(
        e.log.contains("the world's up axis is not z")
            && e.log.contains("relative to the first camera"),
        "{}",
        e.log
    );
    let e = p.fails(
        "slam-relaxed",
        &pipeline("slam_relaxed", &format!("{}\n{relaxed}", folder(&slam, "0.001")), ""),
    );
    assert_eq!(e.code, 2, "{}: {}", e.stage, e.log);
    assert!(e.log.contains("up axis"), "{}", e.log);

    // 0.1 mm depth declared as millimetres: a 6 m median passes the range.
    let tenth = root.join("log-tenth");
    write_folder_log(&scene, &tenth, |q| *q, |v| v * 10);
    let e = p.fails("tenth", &pipeline("tenth", &folder(&tenth, "0.001"), ""));
    assert_eq!((e.code, e.stage.as_str()), (2, "logs"), "{}", e.log);
    assert!(e.log.contains("the depth units") && e.log.contains("0.0001 for 0.1 mm"), "{}", e.log);
    let e = p.fails(
        "tenth-relaxed",
        &pipeline("tenth_relaxed", &format!("{}\n{relaxed}", folder(&tenth, "0.001")), ""),
    );
    assert_eq!((e.code, e.stage.as_str()), (2, "fuse"), "{}", e.log);
    assert!(e.log.contains("no surface") && e.log.contains("Check the depth units"), "{}", e.log);

    // ... and with a box around where its table is, the masks show nothing (the objects hang below the table).
    let slam_box = "workspace_min = [-0.5, -0.5, 0.3]\nworkspace_max = [0.4, 0.4, 0.7]";
    let e = p.fails(
        "slam-boxed",
        &pipeline("slam_boxed", &format!("{}\n{relaxed}", folder(&slam, "0.001")), slam_box),
    );
    assert_eq!((e.code, e.stage.as_str()), (2, "mask"), "{}", e.log);
    assert!(e.log.contains("up axis") && e.log.contains("scene 000000: "), "{}", e.log);

    // Blank first frames (the first surveyed one among them), numbered from 20: the log imports, its ids kept.
    let blank = root.join("log-blank");
    write_authors_log(&scene, &blank, 20, |i, v| if i <= 1 { 0 } else { v });
    let text = pipeline("blank", &format!("logs = [{:?}]", blank), "");
    let g = p.graph("blank", &text);
    let until = vec![g.by_stage[&(0, "mask".to_string())]];
    let exec = LocalProcess { program: env!("CARGO_BIN_EXE_don-worker").into(), args: vec![] };
    let s = don::engine::run(
        &g,
        &p.cache,
        &exec,
        &RunOptions { jobs: 1, threads: 2, until, ..Default::default() },
        &Reporter::new(true),
        &AtomicBool::new(false),
    )
    .unwrap();
    let imported = artifact(&p, &g, &s, "logs");
    let ids: serde_json::Value = serde_json::from_slice(
        &std::fs::read(imported.join("scenes/000000").join(don_import::SOURCE_FRAMES)).unwrap(),
    )
    .unwrap();
    assert_eq!((ids["ids"][0].as_str(), ids["ids"][23].as_str()), (Some("20"), Some("43")));
    let summary: serde_json::Value =
        serde_json::from_slice(&std::fs::read(imported.join("summary.json")).unwrap()).unwrap();
    assert_eq!(summary["000000"]["blank_frames"], serde_json::json!(["21"]), "{summary}");
    assert!(imported.join("sheets/000000.png").is_file());
    // The log moved away: its import is stale, and `status` says the files are not where the declaration says.
    std::fs::rename(&blank, root.join("log-blank-moved")).unwrap();
    let g = p.graph("blank", &text);
    let fresh = don::engine::freshness(&g, &p.cache);
    let node = &g.nodes[g.by_stage[&(0, "logs".to_string())]];
    let index = don::cache::Index::open(&p.cache).ok();
    let why = don::engine::explain(&g, &fresh, node, 0, "logs", index.as_ref());
    assert!(
        why.starts_with(&format!("its recorded files are not at {}", blank.display()))
            && why.contains("relative paths resolve from where `don` runs"),
        "{why}"
    );

    // A fuse box beside the scene: fuse says where the readings are.
    let good = root.join("log-good");
    write_authors_log(&scene, &good, 0, |_, v| v);
    let good_logs = format!("logs = [{:?}]", good);
    // Nothing 45 cm above the table: mask refuses; matches no depth can meet: sample refuses.
    let e = p.fails("tall", &pipeline_with("tall", &good_logs, "", "min_height = 0.45", ""));
    assert_eq!((e.code, e.stage.as_str()), (2, "mask"), "{}", e.log);
    assert!(
        e.log.contains("nothing stands 0.45 m above the table plane")
            && e.log.contains("min_height"),
        "{}",
        e.log
    );
    let e = p.fails(
        "tight",
        &pipeline_with("tight", &good_logs, "", "", "depth_tolerance_m = 0.0\nedge_margin_px = 50"),
    );
    assert_eq!((e.code, e.stage.as_str()), (2, "pairs"), "{}", e.log);
    assert!(
        e.log.contains("none of 8 pairs has a match") && e.log.contains("depth units"),
        "{}",
        e.log
    );
    let e = p.fails(
        "box",
        &pipeline(
            "box",
            &good_logs,
            "workspace_min = [1.5, 1.5, -0.04]\nworkspace_max = [2.0, 2.0, 0.4]",
        ),
    );
    assert_eq!((e.code, e.stage.as_str()), (2, "fuse"), "{}", e.log);
    assert!(
        e.log.contains("0.0% lie inside the fused box") && e.log.contains("workspace box"),
        "{}",
        e.log
    );
}

#[path = "../../../src/stages/mod.rs"]
#[allow(dead_code)]
mod stages;

/// One bad import param is one error: the stages reading the import do not
/// also say they lack a `collect` input.
#[test]
fn one_bad_import_param_is_one_error() {
    let dir = tempfile::tempdir().unwrap();
    let file = dir.path().join("bad.toml");
    std::fs::write(&file, pipeline("bad", "logs = [\"nowhere\"]\nlayout = \"folder\"", ""))
        .unwrap();
    let e = don::spec::load_pipeline(&file, &stages::registry()).unwrap_err();
    let text = e.to_string();
    assert_eq!(e.exit_code(), 2);
    assert!(
        text.contains("param `depth_scale`: unknown depth units")
            && text.ends_with("1 error in the declaration; nothing was run or written"),
        "{text}"
    );
    assert!(!text.contains("needs an input of kind `collect`"), "{text}");
}
