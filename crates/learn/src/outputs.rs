//! What the train stage writes besides its config: the per-step records
//! (`steps.csv`), their curves (`curves.png`), the model
//! (`model.safetensors`), descriptor images of frames no training pair
//! used (`descriptors/`), and the objects it trained on ([`TRAINED_OBJECTS`]).

use std::collections::BTreeSet;
use std::io::Write;
use std::path::Path;

use anyhow::{Context, Result};

use crate::descriptor_image::{descriptor_rgb, training_curves, write_png};
use crate::pool_sampler::PoolSampler;
use crate::train::{Start, StepRecord, Trainer, descriptors};

/// The train artifact's list of the objects of the scenes its pairs came from (a JSON array of
/// names): `evaluate`'s keypoint mode tells seen objects from unseen by it.
pub const TRAINED_OBJECTS: &str = "trained_objects.json";

/// How the run starts, and on what, in words (for the log).
pub fn start_message(trainer: &Trainer) -> String {
    let mixture: Vec<(&str, f64)> =
        trainer.config().mixture.iter().map(|m| (m.comparison.name(), m.weight)).collect();
    let on = format!(
        "device: {:?}, libtorch threads: {}, mixture: {mixture:?}",
        trainer.device(),
        tch::get_num_threads()
    );
    let start: String = match trainer.start() {
        Start::Random => {
            "training starts from random initialisation (no pretrained file named)".into()
        }
        Start::Pretrained(r) => {
            let file = trainer
                .config()
                .pretrained
                .as_deref()
                .map_or(String::new(), |p| p.display().to_string());
            format!(
                "training starts from {file}: {} tensors loaded, {} missing",
                r.loaded.len(),
                r.missing.len()
            )
        }
        Start::Initialised(model) => {
            format!("training starts from the weights of {} (every tensor)", model.display())
        }
        Start::Resumed { step, checkpoint } => {
            format!("resuming from the checkpoint at step {step} ({})", checkpoint.display())
        }
    };
    format!("{start}\n{on}")
}

/// Time per step and the final loss, in words (for the log).
pub fn end_message(trainer: &Trainer) -> String {
    let (net, other, share) = StepRecord::timing_summary(trainer.records());
    let last = trainer.records().last().map_or(f64::NAN, |r| r.loss);
    format!(
        "seconds per step: network {net:.3}, everything else {other:.3} ({:.1}% of the step)\ntrained {} steps, final loss {last:.4}",
        100.0 * share,
        trainer.records().len()
    )
}

/// `steps.csv`, `curves.png` and `model.safetensors` of a finished run into `out`.
pub fn write_run(out: &Path, trainer: &Trainer) -> Result<()> {
    let path = out.join("steps.csv");
    let mut csv =
        std::fs::File::create(&path).with_context(|| format!("cannot write {}", path.display()))?;
    writeln!(csv, "{}", StepRecord::CSV_HEADER)?;
    for r in trainer.records() {
        writeln!(csv, "{}", r.csv_row())?;
    }
    training_curves(trainer.records(), 25).save(&out.join("curves.png"))?;
    trainer.net().save(&out.join("model.safetensors"))
}

/// Descriptor images (D = 3 as RGB, masked and unmasked) of `n` frames,
/// evenly spaced over the frames of `scenes` that no pair of the pools
/// uses, into `dir` as `SSSSSS_FFFFFF_{rgb,descriptors,descriptors_masked}.png`;
/// nothing (not even `dir`) when `n` is 0 or D is not 3.
pub fn write_previews(
    dir: &Path,
    sampler: &PoolSampler,
    trainer: &Trainer,
    scenes: &[u64],
    n: usize,
) -> Result<()> {
    if n == 0 || trainer.config().network.descriptor_dim != 3 {
        return Ok(());
    }
    let used: BTreeSet<(u64, usize)> = sampler
        .pools()
        .pools
        .values()
        .flatten()
        .flat_map(|x| [(x.scene_a, x.frame_a), (x.scene_b, x.frame_b)])
        .collect();
    let mut candidates = Vec::new();
    for &scene in scenes {
        candidates
            .extend((0..sampler.frames(scene)?).map(|f| (scene, f)).filter(|x| !used.contains(x)));
    }
    std::fs::create_dir_all(dir)?;
    for k in 0..n.min(candidates.len()) {
        let (scene, frame) = candidates[k * candidates.len() / n];
        let (rgb, mask) = (sampler.rgb(scene, frame)?, sampler.mask(scene, frame)?);
        let d = descriptors(trainer.net(), &rgb);
        let stem = format!("{scene:06}_{frame:06}");
        write_png(&dir.join(format!("{stem}_rgb.png")), &rgb)?;
        write_png(&dir.join(format!("{stem}_descriptors.png")), &descriptor_rgb(&d, None)?)?;
        write_png(
            &dir.join(format!("{stem}_descriptors_masked.png")),
            &descriptor_rgb(&d, Some(&mask))?,
        )?;
    }
    Ok(())
}
