//! A scene folder (with, when given, the fuse and mask artifacts' files of
//! the same scene) written in the authors' layout, so their code can train
//! on data made here: `processed/images/` (RGB, depth in mm,
//! `pose_data.yaml`, `camera_info.yaml`), `processed/rendered_images/`
//! (depth rendered from the reconstruction), `processed/image_masks/`.
//! [`crate::authors::read`] reads it back.

use anyhow::{Context, Result};
use don_dataset::scene::{Scene, names};
use std::fmt::Write as _;
use std::path::Path;

/// What [`export_scene`] wrote.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct Exported {
    pub frames: usize,
    pub rendered: bool,
    pub masks: bool,
}

/// Export scene `scene` (a scene folder) to the log folder `out`; `fused`
/// and `masks` are the same scene's folders in a fuse and a mask artifact.
pub fn export_scene(
    scene: &Path,
    fused: Option<&Path>,
    masks: Option<&Path>,
    out: &Path,
) -> Result<Exported> {
    let s = Scene::open(scene)?;
    let images = out.join("processed/images");
    std::fs::create_dir_all(&images)
        .with_context(|| format!("cannot create {}", images.display()))?;
    anyhow::ensure!(
        s.depth_scale == don_dataset::scene::DEPTH_SCALE,
        "{}: depth_scale {} (the authors' depth is millimetres)",
        scene.display(),
        s.depth_scale
    );
    let mut poses = String::new();
    for (i, p) in s.poses.iter().enumerate() {
        std::fs::copy(s.path(&names::rgb(i)), images.join(format!("{i:06}_rgb.png")))?;
        std::fs::copy(s.path(&names::depth(i)), images.join(format!("{i:06}_depth.png")))?;
        let (q, t) = (p.rotation.quaternion(), p.translation.vector);
        // `{:?}` of an f64 is its shortest round-trip form, so import reads the same pose back.
        writeln!(
            poses,
            "{i}:\n  camera_to_world:\n    quaternion:\n      w: {:?}\n      x: {:?}\n      y: {:?}\n      z: {:?}",
            q.w, q.i, q.j, q.k
        )?;
        writeln!(
            poses,
            "    translation:\n      x: {:?}\n      y: {:?}\n      z: {:?}",
            t.x, t.y, t.z
        )?;
        writeln!(
            poses,
            "  depth_image_filename: {i:06}_depth.png\n  rgb_image_filename: {i:06}_rgb.png\n  timestamp: {i}"
        )?;
    }
    std::fs::write(images.join(crate::authors::POSE_FILE), poses)?;
    let c = s.camera;
    let info = format!(
        "camera_matrix:\n  cols: 3\n  data: [{:?}, 0.0, {:?}, 0.0, {:?}, {:?}, 0.0, 0.0, 1.0]\n  rows: 3\ndistortion_model: plumb_bob\nimage_height: {}\nimage_width: {}\n",
        c.fx, c.cx, c.fy, c.cy, c.height, c.width
    );
    std::fs::write(images.join(crate::authors::CAMERA_FILE), info)?;
    let mut done = Exported { frames: s.frames(), ..Default::default() };
    let copy_all =
        |from: &Path, name: fn(usize) -> String, dir: &str, suffix: &str| -> Result<()> {
            let to = out.join("processed").join(dir);
            std::fs::create_dir_all(&to)?;
            for i in 0..s.frames() {
                let src = from.join(name(i));
                std::fs::copy(&src, to.join(format!("{i:06}_{suffix}.png")))
                    .with_context(|| format!("cannot copy {}", src.display()))?;
            }
            Ok(())
        };
    if let Some(f) = fused {
        copy_all(f, names::rendered_depth, "rendered_images", "depth")?;
        done.rendered = true;
    }
    if let Some(m) = masks {
        copy_all(m, names::mask, "image_masks", "mask")?;
        done.masks = true;
    }
    Ok(done)
}
