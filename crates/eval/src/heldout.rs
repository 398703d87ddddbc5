//! The `evaluate` stage's work: draw pairs of held-out frames (within a
//! scene, and across scenes: other configurations of the same objects), take
//! exact ground-truth matches from the simulator's `gt/`, score the model's
//! best matches (eq. 6) and, on the same rows, chance's; write
//! `matches.csv`, `summary.json`, `cdf.json`, the figures and `headline.txt` (in the
//! `keypoints` mode also `keypoints.csv` and `keypoints_summary.json`, per keypoint).
//!
//! Chance is a "best match" drawn uniformly at random: on B's object mask
//! for the masked metrics, over the whole image for the others; for the
//! fraction of pixels closer than the truth, uninformative descriptors (a
//! uniform rank; see [`crate::metrics::chance_match_at`]). Its draws come from
//! their own seeded stream, so the model's pairs and rows do not depend on it.
//! The truth itself (the oracle) scores 0 px, 100% under every threshold and
//! a fraction closer of 0, which the headline states beside them.

use crate::figures;
use crate::metrics::{Descriptors, FrameB, MatchRow, Summary, chance_match_at, summarize, to_csv};
pub use crate::scenes::HeldOut;
use crate::scenes::camera_point;
use anyhow::{Result, ensure};
use don_dataset::rng::SplitMix64;
use don_dataset::scene::names;
use don_dataset::truth::{FrameTruth, exact_match};
use don_geometry::camera::translation_distance;
use don_vocab::EvalMode;
use serde::{Deserialize, Serialize};
use std::collections::BTreeMap;
use std::path::Path;

/// What to evaluate (the stage's params, typed).
#[derive(Debug, Clone)]
pub struct EvalConfig {
    pub pairs: u64,
    pub matches_per_pair: u64,
    /// The `keypoints` mode's lookups of each keypoint.
    pub lookups_per_keypoint: u64,
    pub modes: Vec<EvalMode>,
    pub min_translation_m: f64,
    pub area_limit_m: f64,
    /// Pixels per object in the D = 2 scatter; 0: no scatter.
    pub scatter_pixels: u64,
    /// Seeds the pair and match draws.
    pub seed: u64,
    /// Seeds chance's draws (a stream of its own).
    pub chance_seed: u64,
    /// The `keypoints` mode's keypoints and trained objects.
    pub keypoints: crate::keypoints::KeypointSources,
}

/// A mode's summary: the model's, and chance's on the same rows.
#[derive(Debug, Clone, Serialize, Deserialize, PartialEq)]
pub struct ModeSummary {
    #[serde(flatten)]
    pub model: Summary,
    pub chance: Summary,
}

/// Dense descriptors of the RGB image at a path (the network, from the caller).
pub type Describe<'a> = dyn FnMut(&Path) -> Result<Descriptors> + 'a;

/// Runs the evaluation and writes its files into `out`; returns the headline lines.
pub fn run(
    cfg: &EvalConfig,
    held: &[HeldOut],
    describe: &mut Describe<'_>,
    progress: &mut dyn FnMut(u64, u64, &str),
    out: &Path,
) -> Result<Vec<String>> {
    ensure!(!held.is_empty(), "the held-out collect has no scenes");
    let mut run = Run {
        cfg,
        held,
        out,
        cam: held[0].scene.camera,
        rng: SplitMix64::new(cfg.seed),
        chance_rng: SplitMix64::new(cfg.chance_seed),
        tally: Tally::default(),
    };
    let lookups = cfg.lookups_per_keypoint * keypoint_count(&cfg.keypoints);
    let total = cfg
        .modes
        .iter()
        .map(|m| match m {
            EvalMode::Keypoints => lookups,
            EvalMode::WithinScene | EvalMode::AcrossScene => cfg.pairs,
        })
        .sum();
    let mut done = 0;
    for &mode in &cfg.modes {
        let base = done;
        let mut report = |n: u64| progress(base + n, total, mode.name());
        let within = match mode {
            EvalMode::WithinScene => true,
            EvalMode::AcrossScene => false,
            EvalMode::Keypoints => {
                run.keypoints_mode(describe, &mut report)?;
                done = base + lookups;
                continue;
            }
        };
        done = base + run.pair_mode(mode, within, describe, &mut report)?;
    }
    ensure!(!run.tally.summaries.is_empty(), "no mode could be evaluated");
    run.write_files()?;
    if cfg.scatter_pixels > 0 {
        scatter(cfg, held, describe, out)?;
    }
    Ok(run.tally.headlines)
}

/// The number of distinct keypoint names among the objects'.
fn keypoint_count(sources: &crate::keypoints::KeypointSources) -> u64 {
    sources
        .keypoints
        .values()
        .flatten()
        .map(|k| &k.name)
        .collect::<std::collections::BTreeSet<_>>()
        .len() as u64
}

/// One evaluation under way: its inputs, its two random streams (the pairs' and matches', and
/// chance's own) and what the modes have added up so far.
struct Run<'a> {
    cfg: &'a EvalConfig,
    held: &'a [HeldOut],
    out: &'a Path,
    cam: don_geometry::camera::Intrinsics,
    rng: SplitMix64,
    chance_rng: SplitMix64,
    tally: Tally,
}

/// What the modes add up to: the summaries, curves and headline lines, `matches.csv`'s rows
/// and the `keypoints` mode's per-keypoint summaries.
#[derive(Default)]
struct Tally {
    summaries: BTreeMap<String, ModeSummary>,
    curves: serde_json::Map<String, serde_json::Value>,
    csv_rows: Vec<(Vec<String>, MatchRow)>,
    headlines: Vec<String>,
    per_keypoint: BTreeMap<String, Vec<crate::keypoints::KeypointSummary>>,
}

impl Run<'_> {
    /// The `keypoints` mode: every keypoint looked up, each group (all, seen, unseen) summarized
    /// with its headline and table; writes `keypoints.csv` and `keypoints_summary.json`.
    fn keypoints_mode(
        &mut self,
        describe: &mut Describe<'_>,
        report: &mut dyn FnMut(u64),
    ) -> Result<()> {
        let mut describe_frame = |h: &HeldOut, f: usize| describe(&h.scene.path(&names::rgb(f)));
        let rows = crate::keypoints::lookups(
            self.cfg.lookups_per_keypoint,
            self.held,
            &self.cfg.keypoints,
            &mut describe_frame,
            &mut self.rng,
            &mut self.chance_rng,
            report,
        )?;
        if rows.is_empty() {
            println!(
                "keypoints: skipped, no two held-out scenes show a keypoint of objects of one class"
            );
            return Ok(());
        }
        let tally = &mut self.tally;
        for (group, g) in crate::keypoints::groups(&rows) {
            let (model, chance): (Vec<MatchRow>, Vec<MatchRow>) =
                g.iter().map(|r| (r.model.clone(), r.chance.clone())).unzip();
            let s = summarize_mode(
                group,
                &model,
                &chance,
                self.cam,
                self.cfg.area_limit_m,
                self.out,
                &mut tally.curves,
            )?;
            let line = crate::keypoints::headline(group, &g, &s.model);
            let keypoints = crate::keypoints::summarize(&g);
            let table = crate::keypoints::table(group, &keypoints);
            println!("{line}\n{table}");
            tally.headlines.push(line);
            tally.headlines.push(table);
            tally.summaries.insert(group.to_string(), s);
            tally.per_keypoint.insert(group.to_string(), keypoints);
        }
        std::fs::write(self.out.join("keypoints.csv"), crate::keypoints::to_csv(&rows))?;
        std::fs::write(
            self.out.join("keypoints_summary.json"),
            serde_json::to_vec_pretty(&tally.per_keypoint)?,
        )?;
        Ok(())
    }

    /// A mode of frame pairs (`within` one scene, or across scenes of the same objects): pairs
    /// drawn until `pairs` have true matches, each match scored for the model and for chance;
    /// returns the pairs done (none when no two scenes hold the same objects across scenes).
    fn pair_mode(
        &mut self,
        mode: EvalMode,
        within: bool,
        describe: &mut Describe<'_>,
        report: &mut dyn FnMut(u64),
    ) -> Result<u64> {
        let (cfg, held, cam) = (self.cfg, self.held, self.cam);
        if !within
            && !held.iter().any(|a| {
                held.iter().any(|b| a.index != b.index && a.scene.objects == b.scene.objects)
            })
        {
            println!("across_scene: skipped, no two held-out scenes hold the same objects");
            return Ok(0);
        }
        let (mut rows, mut chance) = (Vec::new(), Vec::new());
        let (mut tries, mut pairs_done) = (0, 0);
        while pairs_done < cfg.pairs && tries < cfg.pairs * 20 {
            tries += 1;
            let Some((sa, fa, sb, fb)) =
                draw_pair(held, within, cfg.min_translation_m, &mut self.rng)
            else {
                continue;
            };
            let (ta, tb) = (sa.truth.frame(fa)?, sb.truth.frame(fb)?);
            let truth =
                truth_matches(sa, &ta, sb, &tb, cfg.matches_per_pair as usize, &mut self.rng);
            if truth.is_empty() {
                continue;
            }
            let da = describe(&sa.scene.path(&names::rgb(fa)))?;
            let db = describe(&sb.scene.path(&names::rgb(fb)))?;
            let (mask, on_mask) = object_pixels(&tb);
            let k = sb.scene.camera;
            let points = |px: u32| camera_point(&tb, &k, px);
            let salt = [sb.index, fb as u64, sa.index, fa as u64]
                .into_iter()
                .fold(0, don_geometry::rng::mix_seed);
            let fbv = FrameB { descriptors: &db, mask: &mask, points: &points, tie_salt: salt };
            let pair_rows = crate::metrics::evaluate_pair(&da, &fbv, &truth);
            for ((a, b), r) in truth.iter().zip(&pair_rows) {
                let ex = [
                    mode.to_string(),
                    pairs_done.to_string(),
                    sa.index.to_string(),
                    fa.to_string(),
                    sb.index.to_string(),
                    fb.to_string(),
                ];
                let px = [a % cam.width, a / cam.width, b % cam.width, b / cam.width]
                    .map(|v| v.to_string());
                self.tally.csv_rows.push((ex.into_iter().chain(px).collect(), r.clone()));
                let chance_rng = &mut self.chance_rng;
                let below = &mut |n| chance_rng.below(n);
                chance.push(chance_match_at(&da, *a, &fbv, *b, &on_mask, below).0);
            }
            rows.extend(pair_rows);
            pairs_done += 1;
            report(pairs_done);
        }
        let tally = &mut self.tally;
        let s = summarize_mode(
            mode.name(),
            &rows,
            &chance,
            cam,
            cfg.area_limit_m,
            self.out,
            &mut tally.curves,
        )?;
        let line = headline(mode.name(), pairs_done, &s);
        println!("{line}");
        tally.headlines.push(line);
        tally.summaries.insert(mode.to_string(), s);
        Ok(pairs_done)
    }

    /// `matches.csv`, `summary.json`, `cdf.json` and `headline.txt`.
    fn write_files(&self) -> Result<()> {
        let (out, tally) = (self.out, &self.tally);
        std::fs::write(
            out.join("matches.csv"),
            to_csv(
                &tally.csv_rows,
                &[
                    "mode", "pair", "scene_a", "frame_a", "scene_b", "frame_b", "u_a", "v_a",
                    "u_b", "v_b",
                ],
            ),
        )?;
        std::fs::write(out.join("summary.json"), serde_json::to_vec_pretty(&tally.summaries)?)?;
        std::fs::write(out.join("cdf.json"), serde_json::to_vec(&tally.curves)?)?;
        std::fs::write(out.join("headline.txt"), tally.headlines.join("\n") + "\n")?;
        Ok(())
    }
}

/// A mode's (or keypoint group's) summary beside chance's, its Figure 3b and 3c, and its curves.
fn summarize_mode(
    name: &str,
    rows: &[MatchRow],
    chance: &[MatchRow],
    cam: don_geometry::camera::Intrinsics,
    area_limit_m: f64,
    out: &Path,
    curves: &mut serde_json::Map<String, serde_json::Value>,
) -> Result<ModeSummary> {
    let s = ModeSummary {
        model: summarize(rows, cam.width, cam.height, area_limit_m),
        chance: summarize(chance, cam.width, cam.height, area_limit_m),
    };
    let c = figures::ModeCurves::of(rows, chance, s.model.image_diagonal_px);
    figures::figure3b(
        &format!("Figure 3b, {name}"),
        &[("model", &c)],
        &c,
        s.model.image_diagonal_px,
    )
    .save(&out.join(format!("figure3b_{name}.png")))?;
    figures::figure3c(&format!("Figure 3c, {name}"), &[("model", &c)], &c)
        .save(&out.join(format!("figure3c_{name}.png")))?;
    curves.insert(name.to_string(), serde_json::to_value(&c)?);
    Ok(s)
}

/// B's object mask and its pixels.
pub(crate) fn object_pixels(tb: &FrameTruth) -> (Vec<bool>, Vec<u32>) {
    let mask: Vec<bool> = tb.object.data.iter().map(|&o| o > 0).collect();
    let on_mask = (0..mask.len() as u32).filter(|&p| mask[p as usize]).collect();
    (mask, on_mask)
}

/// The fraction of matches under 13% of the diagonal (the paper's headline threshold).
pub fn under_13(s: &Summary, masked: bool) -> f64 {
    let v = if masked {
        &s.fraction_below_normalised_error_masked
    } else {
        &s.fraction_below_normalised_error
    };
    v.iter().find(|(t, _)| *t == 0.13).map_or(f64::NAN, |x| x.1)
}

/// One mode's headline: the model's median pixel error, fraction under 13%
/// and median fraction closer, each with chance's on the same rows and the truth's.
pub fn headline(mode: &str, pairs: u64, s: &ModeSummary) -> String {
    let (m, c) = (&s.model, &s.chance);
    format!(
        "{mode}: {pairs} pairs, {} matches; median pixel error {:.1} px (chance: random pixel on the object {:.1} px, in the image {:.1} px; truth 0 px); \
         {:.1}% under 13% of the diagonal (chance on the object {:.1}%; truth 100%; paper, standard-SO across scenes: 93%); \
         median fraction of object pixels closer than the truth {:.4} (chance {:.4}; truth 0)",
        m.matches,
        m.median_pixel_match_error_l2,
        c.median_pixel_match_error_l2_masked,
        c.median_pixel_match_error_l2,
        100.0 * under_13(m, false),
        100.0 * under_13(c, true),
        m.median_fraction_pixels_closer_than_ground_truth_masked,
        c.median_fraction_pixels_closer_than_ground_truth_masked,
    )
}

/// A pair of frames for `within` (same scene, the camera moved at least
/// `min_translation_m`) or across scenes (another scene of the same objects).
fn draw_pair<'h>(
    held: &'h [HeldOut],
    within: bool,
    min_translation_m: f64,
    rng: &mut SplitMix64,
) -> Option<(&'h HeldOut, usize, &'h HeldOut, usize)> {
    let sa = &held[rng.below(held.len())];
    let sb = if within {
        sa
    } else {
        let same = |h: &HeldOut| {
            h.scene.objects.iter().map(|o| &o.name).eq(sa.scene.objects.iter().map(|o| &o.name))
        };
        let others: Vec<&HeldOut> =
            held.iter().filter(|h| h.index != sa.index && same(h)).collect();
        if others.is_empty() {
            return None;
        }
        others[rng.below(others.len())]
    };
    let (fa, fb) = (rng.below(sa.scene.frames()), rng.below(sb.scene.frames()));
    if within
        && (fa == fb
            || translation_distance(&sa.truth.poses[fa], &sa.truth.poses[fb]) < min_translation_m)
    {
        return None;
    }
    Some((sa, fa, sb, fb))
}

/// Up to `n` pixels on the object in A with their exact match in B.
fn truth_matches(
    sa: &HeldOut,
    ta: &FrameTruth,
    sb: &HeldOut,
    tb: &FrameTruth,
    n: usize,
    rng: &mut SplitMix64,
) -> Vec<(u32, u32)> {
    let on: Vec<u32> =
        (0..ta.link.data.len() as u32).filter(|&i| ta.link.data[i as usize] > 0).collect();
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
fn scatter(
    cfg: &EvalConfig,
    held: &[HeldOut],
    describe: &mut Describe<'_>,
    out: &Path,
) -> Result<()> {
    let mut rng = SplitMix64::new(cfg.seed ^ 0x5ca7);
    let mut by_object: BTreeMap<String, Vec<(f64, f64)>> = BTreeMap::new();
    for h in held {
        for f in [0, h.scene.frames() / 2] {
            let t = h.truth.frame(f)?;
            let d = describe(&h.scene.path(&names::rgb(f)))?;
            ensure!(d.dim == 2, "the descriptor scatter needs D = 2, the model has D = {}", d.dim);
            for o in &h.scene.objects {
                let px: Vec<u32> = (0..t.object.data.len() as u32)
                    .filter(|&i| t.object.data[i as usize] as u32 == o.id)
                    .collect();
                if px.is_empty() {
                    continue;
                }
                let v = by_object.entry(o.name.clone()).or_default();
                for _ in 0..(cfg.scatter_pixels as usize / (2 * held.len())).max(1) {
                    let x = d.at(px[rng.below(px.len())]);
                    v.push((x[0] as f64, x[1] as f64));
                }
            }
        }
    }
    figures::scatter(by_object).save(&out.join("figure4_scatter.png"))
}
