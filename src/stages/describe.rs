//! `describe`: the network's descriptor images of a few frames per scene,
//! for people to look at (`don view`'s explorer), so `don` computes
//! distances without linking libtorch. Frames are spaced evenly through
//! each scan. Output: `descriptors/index.json` (`dim`, `width`, `height`,
//! frames: scene, frame, `file`, `rgb`) and per frame
//! `descriptors/SSSSSS_FFFFFF.f16` (little-endian float16, D×H×W: channel
//! planes, row-major) beside `SSSSSS_FFFFFF_rgb.png` (the frame it describes).
//! Held-out scenes from a collect stage keep their gt/ out of this artifact.

use don::kind::{InputSlot, KindDef, Output, Params};

don::params! {
    pub struct DescribeParams {
        /// Frames described per scene, spaced evenly through the scan.
        #[range(1, 1000)]
        pub frames_per_scene: u64 = 4,
        /// libtorch's threads (its results differ in the last bits with the count).
        #[range(1, 256)]
        pub torch_threads: u64 = 1,
    }
}

impl Params for DescribeParams {}

static INPUTS: [InputSlot; 2] = [
    InputSlot::one("train", "the model"),
    InputSlot::one("collect", "the scenes whose frames are described"),
];

pub fn kind() -> KindDef {
    let def = KindDef::new::<DescribeParams>(
        "describe",
        1,
        "Descriptor images of a few frames per scene (float16), for `don view`'s explorer.",
        &INPUTS,
    )
    .with_threads(|p: &DescribeParams| p.torch_threads)
    .with_outputs(&[Output::Descriptors]);
    #[cfg(don_worker)]
    let def = def.with_run(run::run);
    def
}

/// The frames `describe` takes of a scan of `frames` frames: `n` spaced evenly, the first included.
pub fn chosen_frames(frames: usize, n: usize) -> Vec<usize> {
    let n = n.min(frames);
    let mut v: Vec<usize> = (0..n).map(|i| i * frames / n.max(1)).collect();
    v.dedup();
    v
}

#[cfg(don_worker)]
mod run {
    use super::DescribeParams;
    use don::kind::StageCtx;
    use don_dataset::scene::{Scene, names};

    pub fn run(p: DescribeParams, ctx: &mut StageCtx) -> anyhow::Result<()> {
        let (train, collect) = (ctx.input("train")?, ctx.input("collect")?);
        let (net, _) = super::super::open_model(train, p.torch_threads)?;
        let out = ctx.out_dir().join("descriptors");
        std::fs::create_dir_all(&out)?;
        let (mut frames, mut shape) = (Vec::new(), None);
        let scenes = super::super::scene_indices(collect)?;
        for (k, &index) in scenes.iter().enumerate() {
            let scene = Scene::open(collect.path(names::scene_dir(index))?)?;
            for f in super::chosen_frames(scene.frames(), p.frames_per_scene as usize) {
                let rgb = scene.rgb(f)?;
                let d = super::super::descriptor_image(&net, &rgb)?;
                let stem = format!("{index:06}_{f:06}");
                std::fs::write(
                    out.join(format!("{stem}.f16")),
                    don_eval::descriptor_file::encode_f16_dhw(&d),
                )?;
                std::fs::copy(scene.path(&names::rgb(f)), out.join(format!("{stem}_rgb.png")))?;
                anyhow::ensure!(
                    shape.is_none_or(|s| s == (d.dim, d.width, d.height)),
                    "scene {index:06}: descriptor images of another size than the first scene's"
                );
                shape = Some((d.dim, d.width, d.height));
                frames.push(serde_json::json!({ "scene": index, "frame": f, "file": format!("descriptors/{stem}.f16"), "rgb": format!("descriptors/{stem}_rgb.png") }));
            }
            ctx.progress().set(k as u64 + 1, scenes.len() as u64, "scenes");
        }
        let (dim, width, height) = shape.ok_or_else(|| anyhow::anyhow!("no frame to describe"))?;
        let index = serde_json::json!({ "format": "float16 D×H×W little-endian", "dim": dim, "width": width, "height": height, "frames": frames });
        std::fs::write(out.join("index.json"), serde_json::to_vec_pretty(&index)?)?;
        println!("described {} frames, {dim}×{height}×{width}", frames.len());
        Ok(())
    }
}
