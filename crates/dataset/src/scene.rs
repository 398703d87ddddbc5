//! A scene folder: `camera.json`, `poses.json`, `objects.json`, `images/`.
//! See docs/scene-format.md. Nothing here opens `gt/`.

use anyhow::{Context, Result};
use don_geometry::camera::{Intrinsics, Pose, pose_from_rows};
use don_geometry::image::{DepthImage, Image, MaskImage, read_depth_png, read_mask_png};
use serde::{Deserialize, Serialize};
use std::path::{Path, PathBuf};

/// Sensor depth PNGs are millimetres.
pub const DEPTH_SCALE: f64 = 0.001;

pub use don_geometry::image::RgbImage;

/// File names inside a scene folder, relative to it.
pub mod names {
    /// The folder of scene folders inside an artifact.
    pub const SCENES: &str = "scenes";
    /// A scene's recorded frames: RGB and depth.
    pub const IMAGES: &str = "images";
    /// Depth rendered from the reconstruction (fuse), per frame.
    pub const RENDERED_IMAGES: &str = "rendered_images";
    /// Object masks from the reconstruction (mask), per frame.
    pub const IMAGE_MASKS: &str = "image_masks";
    /// How a mask's file name ends.
    pub const MASK_SUFFIX: &str = "_mask.png";
    pub fn rgb(frame: usize) -> String {
        format!("{IMAGES}/{frame:06}_rgb.png")
    }
    pub fn depth(frame: usize) -> String {
        format!("{IMAGES}/{frame:06}_depth.png")
    }
    pub fn rendered_depth(frame: usize) -> String {
        format!("{RENDERED_IMAGES}/{frame:06}_depth.png")
    }
    /// 0 background, ids from 1.
    pub fn mask(frame: usize) -> String {
        format!("{IMAGE_MASKS}/{frame:06}{MASK_SUFFIX}")
    }
    /// Frames downsample kept (a JSON array of frame indices).
    pub const KEPT_FRAMES: &str = "kept_frames.json";
    /// The folder of scene `index` inside an artifact.
    pub fn scene_dir(index: u64) -> String {
        format!("{SCENES}/{index:06}")
    }
}

/// A scene's `camera.json`: the camera's intrinsics and the depth PNGs' units.
#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct CameraFile {
    #[serde(flatten)]
    pub intrinsics: Intrinsics,
    /// Metres per unit of the depth PNGs.
    #[serde(default = "default_scale")]
    pub depth_scale: f64,
}

fn default_scale() -> f64 {
    DEPTH_SCALE
}

#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct PoseEntry {
    pub index: usize,
    pub camera_to_world: [[f64; 4]; 4],
}

#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct PosesFile {
    pub frames: Vec<PoseEntry>,
}

#[derive(Debug, Clone, Serialize, Deserialize, PartialEq)]
pub struct ObjectEntry {
    pub id: u32,
    pub name: String,
    #[serde(default)]
    pub class: String,
}

/// What a scene folder says about itself.
#[derive(Debug, Clone)]
pub struct Scene {
    pub root: PathBuf,
    pub camera: Intrinsics,
    pub depth_scale: f64,
    /// camera_to_world of frame i, as the robot recorded it.
    pub poses: Vec<Pose>,
    pub objects: Vec<ObjectEntry>,
}

pub fn read_json<T: for<'de> Deserialize<'de>>(path: &Path) -> Result<T> {
    let bytes = std::fs::read(path).with_context(|| format!("cannot read {}", path.display()))?;
    serde_json::from_slice(&bytes)
        .with_context(|| format!("{} is not as docs/scene-format.md says", path.display()))
}

/// Poses of a poses.json, in frame order (indices must be 0..n).
pub fn read_poses(path: &Path) -> Result<Vec<Pose>> {
    let file: PosesFile = read_json(path)?;
    let mut poses = Vec::with_capacity(file.frames.len());
    for (i, f) in file.frames.iter().enumerate() {
        anyhow::ensure!(
            f.index == i,
            "{}: frame {} is listed as index {}",
            path.display(),
            i,
            f.index
        );
        poses.push(
            pose_from_rows(&f.camera_to_world)
                .map_err(|e| anyhow::anyhow!("{}: frame {i}: {e}", path.display()))?,
        );
    }
    Ok(poses)
}

impl Scene {
    pub fn open(root: impl Into<PathBuf>) -> Result<Scene> {
        let root = root.into();
        let cam: CameraFile = read_json(&root.join("camera.json"))?;
        let poses = read_poses(&root.join("poses.json"))?;
        let objects: Vec<ObjectEntry> = read_json(&root.join("objects.json"))?;
        Ok(Scene { camera: cam.intrinsics, depth_scale: cam.depth_scale, poses, objects, root })
    }

    pub fn frames(&self) -> usize {
        self.poses.len()
    }

    pub fn path(&self, rel: &str) -> PathBuf {
        self.root.join(rel)
    }

    /// Raw sensor depth of a frame, metres (0 = missing).
    pub fn depth(&self, frame: usize) -> Result<DepthImage> {
        let p = self.path(&names::depth(frame));
        read_depth_png(&p, self.depth_scale).map_err(|e| anyhow::anyhow!("{}: {e}", p.display()))
    }

    pub fn rgb(&self, frame: usize) -> Result<RgbImage> {
        read_rgb_png(&self.path(&names::rgb(frame)))
    }
}

/// A depth PNG written by fuse (millimetres, as sensor depth).
pub fn read_rendered_depth(scene_dir: &Path, frame: usize) -> Result<DepthImage> {
    let p = scene_dir.join(names::rendered_depth(frame));
    read_depth_png(&p, DEPTH_SCALE).map_err(|e| anyhow::anyhow!("{}: {e}", p.display()))
}

/// A mask PNG written by mask.
pub fn read_mask(scene_dir: &Path, frame: usize) -> Result<MaskImage> {
    let p = scene_dir.join(names::mask(frame));
    read_mask_png(&p).map_err(|e| anyhow::anyhow!("{}: {e}", p.display()))
}

/// An 8-bit RGB (or RGBA, alpha dropped) PNG.
pub fn read_rgb_png(path: &Path) -> Result<RgbImage> {
    let file =
        std::fs::File::open(path).with_context(|| format!("cannot open {}", path.display()))?;
    let mut decoder = png::Decoder::new(std::io::BufReader::new(file));
    decoder.set_transformations(png::Transformations::EXPAND | png::Transformations::STRIP_16);
    let mut reader =
        decoder.read_info().with_context(|| format!("{} is not a PNG", path.display()))?;
    let mut buf = vec![0; reader.output_buffer_size().context("PNG too large")?];
    let info = reader.next_frame(&mut buf)?;
    let (w, h) = (info.width, info.height);
    let channels = match info.color_type {
        png::ColorType::Rgb => 3,
        png::ColorType::Rgba => 4,
        png::ColorType::Grayscale => 1,
        png::ColorType::GrayscaleAlpha => 2,
        png::ColorType::Indexed => anyhow::bail!("{}: indexed PNG after expansion", path.display()),
    };
    let data = buf[..info.buffer_size()]
        .chunks_exact(channels)
        .map(|c| if channels >= 3 { [c[0], c[1], c[2]] } else { [c[0], c[0], c[0]] })
        .collect();
    Ok(Image { width: w, height: h, data })
}

/// Write an 8-bit RGB PNG.
pub fn write_rgb_png(path: &Path, img: &RgbImage) -> Result<()> {
    let file =
        std::fs::File::create(path).with_context(|| format!("cannot create {}", path.display()))?;
    let mut enc = png::Encoder::new(std::io::BufWriter::new(file), img.width, img.height);
    enc.set_color(png::ColorType::Rgb);
    enc.set_depth(png::BitDepth::Eight);
    let mut w = enc.write_header()?;
    let bytes: Vec<u8> = img.data.iter().flatten().copied().collect();
    w.write_image_data(&bytes)?;
    Ok(())
}
