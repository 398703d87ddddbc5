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
        /// Weight of each comparison type: single_object_within_scene, single_object_across_scene, different_object, multi_object_within_scene, synthetic_multi_object. Types with weight 0 get no pool.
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


impl Params for SampleParams {
    fn validate(&self) -> Result<(), ParamError> {
        super::check_mixture(&self.mixture)?;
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
    let def = KindDef::new::<SampleParams>("sample", 5, "Image pairs per comparison type with pixel matches through the reconstruction.", &INPUTS);
    #[cfg(don_worker)]
    let def = def.with_run(run::run).with_report(run::report);
    def
}

#[cfg(don_worker)]
mod run {
    use super::SampleParams;
    use don::kind::{InputArtifact, ReportCtx, StageCtx, derive_seed};
    use don_dataset::correspond::{Match, MatchParams, PixelSet, View, find_matches};
    use don_dataset::layering::layer_matches;
    use don_dataset::pairs::{PairParams, pick_pair};
    use don_dataset::pools::{Overlay, Pair, Pools, has_matches, match_file, read_matches, read_pools, write_matches};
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
                Some(Pair { scene_a: s.index, frame_a: a, scene_b: s.index, frame_b: b, matches: 0, overlay: None })
            }
            "single_object_across_scene" => {
                let a = single[pick(&single, rng)?];
                let others: Vec<&SceneData> = single.iter().copied().filter(|s| s.index != a.index && s.objects == a.objects).collect();
                let b = others[pick(&others, rng)?];
                Some(Pair { scene_a: a.index, frame_a: frame(a, rng), scene_b: b.index, frame_b: frame(b, rng), matches: 0, overlay: None })
            }
            "different_object" => {
                let a = single[pick(&single, rng)?];
                let others: Vec<&SceneData> = single.iter().copied().filter(|s| s.objects != a.objects).collect();
                let b = others[pick(&others, rng)?];
                Some(Pair { scene_a: a.index, frame_a: frame(a, rng), scene_b: b.index, frame_b: frame(b, rng), matches: 0, overlay: None })
            }
            "synthetic_multi_object" => {
                // The overlay comes from another object's scene where there is
                // one, else from another scene of the same object.
                let base = single[pick(&single, rng)?];
                let mut tops: Vec<&SceneData> = single.iter().copied().filter(|s| s.objects != base.objects).collect();
                if tops.is_empty() {
                    tops = single.iter().copied().filter(|s| s.index != base.index).collect();
                }
                let top = tops[pick(&tops, rng)?];
                let (a, b) = pick_pair(&base.kept, &base.scene.poses, &thresholds, rng)?;
                let (oa, ob) = pick_pair(&top.kept, &top.scene.poses, &thresholds, rng)?;
                let overlay = Overlay { scene: top.index, frame_a: oa, frame_b: ob, base_matches: 0 };
                Some(Pair { scene_a: base.index, frame_a: a, scene_b: base.index, frame_b: b, matches: 0, overlay: Some(overlay) })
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
                            let mut matches = matches_of(by_index[&pair.scene_a], pair.frame_a, pair.frame_b, p.mask_matches, &p, &mut rng)?;
                            if let Some(o) = &mut pair.overlay {
                                // Only the overlay's object is pasted, so its matches are drawn on its mask.
                                let top = by_index[&o.scene];
                                let on_top = matches_of(top, o.frame_a, o.frame_b, true, &p, &mut rng)?;
                                let (layered, from_base) = layer_matches(&matches, &on_top, &read_mask(&top.masks, o.frame_a)?, &read_mask(&top.masks, o.frame_b)?);
                                o.base_matches = from_base;
                                matches = layered;
                            }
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

    /// The matches of frames `fa`, `fb` of one scene, drawn on mask A or over the whole image.
    fn matches_of(s: &SceneData, fa: usize, fb: usize, on_mask: bool, p: &SampleParams, rng: &mut SplitMix64) -> anyhow::Result<Vec<Match>> {
        let cam = &s.scene.camera;
        let (da, db) = (read_rendered_depth(&s.fused, fa)?, read_rendered_depth(&s.fused, fb)?);
        let from = if on_mask { PixelSet::from_mask(&read_mask(&s.masks, fa)?, |m| m > 0) } else { PixelSet::whole(cam.width, cam.height) };
        let params = MatchParams { attempts: p.match_attempts as usize, depth_tolerance_m: p.depth_tolerance_m as f32, edge_margin_px: p.edge_margin_px as u32, ..MatchParams::default() };
        let va = View { k: cam, camera_to_world: &s.scene.poses[fa], depth: &da };
        let vb = View { k: cam, camera_to_world: &s.scene.poses[fb], depth: &db };
        Ok(find_matches(va, vb, &from, &params, rng))
    }

    fn needs(kind: &str) -> &'static str {
        match kind {
            "single_object_within_scene" => "a single-object scene with frames whose poses differ enough",
            "multi_object_within_scene" => "a scene with several objects",
            "single_object_across_scene" => "two single-object scenes of the same object",
            "different_object" => "single-object scenes of different objects",
            "synthetic_multi_object" => "two single-object scenes with frames whose poses differ enough",
            _ => "scenes",
        }
    }

    /// Matches against the simulator's exact correspondences (tests and the
    /// paper's claim rest on this): the share within 2 px, per pool. For
    /// synthetic pairs each layer is checked against its own scene's truth,
    /// and the base's surviving matches against the overlay's true silhouette
    /// (a survivor under it was occluded and should have been dropped).
    pub fn report(_: SampleParams, ctx: &ReportCtx) -> anyhow::Result<serde_json::Value> {
        let pools = read_pools(&ctx.output)?;
        let collect: &InputArtifact = ctx.input("collect")?;
        let mut truths: BTreeMap<u64, SceneTruth> = BTreeMap::new();
        let mut open = |scene: u64| -> anyhow::Result<SceneTruth> {
            if let Some(t) = truths.get(&scene) {
                return Ok(t.clone());
            }
            let rel = names::scene_dir(scene);
            let camera = Scene::open(collect.path(&rel)?)?.camera;
            let t = SceneTruth::open(&collect.path(format!("{rel}/gt"))?, camera)?;
            truths.insert(scene, t.clone());
            Ok(t)
        };
        let mut out = serde_json::Map::new();
        for (kind, pairs) in &pools.pools {
            if !don_dataset::pools::has_matches(kind) {
                continue;
            }
            let (mut checked, mut within_2px, mut hidden, mut under_overlay) = (0usize, 0usize, 0usize, 0usize);
            for (i, pair) in pairs.iter().enumerate().take(50) {
                let matches = read_matches(&ctx.output.join(match_file(kind, i)))?;
                // (scene, frame A, frame B, matches) per layer: the base, then any overlay.
                let mut layers = vec![(pair.scene_a, pair.frame_a, pair.frame_b, &matches[..])];
                if let Some(o) = &pair.overlay {
                    layers = vec![(pair.scene_a, pair.frame_a, pair.frame_b, &matches[..o.base_matches]), (o.scene, o.frame_a, o.frame_b, &matches[o.base_matches..])];
                }
                for (layer, (scene, frame_a, frame_b, ms)) in layers.iter().copied().enumerate() {
                    let truth = open(scene)?;
                    let (fa, fb) = (truth.frame(frame_a)?, truth.frame(frame_b)?);
                    if layer == 1 {
                        // The base's survivors under the overlay's true silhouette.
                        under_overlay += layers[0].3.iter().filter(|m| fa.object.data[m.a as usize] > 0 || fb.object.data[m.b as usize] > 0).count();
                    }
                    let w = truth.camera.width;
                    for m in ms {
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
            }
            let mut entry = serde_json::json!({
                "pairs_checked": pairs.len().min(50),
                "matches_checked": checked,
                "fraction_within_2px_of_truth": within_2px as f64 / checked.max(1) as f64,
                "fraction_hidden_or_off_surface_in_truth": hidden as f64 / checked.max(1) as f64,
            });
            if pairs.iter().any(|p| p.overlay.is_some()) {
                entry["fraction_under_overlay_in_truth"] = serde_json::json!(under_overlay as f64 / checked.max(1) as f64);
            }
            out.insert(kind.clone(), entry);
        }
        Ok(serde_json::Value::Object(out))
    }
}
