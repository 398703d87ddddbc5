//! The authors' layout (pytorch-dense-correspondence's `processed/images/`):
//! `NNNNNN_rgb.png`, `NNNNNN_depth.png` (16-bit millimetres), `pose_data.yaml`
//! (per frame: `camera_to_world` as a quaternion `{w, x, y, z}` and a
//! translation `{x, y, z}`, and the two file names), `camera_info.yaml`
//! (ROS style: `image_width`, `image_height`, `camera_matrix.data` row-major 3×3).

use crate::error::{ImportError, Result};
use crate::yaml::{self, Marked};
use crate::{Frame, Log};
use don_geometry::camera::Pose;
use std::path::{Path, PathBuf};

pub const POSE_FILE: &str = "pose_data.yaml";
pub const CAMERA_FILE: &str = "camera_info.yaml";

/// `processed/images/` of a log folder (or the folder itself when it is that one).
pub fn images_dir(root: &Path) -> Result<PathBuf> {
    for dir in [root.join("processed/images"), root.to_path_buf()] {
        if dir.join(POSE_FILE).is_file() {
            return Ok(dir);
        }
    }
    Err(ImportError::file(&root.join("processed/images").join(POSE_FILE), "missing").fix("the authors' layout keeps pose_data.yaml and camera_info.yaml beside the images in processed/images/; for another layout declare layout = \"folder\""))
}

pub fn read(root: &Path) -> Result<Log> {
    let dir = images_dir(root)?;
    let camera_file = dir.join(CAMERA_FILE);
    let camera = crate::camera::read_camera_info(&camera_file)?;
    let pose_file = dir.join(POSE_FILE);
    let text = crate::read_text(&pose_file)?;
    let doc = yaml::parse(&text, &pose_file)?;
    let mut entries: Vec<(u64, &Marked, &Marked)> = Vec::new();
    for (k, v) in doc.entries(&pose_file)? {
        let key = k.str(&pose_file)?;
        let n = key.trim().parse::<u64>().map_err(|_| {
            ImportError::at(&pose_file, k.line, format!("frame key `{key}` is not a frame number"))
        })?;
        entries.push((n, k, v));
    }
    entries.sort_by_key(|e| e.0);
    if let Some(w) = entries.windows(2).find(|w| w[0].0 == w[1].0) {
        return Err(ImportError::at(
            &pose_file,
            w[1].1.line,
            format!("frame {} is listed twice (also line {})", w[1].0, w[0].1.line),
        ));
    }
    let mut frames = Vec::with_capacity(entries.len());
    for (n, k, v) in entries {
        let file_of = |key: &str, default: String| -> Result<PathBuf> {
            let name = match v.get(key) {
                Some(m) => m.str(&pose_file)?.to_string(),
                None => default,
            };
            let path = dir.join(&name);
            if !path.is_file() {
                return Err(ImportError::at(&pose_file, k.line, format!("frame {n}: its image {name} is missing from {}", dir.display()))
                    .fix("a frame listed in pose_data.yaml needs both its RGB and depth image; remove the entry or restore the file"));
            }
            Ok(path)
        };
        let rgb = file_of("rgb_image_filename", format!("{n:06}_rgb.png"))?;
        let depth = file_of("depth_image_filename", format!("{n:06}_depth.png"))?;
        let pose = read_pose(v.need("camera_to_world", &pose_file)?, &pose_file, n)?;
        frames.push(Frame { id: n.to_string(), rgb, depth, pose });
    }
    Ok(Log {
        root: root.to_path_buf(),
        camera,
        camera_file,
        depth_scale: don_dataset::scene::DEPTH_SCALE,
        frames,
    })
}

fn read_pose(m: &Marked, file: &Path, n: u64) -> Result<Pose> {
    let q = m.need("quaternion", file)?;
    let t = m.need("translation", file)?;
    let c = |node: &Marked, k: &str| node.need(k, file)?.f64(file);
    let rot = crate::rotation(c(q, "w")?, c(q, "x")?, c(q, "y")?, c(q, "z")?).map_err(|e| {
        ImportError::at(
            file,
            q.need("w", file).map_or(q.line, |w| w.line),
            format!("frame {n}: {e}"),
        )
        .fix("camera_to_world must be a rigid motion: a unit quaternion {w, x, y, z}")
    })?;
    Ok(Pose::from_parts(nalgebra::Translation3::new(c(t, "x")?, c(t, "y")?, c(t, "z")?), rot))
}
