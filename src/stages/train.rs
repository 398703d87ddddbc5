//! `train`: the descriptor network trained with the pixelwise contrastive loss (paper §3.1–3.3,
//! eqs. 1–5) on the pools of `sample`, images of `collect`, masks of `mask`. Presets name the paper's
//! procedures; explicit params win. Checkpoints go in the scratch folder (a resumed run matches to float
//! round-off); the artifact: `model.safetensors`, `config.json`, `trained_objects.json`, `steps.csv`, `curves.png`, `descriptors/`.

use don::kind::{InputSlot, KindDef, Output, ParamError, Params};
use don::vocab::{
    Backbone, Comparison, Device, NonMatchCombine, NonMatchRegion, Precision, Preset,
};
// The defaults the library's config types state, read from them: one value each.
use don_learn_config::{
    AugmentConfig, LossConfig, NetworkConfig, OptimizerConfig, PixelWeighting, PoolSamplerConfig,
    TrainConfig,
};

don::params! {
    pub struct TrainParams {
        /// Named procedure (REFERENCE.md). Explicit params below override it.
        pub preset: Preset = Preset::StandardSo,
        /// Divide the non-match loss by the hard negatives (eq. 5) instead of all non-matches (eq. 2). Unset: from the preset.
        pub hard_negative_scaling: Option<bool> = None,
        /// Background domain randomisation. Unset: from the preset.
        pub domain_randomization: Option<bool> = None,
        /// Random 180° rotation of images (and their pixels).
        pub rotate_180: bool = AugmentConfig::DEFAULT.rotate_180,
        /// In-plane rotation (not in the paper) of each image by an angle uniform within ±this many degrees about its centre, after the 180° flip; a pair whose pixel is turned out of the image is dropped. Which part is which must then come from how it looks, not where it lies in the image. 0: off.
        #[range(0, 180)]
        #[added_in(6)]
        pub rotation_max_deg: f64 = AugmentConfig::DEFAULT.rotation_max_deg,
        /// Zoom (not in the paper) of each image about its centre by a factor `zoom_max^u`, `u` uniform in [−1, 1] (as far in as out), in the same resampling as the in-plane rotation; a pair whose pixel leaves the image or is skipped is dropped. Views from nearer and further then show a part at sizes the scans did not. 1: off.
        #[range(1, 4)]
        #[added_in(6)]
        pub zoom_max: f64 = AugmentConfig::DEFAULT.zoom_max,
        /// Photometric jitter (not in the paper), each image independently: exposure uniform within ±this many EV, white balance per channel within a third of it; 0: off. The simulated days differ in exposure and white balance, which a within-scene pair never shows.
        #[range(0, 3)]
        pub photometric_jitter_ev: f64 = AugmentConfig::DEFAULT.photometric_jitter_ev,
        /// Comparison-type weights; empty: the preset's, else the sample stage's.
        #[range(0, 1000)]
        pub mixture: std::collections::BTreeMap<Comparison, f64> = Default::default(),
        /// Backbone: resnet34 (the paper's), resnet18, small (a light plain FCN) or unet (a small U-Net of residual blocks with skips, for training from scratch on a CPU).
        pub backbone: Backbone = Backbone::Resnet34,
        /// Channels of the first stage of the small and unet backbones.
        #[range(4, 256)]
        pub small_width: u64 = 32,
        /// Output stride before upsampling: 8 (the paper's), 16 or 32 for a ResNet; the small FCN has 8, the U-Net 2. Unset: the backbone's first.
        #[range(1, 32)]
        pub output_stride: Option<u64> = None,
        /// The network sees images resized by this factor (0.5: a quarter of the pixels, about 4x faster); descriptors are upsampled back to full size.
        #[range(0.05, 1)]
        pub input_scale: f64 = NetworkConfig::PAPER.input_scale,
        /// Descriptor dimension D.
        #[range(1, 64)]
        pub descriptor_dim: u64 = NetworkConfig::PAPER.descriptor_dim as u64,
        /// Optimizer steps, pairs_per_step image pairs each (the paper: 3500 of one pair).
        #[range(1, 1_000_000)]
        pub steps: u64 = TrainConfig::PAPER_STEPS,
        /// Image pairs per step, all of the step's comparison type, each drawn and augmented on its own; the loss is their mean (1: the paper's).
        #[range(1, 64)]
        pub pairs_per_step: u64 = TrainConfig::PAIRS_PER_STEP,
        /// Copies of the network (not in the paper) that train a step's pairs apart and at once, pairs_per_step / replicas each, on torch_threads / replicas of libtorch's threads each; their gradients are summed into the one Adam step. Batch norm's statistics are then each copy's own pairs' (the running ones their mean), so the numbers are not those of one network. Must divide pairs_per_step.
        #[range(1, 64)]
        #[added_in(6)]
        pub replicas: u64 = TrainConfig::REPLICAS,
        /// What the network computes in: float32, or bf16 (activations and convolutions in bfloat16, float32 master weights and loss) where the CPU has bf16 units.
        pub precision: Precision = TrainConfig::PRECISION,
        /// Activations laid out channels-last (NHWC), which oneDNN's CPU convolutions run faster; the same numbers up to rounding.
        pub channels_last: bool = TrainConfig::CHANNELS_LAST,
        /// The loss in one pass in Rust over the pixel pairs, pairs of a step in parallel, its gradient handed to libtorch (`don_learn::fused_loss`): the same loss up to rounding, several times faster on a CPU.
        pub fused_loss: bool = TrainConfig::FUSED_LOSS,
        /// Adam's learning rate.
        #[range(1e-08, 1)]
        pub learning_rate: f64 = OptimizerConfig::DEFAULT.learning_rate,
        /// L2 weight decay.
        #[range(0, 1)]
        pub weight_decay: f64 = OptimizerConfig::DEFAULT.weight_decay,
        /// Learning-rate factor applied every lr_decay_every steps.
        #[range(0.01, 1)]
        pub lr_decay: f64 = OptimizerConfig::DEFAULT.lr_decay_gamma,
        /// Steps between learning-rate decays (0: a constant rate).
        #[range(0, 10_000_000)]
        pub lr_decay_every: u64 = OptimizerConfig::DEFAULT.lr_decay_every,
        /// Margin M of non-matches on the object (M_masked); also the background's and the cross-object loss's where they are unset (the authors: 0.5 each).
        #[range(0, 10)]
        pub margin: f64 = LossConfig::DEFAULT.margin_masked,
        /// M_background, the margin of non-matches off the object; unset: margin.
        #[range(0, 10)]
        #[added_in(6)]
        pub margin_background: Option<f64> = None,
        /// The margin of the cross-object loss (across-scene and different-object pairs); unset: margin_background's (the authors').
        #[range(0, 10)]
        #[added_in(6)]
        pub margin_cross_object: Option<f64> = None,
        /// Divide the cross-object loss by its hard negatives (eq. 5) instead of all its pixel pairs, whatever hard_negative_scaling says (the paper: on).
        #[added_in(6)]
        pub hard_negative_scaling_cross_object: bool =
            LossConfig::DEFAULT.hard_negative_scaling_cross_object,
        /// How the masked and background non-matches form L_non-matches: pooled (one eq. 2/5 over their union, the authors') or separate (each normalised by its own count, the two terms added).
        #[added_in(6)]
        pub non_match_combine: NonMatchCombine = LossConfig::DEFAULT.non_match_combine,
        /// Within a scene, L = match_loss_weight · L_matches + non_match_loss_weight · L_non-matches (the authors' options).
        #[range(0, 100)]
        pub match_loss_weight: f64 = LossConfig::DEFAULT.match_weight,
        /// See match_loss_weight.
        #[range(0, 100)]
        pub non_match_loss_weight: f64 = LossConfig::DEFAULT.non_match_weight,
        /// Non-match regions whose hinge terms are weighted by min(‖u − u_match‖, pixel_margin) / pixel_margin in B (the authors' use_l2_pixel_loss_on_*; their star_bot config: masked).
        pub l2_pixel_loss_on: Vec<NonMatchRegion> = Vec::new(),
        /// M_pixel of that weighting, pixels (the authors: 50).
        #[range(1, 1000)]
        pub pixel_margin: f64 = PixelWeighting::AUTHORS_MAX_DISTANCE_PX,
        /// Non-matches per match (half on the object, half on the background).
        #[range(0, 10_000)]
        pub non_matches_per_match: u64 = PoolSamplerConfig::DEFAULT.non_matches_per_match as u64,
        /// Matches used per step at most (drawn from the pair's pool).
        #[range(1, 100_000)]
        pub max_matches: u64 = PoolSamplerConfig::DEFAULT.max_matches as u64,
        /// Pixel pairs of an across-scene or different-object comparison.
        #[range(0, 1_000_000)]
        pub blind_non_matches: u64 = PoolSamplerConfig::DEFAULT.blind_non_matches as u64,
        /// A local safetensors file of ImageNet weights with torchvision names; empty: random initialisation. Nothing is downloaded.
        pub pretrained: String = String::new(),
        /// Where libtorch runs: auto (CUDA when available), cpu or cuda.
        pub device: Device = Device::Auto,
        /// Steps between checkpoints (in the stage's scratch folder).
        #[range(0, 10_000_000)]
        pub checkpoint_every: u64 = TrainConfig::CHECKPOINT_EVERY,
        /// libtorch threads. Its results differ in the last bits with the thread count, so it is declared here (not taken from --threads) to keep the artifact byte-identical on every run.
        #[range(1, 256)]
        pub torch_threads: u64 = 2,
        /// Frames not used by any training pair rendered as descriptor images.
        #[range(0, 100)]
        pub preview_frames: u64 = 3,
    }
}

impl Params for TrainParams {
    fn validate(&self) -> Result<(), ParamError> {
        if self.output_stride.is_some_and(|s| !self.backbone.output_strides().contains(&s)) {
            return Err(ParamError::on(
                "output_stride",
                format!(
                    "the {} backbone takes output_stride {:?}",
                    self.backbone,
                    self.backbone.output_strides()
                ),
            ));
        }
        if !self.pairs_per_step.is_multiple_of(self.replicas) {
            return Err(ParamError::on(
                "replicas",
                format!("must divide pairs_per_step ({})", self.pairs_per_step),
            ));
        }
        super::check_mixture(&self.mixture)?;
        // The ranges hold the rest (input_scale, steps, learning_rate, pixel_margin, the loss weights); a margin of 0 is no hinge.
        for (name, margin) in [
            ("margin", Some(self.margin)),
            ("margin_background", self.margin_background),
            ("margin_cross_object", self.margin_cross_object),
        ] {
            if margin.is_some_and(|m| m <= 0.0) {
                return Err(ParamError::on(name, "must be above 0"));
            }
        }
        Ok(())
    }
}

static INPUTS: [InputSlot; 4] = [
    InputSlot::one("sample", "the pools of pairs and matches"),
    InputSlot::one("collect", "the scans the pools were drawn from (images)"),
    InputSlot::one("mask", "object masks (non-matches, domain randomisation)"),
    InputSlot::optional(
        "train",
        "a pretraining: a model of the same network whose weights start this one (other objects, other scenes; shared through the cache by every training that names it)",
    ),
];

pub fn kind() -> KindDef {
    let def = KindDef::new::<TrainParams>(
        "train",
        6,
        "Trains the dense descriptor network with the pixelwise contrastive loss.",
        &INPUTS,
    )
    .with_threads(|p: &TrainParams| p.torch_threads)
    .with_outputs(&[Output::Steps, Output::DescriptorPictures]);
    #[cfg(don_worker)]
    let def = def.with_run(run::run);
    def
}

#[cfg(don_worker)]
pub(crate) mod run {
    use super::TrainParams;
    use don::kind::StageCtx;
    use don::vocab::NonMatchRegion;
    use don_dataset::pools::Pools;
    use don_learn::{
        LossConfig, NetworkConfig, PoolSampler, PoolSamplerConfig, StepRecord, TrainConfig,
        Trainer,
        augment::AugmentConfig,
        loss::PixelWeighting,
        outputs,
        train::{MixtureEntry, OptimizerConfig},
    };

    pub fn network_config(p: &TrainParams) -> NetworkConfig {
        // validate keeps output_stride to what the backbone can be built with.
        let (backbone, output_stride) = (
            don_learn::Backbone::declared(p.backbone, p.small_width as i64),
            p.output_stride.unwrap_or(p.backbone.output_strides()[0]) as i64,
        );
        NetworkConfig {
            backbone,
            output_stride,
            input_scale: p.input_scale,
            ..NetworkConfig::paper(p.descriptor_dim as i64)
        }
    }

    pub fn train_config(p: &TrainParams, pools: &Pools, seed: u64) -> anyhow::Result<TrainConfig> {
        let preset = p.preset.settings();
        if preset.needs_unmasked_matches && pools.mask_matches {
            anyhow::bail!(
                "preset `{}` trains on matches drawn over the whole image, but the sample stage drew them on the mask: set `mask_matches = false` on it",
                p.preset
            );
        }
        let weights = if !p.mixture.is_empty() {
            p.mixture.clone()
        } else {
            preset.mixture.unwrap_or_else(|| pools.mixture.clone())
        };
        let mixture: Vec<MixtureEntry> = weights
            .into_iter()
            .filter(|(_, w)| *w > 0.0)
            .map(|(comparison, weight)| MixtureEntry { comparison, weight })
            .collect();
        if let Some(m) = mixture.iter().find(|m| !pools.pools.contains_key(&m.comparison)) {
            anyhow::bail!(
                "the mixture asks for {}, but the sample stage built no pool of it (add it to the sample stage's mixture)",
                m.comparison
            );
        }
        let hard_negative_scaling = p.hard_negative_scaling.unwrap_or(preset.hard_negative_scaling);
        let (match_weight, non_match_weight, on) =
            (p.match_loss_weight, p.non_match_loss_weight, |r| p.l2_pixel_loss_on.contains(&r));
        let pixel_weighting = (!p.l2_pixel_loss_on.is_empty()).then(|| PixelWeighting {
            masked: on(NonMatchRegion::Masked),
            background: on(NonMatchRegion::Background),
            max_distance_px: p.pixel_margin,
        });
        let margin_background = p.margin_background.unwrap_or(p.margin);
        let (margin_cross_object, hard_negative_scaling_cross_object) = (
            p.margin_cross_object.unwrap_or(margin_background),
            p.hard_negative_scaling_cross_object,
        );
        let loss = LossConfig {
            margin_masked: p.margin,
            margin_background,
            margin_cross_object,
            hard_negative_scaling,
            hard_negative_scaling_cross_object,
            match_weight,
            non_match_weight,
            pixel_weighting,
            non_match_combine: p.non_match_combine,
        };
        let augment = AugmentConfig {
            domain_randomize: p.domain_randomization.unwrap_or(preset.domain_randomization),
            rotate_180: p.rotate_180,
            rotation_max_deg: p.rotation_max_deg,
            zoom_max: p.zoom_max,
            photometric_jitter_ev: p.photometric_jitter_ev,
            ..AugmentConfig::DEFAULT
        };
        let optimizer = OptimizerConfig {
            learning_rate: p.learning_rate,
            weight_decay: p.weight_decay,
            lr_decay_every: p.lr_decay_every,
            lr_decay_gamma: p.lr_decay,
            ..OptimizerConfig::DEFAULT
        };
        let pretrained =
            (!p.pretrained.is_empty()).then(|| std::path::PathBuf::from(&p.pretrained));
        let (steps, device, checkpoint_every) = (p.steps, p.device, p.checkpoint_every);
        let (pairs_per_step, replicas, precision, channels_last, fused_loss) =
            (p.pairs_per_step, p.replicas, p.precision, p.channels_last, p.fused_loss);
        Ok(TrainConfig {
            loss,
            augment,
            mixture,
            optimizer,
            steps,
            seed,
            device,
            checkpoint_every,
            pretrained,
            pairs_per_step,
            replicas,
            precision,
            channels_last,
            fused_loss,
            ..TrainConfig::paper(network_config(p))
        })
    }

    /// The objects of the scenes the pools draw from (evaluate's keypoint mode tells seen objects from unseen by them).
    fn trained_objects(
        pools: &Pools,
        collect: &don::kind::InputArtifact,
    ) -> anyhow::Result<std::collections::BTreeSet<String>> {
        let scenes: std::collections::BTreeSet<u64> =
            pools.pools.values().flatten().flat_map(|p| [p.scene_a, p.scene_b]).collect();
        let mut objects = std::collections::BTreeSet::new();
        for s in scenes {
            let scene = don_dataset::scene::Scene::open(
                collect.path(don_dataset::scene::names::scene_dir(s))?,
            )?;
            objects.extend(scene.objects.into_iter().map(|o| o.name));
        }
        Ok(objects)
    }

    /// The pretraining's model that starts this run, if an input names one: checked before
    /// anything loads to declare the same network and not to compete with a pretrained file.
    fn pretraining(p: &TrainParams, ctx: &StageCtx) -> anyhow::Result<Option<std::path::PathBuf>> {
        let inputs = ctx.inputs_of("train");
        let Some(init) = inputs.first() else { return Ok(None) };
        if !p.pretrained.is_empty() {
            return Err(don::kind::bad_input(format!(
                "both a pretrained file ({}) and a pretraining input (`{}`) start this training: name one",
                p.pretrained, init.stage
            )));
        }
        let theirs: TrainConfig =
            serde_json::from_slice(&std::fs::read(init.path("config.json")?)?)?;
        let ours = network_config(p);
        if theirs.network != ours {
            return Err(don::kind::bad_input(format!(
                "the pretraining `{}` trained another network ({:?}) than this one ({:?}): declare the same backbone, small_width, descriptor_dim and input_scale in both",
                init.stage, theirs.network, ours
            )));
        }
        Ok(Some(init.path("model.safetensors")?))
    }

    pub fn run(p: TrainParams, ctx: &mut StageCtx) -> anyhow::Result<()> {
        don_learn::heap::keep_freed_memory();
        tch::set_num_threads(p.torch_threads.max(1) as i32);
        let init_weights = pretraining(&p, ctx)?;
        let counts = PoolSamplerConfig {
            max_matches: p.max_matches as usize,
            non_matches_per_match: p.non_matches_per_match as usize,
            blind_non_matches: p.blind_non_matches as usize,
        };
        let mut sampler = PoolSampler::new(
            ctx.input("sample")?.path(".")?,
            ctx.input("collect")?.path(".")?,
            ctx.input("mask")?.path(".")?,
            counts,
        )?;
        let mut cfg = train_config(&p, sampler.pools(), ctx.seed())?;
        cfg.init_weights = init_weights;
        // A pool without a match gives a loss with nothing to learn from (libtorch would fail on its gradient).
        for m in cfg.mixture.iter().filter(|m| m.comparison.has_matches()) {
            if sampler.pools().pools[&m.comparison].iter().all(|pair| pair.matches == 0) {
                return Err(don::kind::bad_input(format!(
                    "the sample stage's {} pool has no match in any pair: nothing to learn from; check its log and mask's (the depth units, the up axis, the workspace box)",
                    m.comparison
                )));
            }
        }
        std::fs::write(ctx.out_dir().join("config.json"), serde_json::to_vec_pretty(&cfg)?)?;
        std::fs::write(
            ctx.out_dir().join(outputs::TRAINED_OBJECTS),
            serde_json::to_vec_pretty(&trained_objects(sampler.pools(), ctx.input("collect")?)?)?,
        )?;
        let mut trainer = Trainer::new(cfg.clone(), Some(&ctx.scratch_dir()?.join("checkpoints")))?;
        println!("{}", outputs::start_message(&trainer));
        // steps.csv's rows as they come, for `don view` (a resumed run's start with the checkpoint's).
        let mut live = ctx
            .live_rows(StepRecord::CSV_HEADER, trainer.records().iter().map(StepRecord::csv_row))?;
        trainer.run(&mut sampler, &mut |r| {
            live.append(&r.csv_row());
            ctx.progress().set(r.step + 1, p.steps, &format!("loss {:.4}", r.loss));
            std::ops::ControlFlow::Continue(())
        })?;
        outputs::write_run(ctx.out_dir(), &trainer)?;
        outputs::write_previews(
            &ctx.out_dir().join("descriptors"),
            &sampler,
            &trainer,
            &super::super::scene_indices(ctx.input("collect")?)?,
            p.preview_frames as usize,
        )?;
        println!("{}", outputs::end_message(&trainer));
        Ok(())
    }
}
