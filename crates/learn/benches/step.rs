//! A roofline of the training step on this CPU: for each network and
//! setting (libtorch threads, pairs per step, precision), what a step
//! costs, how many FLOPs it does, and how that compares with the machine's
//! own peak measured in the same run.
//!
//! `cargo bench -p don-learn --bench step` (release). Per network and
//! setting it prints:
//! - **FLOPs per step**: counted, not guessed. One forward and backward
//!   pass over the step's batch (2 images a pair) runs under
//!   [`don_learn::count_flops`], which adds up every convolution as it
//!   runs from its weight's and output's shapes: 2·N·C_out·H_out·W_out·
//!   C_in·k² forward, the same again for the weight's gradient and again
//!   for the input's where something upstream needs it (not the first
//!   layer). Batch norm, ReLU, additions and resizing (a few operations
//!   per element) are not counted, so the achieved rate is a lower bound.
//! - **seconds per step**, the median over the measured steps of
//!   `Trainer::run` (the loader drawing the next step's pairs while the
//!   network works, as `train` runs), split as [`don_learn::StepRecord`]
//!   splits it: network (forward, backward, Adam) and other (waiting for
//!   the pairs, upload, loss).
//! - **achieved GFLOP/s**: FLOPs per step / network seconds per step.
//! - **peak GFLOP/s**: the best of several n×n by n×n matrix multiplies
//!   through libtorch (`Tensor::matmul`, n = 2048) at the same thread count
//!   and dtype (float32, or bfloat16 for bf16 settings), measured just
//!   before the setting's steps and again just after, the better of the
//!   two (a slow moment of a shared machine during one of them would put
//!   the step above its peak); and achieved / peak.
//! - **pairs per second** of the whole step, and its ratio to the first
//!   setting's (the reference: one pair, one thread, float32).
//!
//! `cargo bench -p don-learn --bench step [-- FLAGS]`; `-- --help` lists the flags: the
//! image size (`--size HxW`, default 240x320, the quickstart's images), the network's
//! `--input-scale` (default 0.5: 160×120, round 10's; the quickstart now sees the full image,
//! `--input-scale 1`), `--steps` (measured steps
//! per setting, default 10, after 3 warm-up steps), `--networks` (comma list: light (ResNet-18
//! s8), paper (ResNet-34 s8), small, unet16, unet24, unet32, unet32-context; default
//! unet32-context), `--settings` (comma list of `tT-pP-f32|bf16`, `-cl` appended for
//! channels-last activations, `-fused` for the fused loss; default
//! `t1-p1-f32,t2-p1-f32,t2-p4-f32,t2-p4-bf16`; `-rN` for N copies of the network, each on
//! its share of the threads and of the pairs: train's `replicas`), `--attempts` (match attempts per pair,
//! default 5000; 150 non-matches per match), `--glibc-heap-defaults` (freed memory back to the
//! kernel, as before the train stage kept it: `don_learn::heap`).

use std::ops::ControlFlow;
use std::time::Instant;

use don_learn::augment::augment_pair;
use don_learn::fused_loss::contrastive_loss_fused;
use don_learn::loss::contrastive_loss;
use don_learn::synthetic::ShiftedTextureSampler;
use don_learn::train::{TrainConfig, Trainer};
use don_learn::{Backbone, DenseObjectNet, NetworkConfig, Precision, count_flops};
use don_learn::{PairSampler, PoolSampler, PoolSamplerConfig};
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use tch::{Device, Kind, Tensor};

/// The bench's flags.
#[derive(clap::Parser)]
struct Args {
    /// Image size, HxW.
    #[arg(long, default_value = "240x320")]
    size: String,
    /// The network's input_scale.
    #[arg(long, default_value_t = 0.5)]
    input_scale: f64,
    /// Measured steps per setting (after 3 warm-up steps).
    #[arg(long, default_value_t = 10)]
    steps: u64,
    /// Match attempts per pair.
    #[arg(long, default_value_t = 5000)]
    attempts: usize,
    /// Settings, tT-pP-f32|bf16[-cl][-fused][-rN].
    #[arg(long, value_delimiter = ',', default_value = "t1-p1-f32,t2-p1-f32,t2-p4-f32,t2-p4-bf16")]
    settings: Vec<String>,
    /// Networks (light, paper, small, unet16, unet24, unet32, unet32-context).
    #[arg(long, value_delimiter = ',', default_value = "unet32-context")]
    networks: Vec<String>,
    /// A train artifact's config.json: train with its network, loss, augmentation and mixture.
    #[arg(long)]
    config: Option<std::path::PathBuf>,
    /// SAMPLE,COLLECT,MASK artifact folders: draw the pairs as the train stage does.
    #[arg(long, value_delimiter = ',')]
    pool: Vec<std::path::PathBuf>,
    /// Leave glibc's heap at its defaults (freed blocks of 128 KiB or more go back to the
    /// kernel), not as the train stage runs (`don_learn::heap::keep_freed_memory`).
    #[arg(long)]
    glibc_heap_defaults: bool,
    /// What `cargo bench` passes a harness-less bench.
    #[arg(long, hide = true)]
    bench: bool,
}

/// The pairs the steps train on: the named pool's (as the train stage draws them, with the
/// stage's default counts and `attempts` matches at most), or a synthetic texture's.
fn sampler(args: &Args, w: usize, h: usize) -> anyhow::Result<Box<dyn PairSampler + Send>> {
    Ok(match args.pool.as_slice() {
        [sample, collect, mask] => {
            let counts =
                PoolSamplerConfig { max_matches: args.attempts, ..PoolSamplerConfig::DEFAULT };
            Box::new(PoolSampler::new(sample.clone(), collect.clone(), mask.clone(), counts)?)
        }
        [] => Box::new(
            ShiftedTextureSampler::new(w, h, 4, 1)
                .with_counts(args.attempts, PoolSamplerConfig::DEFAULT.non_matches_per_match),
        ),
        other => anyhow::bail!("--pool: three folders (SAMPLE,COLLECT,MASK), not {}", other.len()),
    })
}

fn median(mut v: Vec<f64>) -> f64 {
    v.sort_by(|a, b| a.partial_cmp(b).unwrap());
    v[v.len() / 2]
}

struct Setting {
    threads: i32,
    pairs: u64,
    precision: Precision,
    channels_last: bool,
    fused_loss: bool,
    /// Copies of the network, each on threads / replicas of libtorch's threads.
    replicas: u64,
}

impl Setting {
    fn parse(s: &str) -> anyhow::Result<Setting> {
        let parts: Vec<&str> = s.trim().split('-').collect();
        let [t, p, d, rest @ ..] = parts.as_slice() else {
            anyhow::bail!("setting `{s}`: expected tT-pP-f32|bf16[-cl][-fused][-rN]")
        };
        let (channels_last, fused_loss) = (rest.contains(&"cl"), rest.contains(&"fused"));
        let mut replicas = 1;
        for x in rest.iter().filter(|x| !["cl", "fused"].contains(x)) {
            match x.strip_prefix('r').map(str::parse) {
                Some(Ok(n)) => replicas = n,
                _ => anyhow::bail!("setting `{s}`: `{x}` is none of cl, fused, rN"),
            }
        }
        let precision = match *d {
            "f32" => Precision::Float32,
            "bf16" => Precision::Bf16,
            other => anyhow::bail!("setting `{s}`: precision `{other}` is not f32 or bf16"),
        };
        Ok(Setting {
            threads: t.trim_start_matches('t').parse()?,
            pairs: p.trim_start_matches('p').parse()?,
            precision,
            channels_last,
            fused_loss,
            replicas,
        })
    }
    fn label(&self) -> String {
        let dtype = if self.precision == Precision::Bf16 { "bf16" } else { "f32" };
        format!(
            "{} thread(s), {} pair(s)/step, {dtype}{}{}{}",
            self.threads,
            self.pairs,
            if self.channels_last { ", NHWC" } else { "" },
            if self.fused_loss { ", fused loss" } else { "" },
            if self.replicas > 1 { format!(", {} copies", self.replicas) } else { String::new() }
        )
    }
}

/// The best rate of an n×n·n×n matmul in `kind` at the current thread count.
fn peak_gflops(kind: Kind) -> f64 {
    let n = 2048i64;
    let a = Tensor::randn([n, n], (Kind::Float, Device::Cpu)).to_kind(kind);
    let b = Tensor::randn([n, n], (Kind::Float, Device::Cpu)).to_kind(kind);
    let _ = a.matmul(&b);
    let mut best = f64::INFINITY;
    for _ in 0..6 {
        let t = Instant::now();
        let c = a.matmul(&b);
        let _ = c.double_value(&[0, 0]);
        best = best.min(t.elapsed().as_secs_f64());
    }
    let matmul = 2.0 * (n * n * n) as f64 / best / 1e9;
    // The same multiply as a 1×1 convolution (oneDNN's kernels, which the
    // network's convolutions use; libtorch's float32 matmul goes to MKL).
    let x = Tensor::randn([1, n, 32, n / 32], (Kind::Float, Device::Cpu)).to_kind(kind);
    let wt = Tensor::randn([n, n, 1, 1], (Kind::Float, Device::Cpu)).to_kind(kind);
    let mut best_conv = f64::INFINITY;
    for _ in 0..6 {
        let t = Instant::now();
        let c = x.conv2d(&wt, None::<Tensor>, [1, 1], [0, 0], [1, 1], 1);
        let _ = c.double_value(&[0, 0, 0, 0]);
        best_conv = best_conv.min(t.elapsed().as_secs_f64());
    }
    let conv = 2.0 * (n * n * n) as f64 / best_conv / 1e9;
    eprintln!("  peak {kind:?}: matmul {matmul:.1} GFLOP/s, 1x1 conv {conv:.1} GFLOP/s");
    matmul.max(conv)
}

/// The parts of "other", one pair at a time: drawing (the loader's work,
/// on its own thread), augmenting (the training's augmentation) and the loss,
/// forward and backward, libtorch's and the fused one, at each thread
/// count the settings use.
fn time_parts(
    args: &Args,
    (w, h): (usize, usize),
    base: &TrainConfig,
    settings: &[Setting],
) -> anyhow::Result<()> {
    let (augment, loss, comparison) = (&base.augment, &base.loss, base.mixture[0].comparison);
    let mut thread_counts: Vec<i32> = settings.iter().map(|s| s.threads).collect();
    thread_counts.sort();
    thread_counts.dedup();
    for &t in &thread_counts {
        tch::set_num_threads(t);
        let mut sampler = sampler(args, w, h)?;
        let mut rng = ChaCha8Rng::seed_from_u64(2);
        let (mut draw, mut aug, mut fwd, mut bwd, mut fused_s) =
            (Vec::new(), Vec::new(), Vec::new(), Vec::new(), Vec::new());
        let mut counts = (0, 0);
        for _ in 0..5 {
            let t0 = Instant::now();
            let mut pair = sampler.sample(comparison, &mut rng)?;
            let t1 = Instant::now();
            augment_pair(&mut pair, augment, &mut rng);
            let t2 = Instant::now();
            let da = Tensor::randn([3, h as i64, w as i64], (Kind::Float, Device::Cpu))
                .set_requires_grad(true);
            let db = Tensor::randn([3, h as i64, w as i64], (Kind::Float, Device::Cpu))
                .set_requires_grad(true);
            let t3 = Instant::now();
            let parts = contrastive_loss(&da, &db, &pair.correspondences, comparison, loss)?;
            let _ = parts.total.double_value(&[]);
            let t4 = Instant::now();
            parts.total.backward();
            let t5 = Instant::now();
            let fused = contrastive_loss_fused(&da, &db, &pair.correspondences, comparison, loss)?;
            fused.total.backward();
            fused_s.push(t5.elapsed().as_secs_f64());
            draw.push((t1 - t0).as_secs_f64());
            aug.push((t2 - t1).as_secs_f64());
            fwd.push((t4 - t3).as_secs_f64());
            bwd.push((t5 - t4).as_secs_f64());
            counts = (parts.num_matches, parts.num_non_matches);
        }
        println!(
            "{t} thread(s), one pair ({} matches, {} non-matches): drawn {:.1} ms, augmented {:.1} ms, loss forward {:.1} ms, backward {:.1} ms; fused loss forward and backward {:.1} ms",
            counts.0,
            counts.1,
            median(draw) * 1e3,
            median(aug) * 1e3,
            median(fwd) * 1e3,
            median(bwd) * 1e3,
            median(fused_s) * 1e3
        );
    }

    Ok(())
}

/// The networks to time: the declared training's, or the named ones at `--input-scale`.
fn networks(args: &Args, declared: Option<&TrainConfig>) -> Vec<(String, NetworkConfig)> {
    let all: [(&str, Backbone, i64); 7] = [
        ("light", Backbone::Resnet18, 8),
        ("paper", Backbone::Resnet34, 8),
        ("small", Backbone::SmallFcn { width: 32 }, 8),
        ("unet16", Backbone::UNet { width: 16, context: false }, 2),
        ("unet24", Backbone::UNet { width: 24, context: false }, 2),
        ("unet32", Backbone::UNet { width: 32, context: false }, 2),
        ("unet32-context", Backbone::UNet { width: 32, context: true }, 2),
    ];
    let wanted: Vec<&str> = args.networks.iter().map(|s| s.trim()).collect();
    match declared {
        Some(cfg) => vec![("the declared network".to_string(), cfg.network.clone())],
        None => all
            .into_iter()
            .filter(|(k, ..)| wanted.contains(k))
            .map(|(name, backbone, stride)| {
                let mut network = NetworkConfig::paper(3).with_backbone(backbone);
                network.output_stride = stride;
                network.input_scale = args.input_scale;
                (name.to_string(), network)
            })
            .collect(),
    }
}

/// One setting's row: FLOPs of a step, the machine's peak, and the medians of the steps.
struct Measured {
    flops: f64,
    peak: f64,
    wall_s: f64,
    network_s: f64,
    other_s: f64,
}

fn measure(
    args: &Args,
    declared: Option<&TrainConfig>,
    network: &NetworkConfig,
    s: &Setting,
    (w, h): (usize, usize),
) -> anyhow::Result<Measured> {
    tch::set_num_threads(s.threads);
    let mut cfg = match declared {
        Some(c) => TrainConfig { checkpoint_every: 0, ..c.clone() },
        None => TrainConfig::paper(network.clone()),
    };
    cfg.device = don_vocab::Device::Cpu;
    cfg.steps = 3 + args.steps;
    cfg.pairs_per_step = s.pairs;
    cfg.precision = s.precision;
    cfg.channels_last = s.channels_last;
    cfg.fused_loss = s.fused_loss;
    cfg.replicas = s.replicas;
    // FLOPs of one step's forward and backward, counted as they run.
    let flops = {
        let mut net = DenseObjectNet::new(network, Device::Cpu)?;
        net.set_precision(s.precision);
        net.set_channels_last(s.channels_last);
        let batch =
            Tensor::rand([2 * s.pairs as i64, 3, h as i64, w as i64], (Kind::Float, Device::Cpu));
        let (_, f) = count_flops(|| net.forward_t(&batch, true));
        f.forward + f.backward
    };
    let peak_before = peak_gflops(don_learn::network::compute_kind(s.precision));
    let mut trainer = Trainer::new(cfg, None)?;
    let mut sampler = sampler(args, w, h)?;
    let (mut net, mut other, mut whole) = (Vec::new(), Vec::new(), Vec::new());
    let mut last = Instant::now();
    trainer.run(sampler.as_mut(), &mut |r| {
        if r.step >= 3 {
            net.push(r.seconds_network);
            other.push(r.seconds_other);
            whole.push(last.elapsed().as_secs_f64());
        }
        last = Instant::now();
        ControlFlow::Continue(())
    })?;
    // Measured again after the steps, the better of the two kept: on a shared machine a slow
    // moment during one measurement would otherwise put the step above its "peak".
    let peak = peak_before.max(peak_gflops(don_learn::network::compute_kind(s.precision)));
    Ok(Measured {
        flops,
        peak,
        wall_s: median(whole),
        network_s: median(net),
        other_s: median(other),
    })
}

fn main() -> anyhow::Result<()> {
    let args = <Args as clap::Parser>::parse();
    if !args.glibc_heap_defaults {
        don_learn::heap::keep_freed_memory();
    }
    let (h, w): (usize, usize) = args
        .size
        .split_once('x')
        .and_then(|(a, b)| Some((a.parse().ok()?, b.parse().ok()?)))
        .ok_or_else(|| anyhow::anyhow!("--size {}: HxW", args.size))?;
    let (steps, attempts) = (args.steps, args.attempts);
    let settings: Vec<Setting> =
        args.settings.iter().map(|s| Setting::parse(s)).collect::<anyhow::Result<_>>()?;
    // The declared training, if named: its network replaces the named networks.
    let declared: Option<TrainConfig> = match &args.config {
        Some(path) => Some(
            serde_json::from_slice(&std::fs::read(path)?)
                .map_err(|e| anyhow::anyhow!("{}: not a train config.json: {e}", path.display()))?,
        ),
        None => None,
    };
    let parts_base =
        declared.clone().unwrap_or_else(|| TrainConfig::paper(NetworkConfig::paper(3)));
    time_parts(&args, (w, h), &parts_base, &settings)?;

    let pairs = match (&args.pool, &args.config) {
        (p, _) if !p.is_empty() => format!("the pairs of {}", p[0].display()),
        _ => "synthetic pairs".to_string(),
    };
    let training = match &args.config {
        Some(c) => format!("the training of {}", c.display()),
        None => "the paper's training".to_string(),
    };
    println!(
        "step roofline: {w}x{h} images, {pairs}, {training}, CPU, {attempts} match attempts and {} non-matches per match, {steps} measured steps after 3 warm-up",
        PoolSamplerConfig::DEFAULT.non_matches_per_match
    );
    let networks = networks(&args, declared.as_ref());
    for (name, network) in networks {
        println!("\n{name} (input scale {}):", network.input_scale);
        println!(
            "{:<38} {:>9} {:>9} {:>9} {:>7} {:>10} {:>9} {:>7} {:>8} {:>6}",
            "setting",
            "GFLOP/st",
            "s/step",
            "net s",
            "other%",
            "GFLOP/s",
            "peak",
            "of peak",
            "pairs/s",
            "×ref"
        );
        let mut reference = None;
        for s in &settings {
            let m = measure(&args, declared.as_ref(), &network, s, (w, h))?;
            let achieved = m.flops / m.network_s / 1e9;
            let pairs_per_s = s.pairs as f64 / m.wall_s;
            let reference = *reference.get_or_insert(pairs_per_s);
            println!(
                "{:<38} {:>9.2} {:>9.4} {:>9.4} {:>6.1}% {:>10.1} {:>9.1} {:>6.1}% {:>8.2} {:>6.2}",
                s.label(),
                m.flops / 1e9,
                m.wall_s,
                m.network_s,
                100.0 * m.other_s / (m.network_s + m.other_s),
                achieved,
                m.peak,
                100.0 * achieved / m.peak,
                pairs_per_s,
                pairs_per_s / reference
            );
        }
    }
    Ok(())
}
