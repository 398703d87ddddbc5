//! `evaluate`: correspondence accuracy of a trained model on held-out scenes
//! (paper §5.1, Figures 3–4), with the simulator's exact correspondences in
//! place of human labels.
//!
//! Pairs of held-out frames (within a scene, and, the paper's headline,
//! across scenes: other configurations and deformations of the object) get
//! ground-truth matches from `gt/`; each match u_a is looked up in B by the
//! nearest descriptor (eq. 6) over the whole image and restricted to the
//! object. Output: `matches.csv` (the authors' columns), `summary.json`,
//! `figure3b_<mode>.png` (CDF of normalised pixel error),
//! `figure3c_<mode>.png` (CDF of the fraction of object pixels closer than
//! the truth), `cdf.json` (the curves, for suites), `headline.txt` (printed
//! by `don run`), and for D = 2 `figure4_scatter.png`.

use don::kind::{InputSlot, KindDef, ParamError, Params};
use don::vocab::EvalMode;

don::params! {
    pub struct EvaluateParams {
        /// Image pairs per mode (the authors: 100).
        pub pairs: u64 = 100,
        /// Ground-truth matches per pair (the authors: 100).
        pub matches_per_pair: u64 = 100,
        /// Which pairs: within_scene, across_scene (the paper's headline), or both.
        pub modes: Vec<EvalMode> = vec![EvalMode::WithinScene, EvalMode::AcrossScene],
        /// Within-scene pairs need this much camera translation, metres (the authors: 5 cm).
        pub min_translation_m: f64 = 0.05,
        /// Range of the 3D-error CDF whose area above the curve is reported, metres.
        pub area_limit_m: f64 = 0.1,
        /// libtorch threads (declared, as in train, so results are byte-identical).
        pub torch_threads: u64 = 2,
        /// Pixels per object in the D = 2 descriptor scatter (Figure 4).
        pub scatter_pixels: u64 = 10_000,
    }
}

impl Params for EvaluateParams {
    fn validate(&self) -> Result<(), ParamError> {
        if self.modes.is_empty() {
            return Err(ParamError::on("modes", "name at least one of within_scene, across_scene"));
        }
        if self.pairs == 0 || self.matches_per_pair == 0 {
            return Err(ParamError::on("pairs", "pairs and matches_per_pair must be at least 1"));
        }
        Ok(())
    }
}

static INPUTS: [InputSlot; 2] = [InputSlot::one("train", "the model"), InputSlot::one("collect", "held-out scans (their gt/ gives the truth)")];

pub fn kind() -> KindDef {
    let def = KindDef::new::<EvaluateParams>("evaluate", 3, "Correspondence accuracy on held-out scenes against the simulator's exact matches.", &INPUTS).reading_ground_truth();
    #[cfg(don_worker)]
    let def = def.with_run(run::run);
    def
}

#[cfg(don_worker)]
mod run {
    use super::EvaluateParams;
    use don::kind::StageCtx;
    use don::vocab::EvalMode;
    use don_dataset::rng::SplitMix64;
    use don_dataset::scene::{Scene, names, read_rgb_png};
    use don_dataset::truth::{FrameTruth, SceneTruth, exact_match};
    use don_eval::metrics::{Descriptors, FrameB, MatchRow, cdf, summarize, to_csv};
    use don_eval::plot::{Chart, PALETTE};
    use don_geometry::camera::translation_distance;
    use don_learn::{DenseObjectNet, RgbImage, TrainConfig};
    use std::collections::BTreeMap;

    struct HeldOut {
        index: u64,
        scene: Scene,
        truth: SceneTruth,
    }

    fn descriptors(net: &DenseObjectNet, rgb: &RgbImage) -> anyhow::Result<Descriptors> {
        let d = don_learn::train::descriptors(net, rgb); // [D, H, W]
        let (dim, h, w) = (d.size()[0] as usize, d.size()[1] as u32, d.size()[2] as u32);
        let hwd = d.permute([1, 2, 0]).contiguous().to_device(tch::Device::Cpu);
        let data = Vec::<f32>::try_from(hwd.flatten(0, -1))?;
        Ok(Descriptors::new(w, h, dim, data))
    }

    pub fn run(p: EvaluateParams, ctx: &mut StageCtx) -> anyhow::Result<()> {
        tch::set_num_threads(p.torch_threads.max(1) as i32);
        let model = ctx.input("train")?;
        let cfg: TrainConfig = serde_json::from_slice(&std::fs::read(model.path("config.json")?)?)?;
        let device = don_learn::resolve_device(cfg.device)?;
        let mut net = DenseObjectNet::new(&cfg.network, device)?;
        net.load(&model.path("model.safetensors")?)?;
        let collect = ctx.input("collect")?;
        let mut held = Vec::new();
        for name in collect.list("scenes")? {
            let index: u64 = name.parse()?;
            let scene = Scene::open(collect.path(names::scene_dir(index))?)?;
            let truth = SceneTruth::open(&collect.path(format!("{}/gt", names::scene_dir(index)))?, scene.camera)?;
            held.push(HeldOut { index, scene, truth });
        }
        anyhow::ensure!(!held.is_empty(), "the held-out collect has no scenes");
        let cam = held[0].scene.camera;
        let mut rng = SplitMix64::new(ctx.seed());
        let mut summaries = serde_json::Map::new();
        let mut curves = serde_json::Map::new();
        let mut csv_rows: Vec<(Vec<String>, MatchRow)> = Vec::new();
        let mut headlines = Vec::new();
        let total = p.modes.len() as u64 * p.pairs;
        let mut done = 0;
        for mode in &p.modes {
            if *mode == EvalMode::AcrossScene && !held.iter().any(|a| held.iter().any(|b| a.index != b.index && a.scene.objects == b.scene.objects)) {
                println!("across_scene: skipped, no two held-out scenes hold the same objects");
                continue;
            }
            let mut rows = Vec::new();
            let mut tries = 0;
            let mut pairs_done = 0;
            while pairs_done < p.pairs && tries < p.pairs * 20 {
                tries += 1;
                let sa = &held[rng.below(held.len())];
                let sb = if *mode == EvalMode::WithinScene {
                    sa
                } else {
                    // Another configuration of the same object(s).
                    let same = |h: &HeldOut| h.scene.objects.iter().map(|o| &o.name).eq(sa.scene.objects.iter().map(|o| &o.name));
                    let others: Vec<&HeldOut> = held.iter().filter(|h| h.index != sa.index && same(h)).collect();
                    if others.is_empty() {
                        continue;
                    }
                    others[rng.below(others.len())]
                };
                let (fa, fb) = (rng.below(sa.scene.frames()), rng.below(sb.scene.frames()));
                if *mode == EvalMode::WithinScene && (fa == fb || translation_distance(&sa.truth.poses[fa], &sa.truth.poses[fb]) < p.min_translation_m) {
                    continue;
                }
                let (ta, tb) = (sa.truth.frame(fa)?, sb.truth.frame(fb)?);
                let truth = truth_matches(sa, &ta, sb, &tb, p.matches_per_pair as usize, &mut rng);
                if truth.is_empty() {
                    continue;
                }
                let rgb = |s: &HeldOut, f: usize| -> anyhow::Result<RgbImage> {
                    let img = read_rgb_png(&s.scene.path(&names::rgb(f)))?;
                    RgbImage::new(img.width as usize, img.height as usize, img.data.into_iter().flatten().collect())
                };
                let (da, db) = (descriptors(&net, &rgb(sa, fa)?)?, descriptors(&net, &rgb(sb, fb)?)?);
                let mask: Vec<bool> = tb.object.data.iter().map(|&o| o > 0).collect();
                let k = sb.scene.camera;
                let depth = &tb.depth;
                let points = |px: u32| -> Option<[f64; 3]> {
                    let z = depth.data[px as usize] as f64;
                    (z > 0.0).then(|| {
                        let q = k.backproject((px % k.width) as f64, (px / k.width) as f64, z);
                        [q.x, q.y, q.z]
                    })
                };
                let fbv = FrameB { descriptors: &db, mask: &mask, points: &points };
                let pair_rows = don_eval::metrics::evaluate_pair(&da, &fbv, &truth);
                for ((a, b), r) in truth.iter().zip(&pair_rows) {
                    let ex = vec![mode.to_string(), pairs_done.to_string(), sa.index.to_string(), fa.to_string(), sb.index.to_string(), fb.to_string(), (a % cam.width).to_string(), (a / cam.width).to_string(), (b % cam.width).to_string(), (b / cam.width).to_string()];
                    csv_rows.push((ex, r.clone()));
                }
                rows.extend(pair_rows);
                pairs_done += 1;
                done += 1;
                ctx.progress().set(done, total, mode.name());
            }
            let s = summarize(&rows, cam.width, cam.height, p.area_limit_m);
            let diag = s.image_diagonal_px;
            let headline = s.fraction_below_normalised_error.iter().find(|(t, _)| *t == 0.13).map_or(f64::NAN, |x| x.1);
            let line = format!("{mode}: {pairs_done} pairs, {} matches; median pixel error {:.1} px; {:.1}% under 13% of the diagonal (paper, standard-SO across scenes: 93%); median fraction of object pixels closer than the truth {:.4}", s.matches, s.median_pixel_match_error_l2, 100.0 * headline, s.median_fraction_pixels_closer_than_ground_truth_masked);
            println!("{line}");
            headlines.push(line);
            let norm: Vec<f64> = rows.iter().map(|r| r.pixel_match_error_l2 / diag).collect();
            let closer: Vec<f64> = rows.iter().map(|r| r.fraction_pixels_closer_than_ground_truth_masked).collect();
            let c1 = cdf(&norm);
            let c2 = cdf(&closer);
            Chart::new(&format!("normalised pixel error, {mode}"), "pixel error / image diagonal", "fraction of matches", (0.0, 0.5), (0.0, 1.0)).line("model", c1.clone()).save(&ctx.out_dir().join(format!("figure3b_{mode}.png")))?;
            Chart::new(&format!("object pixels closer than the truth, {mode}"), "fraction of object pixels", "fraction of matches", (0.0, 0.2), (0.0, 1.0)).line("model", c2.clone()).save(&ctx.out_dir().join(format!("figure3c_{mode}.png")))?;
            curves.insert(mode.to_string(), serde_json::json!({ "normalised_pixel_error": norm, "fraction_closer_masked": closer }));
            summaries.insert(mode.to_string(), serde_json::to_value(&s)?);
        }
        anyhow::ensure!(!summaries.is_empty(), "no mode could be evaluated");
        std::fs::write(ctx.out_dir().join("matches.csv"), to_csv(&csv_rows, &["mode", "pair", "scene_a", "frame_a", "scene_b", "frame_b", "u_a", "v_a", "u_b", "v_b"]))?;
        std::fs::write(ctx.out_dir().join("summary.json"), serde_json::to_vec_pretty(&summaries)?)?;
        std::fs::write(ctx.out_dir().join("cdf.json"), serde_json::to_vec(&curves)?)?;
        std::fs::write(ctx.out_dir().join("headline.txt"), headlines.join("\n") + "\n")?;
        if cfg.network.descriptor_dim == 2 {
            scatter(&p, &net, &held, ctx)?;
        }
        Ok(())
    }

    /// Up to `n` pixels on the object in A with their exact match in B.
    fn truth_matches(sa: &HeldOut, ta: &FrameTruth, sb: &HeldOut, tb: &FrameTruth, n: usize, rng: &mut SplitMix64) -> Vec<(u32, u32)> {
        let on: Vec<u32> = (0..ta.link.data.len() as u32).filter(|&i| ta.link.data[i as usize] > 0).collect();
        let mut out = Vec::new();
        if on.is_empty() {
            return out;
        }
        for _ in 0..n * 20 {
            if out.len() == n {
                break;
            }
            let a = on[rng.below(on.len())];
            if let Some(b) = exact_match(&sa.truth, ta, a, &sb.truth, tb, 0.003) {
                out.push((a, b));
            }
        }
        out
    }

    /// Figure 4a/b: D = 2 descriptors of random object pixels, coloured by object.
    fn scatter(p: &EvaluateParams, net: &DenseObjectNet, held: &[HeldOut], ctx: &StageCtx) -> anyhow::Result<()> {
        let mut rng = SplitMix64::new(ctx.seed() ^ 0x5ca7);
        let mut by_object: BTreeMap<String, Vec<(f64, f64)>> = BTreeMap::new();
        for h in held {
            for f in [0, h.scene.frames() / 2] {
                let t = h.truth.frame(f)?;
                let img = read_rgb_png(&h.scene.path(&names::rgb(f)))?;
                let d = descriptors(net, &RgbImage::new(img.width as usize, img.height as usize, img.data.into_iter().flatten().collect())?)?;
                for o in &h.scene.objects {
                    let px: Vec<u32> = (0..t.object.data.len() as u32).filter(|&i| t.object.data[i as usize] as u32 == o.id).collect();
                    if px.is_empty() {
                        continue;
                    }
                    let v = by_object.entry(o.name.clone()).or_default();
                    for _ in 0..(p.scatter_pixels as usize / (2 * held.len())).max(1) {
                        let x = d.at(px[rng.below(px.len())]);
                        v.push((x[0] as f64, x[1] as f64));
                    }
                }
            }
        }
        let all: Vec<&(f64, f64)> = by_object.values().flatten().collect();
        let (lo, hi) = all.iter().fold((f64::INFINITY, f64::NEG_INFINITY), |(lo, hi), (x, y)| (lo.min(*x).min(*y), hi.max(*x).max(*y)));
        let pad = (hi - lo).max(1e-6) * 0.05;
        let mut chart = Chart::new("descriptors of object pixels (D = 2)", "d0", "d1", (lo - pad, hi + pad), (lo - pad, hi + pad));
        chart.width = 700;
        chart.height = 700;
        for (i, (name, pts)) in by_object.into_iter().enumerate() {
            chart = chart.scatter(&name, pts, PALETTE[i % PALETTE.len()], 1.5);
        }
        chart.save(&ctx.out_dir().join("figure4_scatter.png"))
    }
}
