//! `downsample`: keep a frame only if its camera pose differs from every kept
//! frame by at least `min_translation_m` or `min_rotation_deg` (paper App. B:
//! ~2100 → ~315 frames). Output: `scenes/NNNNNN/kept_frames.json` (frame
//! indices) and `summary.json`.

use don::kind::{InputSlot, KindDef, ParamError, Params};

don::params! {
    pub struct DownsampleParams {
        /// Least camera translation to every kept frame, metres (paper: 5 cm) ...
        pub min_translation_m: f64 = 0.05,
        /// ... or least rotation, degrees (paper: 10°).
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
    let def = KindDef::new::<DownsampleParams>("downsample", 1, "Keeps the frames whose camera poses differ enough from those kept.", &INPUTS);
    #[cfg(don_worker)]
    let def = def.with_run(run);
    def
}

#[cfg(don_worker)]
fn run(p: DownsampleParams, ctx: &mut don::kind::StageCtx) -> anyhow::Result<()> {
    let collect = ctx.input("collect")?;
    let mut summary = serde_json::Map::new();
    let thresholds = don_geometry::downsample::DownsampleParams { min_translation: p.min_translation_m, min_rotation_deg: p.min_rotation_deg };
    for name in collect.list("scenes")? {
        let poses = don_dataset::scene::read_poses(&collect.path(format!("scenes/{name}/poses.json"))?)?;
        let kept = don_geometry::downsample::downsample_poses(&poses, &thresholds);
        let dir = ctx.out_dir().join(format!("scenes/{name}"));
        std::fs::create_dir_all(&dir)?;
        std::fs::write(dir.join(don_dataset::scene::names::KEPT_FRAMES), serde_json::to_vec(&kept)?)?;
        println!("scene {name}: kept {} of {} frames", kept.len(), poses.len());
        summary.insert(name, serde_json::json!({ "frames": poses.len(), "kept": kept.len() }));
    }
    std::fs::write(ctx.out_dir().join("summary.json"), serde_json::to_vec_pretty(&summary)?)?;
    Ok(())
}
