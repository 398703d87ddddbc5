//! The stage kinds, one file each, and the registry of them.
//!
//! This file and the kind files are compiled twice: into `don` (definitions
//! only: params, version, inputs, docs) and into `don-worker` with
//! `cfg(don_worker)`, which adds each kind's `run`. So kind files name the
//! library as `don::` (never `crate::`), and heavy crates only under
//! `cfg(don_worker)`. See ARCHITECTURE.md.
//!
//! Why a `#[path]` include and a cfg rather than a Cargo feature of `don`
//! (say `worker`): Cargo unifies features across a build, so building the
//! workspace (or any package that depends on `don` with the feature) would
//! compile `don` once, with the feature, and link libtorch and MuJoCo into
//! the `don` binary too. A cfg set by the worker's build script applies to
//! the worker's own compilation of these files only.
//!
//! Code that runs only in the worker sits in one `#[cfg(don_worker)] mod run`
//! per kind file; its `kind()` adds `run::run` (and `run::report`) there.

pub mod collect;
pub mod describe;
pub mod downsample;
pub mod evaluate;
pub mod fuse;
pub mod grasp;
pub mod import;
pub mod mask;
pub mod sample;
pub mod train;

/// A mixture's weights are finite and ≥ 0 (its keys, typed, are checked as
/// they parse), and a declared one gives some type a weight above 0 (all 0
/// would leave nothing to draw; an empty one means the kind's default).
pub fn check_mixture(
    mixture: &std::collections::BTreeMap<don::vocab::Comparison, f64>,
) -> Result<(), don::kind::ParamError> {
    match mixture.iter().find(|(_, w)| !(**w >= 0.0 && w.is_finite())) {
        Some((k, _)) => {
            Err(don::kind::ParamError::on("mixture", format!("weight of `{k}` must be ≥ 0")))
        }
        None if !mixture.is_empty() && !mixture.values().any(|w| *w > 0.0) => {
            Err(don::kind::ParamError::on(
                "mixture",
                "every weight is 0: at least one comparison type needs a weight above 0 (or leave `mixture` out for the default)",
            ))
        }
        None => Ok(()),
    }
}

/// The scenes of an input holding scene folders, by index, in order; each
/// one's folder is `don_dataset::scene::names::scene_dir(index)`.
#[cfg(don_worker)]
pub fn scene_indices(input: &don::kind::InputArtifact) -> anyhow::Result<Vec<u64>> {
    let parse = |n: &String| {
        n.parse().map_err(|_| {
            anyhow::anyhow!("unexpected scene folder `{n}` in input `{}`", input.stage)
        })
    };
    input.list("scenes")?.iter().map(parse).collect()
}

/// A train artifact's network and its config, loaded on the device its config names, with libtorch's thread
/// count set (evaluate, grasp).
#[cfg(don_worker)]
pub fn open_model(
    input: &don::kind::InputArtifact,
    torch_threads: u64,
) -> anyhow::Result<(don_learn::DenseObjectNet, don_learn::TrainConfig)> {
    tch::set_num_threads(torch_threads.max(1) as i32);
    let cfg: don_learn::TrainConfig =
        serde_json::from_slice(&std::fs::read(input.path("config.json")?)?)?;
    let mut net =
        don_learn::DenseObjectNet::new(&cfg.network, don_learn::resolve_device(cfg.device)?)?;
    net.load(&input.path("model.safetensors")?)?;
    Ok((net, cfg))
}

/// The network's descriptor image of an RGB image, pixel-major on the CPU.
#[cfg(don_worker)]
pub fn descriptor_image(
    net: &don_learn::DenseObjectNet,
    rgb: &don_geometry::image::RgbImage,
) -> anyhow::Result<don_eval::metrics::Descriptors> {
    let d = don_learn::train::descriptors(net, rgb); // [D, H, W]
    let (dim, h, w) = (d.size()[0] as usize, d.size()[1] as u32, d.size()[2] as u32);
    let hwd = d.permute([1, 2, 0]).contiguous().to_device(tch::Device::Cpu);
    Ok(don_eval::metrics::Descriptors::new(w, h, dim, Vec::<f32>::try_from(hwd.flatten(0, -1))?))
}

/// Every stage kind of the project.
pub fn registry() -> don::kind::Registry {
    don::kind::Registry::new()
        .with(collect::kind())
        .with(import::kind())
        .with(fuse::kind())
        .with(mask::kind())
        .with(downsample::kind())
        .with(sample::kind())
        .with(train::kind())
        .with(evaluate::kind())
        .with(describe::kind())
        .with(grasp::kind())
}
