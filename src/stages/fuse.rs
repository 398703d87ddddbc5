//! `fuse`: dense reconstruction of each scan (paper App. B): TSDF fusion
//! (Curless & Levoy) of every frame's sensor depth with its recorded pose,
//! a marching-cubes mesh, and, for every frame, the depth rendered back out
//! of the reconstruction (globally consistent, hole-free) by ray casting.
//!
//! Output per scene `scenes/NNNNNN/`: `tsdf.bin` (the volume) with
//! `tsdf.json` (its metadata), `mesh.ply`, `rendered_images/NNNNNN_depth.png`
//! (millimetres, 0 = no surface). `report.json` compares rendered and raw
//! depth with the simulator's noiseless depth on object pixels (all, within
//! 2 px of a true depth edge, and away from edges), and the mesh with its
//! surface. A scan whose reconstruction has no surface is refused (exit 2)
//! with what its depth says (`don_geometry::survey`): where the readings lie
//! beside the box, their median beside `max_depth`, the table plane's tilt,
//! so the message points at the depth units, the up axis or the box.

use don::kind::{InputSlot, KindDef, Output, ParamError, Params};
use don_geometry::tsdf::TsdfParams;

don::params! {
    pub struct FuseParams {
        /// Voxel edge, metres (`TsdfParams::voxel_size` says what 3 mm gives beside 4 mm).
        #[range(TsdfParams::VOXEL_SIZE_RANGE[0], TsdfParams::VOXEL_SIZE_RANGE[1])]
        pub voxel_size: f64 = TsdfParams::DEFAULT.voxel_size,
        /// Truncation distance of the signed distance, metres: at least a voxel, 5 voxels by default (`TsdfParams::truncation`).
        #[range(TsdfParams::TRUNCATION_RANGE[0], TsdfParams::TRUNCATION_RANGE[1])]
        pub truncation: f64 = TsdfParams::DEFAULT.truncation,
        /// Fused box, world metres: [x, y, z] of its low corner (table top at z = 0).
        /// The default is collect's square kept clear of edge things (±0.36 m around (0.62, 0)), where its objects lie.
        #[range(-2, 2)]
        pub workspace_min: [f64; 3] = [0.26, -0.36, -0.04],
        /// Fused box: [x, y, z] of its high corner.
        #[range(-2, 2)]
        pub workspace_max: [f64; 3] = [0.98, 0.36, 0.40],
        /// Depth readings beyond this are ignored, metres (the rig's sensor range: `TsdfParams::max_depth`).
        #[range(0.1, 6.5)]
        pub max_depth: f64 = TsdfParams::DEFAULT.max_depth,
        /// Frames integrated: every n-th (1 = all).
        #[range(1, 1000)]
        pub frame_stride: u64 = 1,
    }
}

impl Params for FuseParams {
    fn validate(&self) -> Result<(), ParamError> {
        tsdf_params(self).check().map_err(|e| ParamError::on("truncation", e))?;
        if (0..3).any(|a| self.workspace_max[a] <= self.workspace_min[a]) {
            return Err(ParamError::on("workspace_max", "must exceed workspace_min on every axis"));
        }
        let voxels: f64 = (0..3)
            .map(|a| (self.workspace_max[a] - self.workspace_min[a]) / self.voxel_size)
            .product();
        if voxels > 4e9 {
            return Err(ParamError::on(
                "voxel_size",
                format!(
                    "the workspace would hold {voxels:.1e} voxels; use larger voxels or a smaller box"
                ),
            ));
        }
        Ok(())
    }
}

/// The fusion's params: the declared ones, the library's defaults for the rest.
pub fn tsdf_params(p: &FuseParams) -> TsdfParams {
    TsdfParams {
        voxel_size: p.voxel_size,
        truncation: p.truncation,
        max_depth: p.max_depth,
        ..TsdfParams::DEFAULT
    }
}

static INPUTS: [InputSlot; 1] = [InputSlot::one("collect", "the scans")];

/// The volume's peak: the dense brick index over the box, and bricks of 8³ voxels (i16 distance, f32
/// weight, coordinates, stamp: 3.1 kB each, as `tsdf.json`'s memory_bytes shows) along the surface,
/// taken as twice the box's footprint (table and objects), as thick as the truncation band. Scans of
/// the quickstart hold 2200–2900 bricks (7.0–9.0 MB) at the defaults; this says 5400 (16.8 MB).
fn memory(p: &FuseParams) -> don::kind::MemoryNeed {
    const BRICK_BYTES: f64 = 3.1e3;
    let brick = 8.0 * p.voxel_size;
    let extent: Vec<f64> =
        (0..3).map(|a| (p.workspace_max[a] - p.workspace_min[a]).max(0.0)).collect();
    let index = extent.iter().map(|e| (e / brick).ceil()).product::<f64>() * 5.0;
    let layers = (2.0 * p.truncation / brick).ceil() + 1.0;
    let bricks = 2.0 * extent[0] * extent[1] / (brick * brick) * layers;
    let what = format!(
        "TSDF bricks of a {:.2} × {:.2} m box at {} mm voxels",
        extent[0],
        extent[1],
        p.voxel_size * 1e3
    );
    don::kind::MemoryNeed {
        bytes: (index + bricks * BRICK_BYTES) as u64,
        param: "voxel_size",
        what,
    }
}

/// Per scene the volume (`tsdf.bin`, as large as [`memory`]'s bricks: 10.6 MB
/// of its 16.8 on the quickstart's scans) and its mesh (0.3 of it: 3.1 MB),
/// per frame a rendered depth PNG (0.32 bytes per pixel there, taken as
/// 0.4). The scenes and frames are the collect input's; an import's are not
/// known before it runs.
fn disk(p: &FuseParams, inputs: &[(&str, &serde_json::Value)]) -> Option<don::kind::MemoryNeed> {
    let (_, scans) = inputs.iter().find(|(kind, _)| *kind == "collect")?;
    let n = |k: &str| scans.get(k).and_then(serde_json::Value::as_f64);
    let (scenes, frames, pixels) =
        (n("scenes")?, n("frames_per_scene")?, n("width")? * n("height")?);
    let bytes = scenes * (1.3 * memory(p).bytes as f64 + frames * 0.4 * pixels);
    Some(don::kind::MemoryNeed {
        bytes: bytes as u64,
        param: "voxel_size",
        what: format!("volumes, meshes and rendered depth of {scenes} scenes of {frames} frames"),
    })
}

pub fn kind() -> KindDef {
    let def = KindDef::new::<FuseParams>(
        "fuse",
        4,
        "TSDF fusion of each scan, its mesh, and depth rendered from it for every frame.",
        &INPUTS,
    )
    .with_memory(memory)
    .with_disk(disk)
    .with_outputs(&[Output::RenderedDepth, Output::Mesh]);
    #[cfg(don_worker)]
    let def = def.with_run(run::run).with_report(run::report);
    def
}

#[cfg(don_worker)]
pub(crate) mod run {
    use super::FuseParams;
    use super::tsdf_params;
    use don::kind::bad_input;
    use don::kind::{ReportCtx, StageCtx};
    use don_dataset::scene::{Scene, names, read_rendered_depth};
    use don_dataset::truth::SceneTruth;
    use don_geometry::image::write_depth_png;
    use don_geometry::quality::{
        ObjectDepth, PointIndex, backproject_depth, error_stats, mesh_to_points,
    };
    use don_geometry::raycast::{RaycastParams, render_depth};
    use don_geometry::tsdf::{Aabb, TsdfVolume};

    /// Fewer triangles than this is no reconstruction of a tabletop (a single 5 cm face at 3 mm holds ~550).
    const MIN_TRIANGLES: usize = 100;

    /// What a scene's depth says of its units, its up axis and the box, for a refusal.
    pub fn depth_says(
        scene: &Scene,
        lo: [f64; 3],
        hi: [f64; 3],
        max_depth: f64,
    ) -> anyhow::Result<String> {
        let frames = don_geometry::survey::spread(scene.frames(), 8)
            .into_iter()
            .map(|i| Ok((i, scene.depth(i)?, scene.poses[i])))
            .collect::<anyhow::Result<Vec<_>>>()?;
        let stride = (scene.camera.width as usize / 80).max(1);
        let s = don_geometry::survey::survey(
            &frames,
            &scene.camera,
            &don_geometry::survey::SurveyParams { stride_px: stride, ..Default::default() },
        );
        let said = s.beside_box(lo, hi, max_depth);
        Ok(format!(
            "{said}. Check the depth units (a median of metres from a tabletop camera is a finer unit read as millimetres), the world's up axis (z must be the table's normal) and the workspace box (workspace_min, workspace_max: the table top a little inside it, the objects above)"
        ))
    }

    pub fn raycast_params(p: &FuseParams) -> RaycastParams {
        RaycastParams { max_depth: p.max_depth + 0.2, ..RaycastParams::default() }
    }

    pub fn run(p: FuseParams, ctx: &mut StageCtx) -> anyhow::Result<()> {
        let collect = ctx.input("collect")?;
        let scenes = super::super::scene_indices(collect)?;
        let pool = rayon::ThreadPoolBuilder::new().num_threads(ctx.threads()).build()?;
        let total: usize = scenes
            .iter()
            .map(|&s| {
                collect.path(names::scene_dir(s)).and_then(Scene::open).map_or(0, |x| x.frames())
            })
            .sum::<usize>()
            * 2;
        let mut done = 0u64;
        for &index in &scenes {
            let scene = Scene::open(collect.path(names::scene_dir(index))?)?;
            let out = ctx.out_dir().join(names::scene_dir(index));
            std::fs::create_dir_all(out.join("rendered_images"))?;
            let mut vol =
                TsdfVolume::new(Aabb::new(p.workspace_min, p.workspace_max), tsdf_params(&p))?;
            let mut updates = 0u64;
            pool.install(|| -> anyhow::Result<()> {
                for (i, pose) in scene.poses.iter().enumerate() {
                    if i as u64 % p.frame_stride == 0 {
                        updates +=
                            vol.integrate(&scene.depth(i)?, &scene.camera, pose)?.voxels_updated;
                    }
                    done += 1;
                    ctx.progress().set(done, total as u64, "integrating");
                }
                for (i, pose) in scene.poses.iter().enumerate() {
                    let depth = render_depth(&vol, &scene.camera, pose, &raycast_params(&p));
                    write_depth_png(
                        out.join(names::rendered_depth(i)),
                        &depth,
                        don_dataset::scene::DEPTH_SCALE,
                    )?;
                    done += 1;
                    ctx.progress().set(done, total as u64, "rendering depth");
                }
                Ok(())
            })?;
            vol.save(out.join("tsdf.bin"))?;
            std::fs::write(out.join("tsdf.json"), serde_json::to_vec_pretty(&vol.meta())?)?;
            // A true surface changes the distance by about a voxel per voxel; silhouettes jump by ~2·truncation.
            let mesh = pool.install(|| vol.extract_mesh(3.0 * p.voxel_size as f32));
            if mesh.triangles.len() < MIN_TRIANGLES {
                let what = format!(
                    "scene {index:06}: the reconstruction has no surface to speak of (a mesh of {} triangles from {updates} voxel updates)",
                    mesh.triangles.len()
                );
                return Err(bad_input(format!(
                    "{what}: {}",
                    depth_says(&scene, p.workspace_min, p.workspace_max, p.max_depth)?
                )));
            }
            mesh.save_ply(out.join("mesh.ply"))?;
            println!(
                "scene {index:06}: {} frames fused, {updates} voxel updates, {} bricks, mesh of {} triangles",
                scene.frames(),
                vol.blocks_allocated(),
                mesh.triangles.len()
            );
        }
        Ok(())
    }

    /// Rendered depth and raw depth against noiseless truth on object pixels,
    /// holes where the object is visible, and mesh-to-surface distance.
    pub fn report(_: FuseParams, ctx: &ReportCtx) -> anyhow::Result<serde_json::Value> {
        let collect = ctx.input("collect")?;
        let (mut scenes, mut all) = (serde_json::Map::new(), ObjectDepth::default());
        for index in super::super::scene_indices(collect)? {
            let rel = names::scene_dir(index);
            let scene = Scene::open(collect.path(&rel)?)?;
            let truth = SceneTruth::open(&collect.path(format!("{rel}/gt"))?, scene.camera)?;
            let out = ctx.output.join(&rel);
            let (mut depth, mut reference) = (ObjectDepth::default(), Vec::new());
            for i in 0..scene.frames() {
                let t = truth.frame(i)?;
                depth.add_frame(
                    &t.depth,
                    &t.object,
                    &read_rendered_depth(&out, i)?,
                    &scene.depth(i)?,
                );
                if i % 5 == 0 {
                    reference.extend(backproject_depth(
                        &t.depth,
                        &scene.camera,
                        &t.camera_to_world,
                        2,
                    ));
                }
            }
            let mesh = don_geometry::mesh::TriangleMesh::load_ply(out.join("mesh.ply"))?;
            let mut entry = serde_json::to_value(depth.summary())?;
            entry["mesh_to_truth_m"] = serde_json::json!(error_stats(mesh_to_points(
                &mesh,
                &PointIndex::new(reference, 0.02)
            )));
            scenes.insert(format!("{index:06}"), entry);
            all.extend(&depth);
        }
        let mut out = serde_json::to_value(all.summary())?;
        out["scenes"] = serde_json::Value::Object(scenes);
        Ok(out)
    }
}
