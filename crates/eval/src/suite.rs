//! A suite's comparison across variants: one curve per variant on the
//! paper's figures, a table of summaries, from each variant's evaluate
//! artifact (`summary.json`, `cdf.json`).

use crate::figures::{ModeCurves, figure3b, figure3c};
use crate::heldout::{ModeSummary, under_13};
use anyhow::{Context, Result};
use don_chart::{Axis, Figure, Legend, PALETTE, Panel, Series};
use std::collections::BTreeMap;
use std::fmt::Write as _;
use std::path::{Path, PathBuf};

/// A variant's evaluation: its name and the evaluate artifact folder.
pub struct VariantResult {
    pub name: String,
    pub dir: PathBuf,
    pub digest: String,
}


fn read<T: for<'de> serde::Deserialize<'de>>(p: &Path) -> Result<T> {
    serde_json::from_slice(&std::fs::read(p).with_context(|| format!("cannot read {}", p.display()))?).with_context(|| format!("{} is not an evaluate output", p.display()))
}

/// Write `figure3b_<mode>.png`, `figure3c_<mode>.png`, `headline.png`,
/// `<variant>_figure4_scatter.png` (where the variant has one) and return
/// the markdown table. Modes present in any variant are plotted.
pub fn compare(variants: &[VariantResult], title: &str, out: &Path) -> Result<String> {
    let mut curves: Vec<(String, BTreeMap<String, ModeCurves>)> = Vec::new();
    let mut summaries: Vec<(String, BTreeMap<String, ModeSummary>, String)> = Vec::new();
    for v in variants {
        curves.push((v.name.clone(), read(&v.dir.join("cdf.json"))?));
        summaries.push((v.name.clone(), read(&v.dir.join("summary.json"))?, v.digest.clone()));
    }
    let modes: std::collections::BTreeSet<String> = curves.iter().flat_map(|(_, c)| c.keys().cloned()).collect();
    for mode in &modes {
        let models: Vec<(&str, &ModeCurves)> = curves.iter().filter_map(|(name, cv)| cv.get(mode).map(|c| (name.as_str(), c))).collect();
        // Chance is drawn on each variant's own rows; the first variant's stands for all.
        let chance = models[0].1;
        let diag = summaries.iter().find_map(|(_, s, _)| s.get(mode)).map_or(f64::NAN, |s| s.model.image_diagonal_px);
        figure3b(&format!("{title}, {mode}"), &models, chance, diag).save(&out.join(format!("figure3b_{mode}.png")))?;
        figure3c(&format!("{title}, {mode}"), &models, chance).save(&out.join(format!("figure3c_{mode}.png")))?;
    }
    // The headline per variant: fraction of matches under 13% of the diagonal, chance dashed.
    let names: Vec<String> = variants.iter().map(|v| v.name.clone()).collect();
    let mut h = Panel::new(&format!("{title}: matches under 13% of the image diagonal"), Axis::categories("variant (in suite order)", names), Axis::linear("fraction of matches", (0.0, 1.0))).legend(Legend::LowerRight);
    for (k, mode) in modes.iter().enumerate() {
        let at = |f: &dyn Fn(&ModeSummary) -> f64| summaries.iter().enumerate().filter_map(|(i, (_, s, _))| s.get(mode).map(|x| (i as f64, f(x)))).collect::<Vec<_>>();
        h = h.with(Series::dots(mode, PALETTE[k % PALETTE.len()], 6, at(&|x| under_13(&x.model, false))));
        h = h.with(Series::chance(&format!("chance, {mode}: random pixel on the object"), at(&|x| under_13(&x.chance, true))));
    }
    Figure::single(h, 900, 580).save(&out.join("headline.png"))?;
    // Per-variant figures of the compared stage (the D = 2 descriptor
    // scatter of Figure 4a/b) are copied beside the comparison.
    for v in variants {
        let scatter = v.dir.join("figure4_scatter.png");
        if scatter.exists() {
            let to = out.join(format!("{}_figure4_scatter.png", v.name));
            let _ = std::fs::remove_file(&to);
            std::fs::copy(&scatter, &to).with_context(|| format!("cannot copy {} to {}", scatter.display(), to.display()))?;
        }
    }

    let mut md = String::from(
        "| variant | mode | matches | median pixel error | chance (object) | under 13% of diagonal | chance (object) | median fraction closer (object) | chance | area above 3D-error CDF | chance (object) | evaluate digest |\n|---|---|---|---|---|---|---|---|---|---|---|---|\n",
    );
    for (name, s, digest) in &summaries {
        for (mode, x) in s {
            let (m, c) = (&x.model, &x.chance);
            let _ = writeln!(
                md,
                "| {name} | {mode} | {} | {:.1} px | {:.1} px | {:.1}% | {:.1}% | {:.4} | {:.4} | {:.4} | {:.4} | {} |",
                m.matches,
                m.median_pixel_match_error_l2,
                c.median_pixel_match_error_l2_masked,
                100.0 * under_13(m, false),
                100.0 * under_13(c, true),
                m.median_fraction_pixels_closer_than_ground_truth_masked,
                c.median_fraction_pixels_closer_than_ground_truth_masked,
                m.area_above_3d_error_cdf,
                c.area_above_3d_error_cdf_masked,
                &digest[..12.min(digest.len())]
            );
        }
    }
    Ok(md)
}
