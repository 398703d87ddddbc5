//! `import`: recorded RGBD logs into scene folders (docs/scene-format.md)
//! without gt/, so fuse, mask, downsample, sample and train run on a real
//! robot's data as on the simulator's. It stands for `collect` (fills its
//! input slots); kinds that read ground truth refuse it. Log `i` becomes
//! scene `scene_offset + i`. The logs' content enters the stage key, so a
//! log recorded again in place makes the stage stale. The work and every
//! check (file and line of each malformed input) are `don_import`'s.
//! Before writing, the depth of frames spread over each log is checked
//! against what a tabletop scan shows (`don_import::check_table`): its units
//! (the median reading, and the cameras' height above the one table plane
//! the frames share) and the world's up axis (that plane's normal); a log
//! that fails is refused (exit 2) saying which to check.
//! Output: `scenes/NNNNNN/` (with `source_frames.json`: the log's own frame
//! ids), `sheets/NNNNNN.png` (a contact sheet of the surveyed frames),
//! `summary.json` (per scene: its log, frames, images copied or converted,
//! the survey: table plane, camera heights, blank frames).

use don::kind::{InputSlot, KindDef, Output, ParamError, Params};
use don::vocab::{LogLayout, PoseFormat};

don::params! {
    pub struct ImportParams {
        /// Log folders, one per scene, absolute or relative to where `don` runs (the working directory, not the pipeline file's folder).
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
        /// Metres per depth unit (0.001 for millimetres). Folder layout: 0 = not declared, an error. Authors' layout: 0 = their millimetres; declare it for a log written in other units.
        #[range(0, 0.1)]
        pub depth_scale: f64 = 0.0,
        /// The cameras stand this high above the table plane their depth shows, metres [low, high]: outside it the depth units are wrong (centimetres read as millimetres put a camera 60 cm above the table 6 cm above it).
        #[range(0.01, 20)]
        pub camera_height_m: [f64; 2] = [0.12, 3.0],
        /// The table plane's normal (toward the cameras) lies within this of the world's +z, degrees (fuse's box and mask's table fit assume z up; 180: not checked).
        #[range(0, 180)]
        pub max_up_tilt_deg: f64 = 20.0,
        /// Check each log's depth as a tabletop scan's (one table plane most surveyed frames see, the cameras camera_height_m above it, its normal within max_up_tilt_deg of +z); false: only the median depth (5 cm – 20 m).
        pub check_table: bool = true,
    }
}

impl Params for ImportParams {
    fn validate(&self) -> Result<(), ParamError> {
        if self.logs.is_empty() || self.logs.iter().any(|l| l.is_empty()) {
            return Err(ParamError::on("logs", "name at least one log folder (and no empty name)"));
        }
        if self.layout == LogLayout::Folder && self.depth_scale <= 0.0 {
            return Err(ParamError::on(
                "depth_scale",
                "unknown depth units: the folder layout needs depth_scale, metres per depth unit (0.001 for millimetres)",
            ));
        }
        if self.camera_height_m[0] >= self.camera_height_m[1] {
            return Err(ParamError::on("camera_height_m", "[low, high] with low below high"));
        }
        if self.objects.iter().any(|o| o.is_empty()) {
            return Err(ParamError::on("objects", "an object needs a name"));
        }
        Ok(())
    }
}

static INPUTS: [InputSlot; 0] = [];

fn sources(params: &serde_json::Value) -> Vec<std::path::PathBuf> {
    params["logs"]
        .as_array()
        .map(|l| l.iter().filter_map(|s| s.as_str()).map(std::path::PathBuf::from).collect())
        .unwrap_or_default()
}

pub fn kind() -> KindDef {
    let def = KindDef::new::<ImportParams>("import", 2, "Recorded RGBD logs (the authors' layout or a plain folder) as scene folders, without gt/; stands for collect.", &INPUTS)
        .standing_for("collect")
        .with_sources(sources).with_outputs(&[Output::Scenes, Output::Sheets, Output::Summary]);
    #[cfg(don_worker)]
    let def = def.with_run(run::run);
    def
}

#[cfg(don_worker)]
mod run {
    use super::ImportParams;
    use don::kind::{StageCtx, bad_input};
    use don::vocab::LogLayout;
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
        let expect = don_import::Expect {
            camera_height_m: p.camera_height_m,
            max_tilt_deg: p.max_up_tilt_deg,
        };
        let pool = rayon::ThreadPoolBuilder::new().num_threads(ctx.threads()).build()?;
        let mut summary = serde_json::Map::new();
        for (i, log) in p.logs.iter().enumerate() {
            let index = p.scene_offset + i as u64;
            // Every refusal here is the log's or the declaration's: exit 2.
            let refused = |e: don_import::ImportError| bad_input(e.to_string());
            let read = pool
                .install(|| don_import::read_log(Path::new(log), p.layout, &folder))
                .map_err(refused)?;
            let scale_from = if p.layout == LogLayout::Authors && p.depth_scale == 0.0 {
                "the authors' millimetres"
            } else {
                "declared"
            };
            let survey = pool.install(|| don_import::survey_log(&read)).map_err(refused)?;
            don_import::check_depth_units(&read, &survey, scale_from).map_err(refused)?;
            if p.check_table {
                don_import::check_table(&read, &survey, scale_from, &expect).map_err(refused)?;
            }
            let s = pool.install(|| {
                don_import::write_scene(
                    &read,
                    &ctx.out_dir().join(names::scene_dir(index)),
                    &p.objects,
                )
            })?;
            std::fs::create_dir_all(ctx.out_dir().join("sheets"))?;
            don_import::sheet::survey_sheet(
                &read,
                &survey,
                &format!("scene {index:06} from {log}"),
            )?
            .save(&ctx.out_dir().join(format!("sheets/{index:06}.png")))?;
            let blank: Vec<&str> = survey
                .frames
                .iter()
                .filter(|f| f.readings == 0)
                .map(|f| read.frames[f.frame].id.as_str())
                .collect();
            let table = survey.table.as_ref().map_or("no table plane".into(), |t| {
                format!(
                    "table plane at z = {:.3} m, {:.1}° from level, cameras {:.3} m above it",
                    t.z_m, t.tilt_deg, t.camera_height_m
                )
            });
            println!(
                "scene {index:06}: {} frames of {}×{} from {log} ({} images copied, {} converted); {table}; {} of {} surveyed frames blank",
                s.frames,
                s.width,
                s.height,
                s.copied,
                s.converted,
                blank.len(),
                survey.frames.len()
            );
            summary.insert(format!("{index:06}"), serde_json::json!({ "log": log, "summary": s, "survey": survey, "blank_frames": blank }));
            ctx.progress().set(i as u64 + 1, p.logs.len() as u64, "logs");
        }
        std::fs::write(ctx.out_dir().join("summary.json"), serde_json::to_vec_pretty(&summary)?)?;
        Ok(())
    }
}
