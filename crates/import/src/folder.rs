//! A plain folder log: RGB PNGs in one folder and 16-bit depth PNGs with the
//! same file names in another, frames in file-name order; a poses file with
//! one camera-to-world pose per frame, in the same order (`#` comments and
//! blank lines skipped): 16 or 12 numbers (row-major 4×4 or its top 3×4),
//! or TUM RGB-D's `timestamp tx ty tz qx qy qz qw`; intrinsics in JSON or
//! YAML; the depth scale declared.

use crate::error::{ImportError, Result};
use crate::{FolderLayout, Frame, Log, yaml};
use don_geometry::camera::{Intrinsics, Pose, pose_from_rows};
use don_vocab::PoseFormat;
use std::path::{Path, PathBuf};

pub fn read(root: &Path, layout: &FolderLayout) -> Result<Log> {
    if !(layout.depth_scale > 0.0) {
        return Err(ImportError::file(root, "unknown depth units: the folder layout needs depth_scale declared")
            .fix("set depth_scale to metres per depth unit: 0.001 for millimetres (most sensors' 16-bit PNGs), 0.0001 for 0.1 mm"));
    }
    let camera_file = root.join(&layout.intrinsics);
    let camera = read_intrinsics(&camera_file)?;
    let (rgb_dir, depth_dir) = (root.join(&layout.rgb_dir), root.join(&layout.depth_dir));
    let rgb = pngs(&rgb_dir)?;
    let depth = pngs(&depth_dir)?;
    let unmatched = |a: &[String], a_dir: &Path, b: &[String], b_dir: &Path| -> Result<()> {
        match a.iter().find(|n| b.binary_search(n).is_err()) {
            Some(name) => Err(ImportError::file(&a_dir.join(name), format!("missing frame: {} has no {name}", b_dir.display())).fix("every frame needs an RGB and a depth image with the same file name")),
            None => Ok(()),
        }
    };
    unmatched(&rgb, &rgb_dir, &depth, &depth_dir)?;
    unmatched(&depth, &depth_dir, &rgb, &rgb_dir)?;
    let poses_file = root.join(&layout.poses);
    let poses = read_poses(&poses_file, layout.pose_format)?;
    if poses.len() != rgb.len() {
        let last = poses.last().map_or(0, |p| p.0);
        return Err(ImportError::at(&poses_file, last.max(1), format!("missing frames: {} poses, {} has {} frames", poses.len(), rgb_dir.display(), rgb.len()))
            .fix("one pose per frame, in the images' file-name order"));
    }
    let frames = rgb.iter().zip(poses).map(|(n, (_, pose))| Frame { id: n.strip_suffix(".png").or_else(|| n.strip_suffix(".PNG")).unwrap_or(n).to_string(), rgb: rgb_dir.join(n), depth: depth_dir.join(n), pose }).collect();
    Ok(Log { root: root.to_path_buf(), camera, camera_file, depth_scale: layout.depth_scale, frames })
}

/// The PNG file names of a folder, sorted.
fn pngs(dir: &Path) -> Result<Vec<String>> {
    let rd = std::fs::read_dir(dir).map_err(|e| ImportError::file(dir, format!("cannot list: {e}")).fix("name the image folders with rgb_dir and depth_dir, relative to the log"))?;
    let mut names: Vec<String> = rd.filter_map(|e| e.ok()).map(|e| e.file_name().to_string_lossy().into_owned()).filter(|n| n.to_ascii_lowercase().ends_with(".png")).collect();
    names.sort();
    if names.is_empty() {
        return Err(ImportError::file(dir, "holds no .png image"));
    }
    Ok(names)
}

/// (line, pose) per frame.
pub fn read_poses(path: &Path, format: PoseFormat) -> Result<Vec<(usize, Pose)>> {
    let text = crate::authors::read_text(path)?;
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
            .map(|s| s.parse::<f64>().ok().filter(|x| x.is_finite()).ok_or_else(|| ImportError::at(path, n, format!("`{s}` is not a finite number"))))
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
                    return Err(ImportError::at(path, n, format!("{} numbers; a TUM line has 8: timestamp tx ty tz qx qy qz qw", v.len())).fix("for matrix lines declare pose_format = \"matrix\""));
                }
                let rot = crate::rotation(v[7], v[4], v[5], v[6]).map_err(|e| ImportError::at(path, n, e).fix("TUM's quaternion is qx qy qz qw, unit length"))?;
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

/// Intrinsics from JSON or YAML (by extension): `{width, height, fx, fy, cx, cy}`,
/// `{width, height, K: [[fx,0,cx],[0,fy,cy],[0,0,1]]}`, or ROS camera_info.
pub fn read_intrinsics(path: &Path) -> Result<Intrinsics> {
    let ext = path.extension().and_then(|e| e.to_str()).unwrap_or("").to_ascii_lowercase();
    let text = crate::authors::read_text(path)?;
    match ext.as_str() {
        "json" => {
            let v: serde_json::Value = serde_json::from_str(&text).map_err(|e| ImportError::at(path, e.line(), format!("not JSON: {e}")))?;
            let line_of = |key: &str| text.lines().position(|l| l.contains(&format!("\"{key}\""))).map_or(1, |i| i + 1);
            let num = |key: &str| -> Result<f64> {
                v.get(key).and_then(|x| x.as_f64()).ok_or_else(|| ImportError::at(path, line_of(key), format!("`{key}` must be a number")))
            };
            let size = |key: &str| -> Result<u32> {
                let x = v.get(key).or_else(|| v.get(format!("image_{key}").as_str()));
                x.and_then(|x| x.as_u64()).and_then(|x| u32::try_from(x).ok()).ok_or_else(|| ImportError::at(path, line_of(key), format!("`{key}` must be a whole number of pixels")))
            };
            let (w, h) = (size("width")?, size("height")?);
            let k = if let Some(k) = v.get("K") {
                let flat: Vec<f64> = match k.as_array() {
                    Some(rows) => rows.iter().flat_map(|r| r.as_array().cloned().unwrap_or_else(|| vec![r.clone()])).filter_map(|x| x.as_f64()).collect(),
                    None => Vec::new(),
                };
                if flat.len() != 9 {
                    return Err(ImportError::at(path, line_of("K"), "`K` must be a 3×3 matrix of numbers"));
                }
                std::array::from_fn(|i| flat[i])
            } else {
                [num("fx")?, 0.0, num("cx")?, 0.0, num("fy")?, num("cy")?, 0.0, 0.0, 1.0]
            };
            intrinsics(w, h, k, path, line_of(if v.get("K").is_some() { "K" } else { "fx" }))
        }
        "yaml" | "yml" => {
            let doc = yaml::parse(&text, path)?;
            if doc.get("camera_matrix").is_some() {
                return crate::authors::camera_from_yaml(&doc, path);
            }
            let c = |k: &str| doc.need(k, path)?.f64(path);
            let k = [c("fx")?, 0.0, c("cx")?, 0.0, c("fy")?, c("cy")?, 0.0, 0.0, 1.0];
            intrinsics(doc.need("width", path)?.u32(path)?, doc.need("height", path)?.u32(path)?, k, path, doc.need("fx", path)?.line)
        }
        _ => Err(ImportError::file(path, "intrinsics must be a .json or .yaml file")),
    }
}

/// A pinhole camera from a row-major K: no skew, last row [0 0 1], positive
/// focal lengths, the principal point inside the image.
pub fn intrinsics(w: u32, h: u32, k: [f64; 9], path: &Path, line: usize) -> Result<Intrinsics> {
    let bad = |what: String| Err(ImportError::at(path, line, what));
    if w == 0 || h == 0 {
        return bad(format!("image size {w}×{h}"));
    }
    if k[1] != 0.0 || k[3] != 0.0 || k[6] != 0.0 || k[7] != 0.0 || k[8] != 1.0 {
        return bad(format!("K = {k:?} is not [fx 0 cx; 0 fy cy; 0 0 1] (skew and projective terms are not modelled)"));
    }
    if !(k[0] > 0.0 && k[4] > 0.0) {
        return bad(format!("focal lengths fx {} and fy {} must be > 0 pixels", k[0], k[4]));
    }
    if !((0.0..=w as f64).contains(&k[2]) && (0.0..=h as f64).contains(&k[5])) {
        return bad(format!("principal point ({}, {}) is outside the {w}×{h} image", k[2], k[5]));
    }
    Ok(Intrinsics::new(w, h, k[0], k[4], k[2], k[5]))
}

/// The default places of a folder log's parts.
impl Default for FolderLayout {
    fn default() -> Self {
        FolderLayout { rgb_dir: PathBuf::from("rgb"), depth_dir: PathBuf::from("depth"), poses: PathBuf::from("poses.txt"), pose_format: PoseFormat::Matrix, intrinsics: PathBuf::from("intrinsics.json"), depth_scale: 0.0 }
    }
}
