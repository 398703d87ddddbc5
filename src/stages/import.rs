//! `import`: recorded RGBD logs into scene folders (docs/scene-format.md)
//! without gt/, so fuse, mask, downsample, sample and train run on a real
//! robot's data as on the simulator's. It stands for `collect` (fills its
//! input slots); kinds that read ground truth refuse it. Log `i` becomes
//! scene `scene_offset + i`. The logs' content enters the stage key, so a
//! log recorded again in place makes the stage stale. The work and every
//! check (file and line of each malformed input) are `don_import`'s.
//! Output: `scenes/NNNNNN/`, `summary.json` (per scene: its log, frames, images copied or converted).

use don::kind::{InputSlot, KindDef, ParamError, Params};
use don::vocab::{LogLayout, PoseFormat};

don::params! {
    pub struct ImportParams {
        /// Log folders, one per scene, absolute or relative to where `don` runs.
        pub logs: Vec<String> = Vec::new(),
        /// How the logs lie on disk: "authors" (pytorch-dense-correspondence's processed/images/ with pose_data.yaml and camera_info.yaml) or "folder" (the options below).
        pub layout: LogLayout = LogLayout::Authors,
        /// Index of the first scene.
        #[range(0, 1_000_000)]
        pub scene_offset: u64 = 0,
        /// What each log shows, by any name (the objects.json of every scene; sampling across scenes compares these lists).
        pub objects: Vec<String> = vec!["object".to_string()],
        /// Folder layout: RGB PNGs, relative to the log.
        pub rgb_dir: String = "rgb".to_string(),
        /// Folder layout: 16-bit depth PNGs with the RGB images' file names.
        pub depth_dir: String = "depth".to_string(),
        /// Folder layout: the poses file, one camera-to-world pose per line in file-name order.
        pub poses: String = "poses.txt".to_string(),
        /// Folder layout: its lines, "matrix" (16 or 12 numbers, row-major) or "tum" (timestamp tx ty tz qx qy qz qw).
        pub pose_format: PoseFormat = PoseFormat::Matrix,
        /// Folder layout: intrinsics, .json or .yaml ({width, height, fx, fy, cx, cy}, or K, or ROS camera_info).
        pub intrinsics: String = "intrinsics.json".to_string(),
        /// Folder layout: metres per depth unit (0.001 for millimetres); 0 = not declared, an error (the authors' layout is millimetres).
        #[range(0, 0.1)]
        pub depth_scale: f64 = 0.0,
    }
}

impl Params for ImportParams {
    fn validate(&self) -> Result<(), ParamError> {
        if self.logs.is_empty() || self.logs.iter().any(|l| l.is_empty()) {
            return Err(ParamError::on("logs", "name at least one log folder (and no empty name)"));
        }
        if self.layout == LogLayout::Folder && self.depth_scale <= 0.0 {
            return Err(ParamError::on("depth_scale", "unknown depth units: the folder layout needs depth_scale, metres per depth unit (0.001 for millimetres)"));
        }
        if self.objects.iter().any(|o| o.is_empty()) {
            return Err(ParamError::on("objects", "an object needs a name"));
        }
        Ok(())
    }
}

static INPUTS: [InputSlot; 0] = [];

fn sources(params: &serde_json::Value) -> Vec<std::path::PathBuf> {
    params["logs"].as_array().map(|l| l.iter().filter_map(|s| s.as_str()).map(std::path::PathBuf::from).collect()).unwrap_or_default()
}

pub fn kind() -> KindDef {
    let def = KindDef::new::<ImportParams>("import", 1, "Recorded RGBD logs (the authors' layout or a plain folder) as scene folders, without gt/; stands for collect.", &INPUTS)
        .standing_for("collect")
        .with_sources(sources);
    #[cfg(don_worker)]
    let def = def.with_run(run::run);
    def
}

#[cfg(don_worker)]
mod run {
    use super::ImportParams;
    use don::kind::StageCtx;
    use don_dataset::scene::names;
    use std::path::{Path, PathBuf};

    pub fn run(p: ImportParams, ctx: &mut StageCtx) -> anyhow::Result<()> {
        let folder = don_import::FolderLayout {
            rgb_dir: PathBuf::from(&p.rgb_dir),
            depth_dir: PathBuf::from(&p.depth_dir),
            poses: PathBuf::from(&p.poses),
            pose_format: p.pose_format,
            intrinsics: PathBuf::from(&p.intrinsics),
            depth_scale: p.depth_scale,
        };
        let pool = rayon::ThreadPoolBuilder::new().num_threads(ctx.threads()).build()?;
        let mut summary = serde_json::Map::new();
        for (i, log) in p.logs.iter().enumerate() {
            let index = p.scene_offset + i as u64;
            let read = pool.install(|| don_import::read_log(Path::new(log), p.layout, &folder)).map_err(|e| anyhow::anyhow!("{e}"))?;
            let scale_from = if p.layout == don::vocab::LogLayout::Authors { "the authors' millimetres" } else { "declared" };
            don_import::check_depth_units(&read, scale_from).map_err(|e| anyhow::anyhow!("{e}"))?;
            let s = pool.install(|| don_import::write_scene(&read, &ctx.out_dir().join(names::scene_dir(index)), &p.objects))?;
            println!("scene {index:06}: {} frames of {}×{} from {log} ({} images copied, {} converted)", s.frames, s.width, s.height, s.copied, s.converted);
            summary.insert(format!("{index:06}"), serde_json::json!({ "log": log, "summary": s }));
            ctx.progress().set(i as u64 + 1, p.logs.len() as u64, "logs");
        }
        std::fs::write(ctx.out_dir().join("summary.json"), serde_json::to_vec_pretty(&summary)?)?;
        Ok(())
    }
}
