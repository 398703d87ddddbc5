//! `train`: a dense descriptor network trained with the pixelwise
//! contrastive loss (paper §3.1–3.3, eqs. 1–5) on the pools of `sample`,
//! with the images of `collect` and the masks of `mask`.
//!
//! Each step draws its comparison type from the mixture (the train stage's
//! own `mixture`, else its preset's, else the pools'), takes a random pair of
//! that pool, draws non-matches per match from mask B (half on the object,
//! half on the background, none near the match), augments, and takes an Adam
//! step. The named procedures of the paper are presets; explicit params win.
//! Checkpoints live in the stage's scratch folder, so an interrupted run
//! resumes (to float round-off: a resumed run is not bit-identical to an
//! uninterrupted one); the artifact holds only the finished model: `model.safetensors`,
//! `config.json`, `steps.csv`, `curves.png`, `descriptors/*.png`.

use don::kind::{InputSlot, KindDef, ParamError, Params};
use std::collections::BTreeMap;

/// The named training procedures (REFERENCE.md) and what each sets.
pub const PRESETS: &[&str] = &["standard-SO", "no-hard-neg", "no-masking", "Schmidt", "without-DR", "specific", "consistent"];

/// (hard-negative scaling, domain randomisation, pools must be unmasked, mixture)
pub fn preset(name: &str) -> Option<(bool, bool, bool, Option<BTreeMap<String, f64>>)> {
    let within = |w: f64, other: Option<(&str, f64)>| {
        let mut m = BTreeMap::from([("single_object_within_scene".to_string(), w)]);
        if let Some((k, v)) = other {
            m.insert(k.to_string(), v);
        }
        Some(m)
    };
    Some(match name {
        "standard-SO" => (true, true, false, None),
        "no-hard-neg" => (false, true, false, None),
        "no-masking" => (true, true, true, None),
        "Schmidt" => (false, false, true, None),
        "without-DR" => (true, false, false, None),
        // The authors' code: 0.25 different-object, 0.75 within-scene.
        "specific" => (true, true, false, within(0.75, Some(("different_object", 0.25)))),
        "consistent" => (true, true, false, within(1.0, None)),
        _ => return None,
    })
}

don::params! {
    pub struct TrainParams {
        /// Named procedure: standard-SO, no-hard-neg, no-masking, Schmidt, without-DR, specific, consistent. Explicit params below override it.
        pub preset: String = "standard-SO".into(),
        /// Divide the non-match loss by the hard negatives (eq. 5) instead of all non-matches (eq. 2). Unset: from the preset.
        pub hard_negative_scaling: Option<bool> = None,
        /// Background domain randomisation. Unset: from the preset.
        pub domain_randomization: Option<bool> = None,
        /// Random 180° rotation of images (and their pixels).
        pub rotate_180: bool = true,
        /// Comparison-type weights; empty: the preset's, else the sample stage's.
        pub mixture: BTreeMap<String, f64> = BTreeMap::new(),
        /// Backbone: resnet34 (the paper's), resnet18, small (a light plain FCN) or unet (a small U-Net of residual blocks with skips, for training from scratch on a CPU).
        pub backbone: String = "resnet34".into(),
        /// Channels of the first stage of the small and unet backbones.
        pub small_width: u64 = 32,
        /// Output stride of a ResNet backbone before upsampling: 8 (the paper's), 16 or 32.
        pub output_stride: u64 = 8,
        /// The network sees images resized by this factor (0.5: a quarter of the pixels, about 4x faster); descriptors are upsampled back to full size.
        pub input_scale: f64 = 1.0,
        /// Descriptor dimension D.
        pub descriptor_dim: u64 = 3,
        /// Optimizer steps, one image pair each (the paper: 3500).
        pub steps: u64 = 3500,
        /// Adam's learning rate.
        pub learning_rate: f64 = 1e-4,
        /// L2 weight decay.
        pub weight_decay: f64 = 1e-4,
        /// Learning-rate factor applied every lr_decay_every steps.
        pub lr_decay: f64 = 0.9,
        pub lr_decay_every: u64 = 250,
        /// Margin M of non-matches on the object and on the background.
        pub margin: f64 = 0.5,
        /// Non-matches per match (half on the object, half on the background).
        pub non_matches_per_match: u64 = 150,
        /// Matches used per step at most (drawn from the pair's pool).
        pub max_matches: u64 = 5000,
        /// Pixel pairs of an across-scene or different-object comparison.
        pub blind_non_matches: u64 = 5000,
        /// A local safetensors file of ImageNet weights with torchvision names; empty: random initialisation. Nothing is downloaded.
        pub pretrained: String = String::new(),
        /// auto (CUDA when available), cpu or cuda.
        pub device: String = "auto".into(),
        /// Steps between checkpoints (in the stage's scratch folder).
        pub checkpoint_every: u64 = 250,
        /// libtorch threads. Its results differ in the last bits with the thread count, so it is declared here (not taken from --threads) to keep the artifact byte-identical on every run.
        pub torch_threads: u64 = 2,
        /// Frames not used by any training pair rendered as descriptor images.
        pub preview_frames: u64 = 3,
    }
}

impl Params for TrainParams {
    fn validate(&self) -> Result<(), ParamError> {
        if preset(&self.preset).is_none() {
            let hint = don::error::closest(&self.preset, PRESETS.iter().copied()).map_or(String::new(), |c| format!(" (did you mean `{c}`?)"));
            return Err(ParamError::on("preset", format!("unknown preset `{}`{hint}; the presets are: {}", self.preset, PRESETS.join(", "))));
        }
        if !["resnet34", "resnet18", "small", "unet"].contains(&self.backbone.as_str()) {
            return Err(ParamError::on("backbone", "must be resnet34, resnet18, small or unet"));
        }
        if ![8, 16, 32].contains(&self.output_stride) {
            return Err(ParamError::on("output_stride", "must be 8, 16 or 32"));
        }
        if !["auto", "cpu", "cuda"].contains(&self.device.as_str()) {
            return Err(ParamError::on("device", "must be auto, cpu or cuda"));
        }
        if self.steps == 0 || self.descriptor_dim == 0 {
            return Err(ParamError::on("steps", "steps and descriptor_dim must be at least 1"));
        }
        super::check_mixture(&self.mixture)?;
        if !(self.input_scale > 0.0 && self.input_scale <= 1.0) {
            return Err(ParamError::on("input_scale", "must be above 0 and at most 1"));
        }
        if !(self.learning_rate > 0.0) || !(self.margin > 0.0) {
            return Err(ParamError::on("learning_rate", "learning_rate and margin must be above 0"));
        }
        Ok(())
    }
}

static INPUTS: [InputSlot; 3] = [
    InputSlot::one("sample", "the pools of pairs and matches"),
    InputSlot::one("collect", "the scans the pools were drawn from (images)"),
    InputSlot::one("mask", "object masks (non-matches, domain randomisation)"),
];

pub fn kind() -> KindDef {
    let def = KindDef::new::<TrainParams>("train", 5, "Trains the dense descriptor network with the pixelwise contrastive loss.", &INPUTS);
    #[cfg(don_worker)]
    let def = def.with_run(run::run);
    def
}

#[cfg(don_worker)]
pub(crate) mod run {
    use super::{TrainParams, preset};
    use don::kind::{InputArtifact, StageCtx};
    use don_dataset::correspond::{Match, NonMatchParams, NonMatchSet, PixelSet, Regions, sample_non_matches};
    use don_dataset::layering::{layer_masks, paste};
    use don_dataset::pools::{Pools, match_file, read_matches, read_pools};
    use don_dataset::rng::SplitMix64;
    use don_dataset::scene::{names, read_mask, read_rgb_png};
    use don_learn::train::{MixtureEntry, OptimizerConfig, Start};
    use don_learn::{Backbone, Comparison, Correspondences, DeviceChoice, LossConfig, Mask, NetworkConfig, PairSample, PairSampler, PixelPairs, RgbImage, TrainConfig, Trainer};
    use rand::RngCore;
    use rand_chacha::ChaCha8Rng;
    use std::collections::BTreeMap;
    use std::io::Write;
    use std::ops::ControlFlow;
    use std::path::PathBuf;

    pub fn comparison(name: &str) -> Option<Comparison> {
        Comparison::ALL.into_iter().find(|c| c.name() == name)
    }

    pub fn network_config(p: &TrainParams) -> NetworkConfig {
        let backbone = match p.backbone.as_str() {
            "resnet18" => Backbone::Resnet18,
            "small" => Backbone::SmallFcn { width: p.small_width as i64 },
            "unet" => Backbone::UNet { width: p.small_width as i64 },
            _ => Backbone::Resnet34,
        };
        let stride = match p.backbone.as_str() {
            "small" => 8,
            "unet" => 2,
            _ => p.output_stride as i64,
        };
        NetworkConfig { backbone, output_stride: stride, input_scale: p.input_scale, ..NetworkConfig::paper(p.descriptor_dim as i64) }
    }

    /// Draws training pairs from the pools: images from collect, masks from mask.
    pub struct PoolSampler {
        pools: Pools,
        collect: InputArtifact,
        masks: InputArtifact,
        pool_dir: PathBuf,
        p: TrainParams,
    }

    impl PoolSampler {
        pub fn new(ctx: &StageCtx, p: &TrainParams) -> anyhow::Result<PoolSampler> {
            let sample = ctx.input("sample")?;
            let pool_dir = sample.path(".")?;
            Ok(PoolSampler { pools: read_pools(&pool_dir)?, collect: ctx.input("collect")?.clone(), masks: ctx.input("mask")?.clone(), pool_dir, p: p.clone() })
        }
        pub fn pools(&self) -> &Pools {
            &self.pools
        }
        fn rgb(&self, scene: u64, frame: usize) -> anyhow::Result<don_geometry::image::Image<[u8; 3]>> {
            read_rgb_png(&self.collect.path(format!("{}/{}", names::scene_dir(scene), names::rgb(frame)))?)
        }
        fn mask(&self, scene: u64, frame: usize) -> anyhow::Result<don_geometry::image::MaskImage> {
            read_mask(&self.masks.path(names::scene_dir(scene))?, frame)
        }
    }

    fn learn_rgb(img: don_geometry::image::Image<[u8; 3]>) -> anyhow::Result<RgbImage> {
        RgbImage::new(img.width as usize, img.height as usize, img.data.into_iter().flatten().collect())
    }

    fn to_learn_mask(m: &don_geometry::image::MaskImage) -> anyhow::Result<Mask> {
        Mask::new(m.width as usize, m.height as usize, m.data.iter().map(|&x| x > 0).collect())
    }

    fn pairs(a: Vec<u32>, b: Vec<u32>) -> PixelPairs {
        PixelPairs::new(a.into_iter().map(i64::from).collect(), b.into_iter().map(i64::from).collect())
    }

    impl PairSampler for PoolSampler {
        fn sample(&mut self, comparison: Comparison, rng: &mut ChaCha8Rng) -> anyhow::Result<PairSample> {
            let pool = self.pools.pools.get(comparison.name()).ok_or_else(|| anyhow::anyhow!("the sample stage built no pool of {}", comparison.name()))?;
            anyhow::ensure!(!pool.is_empty(), "the pool of {} is empty", comparison.name());
            let mut r = SplitMix64::new(rng.next_u64());
            // Pairs without matches are skipped for within-scene types (a few tries).
            let mut idx = r.below(pool.len());
            let masks = |i: usize| -> anyhow::Result<_> { Ok((self.mask(pool[i].scene_a, pool[i].frame_a)?, self.mask(pool[i].scene_b, pool[i].frame_b)?)) };
            let (mut ma, mut mb) = if comparison.is_within_scene() {
                for _ in 0..32 {
                    if pool[idx].matches > 0 {
                        break;
                    }
                    idx = r.below(pool.len());
                }
                masks(idx)?
            } else {
                // Across scenes or objects the non-matches lie on both masks: a
                // frame that shows no object (empty mask) is redrawn (a few tries).
                let mut tries = 0;
                loop {
                    let (ma, mb) = masks(idx)?;
                    if tries == 32 || (ma.data.iter().any(|&m| m > 0) && mb.data.iter().any(|&m| m > 0)) {
                        break (ma, mb);
                    }
                    tries += 1;
                    idx = r.below(pool.len());
                }
            };
            let pair = &pool[idx];
            let (mut ia, mut ib) = (self.rgb(pair.scene_a, pair.frame_a)?, self.rgb(pair.scene_b, pair.frame_b)?);
            if let Some(o) = &pair.overlay {
                // Synthetic multi-object: the overlay's object pasted on top; the match file is of the layered images.
                let (oa, ob) = (self.mask(o.scene, o.frame_a)?, self.mask(o.scene, o.frame_b)?);
                paste(&mut ia.data, &self.rgb(o.scene, o.frame_a)?.data, &oa);
                paste(&mut ib.data, &self.rgb(o.scene, o.frame_b)?.data, &ob);
                (ma, mb) = (layer_masks(&ma, &oa), layer_masks(&mb, &ob));
            }
            let mut corr = Correspondences::default();
            if comparison.is_within_scene() {
                let mut matches: Vec<Match> = read_matches(&self.pool_dir.join(match_file(comparison.name(), idx)))?;
                // A seeded partial shuffle keeps at most max_matches.
                let keep = (self.p.max_matches as usize).min(matches.len());
                for i in 0..keep {
                    let j = i + r.below(matches.len() - i);
                    matches.swap(i, j);
                }
                matches.truncate(keep);
                let regions = Regions::from_mask(&mb);
                let nm = sample_non_matches(&matches, &regions, &NonMatchParams { per_match: self.p.non_matches_per_match as usize, ..NonMatchParams::default() }, &mut r);
                // Non-matches drawn per match keep A implied (the loss broadcasts it).
                let non_matches = |set: NonMatchSet| -> PixelPairs {
                    let b: Vec<i64> = set.b.iter().map(|&x| i64::from(x)).collect();
                    match set.a {
                        None => PixelPairs::shared(matches.iter().map(|m| i64::from(m.a)).collect(), b, set.per_match),
                        Some(a) => PixelPairs::new(a.into_iter().map(i64::from).collect(), b),
                    }
                };
                corr.masked_non_matches = non_matches(nm.object);
                corr.background_non_matches = non_matches(nm.background);
                corr.matches = pairs(matches.iter().map(|m| m.a).collect(), matches.iter().map(|m| m.b).collect());
            } else {
                // Across scenes or objects: pixel pairs between the two masks, every one a non-match.
                let (sa, sb) = (PixelSet::from_mask(&ma, |m| m > 0), PixelSet::from_mask(&mb, |m| m > 0));
                anyhow::ensure!(!sa.is_empty() && !sb.is_empty(), "32 draws of {} pairs all had a frame with an empty mask (no object in view)", comparison.name());
                let n = self.p.blind_non_matches as usize;
                let a = (0..n).map(|_| sa.get(r.below(sa.len())).index).collect();
                let b = (0..n).map(|_| sb.get(r.below(sb.len())).index).collect();
                corr.blind_non_matches = pairs(a, b);
            }
            Ok(PairSample { image_a: learn_rgb(ia)?, image_b: learn_rgb(ib)?, mask_a: Some(to_learn_mask(&ma)?), mask_b: Some(to_learn_mask(&mb)?), correspondences: corr })
        }
    }

    pub fn train_config(p: &TrainParams, pools: &Pools, seed: u64) -> anyhow::Result<TrainConfig> {
        let (hard_neg, dr, needs_unmasked, preset_mixture) = preset(&p.preset).expect("validated preset");
        if needs_unmasked && pools.mask_matches {
            anyhow::bail!("preset `{}` trains on matches drawn over the whole image, but the sample stage drew them on the mask: set `mask_matches = false` on it", p.preset);
        }
        let weights: BTreeMap<String, f64> = if !p.mixture.is_empty() { p.mixture.clone() } else { preset_mixture.unwrap_or_else(|| pools.mixture.clone()) };
        let mut mixture = Vec::new();
        for (name, w) in weights.into_iter().filter(|(_, w)| *w > 0.0) {
            anyhow::ensure!(pools.pools.contains_key(&name), "the mixture asks for {name}, but the sample stage built no pool of it (add it to the sample stage's mixture)");
            mixture.push(MixtureEntry { comparison: comparison(&name).ok_or_else(|| anyhow::anyhow!("unknown comparison {name}"))?, weight: w });
        }
        let mut cfg = TrainConfig::paper(network_config(p));
        cfg.loss = LossConfig { margin_masked: p.margin, margin_background: p.margin, margin_cross_object: p.margin, hard_negative_scaling: p.hard_negative_scaling.unwrap_or(hard_neg), ..LossConfig::default() };
        cfg.augment.domain_randomize = p.domain_randomization.unwrap_or(dr);
        cfg.augment.rotate_180 = p.rotate_180;
        cfg.mixture = mixture;
        cfg.optimizer = OptimizerConfig { learning_rate: p.learning_rate, weight_decay: p.weight_decay, lr_decay_every: p.lr_decay_every, lr_decay_gamma: p.lr_decay, ..OptimizerConfig::default() };
        cfg.steps = p.steps;
        cfg.seed = seed;
        cfg.device = match p.device.as_str() {
            "cpu" => DeviceChoice::Cpu,
            "cuda" => DeviceChoice::Cuda,
            _ => DeviceChoice::Auto,
        };
        cfg.checkpoint_every = p.checkpoint_every;
        cfg.pretrained = (!p.pretrained.is_empty()).then(|| PathBuf::from(&p.pretrained));
        Ok(cfg)
    }

    pub fn run(p: TrainParams, ctx: &mut StageCtx) -> anyhow::Result<()> {
        tch::set_num_threads(p.torch_threads.max(1) as i32);
        let mut sampler = PoolSampler::new(ctx, &p)?;
        let cfg = train_config(&p, sampler.pools(), ctx.seed())?;
        std::fs::write(ctx.out_dir().join("config.json"), serde_json::to_vec_pretty(&cfg)?)?;
        let checkpoints = ctx.scratch_dir()?.join("checkpoints");
        let mut trainer = Trainer::new(cfg.clone(), Some(&checkpoints))?;
        match trainer.start() {
            Start::Random => println!("training starts from random initialisation (no pretrained file named)"),
            Start::Pretrained(r) => println!("training starts from {}: {} tensors loaded, {} missing", p.pretrained, r.loaded.len(), r.missing.len()),
            Start::Resumed { step, checkpoint } => println!("resuming from the checkpoint at step {step} ({})", checkpoint.display()),
        }
        println!("device: {:?}, libtorch threads: {}, mixture: {:?}", cfg.device.resolve()?, p.torch_threads, cfg.mixture.iter().map(|m| (m.comparison.name(), m.weight)).collect::<Vec<_>>());
        let progress = ctx.progress().clone();
        let total = p.steps;
        trainer.run(&mut sampler, &mut |r| {
            progress.set(r.step + 1, total, &format!("loss {:.4}", r.loss));
            ControlFlow::Continue(())
        })?;
        let out = ctx.out_dir();
        let mut csv = std::fs::File::create(out.join("steps.csv"))?;
        writeln!(csv, "{}", don_learn::StepRecord::CSV_HEADER)?;
        for r in trainer.records() {
            writeln!(csv, "{}", r.csv_row())?;
        }
        don_learn::descriptor_image::training_curves(trainer.records(), 25).save(&out.join("curves.png"))?;
        previews(&p, ctx, &sampler, trainer.net())?;
        trainer.net().save(&out.join("model.safetensors"))?;
        let (net, other, share) = don_learn::StepRecord::timing_summary(trainer.records());
        println!("seconds per step: network {net:.3}, everything else {other:.3} ({:.1}% of the step)", 100.0 * share);
        let last = trainer.records().last().map(|r| r.loss).unwrap_or(f64::NAN);
        println!("trained {} steps, final loss {last:.4}", trainer.records().len());
        Ok(())
    }

    /// Descriptor images (D = 3 as RGB, masked and unmasked) of frames no training pair used.
    fn previews(p: &TrainParams, ctx: &StageCtx, sampler: &PoolSampler, net: &don_learn::DenseObjectNet) -> anyhow::Result<()> {
        if p.descriptor_dim != 3 || p.preview_frames == 0 {
            return Ok(());
        }
        let used: std::collections::BTreeSet<(u64, usize)> = sampler.pools.pools.values().flatten().flat_map(|x| [(x.scene_a, x.frame_a), (x.scene_b, x.frame_b)]).collect();
        let collect = ctx.input("collect")?;
        let mut candidates = Vec::new();
        for name in collect.list("scenes")? {
            let scene: u64 = name.parse()?;
            let frames = don_dataset::scene::Scene::open(collect.path(names::scene_dir(scene))?)?.frames();
            candidates.extend((0..frames).filter(|f| !used.contains(&(scene, *f))).map(|f| (scene, f)));
        }
        let dir = ctx.out_dir().join("descriptors");
        std::fs::create_dir_all(&dir)?;
        let n = p.preview_frames as usize;
        for k in 0..n.min(candidates.len()) {
            let (scene, frame) = candidates[k * candidates.len() / n];
            let rgb = learn_rgb(sampler.rgb(scene, frame)?)?;
            let mask = to_learn_mask(&sampler.mask(scene, frame)?)?;
            let d = don_learn::train::descriptors(net, &rgb);
            let stem = format!("{scene:06}_{frame:06}");
            don_learn::descriptor_image::write_png(&dir.join(format!("{stem}_rgb.png")), &rgb)?;
            don_learn::descriptor_image::write_png(&dir.join(format!("{stem}_descriptors.png")), &don_learn::descriptor_image::descriptor_rgb(&d, None)?)?;
            don_learn::descriptor_image::write_png(&dir.join(format!("{stem}_descriptors_masked.png")), &don_learn::descriptor_image::descriptor_rgb(&d, Some(&mask))?)?;
        }
        Ok(())
    }
}
