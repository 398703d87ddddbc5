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

use don::kind::{InputSlot, KindDef, ParamError, Params};
use std::collections::BTreeMap;

don::params! {
    pub struct SampleParams {
        /// Weight of each comparison type: single_object_within_scene, single_object_across_scene, different_object, multi_object_within_scene (synthetic_multi_object is not built yet). Types with weight 0 get no pool.
        pub mixture: BTreeMap<String, f64> = BTreeMap::from([("single_object_within_scene".to_string(), 1.0)]),
        /// Image pairs drawn per comparison type.
        pub pairs_per_type: u64 = 400,
        /// Pixels of A tried per pair (the authors: 10 000).
        pub match_attempts: u64 = 10_000,
        /// Draw matches on the object mask (false: the whole image, the no-masking ablation).
        pub mask_matches: bool = true,
        /// Largest depth disagreement of a match in B, metres (the authors: 3 mm).
        pub depth_tolerance_m: f64 = 0.003,
        /// Matches keep this many pixels away from depth edges of the reconstruction (0: none).
        pub edge_margin_px: u64 = 2,
        /// Pairs within a scene: least camera translation, metres (or rotation below).
        pub min_translation_m: f64 = 0.2,
        /// Pairs within a scene: least camera rotation, degrees (or translation above).
        pub min_rotation_deg: f64 = 20.0,
    }
}

const BUILT: &[&str] = &["single_object_within_scene", "single_object_across_scene", "different_object", "multi_object_within_scene"];

impl Params for SampleParams {
    fn validate(&self) -> Result<(), ParamError> {
        for (k, w) in &self.mixture {
            if !BUILT.contains(&k.as_str()) {
                let msg = if k == "synthetic_multi_object" {
                    "synthetic_multi_object pairs are not built yet; use the other comparison types".to_string()
                } else {
                    let hint = don::error::closest(k, BUILT.iter().copied()).map_or(String::new(), |c| format!(" (did you mean `{c}`?)"));
                    format!("unknown comparison type `{k}`{hint}; the types are: {}", BUILT.join(", "))
                };
                return Err(ParamError::on("mixture", msg));
            }
            if !(*w >= 0.0 && w.is_finite()) {
                return Err(ParamError::on("mixture", format!("weight of `{k}` must be ≥ 0")));
            }
        }
        if !self.mixture.values().any(|w| *w > 0.0) {
            return Err(ParamError::on("mixture", "at least one comparison type needs a weight above 0"));
        }
        if self.pairs_per_type == 0 || self.match_attempts == 0 {
            return Err(ParamError::on("pairs_per_type", "pairs_per_type and match_attempts must be at least 1"));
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
    let def = KindDef::new::<SampleParams>("sample", 2, "Image pairs per comparison type with pixel matches through the reconstruction.", &INPUTS);
    #[cfg(don_worker)]
    let def = def.with_run(run::run).with_report(run::report);
    def
}

#[cfg(don_worker)]
mod run {
    use super::SampleParams;
    use don::kind::{InputArtifact, ReportCtx, StageCtx, derive_seed};
    use don_dataset::correspond::{MatchParams, PixelSet, View, find_matches};
    use don_dataset::pairs::{PairParams, pick_pair};
    use don_dataset::pools::{Pair, Pools, has_matches, match_file, read_matches, read_pools, write_matches};
    use don_dataset::rng::SplitMix64;
    use don_dataset::scene::{Scene, names, read_json, read_mask, read_rendered_depth};
    use don_dataset::truth::{SceneTruth, exact_match};
    use rayon::prelude::*;
    use std::collections::BTreeMap;
    use std::path::PathBuf;
    use std::sync::atomic::{AtomicU64, Ordering};

    struct SceneData {
        index: u64,
        scene: Scene,
        kept: Vec<usize>,
        fused: PathBuf,
        masks: PathBuf,
        objects: Vec<String>,
    }

    fn scenes(ctx: &StageCtx) -> anyhow::Result<Vec<SceneData>> {
        let (collect, fuse, mask, down) = (ctx.input("collect")?, ctx.input("fuse")?, ctx.input("mask")?, ctx.input("downsample")?);
        let mut out = Vec::new();
        for name in collect.list("scenes")? {
            let index: u64 = name.parse().map_err(|_| anyhow::anyhow!("unexpected scene folder {name}"))?;
            let rel = names::scene_dir(index);
            let scene = Scene::open(collect.path(&rel)?)?;
            let kept: Vec<usize> = read_json(&down.path(format!("{rel}/{}", names::KEPT_FRAMES))?)?;
            let objects = scene.objects.iter().map(|o| o.name.clone()).collect();
            out.push(SceneData { index, scene, kept, fused: fuse.path(&rel)?, masks: mask.path(&rel)?, objects });
        }
        anyhow::ensure!(!out.is_empty(), "the collect input has no scenes");
        Ok(out)
    }

    /// Pair `i` of a pool: which scenes and frames (no matches yet).
    fn draw_pair(kind: &str, data: &[SceneData], p: &SampleParams, rng: &mut SplitMix64) -> Option<Pair> {
        let thresholds = PairParams { min_translation_m: p.min_translation_m, min_rotation_deg: p.min_rotation_deg };
        let single: Vec<&SceneData> = data.iter().filter(|s| s.objects.len() == 1).collect();
        let pick = |v: &[&SceneData], rng: &mut SplitMix64| -> Option<usize> { (!v.is_empty()).then(|| rng.below(v.len())) };
        let frame = |s: &SceneData, rng: &mut SplitMix64| s.kept[rng.below(s.kept.len())];
        match kind {
            "single_object_within_scene" | "multi_object_within_scene" => {
                let pool: Vec<&SceneData> = if kind.starts_with("single") { single.clone() } else { data.iter().filter(|s| s.objects.len() > 1).collect() };
                let s = pool[pick(&pool, rng)?];
                let (a, b) = pick_pair(&s.kept, &s.scene.poses, &thresholds, rng)?;
                Some(Pair { scene_a: s.index, frame_a: a, scene_b: s.index, frame_b: b, matches: 0 })
            }
            "single_object_across_scene" => {
                let a = single[pick(&single, rng)?];
                let others: Vec<&SceneData> = single.iter().copied().filter(|s| s.index != a.index && s.objects == a.objects).collect();
                let b = others[pick(&others, rng)?];
                Some(Pair { scene_a: a.index, frame_a: frame(a, rng), scene_b: b.index, frame_b: frame(b, rng), matches: 0 })
            }
            "different_object" => {
                let a = single[pick(&single, rng)?];
                let others: Vec<&SceneData> = single.iter().copied().filter(|s| s.objects != a.objects).collect();
                let b = others[pick(&others, rng)?];
                Some(Pair { scene_a: a.index, frame_a: frame(a, rng), scene_b: b.index, frame_b: frame(b, rng), matches: 0 })
            }
            _ => None,
        }
    }

    pub fn run(p: SampleParams, ctx: &mut StageCtx) -> anyhow::Result<()> {
        let data = scenes(ctx)?;
        let by_index: BTreeMap<u64, &SceneData> = data.iter().map(|s| (s.index, s)).collect();
        let cam = data[0].scene.camera;
        let kinds: Vec<&String> = p.mixture.iter().filter(|(_, w)| **w > 0.0).map(|(k, _)| k).collect();
        let total = kinds.len() as u64 * p.pairs_per_type;
        let done = AtomicU64::new(0);
        let progress = ctx.progress().clone();
        let pool = rayon::ThreadPoolBuilder::new().num_threads(ctx.threads()).build()?;
        let mut pools = BTreeMap::new();
        for kind in kinds {
            std::fs::create_dir_all(ctx.out_dir().join(format!("matches/{kind}")))?;
            let seed = ctx.seed_for("pool", 0) ^ derive_seed(ctx.seed(), kind);
            let pairs: Vec<Pair> = pool.install(|| {
                (0..p.pairs_per_type as usize)
                    .into_par_iter()
                    .map(|i| -> anyhow::Result<Pair> {
                        // Each pair has its own stream: the same pools whatever the thread count.
                        let mut rng = SplitMix64::new(derive_seed(seed, &i.to_string()));
                        let mut pair = draw_pair(kind, &data, &p, &mut rng).ok_or_else(|| anyhow::anyhow!("no scenes fit comparison type `{kind}` (it needs {})", needs(kind)))?;
                        if has_matches(kind) {
                            let s = by_index[&pair.scene_a];
                            let (da, db) = (read_rendered_depth(&s.fused, pair.frame_a)?, read_rendered_depth(&s.fused, pair.frame_b)?);
                            let from = if p.mask_matches { PixelSet::from_mask(&read_mask(&s.masks, pair.frame_a)?, |m| m > 0) } else { PixelSet::whole(cam.width, cam.height) };
                            let params = MatchParams { attempts: p.match_attempts as usize, depth_tolerance_m: p.depth_tolerance_m as f32, edge_margin_px: p.edge_margin_px as u32, ..MatchParams::default() };
                            let va = View { k: &s.scene.camera, camera_to_world: &s.scene.poses[pair.frame_a], depth: &da };
                            let vb = View { k: &s.scene.camera, camera_to_world: &s.scene.poses[pair.frame_b], depth: &db };
                            let matches = find_matches(va, vb, &from, &params, &mut rng);
                            write_matches(&ctx.out_dir().join(match_file(kind, i)), &matches)?;
                            pair.matches = matches.len();
                        }
                        let n = done.fetch_add(1, Ordering::Relaxed) + 1;
                        progress.set(n, total, kind);
                        Ok(pair)
                    })
                    .collect::<anyhow::Result<Vec<_>>>()
            })?;
            let with = pairs.iter().filter(|x| x.matches > 0).count();
            let mean = pairs.iter().map(|x| x.matches).sum::<usize>() as f64 / pairs.len().max(1) as f64;
            println!("{kind}: {} pairs, {with} with matches, {mean:.0} matches per pair", pairs.len());
            pools.insert(kind.clone(), pairs);
        }
        let out = Pools { format: 1, width: cam.width, height: cam.height, mask_matches: p.mask_matches, mixture: p.mixture.clone(), pools };
        std::fs::write(ctx.out_dir().join("pools.json"), serde_json::to_vec_pretty(&out)?)?;
        Ok(())
    }

    fn needs(kind: &str) -> &'static str {
        match kind {
            "single_object_within_scene" => "a single-object scene with frames whose poses differ enough",
            "multi_object_within_scene" => "a scene with several objects",
            "single_object_across_scene" => "two single-object scenes of the same object",
            "different_object" => "single-object scenes of different objects",
            _ => "scenes",
        }
    }

    /// Matches against the simulator's exact correspondences (tests and the
    /// paper's claim rest on this): the share within 2 px, per pool.
    pub fn report(_: SampleParams, ctx: &ReportCtx) -> anyhow::Result<serde_json::Value> {
        let pools = read_pools(&ctx.output)?;
        let collect: &InputArtifact = ctx.input("collect")?;
        let mut out = serde_json::Map::new();
        for (kind, pairs) in &pools.pools {
            if !don_dataset::pools::has_matches(kind) {
                continue;
            }
            let (mut checked, mut within_2px, mut hidden) = (0usize, 0usize, 0usize);
            for (i, pair) in pairs.iter().enumerate().take(50) {
                let rel = names::scene_dir(pair.scene_a);
                let scene = Scene::open(collect.path(&rel)?)?;
                let truth = SceneTruth::open(&collect.path(format!("{rel}/gt"))?, scene.camera)?;
                let (fa, fb) = (truth.frame(pair.frame_a)?, truth.frame(pair.frame_b)?);
                let w = scene.camera.width;
                for m in read_matches(&ctx.output.join(match_file(kind, i)))? {
                    checked += 1;
                    match exact_match(&truth, &fa, m.a, &truth, &fb, 0.005) {
                        Some(t) => {
                            let d = ((t % w) as f64 - (m.b % w) as f64).hypot((t / w) as f64 - (m.b / w) as f64);
                            within_2px += usize::from(d <= 2.0);
                        }
                        None => hidden += 1,
                    }
                }
            }
            out.insert(
                kind.clone(),
                serde_json::json!({
                    "pairs_checked": pairs.len().min(50),
                    "matches_checked": checked,
                    "fraction_within_2px_of_truth": within_2px as f64 / checked.max(1) as f64,
                    "fraction_hidden_or_off_surface_in_truth": hidden as f64 / checked.max(1) as f64,
                }),
            );
        }
        Ok(serde_json::Value::Object(out))
    }
}
