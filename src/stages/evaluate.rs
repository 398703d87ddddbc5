//! `evaluate`: correspondence accuracy of a trained model on held-out scenes
//! (paper §5.1, Figures 3–4), with the simulator's exact correspondences in
//! place of human labels.
//!
//! Pairs of held-out frames (within a scene, and, the paper's headline,
//! across scenes: other configurations and deformations of the object) get
//! ground-truth matches from `gt/`; each match u_a is looked up in B by the
//! nearest descriptor (eq. 6) over the whole image and restricted to the
//! object; chance (a random pick on the object, or in the image) is scored
//! on the same rows. Output: `matches.csv` (the authors' columns),
//! `summary.json` (per mode, the model's summary and chance's),
//! `figure3b_<mode>.png` (CDF of normalised pixel error),
//! `figure3c_<mode>.png` (CDF of the fraction of object pixels closer than
//! the truth), `cdf.json` (the curves, for suites), `headline.txt` (printed
//! by `don run`), and for D = 2 `figure4_scatter.png`. The `keypoints` mode
//! (`don_eval::keypoints`) looks every named keypoint up `lookups_per_keypoint`
//! times across scenes and instances of a class, seen and unseen objects apart:
//! `keypoints.csv`, summaries `keypoints`, `keypoints_seen`, `keypoints_unseen`,
//! and per keypoint (`keypoints_summary.json`, a table in the headline) the
//! median 3D error, within 2 cm, swapped and off the object, over the image and
//! on the object, beside chance and the oracle. The work is
//! `don_eval::heldout::run`.

use don::kind::{InputSlot, KindDef, Output, ParamError, Params, SuiteComparison};
use don::vocab::EvalMode;

don::params! {
    pub struct EvaluateParams {
        /// Image pairs per mode (the authors: 100).
        #[range(1, 10_000)]
        pub pairs: u64 = 100,
        /// Ground-truth matches per pair (the authors: 100).
        #[range(1, 10_000)]
        pub matches_per_pair: u64 = 100,
        /// Which pairs: within_scene, across_scene (the paper's headline), keypoints (named keypoints across scenes and instances of a class; `keypoints.csv`, `keypoints_summary.json`).
        pub modes: Vec<EvalMode> = vec![EvalMode::WithinScene, EvalMode::AcrossScene],
        /// The keypoints mode's lookups of every keypoint (each keypoint the same number, so none rests on a few).
        #[range(1, 10_000)]
        pub lookups_per_keypoint: u64 = 30,
        /// Within-scene pairs need this much camera translation, metres (the authors: 5 cm).
        #[range(0, 2)]
        pub min_translation_m: f64 = 0.05,
        /// Range of the 3D-error CDF whose area above the curve is reported, metres.
        #[range(0.001, 1)]
        pub area_limit_m: f64 = 0.1,
        /// libtorch threads (declared, as in train, so results are byte-identical).
        #[range(1, 256)]
        pub torch_threads: u64 = 2,
        /// Pixels per object in the D = 2 descriptor scatter (Figure 4).
        #[range(0, 1_000_000)]
        pub scatter_pixels: u64 = 10_000,
    }
}

impl Params for EvaluateParams {
    fn validate(&self) -> Result<(), ParamError> {
        if self.modes.is_empty() {
            return Err(ParamError::on(
                "modes",
                format!("name at least one of {}", <EvalMode as don::vocab::Word>::names()),
            ));
        }
        Ok(())
    }
}

static INPUTS: [InputSlot; 2] = [
    InputSlot::one("train", "the model"),
    InputSlot::one("collect", "held-out scans (their gt/ gives the truth)"),
];

pub fn kind() -> KindDef {
    let def = KindDef::new::<EvaluateParams>(
        "evaluate",
        9,
        "Correspondence accuracy on held-out scenes against the simulator's exact matches.",
        &INPUTS,
    )
    .reading_ground_truth()
    .with_threads(|p: &EvaluateParams| p.torch_threads)
    .with_outputs(&[Output::Summary, Output::Curves])
    .compared_as(SuiteComparison::Matches);
    #[cfg(don_worker)]
    let def = def.with_run(run::run);
    def
}

#[cfg(don_worker)]
mod run {
    use super::EvaluateParams;
    use don::kind::StageCtx;
    use don_dataset::scene::{Scene, names, read_rgb_png};
    use don_dataset::truth::SceneTruth;
    use don_eval::heldout::{EvalConfig, HeldOut};
    use don_eval::keypoints::KeypointSources;

    /// The keypoints of the held-out scenes' objects (exact, from the object models) and the
    /// objects the model trained on (older train artifacts do not say: then neither seen nor unseen).
    fn keypoint_sources(
        model: &don::kind::InputArtifact,
        held: &[HeldOut],
    ) -> anyhow::Result<KeypointSources> {
        let mut keypoints = std::collections::BTreeMap::new();
        // Once per object, not per scene: the keypoints come from building the object's model.
        let names: std::collections::BTreeSet<&str> =
            held.iter().flat_map(|h| &h.scene.objects).map(|o| o.name.as_str()).collect();
        // a scene's objects.json may name what is no library object (clutter, an imported log's)
        for (name, object) in names.into_iter().filter_map(|n| Some((n, n.parse().ok()?))) {
            let k = don_sim::keypoints(object);
            if !k.is_empty() {
                keypoints.insert(name.to_string(), k);
            }
        }
        let trained_objects = match model.path(don_learn::outputs::TRAINED_OBJECTS) {
            Ok(path) if path.exists() => Some(don_dataset::scene::read_json(&path)?),
            _ => None,
        };
        Ok(KeypointSources { keypoints, trained_objects })
    }

    pub fn run(p: EvaluateParams, ctx: &mut StageCtx) -> anyhow::Result<()> {
        let model = ctx.input("train")?;
        let (net, cfg) = crate::stages::open_model(model, p.torch_threads)?;
        let collect = ctx.input("collect")?;
        let mut held = Vec::new();
        for name in collect.list("scenes")? {
            let index: u64 = name.parse()?;
            let scene = Scene::open(collect.path(names::scene_dir(index))?)?;
            let truth = SceneTruth::open(
                &collect.path(format!("{}/gt", names::scene_dir(index)))?,
                scene.camera,
            )?;
            held.push(HeldOut { index, scene, truth });
        }
        let eval = EvalConfig {
            pairs: p.pairs,
            matches_per_pair: p.matches_per_pair,
            lookups_per_keypoint: p.lookups_per_keypoint,
            modes: p.modes.clone(),
            min_translation_m: p.min_translation_m,
            area_limit_m: p.area_limit_m,
            scatter_pixels: if cfg.network.descriptor_dim == 2 { p.scatter_pixels } else { 0 },
            seed: ctx.seed(),
            chance_seed: ctx.seed_for("chance", 0),
            keypoints: if p.modes.contains(&don::vocab::EvalMode::Keypoints) {
                keypoint_sources(model, &held)?
            } else {
                Default::default()
            },
        };
        let mut describe =
            |path: &std::path::Path| crate::stages::descriptor_image(&net, &read_rgb_png(path)?);
        let progress = ctx.progress();
        let out = ctx.out_dir().to_path_buf();
        don_eval::heldout::run(
            &eval,
            &held,
            &mut describe,
            &mut |done, total, mode| progress.set(done, total, mode),
            &out,
        )?;
        Ok(())
    }
}
