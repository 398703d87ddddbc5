//! Seconds per training step on CPU, split into network (forward, backward,
//! Adam) and everything else (sampling, augmentation, upload, loss), for the
//! light backbone (ResNet-18, stride 8) and the paper's ResNet-34 stride 8;
//! each with the pair drawn inside the step and with `Trainer::run`'s
//! loader drawing it one step ahead.
//!
//! `cargo bench -p don-learn --bench step` (release). Environment:
//! `DON_BENCH_SIZE=HxW` (default 240x320), `DON_BENCH_STEPS` (measured steps
//! per network, default 5, after 2 warm-up steps), `DON_BENCH_THREADS`
//! (libtorch intra-op threads; default libtorch's), `DON_BENCH_ATTEMPTS`
//! (match attempts per pair, default 5000; 150 non-matches per match),
//! `DON_BENCH_NETWORKS`: comma list of light (ResNet-18 s8), paper (ResNet-34
//! s8), resnet18-s16, small (SmallFcn width 32), unet16, unet24, unet32
//! (UNet of that width); default `light,paper`;
//! anything else (e.g. `none`) times only the non-network parts.

use std::ops::ControlFlow;
use std::time::Instant;

use don_learn::augment::{AugmentConfig, augment_pair};
use don_learn::loss::contrastive_loss;
use don_learn::synthetic::ShiftedTextureSampler;
use don_learn::train::{TrainConfig, Trainer};
use don_learn::PairSampler;
use don_learn::{Backbone, Comparison, NetworkConfig};
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use tch::{Device, Kind, Tensor};

fn env<T: std::str::FromStr>(name: &str, default: T) -> T {
    std::env::var(name).ok().and_then(|s| s.parse().ok()).unwrap_or(default)
}

fn median(mut v: Vec<f64>) -> f64 {
    v.sort_by(|a, b| a.partial_cmp(b).unwrap());
    v[v.len() / 2]
}

fn main() -> anyhow::Result<()> {
    let (h, w) = std::env::var("DON_BENCH_SIZE")
        .ok()
        .and_then(|s| s.split_once('x').map(|(a, b)| (a.parse().unwrap(), b.parse().unwrap())))
        .unwrap_or((240usize, 320usize));
    let steps: u64 = env("DON_BENCH_STEPS", 5);
    let attempts: usize = env("DON_BENCH_ATTEMPTS", 5000);
    if let Ok(t) = std::env::var("DON_BENCH_THREADS") {
        tch::set_num_threads(t.parse()?);
    }
    println!("step benchmark: {w}x{h}, CPU, {} libtorch threads, {attempts} match attempts, 150 non-matches/match", tch::get_num_threads());

    // The parts of "other", timed alone on one pair.
    let mut sampler = ShiftedTextureSampler::new(w, h, 4, 1).with_counts(attempts, 150);
    let mut rng = ChaCha8Rng::seed_from_u64(2);
    let t = Instant::now();
    let mut pair = sampler.sample(Comparison::SingleObjectWithinScene, &mut rng)?;
    let t_sample = t.elapsed().as_secs_f64();
    // Worst case of augmentation: both backgrounds randomised, both rotated.
    let t = Instant::now();
    let always = AugmentConfig { domain_randomize_probability: 1.0, rotate_probability: 1.0, ..Default::default() };
    let applied = augment_pair(&mut pair, &always, &mut rng);
    let t_aug = t.elapsed().as_secs_f64();
    assert!(applied.domain_randomized_a && applied.domain_randomized_b && applied.rotated_a && applied.rotated_b);
    let da = Tensor::randn([3, h as i64, w as i64], (Kind::Float, Device::Cpu)).set_requires_grad(true);
    let db = Tensor::randn([3, h as i64, w as i64], (Kind::Float, Device::Cpu)).set_requires_grad(true);
    let mut loss_times = Vec::new();
    for _ in 0..5 {
        let t = Instant::now();
        let _ = contrastive_loss(&da, &db, &pair.correspondences, Comparison::SingleObjectWithinScene, &Default::default())?;
        loss_times.push(t.elapsed().as_secs_f64());
    }
    let c = &pair.correspondences;
    println!(
        "one pair: {} matches, {} non-matches; synthetic sampling {:.1} ms, augmentation (DR + rotation of both) {:.1} ms, loss forward {:.1} ms",
        c.matches.len(),
        c.masked_non_matches.len() + c.background_non_matches.len(),
        t_sample * 1e3,
        t_aug * 1e3,
        median(loss_times) * 1e3
    );

    let which = std::env::var("DON_BENCH_NETWORKS").unwrap_or_else(|_| "light,paper".into());
    let all: [(&str, &str, Backbone, i64); 8] = [
        ("light", "ResNet-18 stride 8 (light)", Backbone::Resnet18, 8),
        ("paper", "ResNet-34 stride 8 (paper)", Backbone::Resnet34, 8),
        ("resnet18-s16", "ResNet-18 stride 16", Backbone::Resnet18, 16),
        ("small", "SmallFcn width 32", Backbone::SmallFcn { width: 32 }, 8),
        ("unet16", "UNet width 16", Backbone::UNet { width: 16, context: false }, 2),
        ("unet24", "UNet width 24", Backbone::UNet { width: 24, context: false }, 2),
        ("unet32", "UNet width 32", Backbone::UNet { width: 32, context: false }, 2),
        ("unet32-context", "UNet width 32 + context module", Backbone::UNet { width: 32, context: true }, 2),
    ];
    let wanted: Vec<&str> = which.split(',').map(str::trim).collect();
    for (_, label, backbone, stride) in all.into_iter().filter(|(k, ..)| wanted.contains(k)) {
        let mut network = NetworkConfig::paper(3).with_backbone(backbone);
        network.output_stride = stride;
        let mut cfg = TrainConfig::paper(network);
        cfg.device = don_vocab::Device::Cpu;
        cfg.steps = 2 + steps;
        // Drawing each pair in the step (`train_step`), and with the loader
        // drawing one step ahead (`run`, what `train` uses).
        for loader in [false, true] {
            let mut trainer = Trainer::new(cfg.clone(), None)?;
            let mut sampler = ShiftedTextureSampler::new(w, h, 4, 1).with_counts(attempts, 150);
            let (mut net, mut other, mut whole) = (Vec::new(), Vec::new(), Vec::new());
            let mut last = Instant::now();
            let mut record = |r: &don_learn::StepRecord| {
                if r.step >= 2 {
                    net.push(r.seconds_network);
                    other.push(r.seconds_other);
                    whole.push(last.elapsed().as_secs_f64());
                }
                last = Instant::now();
                ControlFlow::Continue(())
            };
            if loader {
                trainer.run(&mut sampler, &mut record)?;
            } else {
                for _ in 0..2 + steps {
                    let r = trainer.train_step(&mut sampler)?;
                    let _ = record(&r);
                }
            }
            let (n, o) = (median(net), median(other));
            println!(
                "{label}, {}: {:.3} s/step wall (median of {steps}) = network {n:.3} s + other {o:.3} s ({:.1}% other)",
                if loader { "loader one step ahead" } else { "pair drawn in the step" },
                median(whole),
                100.0 * o / (n + o)
            );
        }
    }
    Ok(())
}
