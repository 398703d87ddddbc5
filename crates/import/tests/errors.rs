//! Every malformed log is refused with its file and line: missing frames,
//! mismatched sizes, non-rigid rotations, unknown depth units, bad YAML.
//! Logs here are tiny (8×6 pixels) and written by hand, so each test knows
//! the line it expects.

use don_geometry::image::{Image, write_png_u16};
use don_import::{FolderLayout, ImportError, read_log};
use don_vocab::{LogLayout, PoseFormat};
use std::path::Path;

const W: u32 = 8;
const H: u32 = 6;

fn rgb(path: &Path, w: u32, h: u32) {
    let img = Image { width: w, height: h, data: vec![[10u8, 20, 30]; (w * h) as usize] };
    don_dataset::scene::write_rgb_png(path, &img).unwrap();
}

fn depth(path: &Path, w: u32, h: u32, v: u16) {
    write_png_u16(path, &Image { width: w, height: h, data: vec![v; (w * h) as usize] }).unwrap();
}

/// An authors' log of `n` frames; returns processed/images/.
fn authors_log(root: &Path, n: usize) -> std::path::PathBuf {
    let dir = root.join("processed/images");
    std::fs::create_dir_all(&dir).unwrap();
    let mut poses = String::new();
    for i in 0..n {
        rgb(&dir.join(format!("{i:06}_rgb.png")), W, H);
        depth(&dir.join(format!("{i:06}_depth.png")), W, H, 600);
        poses += &format!(
            "{i}:\n  camera_to_world:\n    quaternion:\n      w: 1.0\n      x: 0.0\n      y: 0.0\n      z: 0.0\n    translation:\n      x: 0.{i}\n      y: 0.0\n      z: 0.5\n  depth_image_filename: {i:06}_depth.png\n  rgb_image_filename: {i:06}_rgb.png\n"
        );
    }
    std::fs::write(dir.join("pose_data.yaml"), poses).unwrap();
    std::fs::write(dir.join("camera_info.yaml"), format!("camera_matrix:\n  cols: 3\n  data: [10.0, 0.0, 4.0, 0.0, 10.0, 3.0, 0.0, 0.0, 1.0]\n  rows: 3\nimage_height: {H}\nimage_width: {W}\n")).unwrap();
    dir
}

fn read_authors(root: &Path) -> Result<don_import::Log, ImportError> {
    read_log(root, LogLayout::Authors, &FolderLayout::default())
}

fn edit(path: &Path, from: &str, to: &str) {
    let s = std::fs::read_to_string(path).unwrap();
    assert!(s.contains(from), "{from} not in {}", path.display());
    std::fs::write(path, s.replacen(from, to, 1)).unwrap();
}

#[test]
fn a_good_authors_log_reads() {
    let t = tempfile::tempdir().unwrap();
    authors_log(t.path(), 3);
    let log = read_authors(t.path()).unwrap();
    assert_eq!(log.frames.len(), 3);
    assert_eq!((log.camera.width, log.camera.fx, log.camera.cy), (W, 10.0, 3.0));
    assert!((log.frames[2].pose.translation.vector.x - 0.2).abs() < 1e-12);
}

#[test]
fn a_missing_frame_names_its_pose_entry() {
    let t = tempfile::tempdir().unwrap();
    let dir = authors_log(t.path(), 3);
    std::fs::remove_file(dir.join("000001_depth.png")).unwrap();
    let e = read_authors(t.path()).unwrap_err();
    // 13 lines per entry: frame 1's key is line 14.
    assert_eq!(e.file, dir.join("pose_data.yaml"));
    assert_eq!(e.line, Some(14), "{e}");
    assert!(e.what.contains("000001_depth.png is missing"), "{e}");
}

#[test]
fn a_non_rigid_rotation_names_its_line() {
    let t = tempfile::tempdir().unwrap();
    let dir = authors_log(t.path(), 3);
    let p = dir.join("pose_data.yaml");
    let s = std::fs::read_to_string(&p).unwrap();
    // Frame 2's key is line 27, its quaternion's w line 30: 1.0 → 2.0 (norm 2: a scaling, not a rotation).
    let lines: Vec<String> = s
        .lines()
        .enumerate()
        .map(|(i, l)| if i + 1 == 30 { l.replace("1.0", "2.0") } else { l.to_string() })
        .collect();
    std::fs::write(&p, lines.join("\n")).unwrap();
    let e = read_authors(t.path()).unwrap_err();
    assert_eq!((e.file.clone(), e.line), (p, Some(30)), "{e}");
    assert!(e.what.contains("frame 2") && e.what.contains("not a rotation"), "{e}");
}

#[test]
fn a_mismatched_size_names_the_image() {
    let t = tempfile::tempdir().unwrap();
    let dir = authors_log(t.path(), 3);
    rgb(&dir.join("000002_rgb.png"), W * 2, H * 2);
    let e = read_authors(t.path()).unwrap_err();
    assert_eq!(e.file, dir.join("000002_rgb.png"));
    assert!(e.what.contains("16×12") && e.what.contains("8×6"), "{e}");
    assert!(e.fix.as_deref().unwrap().contains("camera_info.yaml"), "{e}");
}

#[test]
fn an_eight_bit_depth_image_is_refused() {
    let t = tempfile::tempdir().unwrap();
    let dir = authors_log(t.path(), 2);
    rgb(&dir.join("000001_depth.png"), W, H);
    let e = read_authors(t.path()).unwrap_err();
    assert_eq!(e.file, dir.join("000001_depth.png"));
    assert!(e.what.contains("16-bit grey"), "{e}");
}

#[test]
fn bad_yaml_and_bad_numbers_name_their_lines() {
    let t = tempfile::tempdir().unwrap();
    let dir = authors_log(t.path(), 2);
    let cam = dir.join("camera_info.yaml");
    edit(&cam, "image_height: 6", "image_height: six");
    let e = read_authors(t.path()).unwrap_err();
    assert_eq!((e.file.clone(), e.line), (cam.clone(), Some(5)), "{e}");
    edit(&cam, "image_height: six", "image_height: 6");
    edit(
        &cam,
        "data: [10.0, 0.0, 4.0, 0.0, 10.0, 3.0, 0.0, 0.0, 1.0]",
        "data: [10.0, 0.0, 4.0, 0.0, 10.0, 3.0]",
    );
    let e = read_authors(t.path()).unwrap_err();
    assert_eq!((e.line, e.what.contains("has 6 numbers")), (Some(3), true), "{e}");
    edit(&cam, "3.0]", "3.0, 0.0, 0.0, 1.0]");
    let poses = dir.join("pose_data.yaml");
    edit(
        &poses,
        "      z: 0.5\n  depth_image_filename: 000001",
        "      z: [0.5\n  depth_image_filename: 000001",
    );
    let e = read_authors(t.path()).unwrap_err();
    assert_eq!(e.file, poses);
    assert!(e.line.is_some_and(|l| l >= 22) && e.what.starts_with("not YAML"), "{e}");
}

/// A folder log of `n` frames; poses as TUM lines.
fn folder_log(root: &Path, n: usize) -> FolderLayout {
    std::fs::create_dir_all(root.join("rgb")).unwrap();
    std::fs::create_dir_all(root.join("depth")).unwrap();
    let mut poses = String::from("# timestamp tx ty tz qx qy qz qw\n");
    for i in 0..n {
        rgb(&root.join(format!("rgb/{i:04}.png")), W, H);
        depth(&root.join(format!("depth/{i:04}.png")), W, H, 6000);
        poses += &format!("{i}.5 0.{i} 0 0.5 0 0 0 1\n");
    }
    std::fs::write(root.join("poses.txt"), poses).unwrap();
    std::fs::write(root.join("intrinsics.json"), format!("{{\n  \"width\": {W},\n  \"height\": {H},\n  \"fx\": 10.0,\n  \"fy\": 10.0,\n  \"cx\": 4.0,\n  \"cy\": 3.0\n}}\n")).unwrap();
    FolderLayout { pose_format: PoseFormat::Tum, depth_scale: 0.0001, ..FolderLayout::default() }
}

#[test]
fn a_good_folder_log_reads() {
    let t = tempfile::tempdir().unwrap();
    let layout = folder_log(t.path(), 4);
    let log = read_log(t.path(), LogLayout::Folder, &layout).unwrap();
    assert_eq!(log.frames.len(), 4);
    assert!((log.frames[3].pose.translation.vector.x - 0.3).abs() < 1e-12);
    don_import::check_depth_units(&log, &don_import::survey_log(&log).unwrap(), "declared")
        .unwrap();
    // 6000 × 0.1 mm = 0.6 m: written as 600 mm.
    let out = t.path().join("scene");
    let s = don_import::write_scene(&log, &out, &["thing".into()]).unwrap();
    assert_eq!((s.copied, s.converted), (4, 4));
    let d = don_geometry::image::read_png_u16(out.join("images/000002_depth.png")).unwrap();
    assert!(d.data.iter().all(|&v| v == 600));
    let scene = don_dataset::scene::Scene::open(&out).unwrap();
    assert_eq!((scene.frames(), scene.objects[0].name.as_str()), (4, "thing"));
}

#[test]
fn folder_errors_name_file_and_line() {
    let t = tempfile::tempdir().unwrap();
    let root = t.path();
    let layout = folder_log(root, 4);
    let read = |l: &FolderLayout| read_log(root, LogLayout::Folder, l).unwrap_err();

    // Unknown depth units: not declared, or declared wrong (metres per unit of 1: 6 km).
    let e = read(&FolderLayout { depth_scale: 0.0, ..layout.clone() });
    assert!(e.what.contains("unknown depth units"), "{e}");
    let log =
        read_log(root, LogLayout::Folder, &FolderLayout { depth_scale: 1.0, ..layout.clone() })
            .unwrap();
    let e = don_import::check_depth_units(&log, &don_import::survey_log(&log).unwrap(), "declared")
        .unwrap_err();
    assert!(
        e.what.contains("unknown depth units") && e.fix.as_deref().unwrap().contains("0.001"),
        "{e}"
    );

    // A depth image without its RGB twin.
    depth(&root.join("depth/0009.png"), W, H, 6000);
    let e = read(&layout);
    assert_eq!(e.file, root.join("depth/0009.png"));
    assert!(e.what.contains("missing frame"), "{e}");
    rgb(&root.join("rgb/0009.png"), W, H);

    // Five frames, four poses: the last pose line is named.
    let e = read(&layout);
    assert_eq!((e.file.clone(), e.line), (root.join("poses.txt"), Some(5)), "{e}");
    assert!(e.what.contains("4 poses") && e.what.contains("5 frames"), "{e}");
    let p = root.join("poses.txt");
    std::fs::write(&p, std::fs::read_to_string(&p).unwrap() + "9.5 0 0 0.5 0 0 0.7 0.7\n").unwrap();
    let e = read(&layout);
    assert_eq!(e.line, Some(6), "{e}");
    assert!(e.what.contains("not a rotation"), "{e}");

    // Matrices: a scaled rotation block is not rigid.
    let m = "1 0 0 0 0 1 0 0 0 0 1 0.5\n";
    let lines = format!("{m}{m}{}{m}{m}", "2 0 0 0 0 2 0 0 0 0 2 0.5\n");
    std::fs::write(&p, lines).unwrap();
    let e = read(&FolderLayout { pose_format: PoseFormat::Matrix, ..layout.clone() });
    assert_eq!(e.line, Some(3), "{e}");
    assert!(
        e.what.contains("not a rigid camera-to-world pose") && e.what.contains("orthonormal"),
        "{e}"
    );

    // Intrinsics: a principal point outside the image; a missing key.
    std::fs::write(&p, m.repeat(5)).unwrap();
    let k = root.join("intrinsics.json");
    edit(&k, "\"cx\": 4.0", "\"cx\": 40.0");
    let e = read(&FolderLayout { pose_format: PoseFormat::Matrix, ..layout.clone() });
    assert_eq!((e.file.clone(), e.what.contains("outside")), (k.clone(), true), "{e}");
    edit(&k, "\"fy\": 10.0,", "");
    let e = read(&FolderLayout { pose_format: PoseFormat::Matrix, ..layout.clone() });
    assert!(e.what.contains("`fy`"), "{e}");
}
