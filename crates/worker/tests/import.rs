//! Recorded logs through the real engine and worker: a simulated scene is
//! written as a log in the authors' layout and as a plain folder (TUM poses,
//! depth in 0.1 mm, YAML intrinsics) by this file's own writers; `import`
//! → `fuse` → `mask` on each gives the masks of the direct path
//! (collect → fuse → mask), with no quality report (no gt/). Editing a log
//! in place makes its import stale, in words; export to the authors' layout
//! reads back through import as the same scene.

use don::engine::{Graph, LocalProcess, Reporter, RunOptions};
use don_dataset::scene::{Scene, names};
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

[stages.fuse]
kind = "fuse"
inputs = ["scans"]

[stages.mask]
kind = "mask"
inputs = ["scans", "fuse"]
"#;

fn own_toml(authors: &Path, folder: &Path) -> String {
    format!(
        r#"
[pipeline]
name = "own"
seed = 3

[stages.logs_a]
kind = "import"
logs = ["{}"]
objects = ["mug"]

[stages.logs_b]
kind = "import"
layout = "folder"
logs = ["{}"]
pose_format = "tum"
intrinsics = "camera.yaml"
depth_scale = 0.0001
objects = ["mug"]

[stages.fuse_a]
kind = "fuse"
inputs = ["logs_a"]

[stages.mask_a]
kind = "mask"
inputs = ["logs_a", "fuse_a"]

[stages.fuse_b]
kind = "fuse"
inputs = ["logs_b"]

[stages.mask_b]
kind = "mask"
inputs = ["logs_b", "fuse_b"]
"#,
        authors.display(),
        folder.display()
    )
}

/// The scene as the authors' code writes a log: processed/images/ with pose_data.yaml and camera_info.yaml.
fn write_authors_log(scene: &Scene, root: &Path) {
    let dir = root.join("processed/images");
    std::fs::create_dir_all(&dir).unwrap();
    let mut yaml = String::new();
    for (i, p) in scene.poses.iter().enumerate() {
        std::fs::copy(scene.path(&names::rgb(i)), dir.join(format!("{i:06}_rgb.png"))).unwrap();
        std::fs::copy(scene.path(&names::depth(i)), dir.join(format!("{i:06}_depth.png"))).unwrap();
        let (q, t) = (p.rotation.quaternion(), p.translation.vector);
        write!(yaml, "{i}:\n  camera_to_world:\n    quaternion: {{w: {:?}, x: {:?}, y: {:?}, z: {:?}}}\n    translation: {{x: {:?}, y: {:?}, z: {:?}}}\n", q.w, q.i, q.j, q.k, t.x, t.y, t.z).unwrap();
        write!(yaml, "  depth_image_filename: {i:06}_depth.png\n  rgb_image_filename: {i:06}_rgb.png\n  timestamp: {}\n", 1000 + i).unwrap();
    }
    std::fs::write(dir.join("pose_data.yaml"), yaml).unwrap();
    let c = scene.camera;
    let info = format!(
        "camera_matrix:\n  cols: 3\n  data: [{:?}, 0, {:?}, 0, {:?}, {:?}, 0, 0, 1]\n  rows: 3\nimage_height: {}\nimage_width: {}\n",
        c.fx, c.cx, c.fy, c.cy, c.height, c.width
    );
    std::fs::write(dir.join("camera_info.yaml"), info).unwrap();
}

/// The scene as a plain folder: rgb/ and depth/ (0.1 mm units) by timestamp name, TUM poses, YAML intrinsics.
fn write_folder_log(scene: &Scene, root: &Path) {
    std::fs::create_dir_all(root.join("rgb")).unwrap();
    std::fs::create_dir_all(root.join("depth")).unwrap();
    let mut tum = String::from("# timestamp tx ty tz qx qy qz qw\n");
    for (i, p) in scene.poses.iter().enumerate() {
        let name = format!("{}.{:06}.png", 1_700_000_000 + i, i * 33_000);
        std::fs::copy(scene.path(&names::rgb(i)), root.join("rgb").join(&name)).unwrap();
        let mm = read_png_u16(scene.path(&names::depth(i))).unwrap();
        write_png_u16(root.join("depth").join(&name), &mm.map(|v| v * 10)).unwrap();
        let (q, t) = (p.rotation.quaternion(), p.translation.vector);
        writeln!(
            tum,
            "{}.{:06} {:?} {:?} {:?} {:?} {:?} {:?} {:?}",
            1_700_000_000 + i,
            i * 33_000,
            t.x,
            t.y,
            t.z,
            q.i,
            q.j,
            q.k,
            q.w
        )
        .unwrap();
    }
    std::fs::write(root.join("poses.txt"), tum).unwrap();
    let c = scene.camera;
    std::fs::write(
        root.join("camera.yaml"),
        format!(
            "width: {}\nheight: {}\nfx: {:?}\nfy: {:?}\ncx: {:?}\ncy: {:?}\n",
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

impl Project {
    fn graph(&self, name: &str, text: &str) -> Graph {
        let file = self.dir.path().join(name);
        std::fs::write(&file, text).unwrap();
        Graph::build(vec![don::spec::load_pipeline(&file, &self.registry).unwrap()], &self.registry)
    }
    /// Run everything; the artifact folder of each stage by name.
    fn run(&self, graph: &Graph) -> std::collections::BTreeMap<String, PathBuf> {
        let exec = LocalProcess { program: env!("CARGO_BIN_EXE_don-worker").into(), args: vec![] };
        let s = don::engine::run(
            graph,
            &self.cache,
            &exec,
            &RunOptions { jobs: 2, threads: 1, ..Default::default() },
            &Reporter::new(true),
            &AtomicBool::new(false),
        )
        .unwrap();
        graph
            .by_stage
            .iter()
            .map(|((_, name), id)| (name.clone(), self.cache.artifact_path(&s.provenance[id].key)))
            .collect()
    }
}

#[test]
fn imported_logs_give_the_direct_paths_masks() {
    let p = Project {
        dir: tempfile::tempdir().unwrap(),
        cache: don::cache::Cache::open(tempfile::tempdir().unwrap().keep()).unwrap(),
        registry: stages::registry(),
    };
    let sim = p.run(&p.graph("sim.toml", SIM));
    let scene = Scene::open(sim["scans"].join(names::scene_dir(0))).unwrap();
    let (authors, folder) = (p.dir.path().join("log-authors"), p.dir.path().join("log-folder"));
    write_authors_log(&scene, &authors);
    write_folder_log(&scene, &folder);

    let graph = p.graph("own.toml", &own_toml(&authors, &folder));
    let own = p.run(&graph);
    let sim_masks = sim["mask"].join(names::scene_dir(0));
    for (imp, fuse, mask) in [("logs_a", "fuse_a", "mask_a"), ("logs_b", "fuse_b", "mask_b")] {
        let imported = Scene::open(own[imp].join(names::scene_dir(0))).unwrap();
        assert_eq!((imported.frames(), imported.camera), (scene.frames(), scene.camera), "{imp}");
        for (a, b) in imported.poses.iter().zip(&scene.poses) {
            let d = (a.to_homogeneous() - b.to_homogeneous()).abs().max();
            assert!(d < 1e-9, "{imp}: pose differs by {d:e}");
        }
        assert!(!own[imp].join(names::scene_dir(0)).join("gt").exists());
        let (mut same, mut total, mut object) = (0usize, 0usize, 0usize);
        for i in 0..scene.frames() {
            let (m, d) = (
                don_dataset::scene::read_mask(&own[mask].join(names::scene_dir(0)), i).unwrap(),
                don_dataset::scene::read_mask(&sim_masks, i).unwrap(),
            );
            same += m.data.iter().zip(&d.data).filter(|(a, b)| a == b).count();
            object += d.data.iter().filter(|&&v| v > 0).count();
            total += m.data.len();
        }
        println!(
            "{imp}: {same} of {total} mask pixels as the direct path's ({object} object pixels there)"
        );
        assert!(object > total / 50, "the direct path's masks should show the mug");
        assert_eq!(same, total, "{mask}: masks differ from the direct path's");
        for stage in [fuse, mask] {
            assert!(
                !own[stage].join("report.json").exists(),
                "{stage} wrote a quality report without gt/"
            );
            let log = std::fs::read_to_string(own[stage].join(".don/log.txt")).unwrap();
            assert!(
                log.contains("no quality report: input `") && log.contains("(import) is recorded"),
                "{stage}: {log}"
            );
        }
    }
    assert!(sim["fuse"].join("report.json").exists(), "the direct path keeps its report");

    // A log edited in place: its import is stale and says why; the other stays fresh.
    let p0 = folder.join("poses.txt");
    let text = std::fs::read_to_string(&p0).unwrap();
    std::fs::write(&p0, text.replacen("# timestamp", "# recorded again: timestamp", 1)).unwrap();
    let graph = p.graph("own.toml", &own_toml(&authors, &folder));
    let fresh = don::engine::freshness(&graph, &p.cache);
    let node = |s: &str| graph.by_stage[&(0, s.to_string())];
    assert!(matches!(fresh[node("logs_a")], don::engine::Freshness::Fresh(_)));
    assert!(matches!(fresh[node("logs_b")], don::engine::Freshness::Stale(_)));
    let index = don::cache::Index::open(&p.cache).ok();
    let why = don::engine::explain(
        &graph,
        &fresh,
        &graph.nodes[node("logs_b")],
        0,
        "logs_b",
        index.as_ref(),
    );
    assert_eq!(why, "its recorded files changed");

    // Export to the authors' layout reads back through import as the same scene, masks and rendered depth beside.
    let out = p.dir.path().join("exported");
    let done = don_import::export::export_scene(
        &scene.root,
        Some(&sim["fuse"].join(names::scene_dir(0))),
        Some(&sim_masks),
        &out,
    )
    .unwrap();
    assert_eq!((done.frames, done.rendered, done.masks), (scene.frames(), true, true));
    let back = don_import::read_log(
        &out,
        don::vocab::LogLayout::Authors,
        &don_import::FolderLayout::default(),
    )
    .unwrap();
    assert_eq!(back.camera, scene.camera);
    for (i, f) in back.frames.iter().enumerate() {
        let d = (f.pose.to_homogeneous() - scene.poses[i].to_homogeneous()).abs().max();
        assert!(d < 1e-9, "frame {i}: the pose comes back {d:e} off");
        assert_eq!(
            std::fs::read(&f.depth).unwrap(),
            std::fs::read(scene.path(&names::depth(i))).unwrap()
        );
        assert_eq!(
            std::fs::read(&f.rgb).unwrap(),
            std::fs::read(scene.path(&names::rgb(i))).unwrap()
        );
        let m = out.join(format!("processed/image_masks/{i:06}_mask.png"));
        assert_eq!(
            std::fs::read(m).unwrap(),
            std::fs::read(sim_masks.join(names::mask(i))).unwrap()
        );
    }
}

#[path = "../../../src/stages/mod.rs"]
#[allow(dead_code)]
mod stages;
