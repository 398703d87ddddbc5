//! Trains the small FCN on synthetic shifted textures for a few hundred
//! steps and writes the artifacts a train stage would: a per-step CSV, the
//! curves PNG and descriptor images (masked and unmasked) of a held-out pair.
//!
//! `cargo run -p don-learn --release --example demo -- OUT_DIR [STEPS] [plain]`
//! (`plain`: no rotation, no domain randomisation).

use std::io::Write;
use std::ops::ControlFlow;
use std::path::PathBuf;

use don_learn::descriptor_image::{descriptor_rgb, training_curves, write_png};
use don_learn::synthetic::ShiftedTextureSampler;
use don_learn::train::{Start, descriptors, pair_distances};
use don_learn::{
    Backbone, Comparison, NetworkConfig, PairSampler, StepRecord, TrainConfig, Trainer,
};
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;

fn main() -> anyhow::Result<()> {
    let mut args = std::env::args().skip(1);
    let out = PathBuf::from(args.next().unwrap_or_else(|| "demo-out".into()));
    let steps: u64 = args.next().map(|s| s.parse()).transpose()?.unwrap_or(300);
    let plain = args.next().as_deref() == Some("plain");
    std::fs::create_dir_all(&out)?;
    let mut cfg =
        TrainConfig::paper(NetworkConfig::paper(3).with_backbone(Backbone::SmallFcn { width: 8 }));
    cfg.device = don_vocab::Device::Cpu;
    cfg.steps = steps;
    cfg.optimizer.learning_rate = 1e-3;
    cfg.optimizer.lr_decay_every = 100;
    if plain {
        cfg.augment.rotate_180 = false;
        cfg.augment.domain_randomize = false;
    }
    let mut sampler = ShiftedTextureSampler::new(96, 72, 4, 11).with_counts(500, 40);
    let held_out =
        sampler.sample(Comparison::SingleObjectWithinScene, &mut ChaCha8Rng::seed_from_u64(99))?;
    let mut trainer = Trainer::new(cfg, Some(&out.join("checkpoints")))?;
    match trainer.start() {
        Start::Random => println!("training starts from random initialisation"),
        Start::Pretrained(r) => {
            println!("pretrained: {} tensors loaded, {} missing", r.loaded.len(), r.missing.len())
        }
        Start::Initialised(model) => println!("training starts from {}", model.display()),
        Start::Resumed { step, checkpoint } => {
            println!("resuming after step {step} from {}", checkpoint.display())
        }
    }
    println!("before: {:?}", pair_distances(trainer.net(), &held_out));
    trainer.run(&mut sampler, &mut |r: &StepRecord| {
        if r.step.is_multiple_of(50) {
            println!(
                "step {} loss {:.4} hard-negative rate {:.3}",
                r.step, r.loss, r.hard_negative_rate
            );
        }
        ControlFlow::Continue(())
    })?;
    println!("after: {:?}", pair_distances(trainer.net(), &held_out));
    let mut csv = std::fs::File::create(out.join("steps.csv"))?;
    writeln!(csv, "{}", StepRecord::CSV_HEADER)?;
    for r in trainer.records() {
        writeln!(csv, "{}", r.csv_row())?;
    }
    training_curves(trainer.records(), 15).save(&out.join("curves.png"))?;
    for (name, image, mask) in
        [("a", &held_out.image_a, &held_out.mask_a), ("b", &held_out.image_b, &held_out.mask_b)]
    {
        let d = descriptors(trainer.net(), image);
        write_png(&out.join(format!("{name}_rgb.png")), image)?;
        write_png(&out.join(format!("{name}_descriptors.png")), &descriptor_rgb(&d, None)?)?;
        write_png(
            &out.join(format!("{name}_descriptors_masked.png")),
            &descriptor_rgb(&d, mask.as_ref())?,
        )?;
    }
    trainer.net().save(&out.join("weights.safetensors"))?;
    println!("wrote {}", out.display());
    Ok(())
}
