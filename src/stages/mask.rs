//! `mask`: object masks from the reconstruction alone (paper §3.2, "object
//! masking via 3D change detection"), never from gt/: the table plane is fit
//! robustly to the reconstruction, what stands above it within the table's
//! bounds is split into connected components (one id per object), and the
//! labelled reconstruction is ray cast into every frame, so occlusion is
//! respected. Output per scene: `image_masks/NNNNNN_mask.png` (0 background,
//! ids from 1) and `segmentation.json`; `report.json` gives the IoU of each
//! frame's mask with the simulator's segmentation. A reconstruction with no
//! table plane, nothing above it, or masks that cover almost nothing is
//! refused (exit 2) with what the scan's depth says (see `fuse`).

use don::kind::{InputSlot, KindDef, Output, ParamError, Params};

don::params! {
    pub struct MaskParams {
        /// Reconstruction this far above the table plane starts an object, metres.
        #[range(0, 0.5)]
        pub min_height: f64 = don_geometry::mask::MaskParams::DEFAULT.min_height,
        /// Reconstruction inside the surface at least this far above the table joins an object it touches, metres (an object's flat parts, lower than min_height; the voxels just above the table are in front of it). ≥ min_height: seeds only.
        #[range(0, 0.5)]
        pub grow_min_height: f64 = don_geometry::mask::MaskParams::DEFAULT.grow_min_height,
        /// Nothing higher than this above the table counts, metres.
        #[range(0.01, 2)]
        pub max_height: f64 = don_geometry::mask::MaskParams::DEFAULT.max_height,
        /// Rendered surface lower than this above the plane is table, metres (below 4 mm the reconstruction's skirt at objects' feet is counted as object).
        #[range(0, 0.1)]
        pub render_min_height: f64 = don_geometry::mask::MaskParams::DEFAULT.render_min_height,
        /// Components smaller than this many voxels are dropped (specks).
        #[range(0, 1_000_000)]
        pub min_component_voxels: u64 = don_geometry::mask::MaskParams::DEFAULT.min_component_voxels as u64,
    }
}

impl Params for MaskParams {
    fn validate(&self) -> Result<(), ParamError> {
        if !(self.max_height > self.min_height) {
            return Err(ParamError::on("max_height", "must exceed min_height"));
        }
        Ok(())
    }
}

static INPUTS: [InputSlot; 2] = [
    InputSlot::one("collect", "the scans (intrinsics, poses)"),
    InputSlot::one("fuse", "the reconstructions"),
];

pub fn kind() -> KindDef {
    let def = KindDef::new::<MaskParams>("mask", 5, "Object masks from the reconstruction: above the table plane, split into objects, rendered into every frame.", &INPUTS).with_outputs(&[Output::Masks]);
    #[cfg(don_worker)]
    let def = def.with_run(run::run).with_report(run::report);
    def
}

#[cfg(don_worker)]
mod run {
    use super::super::fuse::run::depth_says;
    use super::MaskParams;
    use don::kind::bad_input;
    use don::kind::{ReportCtx, StageCtx};
    use don_dataset::scene::{Scene, names, read_mask};
    use don_dataset::truth::SceneTruth;
    use don_geometry::GeometryError;
    use don_geometry::image::write_mask_png;
    use don_geometry::mask::{render_mask, segment_objects};
    use don_geometry::quality::{error_stats, mask_iou};
    use don_geometry::raycast::RaycastParams;
    use don_geometry::tsdf::TsdfVolume;

    /// Masks covering less than this share of all pixels are refused (0.1%: a 320×240 frame's 77 pixels).
    const MIN_MASK_SHARE: f64 = 0.001;

    pub fn run(p: MaskParams, ctx: &mut StageCtx) -> anyhow::Result<()> {
        let (collect, fuse) = (ctx.input("collect")?, ctx.input("fuse")?);
        let scenes = super::super::scene_indices(collect)?;
        let pool = rayon::ThreadPoolBuilder::new().num_threads(ctx.threads()).build()?;
        let params = don_geometry::mask::MaskParams {
            min_height: p.min_height,
            grow_min_height: p.grow_min_height,
            max_height: p.max_height,
            render_min_height: p.render_min_height,
            min_component_voxels: p.min_component_voxels as usize,
            ..don_geometry::mask::MaskParams::DEFAULT
        };
        let total: usize = scenes
            .iter()
            .map(|&s| {
                collect.path(names::scene_dir(s)).and_then(Scene::open).map_or(0, |x| x.frames())
            })
            .sum();
        let mut done = 0u64;
        for &index in &scenes {
            let rel = names::scene_dir(index);
            let scene = Scene::open(collect.path(&rel)?)?;
            let vol = TsdfVolume::load(fuse.path(format!("{rel}/tsdf.bin"))?)?;
            let out = ctx.out_dir().join(&rel);
            std::fs::create_dir_all(out.join("image_masks"))?;
            let box_ = vol.workspace();
            let says =
                || depth_says(&scene, box_.min, box_.max, RaycastParams::default().max_depth);
            let seg = match pool.install(|| segment_objects(&vol, &params)) {
                Ok(s) => s,
                Err(e @ GeometryError::NoPlane(_)) => {
                    return Err(bad_input(format!("scene {index:06}: {e}: {}", says()?)));
                }
                Err(e) => return Err(e.into()),
            };
            if seg.components.is_empty() {
                let t = &seg.table;
                let what = format!(
                    "scene {index:06}: nothing stands {} m above the table plane (fit to {} points, {:.0}° from level) inside the box",
                    p.min_height,
                    t.inliers,
                    t.plane.normal.z.clamp(-1.0, 1.0).acos().to_degrees()
                );
                return Err(bad_input(format!("{what}: {}; or lower min_height", says()?)));
            }
            let ray = RaycastParams::default();
            let object_px = pool.install(|| -> anyhow::Result<usize> {
                let mut n = 0;
                for (i, pose) in scene.poses.iter().enumerate() {
                    let m = render_mask(&vol, &seg, &scene.camera, pose, &ray);
                    n += m.data.iter().filter(|&&v| v > 0).count();
                    write_mask_png(out.join(names::mask(i)), &m)?;
                    done += 1;
                    ctx.progress().set(done, total as u64, "rendering masks");
                }
                Ok(n)
            })?;
            // An object a tabletop camera is aimed at covers percents of its frames; a speck is a wrong world.
            let share =
                object_px as f64 / (scene.frames().max(1) * scene.camera.pixel_count()) as f64;
            if share < MIN_MASK_SHARE {
                let what = format!(
                    "scene {index:06}: the masks of {} object(s) cover {:.3}% of the pixels of {} frames",
                    seg.components.len(),
                    100.0 * share,
                    scene.frames()
                );
                return Err(bad_input(format!("{what}: {}", says()?)));
            }
            let info = serde_json::json!({ "table": { "inliers": seg.table.inliers, "rms_m": seg.table.rms }, "table_bounds": seg.table_bounds, "components": seg.components });
            std::fs::write(out.join("segmentation.json"), serde_json::to_vec_pretty(&info)?)?;
            println!("scene {index:06}: {} object(s) above the table", seg.components.len());
        }
        Ok(())
    }

    /// Foreground IoU of every frame's mask with the simulator's segmentation.
    pub fn report(_: MaskParams, ctx: &ReportCtx) -> anyhow::Result<serde_json::Value> {
        let collect = ctx.input("collect")?;
        let mut scenes = serde_json::Map::new();
        let mut all = Vec::new();
        for index in super::super::scene_indices(collect)? {
            let rel = names::scene_dir(index);
            let scene = Scene::open(collect.path(&rel)?)?;
            let truth = SceneTruth::open(&collect.path(format!("{rel}/gt"))?, scene.camera)?;
            let out = ctx.output.join(&rel);
            let mut ious = Vec::new();
            for i in 0..scene.frames() {
                if let Some(iou) = mask_iou(&read_mask(&out, i)?, &truth.frame(i)?.object) {
                    ious.push(iou);
                }
            }
            scenes.insert(format!("{index:06}"), serde_json::json!({ "mask_iou": error_stats(ious.iter().copied()), "per_frame": ious }));
            all.extend(ious);
        }
        Ok(serde_json::json!({ "mask_iou": error_stats(all), "scenes": scenes }))
    }
}
