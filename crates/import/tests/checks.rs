//! What import can know from a log's depth, on an analytic tabletop scan
//! (don-geometry's synthetic scene: a table at z = 0 and three objects,
//! cameras orbiting 0.55–0.7 m away, exact depth): millimetres pass; the
//! issue's silent mistakes each fail with what to check; blank first
//! frames do not refuse a log; the log's frame ids are kept.

use don_geometry::camera::{Intrinsics, Pose};
use don_geometry::image::write_png_u16;
use don_geometry::synthetic::{SyntheticScene, orbit_poses};
use don_import::{Expect, FolderLayout, Log, check_depth_units, check_table, read_log, survey_log};
use don_vocab::{LogLayout, PoseFormat};
use nalgebra::Point3;
use std::fmt::Write as _;
use std::path::Path;

const K: Intrinsics =
    Intrinsics { width: 160, height: 120, fx: 140.0, fy: 140.0, cx: 79.5, cy: 59.5 };

/// A plain folder log of the scan: matrix poses through `pose`, depth in `unit` metres per count.
fn write_log(root: &Path, unit: f64, pose: impl Fn(&Pose) -> Pose, blank: usize) {
    let scene = SyntheticScene::tabletop();
    std::fs::create_dir_all(root.join("rgb")).unwrap();
    std::fs::create_dir_all(root.join("depth")).unwrap();
    let mut lines = String::new();
    for (i, p) in orbit_poses(16, Point3::new(0.0, 0.0, 0.05), (0.55, 0.7), (35.0, 60.0), 3)
        .iter()
        .enumerate()
    {
        let (depth, _) = scene.render(&K, p);
        let counts = depth
            .map(|z| if i < blank { 0 } else { (z as f64 / unit).round().min(65535.0) as u16 });
        let name = format!("{:04}.png", 100 + i);
        write_png_u16(root.join("depth").join(&name), &counts).unwrap();
        let rgb = don_geometry::image::Image {
            width: K.width,
            height: K.height,
            data: vec![[90u8, 90, 90]; K.pixel_count()],
        };
        don_dataset::scene::write_rgb_png(&root.join("rgb").join(&name), &rgb).unwrap();
        let m = pose(p).to_homogeneous();
        let row: Vec<String> = (0..16).map(|k| format!("{:?}", m[(k / 4, k % 4)])).collect();
        writeln!(lines, "{}", row.join(" ")).unwrap();
    }
    std::fs::write(root.join("poses.txt"), lines).unwrap();
    std::fs::write(
        root.join("intrinsics.json"),
        format!(
            r#"{{"width": {}, "height": {}, "fx": {}, "fy": {}, "cx": {}, "cy": {}}}"#,
            K.width, K.height, K.fx, K.fy, K.cx, K.cy
        ),
    )
    .unwrap();
}

fn read(root: &Path, scale: f64) -> Log {
    read_log(
        root,
        LogLayout::Folder,
        &FolderLayout {
            pose_format: PoseFormat::Matrix,
            depth_scale: scale,
            ..FolderLayout::default()
        },
    )
    .unwrap()
}

/// The units and table checks, as the import stage runs them; the error's text.
fn check(log: &Log) -> Result<(), String> {
    let s = survey_log(log).map_err(|e| e.to_string())?;
    check_depth_units(log, &s, "declared").map_err(|e| e.to_string())?;
    check_table(log, &s, "declared", &Expect::default()).map_err(|e| e.to_string())
}

#[test]
fn millimetres_pass_and_the_table_is_the_scenes() {
    let t = tempfile::tempdir().unwrap();
    write_log(t.path(), 0.001, |p| *p, 0);
    let log = read(t.path(), 0.001);
    check(&log).unwrap();
    let s = survey_log(&log).unwrap();
    let table = s.table.unwrap();
    // The synthetic table top is z = 0, level; the cameras 0.55–0.7 m from a point 5 cm above it, 35–60° up.
    assert!(table.z_m.abs() < 0.003 && table.tilt_deg < 1.0, "{table:?}");
    assert!((0.3..0.7).contains(&table.camera_height_m), "{table:?}");
    // The log's own frame ids (file stems), in order.
    assert_eq!(
        log.frames.iter().map(|f| f.id.as_str()).take(2).collect::<Vec<_>>(),
        ["0100", "0101"]
    );
}

#[test]
fn centimetres_read_as_millimetres_are_refused_by_the_camera_height() {
    let t = tempfile::tempdir().unwrap();
    write_log(t.path(), 0.01, |p| *p, 0);
    // 0.6 m in centimetres is 60: read as millimetres, 6 cm, within the 5 cm–20 m of the median check.
    let log = read(t.path(), 0.001);
    let e = check(&log).unwrap_err();
    assert!(e.contains("depth units") && e.contains("0.01 for centimetres"), "{e}");
    check(&read(t.path(), 0.01)).unwrap();
}

#[test]
fn a_tenth_of_a_millimetre_read_as_millimetres_is_refused() {
    let t = tempfile::tempdir().unwrap();
    write_log(t.path(), 0.0001, |p| *p, 0);
    let e = check(&read(t.path(), 0.001)).unwrap_err();
    assert!(e.contains("depth units") && e.contains("0.0001 for 0.1 mm"), "{e}");
    check(&read(t.path(), 0.0001)).unwrap();
}

#[test]
fn poses_relative_to_the_first_camera_are_refused_by_the_up_axis() {
    let t = tempfile::tempdir().unwrap();
    let first =
        orbit_poses(16, Point3::new(0.0, 0.0, 0.05), (0.55, 0.7), (35.0, 60.0), 3)[0].inverse();
    write_log(t.path(), 0.001, |p| first * p, 0);
    let e = check(&read(t.path(), 0.001)).unwrap_err();
    assert!(
        e.contains("the world's up axis is not z") && e.contains("relative to the first camera"),
        "{e}"
    );
}

#[test]
fn blank_first_frames_do_not_refuse_a_log() {
    let t = tempfile::tempdir().unwrap();
    // Frames 0–3 blank: the first two surveyed frames (1 and 3 of 16) among them.
    write_log(t.path(), 0.001, |p| *p, 4);
    let log = read(t.path(), 0.001);
    check(&log).unwrap();
    let s = survey_log(&log).unwrap();
    assert_eq!(
        s.frames.iter().filter(|f| f.readings == 0).map(|f| f.frame).collect::<Vec<_>>(),
        [1, 3]
    );
}
