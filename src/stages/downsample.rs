//! `downsample`: keep a frame only if its camera pose differs from every kept
//! frame by at least `min_translation_m` or `min_rotation_deg` (paper App. B:
//! ~2100 → ~315 frames). Output: `scenes/NNNNNN/kept_frames.json` (frame
//! indices) and `summary.json`.

use don::kind::{InputSlot, KindDef, Output, ParamError, Params};

don::params! {
    pub struct DownsampleParams {
        /// Least camera translation to every kept frame, metres (paper: 5 cm) ...
        #[range(0, 2)]
        pub min_translation_m: f64 = 0.05,
        /// ... or least rotation, degrees (paper: 10°).
        #[range(0, 180)]
        pub min_rotation_deg: f64 = 10.0,
    }
}

impl Params for DownsampleParams {
    fn validate(&self) -> Result<(), ParamError> {
        if self.min_translation_m < 0.0 || self.min_rotation_deg < 0.0 {
            return Err(ParamError::on("min_translation_m", "thresholds must be ≥ 0"));
        }
        Ok(())
    }
}

static INPUTS: [InputSlot; 1] = [InputSlot::one("collect", "the scans (their recorded poses)")];

pub fn kind() -> KindDef {
    let def = KindDef::new::<DownsampleParams>(
        "downsample",
        1,
        "Keeps the frames whose camera poses differ enough from those kept.",
        &INPUTS,
    )
    .with_outputs(&[Output::Summary]);
    #[cfg(don_worker)]
    let def = def.with_run(run::run);
    def
}

#[cfg(don_worker)]
mod run {
    use super::DownsampleParams;
    use don::kind::StageCtx;
    use don_dataset::scene::{names, read_poses};
    use don_geometry::downsample::downsample_poses;

    pub fn run(p: DownsampleParams, ctx: &mut StageCtx) -> anyhow::Result<()> {
        let collect = ctx.input("collect")?;
        let mut summary = serde_json::Map::new();
        let thresholds = don_geometry::downsample::DownsampleParams {
            min_translation: p.min_translation_m,
            min_rotation_deg: p.min_rotation_deg,
        };
        for index in super::super::scene_indices(collect)? {
            let rel = names::scene_dir(index);
            let poses = read_poses(&collect.path(format!("{rel}/poses.json"))?)?;
            let kept = downsample_poses(&poses, &thresholds);
            let dir = ctx.out_dir().join(&rel);
            std::fs::create_dir_all(&dir)?;
            std::fs::write(dir.join(names::KEPT_FRAMES), serde_json::to_vec(&kept)?)?;
            println!("scene {index:06}: kept {} of {} frames", kept.len(), poses.len());
            summary.insert(
                format!("{index:06}"),
                serde_json::json!({ "frames": poses.len(), "kept": kept.len() }),
            );
        }
        std::fs::write(ctx.out_dir().join("summary.json"), serde_json::to_vec_pretty(&summary)?)?;
        Ok(())
    }
}
