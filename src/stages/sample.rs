//! `sample`: image pairs per comparison type and their pixel matches, found
//! through the reconstruction (paper §3.1–3.3). `train` draws from these
//! pools, so ablations that change only the loss reuse them; non-matches are
//! drawn per step in `train`, from the masks.
//!
//! Matches: pixels of A (on mask A, or anywhere with `mask_matches = false`,
//! the no-masking ablation) reprojected through the depth fuse rendered and
//! the recorded poses, with field-of-view and occlusion checks
//! (`don_dataset::correspond`). Pairs within a scene differ in pose by more
//! than `min_translation_m` or `min_rotation_deg`; only frames downsample kept
//! are used. Output: `pools.json` and `matches/` (`don_dataset::pools`).
//! A pool of a type with matches whose pairs hold none is refused (exit 2):
//! training on it would learn nothing (the masks, the depth units or the
//! poses are wrong, or the tolerances too tight).

use don::kind::{InputSlot, KindDef, Output, ParamError, Params};
use don::vocab::Comparison;
use std::collections::BTreeMap;

don::params! {
    pub struct SampleParams {
        /// Weight of each comparison type: single_object_within_scene, single_object_across_scene, different_object, multi_object_within_scene, synthetic_multi_object. Types with weight 0 get no pool.
        #[range(0, 1000)]
        pub mixture: BTreeMap<Comparison, f64> = BTreeMap::from([(Comparison::SingleObjectWithinScene, 1.0)]),
        /// Image pairs drawn per comparison type.
        #[range(1, 100_000)]
        pub pairs_per_type: u64 = 400,
        /// Pixels of A tried per pair (the authors: 10 000).
        #[range(1, 1_000_000)]
        pub match_attempts: u64 = 10_000,
        /// Draw matches on the object mask (false: the whole image, the no-masking ablation).
        pub mask_matches: bool = true,
        /// Largest depth disagreement of a match in B, metres (the authors: 3 mm).
        #[range(0, 0.1)]
        pub depth_tolerance_m: f64 = 0.003,
        /// Matches keep this many pixels away from depth edges of the reconstruction (0: none).
        #[range(0, 50)]
        pub edge_margin_px: u64 = 2,
        /// Pairs within a scene: least camera translation, metres (or rotation below).
        #[range(0, 2)]
        pub min_translation_m: f64 = 0.2,
        /// Pairs within a scene: least camera rotation, degrees (or translation above).
        #[range(0, 180)]
        pub min_rotation_deg: f64 = 20.0,
    }
}

impl Params for SampleParams {
    fn validate(&self) -> Result<(), ParamError> {
        super::check_mixture(&self.mixture)?;
        if !self.mixture.values().any(|w| *w > 0.0) {
            return Err(ParamError::on(
                "mixture",
                "at least one comparison type needs a weight above 0",
            ));
        }
        Ok(())
    }
}

static INPUTS: [InputSlot; 4] = [
    InputSlot::one("collect", "the scans: images, poses, intrinsics"),
    InputSlot::one("fuse", "depth rendered from the reconstruction"),
    InputSlot::one("mask", "object masks"),
    InputSlot::one("downsample", "the frames to use"),
];

pub fn kind() -> KindDef {
    let def = KindDef::new::<SampleParams>(
        "sample",
        5,
        "Image pairs per comparison type with pixel matches through the reconstruction.",
        &INPUTS,
    )
    .with_outputs(&[Output::Matches]);
    #[cfg(don_worker)]
    let def = def.with_run(run::run).with_report(run::report);
    def
}

#[cfg(don_worker)]
mod run {
    use super::SampleParams;
    use don::kind::{ReportCtx, StageCtx, bad_input, derive_seed};
    use don::vocab::Comparison;
    use don_dataset::correspond::MatchParams;
    use don_dataset::pairs::{PairParams, SceneData, draw_pair, pair_matches};
    use don_dataset::pools::{Pair, Pools, match_file, read_pools, write_matches};
    use don_dataset::rng::SplitMix64;
    use don_dataset::truth::MatchTruth;
    use rayon::prelude::*;
    use std::collections::BTreeMap;
    use std::sync::atomic::{AtomicU64, Ordering};

    fn scenes(ctx: &StageCtx) -> anyhow::Result<Vec<SceneData>> {
        let (collect, fuse, mask, down) = (
            ctx.input("collect")?,
            ctx.input("fuse")?,
            ctx.input("mask")?,
            ctx.input("downsample")?,
        );
        let roots = [collect.path(".")?, fuse.path(".")?, mask.path(".")?, down.path(".")?];
        let out = super::super::scene_indices(collect)?
            .into_iter()
            .map(|i| SceneData::open(i, &roots[0], &roots[1], &roots[2], &roots[3]))
            .collect::<anyhow::Result<Vec<_>>>()?;
        anyhow::ensure!(!out.is_empty(), "the collect input has no scenes");
        Ok(out)
    }

    pub fn run(p: SampleParams, ctx: &mut StageCtx) -> anyhow::Result<()> {
        let data = scenes(ctx)?;
        let by_index: BTreeMap<u64, &SceneData> = data.iter().map(|s| (s.index, s)).collect();
        let cam = data[0].scene.camera;
        let thresholds = PairParams {
            min_translation_m: p.min_translation_m,
            min_rotation_deg: p.min_rotation_deg,
        };
        let params = MatchParams {
            attempts: p.match_attempts as usize,
            depth_tolerance_m: p.depth_tolerance_m as f32,
            edge_margin_px: p.edge_margin_px as u32,
            ..MatchParams::default()
        };
        let kinds: Vec<Comparison> =
            p.mixture.iter().filter(|(_, w)| **w > 0.0).map(|(k, _)| *k).collect();
        let total = kinds.len() as u64 * p.pairs_per_type;
        let done = AtomicU64::new(0);
        let progress = ctx.progress().clone();
        let pool = rayon::ThreadPoolBuilder::new().num_threads(ctx.threads()).build()?;
        let mut pools = BTreeMap::new();
        for kind in kinds {
            std::fs::create_dir_all(ctx.out_dir().join(format!("matches/{kind}")))?;
            let seed = ctx.seed_for("pool", 0) ^ derive_seed(ctx.seed(), kind.name());
            let pairs: Vec<Pair> = pool.install(|| {
                (0..p.pairs_per_type as usize)
                    .into_par_iter()
                    .map(|i| -> anyhow::Result<Pair> {
                        // Each pair has its own stream: the same pools whatever the thread count.
                        let mut rng = SplitMix64::new(derive_seed(seed, &i.to_string()));
                        let mut pair = draw_pair(kind, &data, &thresholds, &mut rng).ok_or_else(|| bad_input(format!("no scenes fit comparison type `{kind}` (it needs {}; within a scene, frames {} m or {}° apart)", kind.needs(), p.min_translation_m, p.min_rotation_deg)))?;
                        if kind.has_matches() {
                            let matches = pair_matches(&mut pair, &by_index, p.mask_matches, &params, &mut rng)?;
                            write_matches(&ctx.out_dir().join(match_file(kind, i)), &matches)?;
                            pair.matches = matches.len();
                        }
                        let n = done.fetch_add(1, Ordering::Relaxed) + 1;
                        progress.set(n, total, kind.name());
                        Ok(pair)
                    })
                    .collect::<anyhow::Result<Vec<_>>>()
            })?;
            let with = pairs.iter().filter(|x| x.matches > 0).count();
            let mean =
                pairs.iter().map(|x| x.matches).sum::<usize>() as f64 / pairs.len().max(1) as f64;
            println!(
                "{kind}: {} pairs, {with} with matches, {mean:.0} matches per pair",
                pairs.len()
            );
            if kind.has_matches() && with == 0 {
                return Err(bad_input(format!(
                    "{kind}: none of {} pairs has a match (pixels of A's object mask that reproject onto B's rendered depth within depth_tolerance_m {} m, {} px from depth edges): check mask's masks (its log says how much of the frames they cover), the depth units and the poses (fuse's rendered depth against the raw), or loosen depth_tolerance_m and edge_margin_px",
                    pairs.len(),
                    p.depth_tolerance_m,
                    p.edge_margin_px
                )));
            }
            if kind.has_matches() && with * 2 < pairs.len() {
                println!("warning: {kind}: only {with} of {} pairs have matches", pairs.len());
            }
            pools.insert(kind, pairs);
        }
        let out = Pools {
            format: 1,
            width: cam.width,
            height: cam.height,
            mask_matches: p.mask_matches,
            mixture: p.mixture.clone(),
            pools,
        };
        std::fs::write(ctx.out_dir().join("pools.json"), serde_json::to_vec_pretty(&out)?)?;
        Ok(())
    }

    /// Matches against the simulator's exact correspondences (tests and the
    /// paper's claim rest on this), per pool, over its first 50 pairs.
    pub fn report(_: SampleParams, ctx: &ReportCtx) -> anyhow::Result<serde_json::Value> {
        let (pools, scans) = (read_pools(&ctx.output)?, ctx.input("collect")?.path(".")?);
        let mut out = serde_json::Map::new();
        for (kind, pairs) in pools.pools.iter().filter(|(k, _)| k.has_matches()) {
            let t = MatchTruth::of_pool(&scans, &ctx.output, *kind, pairs, 50)?;
            let mut entry = serde_json::json!({
                "pairs_checked": pairs.len().min(50),
                "matches_checked": t.checked,
                "fraction_within_2px_of_truth": t.share(t.within_2px),
                "fraction_hidden_or_off_surface_in_truth": t.share(t.hidden),
            });
            if pairs.iter().any(|p| p.overlay.is_some()) {
                entry["fraction_under_overlay_in_truth"] =
                    serde_json::json!(t.share(t.under_overlay));
            }
            out.insert(kind.name().to_string(), entry);
        }
        Ok(serde_json::Value::Object(out))
    }
}
