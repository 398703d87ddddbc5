//! A log's camera intrinsics as either layout states them: the authors'
//! ROS `camera_info.yaml`, a plain folder's JSON or YAML file (which may be a
//! `camera_info.yaml` too); every K checked the same way ([`intrinsics`]).

use crate::error::{ImportError, Result};
use crate::yaml::{self, Marked};
use don_geometry::camera::Intrinsics;
use std::path::Path;

/// ROS `camera_info.yaml`: `image_width`, `image_height`, `camera_matrix: {rows: 3, cols: 3, data: [fx, 0, cx, 0, fy, cy, 0, 0, 1]}`
/// (also read as a plain folder's intrinsics).
pub fn read_camera_info(path: &Path) -> Result<Intrinsics> {
    let text = crate::read_text(path)?;
    let doc = yaml::parse(&text, path)?;
    camera_from_yaml(&doc, path)
}

pub(crate) fn camera_from_yaml(doc: &Marked, path: &Path) -> Result<Intrinsics> {
    let w = doc.need("image_width", path)?.u32(path)?;
    let h = doc.need("image_height", path)?.u32(path)?;
    let k = doc.need("camera_matrix", path)?;
    let data = k.need("data", path)?;
    let v: Vec<f64> = data.seq(path)?.iter().map(|x| x.f64(path)).collect::<Result<_>>()?;
    if v.len() != 9 {
        return Err(ImportError::at(
            path,
            data.line,
            format!("camera_matrix.data has {} numbers, a 3×3 matrix has 9", v.len()),
        ));
    }
    intrinsics(w, h, [v[0], v[1], v[2], v[3], v[4], v[5], v[6], v[7], v[8]], path, data.line)
}

/// Intrinsics from JSON or YAML (by extension): `{width, height, fx, fy, cx, cy}`,
/// `{width, height, K: [[fx,0,cx],[0,fy,cy],[0,0,1]]}`, or ROS camera_info.
pub fn read_intrinsics(path: &Path) -> Result<Intrinsics> {
    let ext = path.extension().and_then(|e| e.to_str()).unwrap_or("").to_ascii_lowercase();
    let text = crate::read_text(path)?;
    match ext.as_str() {
        "json" => {
            let v: serde_json::Value = serde_json::from_str(&text)
                .map_err(|e| ImportError::at(path, e.line(), format!("not JSON: {e}")))?;
            let line_of = |key: &str| {
                text.lines().position(|l| l.contains(&format!("\"{key}\""))).map_or(1, |i| i + 1)
            };
            let num = |key: &str| -> Result<f64> {
                v.get(key).and_then(|x| x.as_f64()).ok_or_else(|| {
                    ImportError::at(path, line_of(key), format!("`{key}` must be a number"))
                })
            };
            let size = |key: &str| -> Result<u32> {
                let x = v.get(key).or_else(|| v.get(format!("image_{key}").as_str()));
                x.and_then(|x| x.as_u64()).and_then(|x| u32::try_from(x).ok()).ok_or_else(|| {
                    ImportError::at(
                        path,
                        line_of(key),
                        format!("`{key}` must be a whole number of pixels"),
                    )
                })
            };
            let (w, h) = (size("width")?, size("height")?);
            let k = if let Some(k) = v.get("K") {
                let flat: Vec<f64> = match k.as_array() {
                    Some(rows) => rows
                        .iter()
                        .flat_map(|r| r.as_array().cloned().unwrap_or_else(|| vec![r.clone()]))
                        .filter_map(|x| x.as_f64())
                        .collect(),
                    None => Vec::new(),
                };
                if flat.len() != 9 {
                    return Err(ImportError::at(
                        path,
                        line_of("K"),
                        "`K` must be a 3×3 matrix of numbers",
                    ));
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
                return camera_from_yaml(&doc, path);
            }
            let c = |k: &str| doc.need(k, path)?.f64(path);
            let k = [c("fx")?, 0.0, c("cx")?, 0.0, c("fy")?, c("cy")?, 0.0, 0.0, 1.0];
            intrinsics(
                doc.need("width", path)?.u32(path)?,
                doc.need("height", path)?.u32(path)?,
                k,
                path,
                doc.need("fx", path)?.line,
            )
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
        return bad(format!(
            "K = {k:?} is not [fx 0 cx; 0 fy cy; 0 0 1] (skew and projective terms are not modelled)"
        ));
    }
    if !(k[0] > 0.0 && k[4] > 0.0) {
        return bad(format!("focal lengths fx {} and fy {} must be > 0 pixels", k[0], k[4]));
    }
    if !((0.0..=w as f64).contains(&k[2]) && (0.0..=h as f64).contains(&k[5])) {
        return bad(format!("principal point ({}, {}) is outside the {w}×{h} image", k[2], k[5]));
    }
    Ok(Intrinsics::new(w, h, k[0], k[4], k[2], k[5]))
}
