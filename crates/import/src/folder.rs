//! A plain folder log: RGB PNGs in one folder and 16-bit depth PNGs with the
//! same file names in another, frames in file-name order; a poses file with
//! one camera-to-world pose per frame, in the same order (`#` comments and
//! blank lines skipped): 16 or 12 numbers (row-major 4×4 or its top 3×4),
//! or TUM RGB-D's `timestamp tx ty tz qx qy qz qw`; intrinsics in JSON or
//! YAML; the depth scale declared.

use crate::error::{ImportError, Result};
use crate::{FolderLayout, Frame, Log};
use don_geometry::camera::{Pose, pose_from_rows};
use don_vocab::PoseFormat;
use std::path::{Path, PathBuf};

pub fn read(root: &Path, layout: &FolderLayout) -> Result<Log> {
    if !(layout.depth_scale > 0.0) {
        return Err(ImportError::file(root, "unknown depth units: the folder layout needs depth_scale declared")
            .fix("set depth_scale to metres per depth unit: 0.001 for millimetres (most sensors' 16-bit PNGs), 0.0001 for 0.1 mm"));
    }
    let camera_file = root.join(&layout.intrinsics);
    let camera = crate::camera::read_intrinsics(&camera_file)?;
    let (rgb_dir, depth_dir) = (root.join(&layout.rgb_dir), root.join(&layout.depth_dir));
    let rgb = pngs(&rgb_dir)?;
    let depth = pngs(&depth_dir)?;
    let unmatched = |a: &[String], a_dir: &Path, b: &[String], b_dir: &Path| -> Result<()> {
        match a.iter().find(|n| b.binary_search(n).is_err()) {
            Some(name) => Err(ImportError::file(
                &a_dir.join(name),
                format!("missing frame: {} has no {name}", b_dir.display()),
            )
            .fix("every frame needs an RGB and a depth image with the same file name")),
            None => Ok(()),
        }
    };
    unmatched(&rgb, &rgb_dir, &depth, &depth_dir)?;
    unmatched(&depth, &depth_dir, &rgb, &rgb_dir)?;
    let poses_file = root.join(&layout.poses);
    let poses = read_poses(&poses_file, layout.pose_format)?;
    if poses.len() != rgb.len() {
        let last = poses.last().map_or(0, |p| p.0);
        return Err(ImportError::at(
            &poses_file,
            last.max(1),
            format!(
                "missing frames: {} poses, {} has {} frames",
                poses.len(),
                rgb_dir.display(),
                rgb.len()
            ),
        )
        .fix("one pose per frame, in the images' file-name order"));
    }
    let frames = rgb
        .iter()
        .zip(poses)
        .map(|(n, (_, pose))| Frame {
            id: n.strip_suffix(".png").or_else(|| n.strip_suffix(".PNG")).unwrap_or(n).to_string(),
            rgb: rgb_dir.join(n),
            depth: depth_dir.join(n),
            pose,
        })
        .collect();
    Ok(Log {
        root: root.to_path_buf(),
        camera,
        camera_file,
        depth_scale: layout.depth_scale,
        frames,
    })
}

/// The PNG file names of a folder, sorted.
fn pngs(dir: &Path) -> Result<Vec<String>> {
    let rd = std::fs::read_dir(dir).map_err(|e| {
        ImportError::file(dir, format!("cannot list: {e}"))
            .fix("name the image folders with rgb_dir and depth_dir, relative to the log")
    })?;
    let mut names: Vec<String> = rd
        .filter_map(|e| e.ok())
        .map(|e| e.file_name().to_string_lossy().into_owned())
        .filter(|n| n.to_ascii_lowercase().ends_with(".png"))
        .collect();
    names.sort();
    if names.is_empty() {
        return Err(ImportError::file(dir, "holds no .png image"));
    }
    Ok(names)
}

/// (line, pose) per frame.
pub fn read_poses(path: &Path, format: PoseFormat) -> Result<Vec<(usize, Pose)>> {
    let text = crate::read_text(path)?;
    let mut out = Vec::new();
    for (i, line) in text.lines().enumerate() {
        let n = i + 1;
        let line = line.trim();
        if line.is_empty() || line.starts_with('#') {
            continue;
        }
        let v: Vec<f64> = line
            .split(|c: char| c.is_whitespace() || c == ',')
            .filter(|s| !s.is_empty())
            .map(|s| {
                s.parse::<f64>().ok().filter(|x| x.is_finite()).ok_or_else(|| {
                    ImportError::at(path, n, format!("`{s}` is not a finite number"))
                })
            })
            .collect::<Result<_>>()?;
        let pose = match format {
            PoseFormat::Matrix => {
                let rows: [[f64; 4]; 4] = match v.len() {
                    16 => std::array::from_fn(|r| std::array::from_fn(|c| v[4 * r + c])),
                    12 => std::array::from_fn(|r| std::array::from_fn(|c| if r < 3 { v[4 * r + c] } else if c == 3 { 1.0 } else { 0.0 })),
                    k => return Err(ImportError::at(path, n, format!("{k} numbers; a camera-to-world matrix line has 16 (4×4) or 12 (3×4), row-major")).fix("for TUM lines (timestamp tx ty tz qx qy qz qw) declare pose_format = \"tum\"")),
                };
                pose_from_rows(&rows).map_err(|e| ImportError::at(path, n, format!("not a rigid camera-to-world pose: {e}")).fix("the rotation block must be orthonormal with determinant +1 (a scaled or sheared matrix is not a camera pose)"))?
            }
            PoseFormat::Tum => {
                if v.len() != 8 {
                    return Err(ImportError::at(
                        path,
                        n,
                        format!(
                            "{} numbers; a TUM line has 8: timestamp tx ty tz qx qy qz qw",
                            v.len()
                        ),
                    )
                    .fix("for matrix lines declare pose_format = \"matrix\""));
                }
                let rot = crate::rotation(v[7], v[4], v[5], v[6]).map_err(|e| {
                    ImportError::at(path, n, e).fix("TUM's quaternion is qx qy qz qw, unit length")
                })?;
                Pose::from_parts(nalgebra::Translation3::new(v[1], v[2], v[3]), rot)
            }
        };
        out.push((n, pose));
    }
    if out.is_empty() {
        return Err(ImportError::file(path, "holds no pose"));
    }
    Ok(out)
}

/// The default places of a folder log's parts.
impl Default for FolderLayout {
    fn default() -> Self {
        FolderLayout {
            rgb_dir: PathBuf::from("rgb"),
            depth_dir: PathBuf::from("depth"),
            poses: PathBuf::from("poses.txt"),
            pose_format: PoseFormat::Matrix,
            intrinsics: PathBuf::from("intrinsics.json"),
            depth_scale: 0.0,
        }
    }
}
