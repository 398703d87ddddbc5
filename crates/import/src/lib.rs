//! Recorded RGBD logs into scene folders (docs/scene-format.md, without
//! `gt/`), and scene folders back out into the authors' layout.
//!
//! Two layouts are read ([`don_vocab::LogLayout`]): the authors'
//! (`processed/images/NNNNNN_rgb.png`, `NNNNNN_depth.png` in millimetres,
//! `pose_data.yaml`, `camera_info.yaml`, as pytorch-dense-correspondence
//! writes them) and a plain folder (two image folders with the same file
//! names, a poses file of camera-to-world matrices or TUM lines, intrinsics
//! in JSON or YAML, a declared depth scale). Every malformed input is an
//! [`ImportError`] naming its file and, where there is one, its line.
//!
//! Reading ([`read_log`]) checks everything that can be checked from the
//! files' text and PNG headers; writing ([`write_scene`]) copies PNGs that
//! are already in the scene format byte for byte and converts the others.

pub mod authors;
pub mod camera;
pub mod error;
pub mod export;
pub mod folder;
pub mod sheet;
pub mod yaml;

pub use error::{ImportError, Result};

use don_dataset::scene::{CameraFile, DEPTH_SCALE, ObjectEntry, PoseEntry, PosesFile, names};
use don_geometry::camera::{Intrinsics, Pose, pose_to_rows};
use don_vocab::{LogLayout, PoseFormat};
use rayon::prelude::*;
use std::path::{Path, PathBuf};

/// Where the parts of a plain folder log are, relative to the log (layout `folder`).
#[derive(Debug, Clone)]
pub struct FolderLayout {
    pub rgb_dir: PathBuf,
    pub depth_dir: PathBuf,
    pub poses: PathBuf,
    pub pose_format: PoseFormat,
    pub intrinsics: PathBuf,
    /// Metres per depth unit; must be declared (no guess from the numbers).
    pub depth_scale: f64,
}

/// One frame of a log: its id in the log, its two images and its recorded camera-to-world pose.
#[derive(Debug, Clone)]
pub struct Frame {
    /// The log's own name of the frame (the authors' frame number, a plain folder's file stem),
    /// kept in the scene as `source_frames.json`: scene frame `i` is log frame `ids[i]`.
    pub id: String,
    pub rgb: PathBuf,
    pub depth: PathBuf,
    pub pose: Pose,
}

/// A log as read and checked: frames in order, one camera.
#[derive(Debug, Clone)]
pub struct Log {
    pub root: PathBuf,
    pub camera: Intrinsics,
    /// Where the intrinsics came from, for size mismatch messages.
    pub camera_file: PathBuf,
    pub depth_scale: f64,
    pub frames: Vec<Frame>,
}

/// Read and check a log (text files and PNG headers; pixels are read by [`write_scene`]).
pub fn read_log(root: &Path, layout: LogLayout, folder: &FolderLayout) -> Result<Log> {
    if !root.is_dir() {
        let cwd = std::env::current_dir().map_or_else(|_| "?".into(), |d| d.display().to_string());
        return Err(ImportError::file(root, "no such folder").fix(format!("`logs` names folders of recorded logs, absolute or relative to where `don` runs (here: {cwd})")));
    }
    let mut log = match layout {
        LogLayout::Authors => authors::read(root)?,
        LogLayout::Folder => folder::read(root, folder)?,
    };
    // The authors' layout is millimetres unless a scale is declared (a log written in other units).
    if layout == LogLayout::Authors && folder.depth_scale > 0.0 {
        log.depth_scale = folder.depth_scale;
    }
    if log.frames.is_empty() {
        return Err(ImportError::file(root, "the log has no frames"));
    }
    log.frames.par_iter().try_for_each(|f| check_headers(&log, f))?;
    Ok(log)
}

/// What a PNG header says.
struct Header {
    width: u32,
    height: u32,
    color: png::ColorType,
    depth: png::BitDepth,
}

fn header(path: &Path) -> Result<Header> {
    let file = std::fs::File::open(path)
        .map_err(|e| ImportError::file(path, format!("cannot open: {e}")))?;
    let reader = png::Decoder::new(std::io::BufReader::new(file))
        .read_info()
        .map_err(|e| ImportError::file(path, format!("not a PNG: {e}")))?;
    let info = reader.info();
    Ok(Header {
        width: info.width,
        height: info.height,
        color: info.color_type,
        depth: info.bit_depth,
    })
}

fn check_headers(log: &Log, f: &Frame) -> Result<()> {
    let (w, h) = (log.camera.width, log.camera.height);
    let size_fix = || {
        format!(
            "{} says {w}×{h}; images and intrinsics must agree (resize the images, or give the intrinsics of the images as recorded)",
            log.camera_file.display()
        )
    };
    let rgb = header(&f.rgb)?;
    if (rgb.width, rgb.height) != (w, h) {
        return Err(ImportError::file(
            &f.rgb,
            format!("is {}×{}, the intrinsics are for {w}×{h}", rgb.width, rgb.height),
        )
        .fix(size_fix()));
    }
    let d = header(&f.depth)?;
    if (d.width, d.height) != (w, h) {
        return Err(ImportError::file(
            &f.depth,
            format!("is {}×{}, the intrinsics are for {w}×{h}", d.width, d.height),
        )
        .fix(size_fix()));
    }
    if !(d.color == png::ColorType::Grayscale && d.depth == png::BitDepth::Sixteen) {
        return Err(ImportError::file(&f.depth, format!("is {:?} {:?}-bit; depth must be 16-bit grey PNG in units of depth_scale", d.color, d.depth as u8))
            .fix("an 8-bit or colour depth image has lost its units; export the sensor's raw 16-bit depth"));
    }
    Ok(())
}

/// Beside a scene's poses: `{"log": folder, "ids": [the log's name of frame 0, 1, …]}`.
pub const SOURCE_FRAMES: &str = "source_frames.json";

/// What [`write_scene`] did.
#[derive(Debug, Clone, serde::Serialize)]
pub struct SceneSummary {
    pub frames: usize,
    pub width: u32,
    pub height: u32,
    /// Images copied as they were (already in the scene format), converted.
    pub copied: usize,
    pub converted: usize,
}

/// Write `log` as a scene folder in `out` (created): images, camera.json, poses.json, objects.json.
pub fn write_scene(log: &Log, out: &Path, objects: &[String]) -> anyhow::Result<SceneSummary> {
    use anyhow::Context;
    std::fs::create_dir_all(out.join("images"))
        .with_context(|| format!("cannot create {}", out.display()))?;
    let cam = CameraFile { intrinsics: log.camera, depth_scale: DEPTH_SCALE };
    std::fs::write(out.join("camera.json"), serde_json::to_vec_pretty(&cam)?)?;
    let frames = log
        .frames
        .iter()
        .enumerate()
        .map(|(index, f)| PoseEntry { index, camera_to_world: pose_to_rows(&f.pose) })
        .collect();
    std::fs::write(out.join("poses.json"), serde_json::to_vec_pretty(&PosesFile { frames })?)?;
    let ids: Vec<&str> = log.frames.iter().map(|f| f.id.as_str()).collect();
    std::fs::write(
        out.join(SOURCE_FRAMES),
        serde_json::to_vec_pretty(&serde_json::json!({ "log": log.root, "ids": ids }))?,
    )?;
    let objs: Vec<ObjectEntry> = objects
        .iter()
        .enumerate()
        .map(|(i, n)| ObjectEntry { id: i as u32 + 1, name: n.clone(), class: String::new() })
        .collect();
    std::fs::write(out.join("objects.json"), serde_json::to_vec_pretty(&objs)?)?;
    let copied: Vec<usize> = log
        .frames
        .par_iter()
        .enumerate()
        .map(|(i, f)| -> anyhow::Result<usize> {
            let a = write_rgb(&f.rgb, &out.join(names::rgb(i)))?;
            let b = write_depth(&f.depth, &out.join(names::depth(i)), log.depth_scale)?;
            Ok(a as usize + b as usize)
        })
        .collect::<anyhow::Result<_>>()?;
    let copied: usize = copied.iter().sum();
    Ok(SceneSummary {
        frames: log.frames.len(),
        width: log.camera.width,
        height: log.camera.height,
        copied,
        converted: 2 * log.frames.len() - copied,
    })
}

/// 8-bit RGB PNGs are copied; others (RGBA, grey, 16-bit) are converted. True when copied.
fn write_rgb(src: &Path, dst: &Path) -> anyhow::Result<bool> {
    let h = header(src)?;
    if h.color == png::ColorType::Rgb && h.depth == png::BitDepth::Eight {
        std::fs::copy(src, dst).map_err(|e| {
            anyhow::anyhow!("cannot copy {} to {}: {e}", src.display(), dst.display())
        })?;
        return Ok(true);
    }
    don_dataset::scene::write_rgb_png(dst, &don_dataset::scene::read_rgb_png(src)?)?;
    Ok(false)
}

/// Millimetre depth is copied; other units are converted to millimetres
/// (rounded; beyond 65.535 m reads 0, as out of range). True when copied.
fn write_depth(src: &Path, dst: &Path, scale: f64) -> anyhow::Result<bool> {
    if scale == DEPTH_SCALE {
        std::fs::copy(src, dst).map_err(|e| {
            anyhow::anyhow!("cannot copy {} to {}: {e}", src.display(), dst.display())
        })?;
        return Ok(true);
    }
    let raw = don_geometry::image::read_png_u16(src)
        .map_err(|e| anyhow::anyhow!("{}: {e}", src.display()))?;
    let mm = raw.map(|v| {
        let x = (v as f64 * scale / DEPTH_SCALE).round();
        if x <= u16::MAX as f64 { x as u16 } else { 0 }
    });
    don_geometry::image::write_png_u16(dst, &mm)?;
    Ok(false)
}

/// A text file of the log; failing to read it is an error naming the file.
pub(crate) fn read_text(path: &Path) -> Result<String> {
    std::fs::read_to_string(path).map_err(|e| ImportError::file(path, format!("cannot read: {e}")))
}

/// A rotation from a quaternion that must be unit to 1e-3 (then normalised):
/// anything further is not a rigid pose.
pub fn rotation(
    w: f64,
    x: f64,
    y: f64,
    z: f64,
) -> std::result::Result<nalgebra::UnitQuaternion<f64>, String> {
    let n = (w * w + x * x + y * y + z * z).sqrt();
    if !n.is_finite() || (n - 1.0).abs() > 1e-3 {
        return Err(format!(
            "quaternion (w {w}, x {x}, y {y}, z {z}) has norm {n:.4}, not 1: not a rotation"
        ));
    }
    Ok(nalgebra::UnitQuaternion::new_normalize(nalgebra::Quaternion::new(w, x, y, z)))
}

/// What a tabletop scan's depth must show ([`check_table`]).
#[derive(Debug, Clone, Copy)]
pub struct Expect {
    /// Cameras stand this high above the table plane, metres (low, high).
    pub camera_height_m: [f64; 2],
    /// The table's normal lies within this of world +z, degrees.
    pub max_tilt_deg: f64,
}

impl Default for Expect {
    fn default() -> Self {
        Expect { camera_height_m: [0.12, 3.0], max_tilt_deg: 20.0 }
    }
}

/// Frames surveyed for the units and table checks, spread over the log.
pub const SURVEYED_FRAMES: usize = 8;

/// The depth of up to [`SURVEYED_FRAMES`] frames spread over the log, in
/// metres at the declared scale, through the recorded poses.
pub fn survey_log(log: &Log) -> Result<don_geometry::survey::Survey> {
    let picks = don_geometry::survey::spread(log.frames.len(), SURVEYED_FRAMES);
    let frames = picks
        .par_iter()
        .map(|&i| {
            let f = &log.frames[i];
            let raw = don_geometry::image::read_png_u16(&f.depth)
                .map_err(|e| ImportError::file(&f.depth, e.to_string()))?;
            Ok((i, raw.map(|v| (v as f64 * log.depth_scale) as f32), f.pose))
        })
        .collect::<Result<Vec<_>>>()?;
    let stride = (log.camera.width as usize / 80).max(1);
    Ok(don_geometry::survey::survey(
        &frames,
        &log.camera,
        &don_geometry::survey::SurveyParams { stride_px: stride, ..Default::default() },
    ))
}

fn depth_dir(log: &Log) -> PathBuf {
    log.frames[0].depth.parent().map_or_else(|| log.root.clone(), Path::to_path_buf)
}

const UNITS_FIX: &str = "declare depth_scale as metres per depth unit: 0.001 for millimetres, 0.01 for centimetres, 0.0001 for 0.1 mm, 0.000125 for Kinect v2's 1/8 mm";

/// The median depth of the surveyed frames with readings (blank frames are
/// skipped: a sensor's first frame is often empty), metres at the declared
/// scale, must be what a tabletop RGBD sensor sees (5 cm – 20 m).
pub fn check_depth_units(
    log: &Log,
    survey: &don_geometry::survey::Survey,
    scale_source: &str,
) -> Result<()> {
    let Some(median) = survey.median_m else {
        let f = &log.frames[survey.frames.first().map_or(0, |f| f.frame)];
        return Err(ImportError::file(
            &f.depth,
            format!(
                "none of the {} frames surveyed (spread over the log's {}) has a depth reading",
                survey.frames.len(),
                log.frames.len()
            ),
        )
        .fix("check that the depth images are the sensor's depth, not a mask or a blank export"));
    };
    if !(0.05..=20.0).contains(&median) {
        let mm = median / log.depth_scale * 0.001;
        return Err(ImportError::file(&depth_dir(log), format!("median depth of {} frames reads {median:.3} m at depth_scale {} ({scale_source}): unknown depth units", survey.with_readings(), log.depth_scale))
            .fix(format!("{UNITS_FIX} (as millimetres the median would be {mm:.3} m)")));
    }
    Ok(())
}

/// What the surveyed frames' depth says of the scene: one table plane that
/// most frames see (else the units or the poses are wrong), the cameras
/// at a tabletop rig's height above it (else the units are wrong: a wrong
/// scale moves each frame's table toward or away from its camera, see
/// `don_geometry::survey`), and its normal along world +z (else the
/// world's up axis is not z, as in poses relative to a first camera).
pub fn check_table(
    log: &Log,
    survey: &don_geometry::survey::Survey,
    scale_source: &str,
    expect: &Expect,
) -> Result<()> {
    let dir = depth_dir(log);
    let seen = survey.with_readings();
    let units = format!("depth_scale {} ({scale_source})", log.depth_scale);
    let Some(t) = &survey.table else {
        return Err(ImportError::file(
            &dir,
            format!("the depth of {seen} frames holds no plane (no table) at {units}"),
        )
        .fix(UNITS_FIX));
    };
    if seen >= 2 && t.frames_seeing * 2 < seen {
        return Err(ImportError::file(&dir, format!("the depth of {seen} frames spread over the log meets in no common table: the largest plane is under {} of them, at {units}", t.frames_seeing))
            .fix(format!("the depth units or the poses are wrong: {UNITS_FIX}; poses must be camera-to-world in metres")));
    }
    let [lo, hi] = expect.camera_height_m;
    if !(lo..=hi).contains(&t.camera_height_m) {
        let heights: Vec<String> = survey
            .frames
            .iter()
            .filter_map(|f| f.camera_height_m.map(|h| format!("{h:.3}")))
            .collect();
        return Err(ImportError::file(&dir, format!("the cameras stand {:.3} m above the table plane their depth shows (median of {} frames: {} m) at {units}; a tabletop scan's stand {lo}–{hi} m above it: the depth units are wrong", t.camera_height_m, heights.len(), heights.join(", ")))
            .fix(format!("{UNITS_FIX}; if the camera really stands there, set camera_height_m")));
    }
    if t.tilt_deg > expect.max_tilt_deg {
        let [x, y, z] = t.normal;
        return Err(ImportError::file(&dir, format!("the table plane's normal (toward the cameras) is ({x:.2}, {y:.2}, {z:.2}) in the poses' world frame, {:.0}° from +z: the world's up axis is not z", t.tilt_deg))
            .fix("give camera-to-world poses in a frame whose z is up (the table's normal), as a robot's base frame is; poses relative to the first camera (as SLAM tools write them) are not; fuse's box and mask's table fit assume z up"));
    }
    Ok(())
}
