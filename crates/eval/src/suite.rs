//! A suite's comparison across variants: one curve per variant on the
//! paper's figures, a table of summaries, from each variant's evaluate
//! artifact (`summary.json`, `cdf.json`).

use crate::figures::{ModeCurves, figure3b, figure3c};
use crate::heldout::{ModeSummary, under_13};
use anyhow::{Context, Result};
use don_chart::{Axis, Figure, Legend, Mark, PALETTE, Panel, Series};
use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

/// A variant's evaluation: its name and the evaluate artifact folder.
pub struct VariantResult {
    pub name: String,
    pub dir: PathBuf,
    pub digest: String,
}

/// A comparison table: its header and its rows of cells, as `don suite`
/// writes it in `summary.md` and `don view` shows it.
#[derive(Debug, Clone, PartialEq, serde::Serialize)]
pub struct Table {
    pub header: Vec<String>,
    pub rows: Vec<Vec<String>>,
}

impl Table {
    pub fn new(header: &[&str]) -> Table {
        Table { header: header.iter().map(|h| h.to_string()).collect(), rows: Vec::new() }
    }
    /// The table in markdown, one line per row.
    pub fn markdown(&self) -> String {
        let line = |cells: &[String]| format!("| {} |\n", cells.join(" | "));
        let mut md = line(&self.header);
        md += &format!("|{}\n", "---|".repeat(self.header.len()));
        for r in &self.rows {
            md += &line(r);
        }
        md
    }
}

fn read<T: for<'de> serde::Deserialize<'de>>(p: &Path) -> Result<T> {
    serde_json::from_slice(
        &std::fs::read(p).with_context(|| format!("cannot read {}", p.display()))?,
    )
    .with_context(|| format!("{} is not an evaluate output", p.display()))
}

/// Empty category columns right of the headline's variants, where its legend goes (about 500
/// px: its longest entry is about 360).
const HEADLINE_LEGEND_COLUMNS: u32 = 3;
/// The headline's width beside its columns of 170 px: the y axis's labels and the margins.
const HEADLINE_MARGINS_PX: u32 = 110;

/// Write `figure3b_<mode>.png`, `figure3c_<mode>.png`, `headline.png`,
/// `<variant>_figure4_scatter.png` (where the variant has one) and return
/// the markdown table. Modes present in any variant are plotted.
pub fn compare(variants: &[VariantResult], title: &str, out: &Path) -> Result<String> {
    let mut curves: Vec<(String, BTreeMap<String, ModeCurves>)> = Vec::new();
    for v in variants {
        curves.push((v.name.clone(), read(&v.dir.join("cdf.json"))?));
    }
    let summaries = read_summaries(variants)?;
    let modes: std::collections::BTreeSet<String> =
        curves.iter().flat_map(|(_, c)| c.keys().cloned()).collect();
    for mode in &modes {
        let models: Vec<(&str, &ModeCurves)> = curves
            .iter()
            .filter_map(|(name, cv)| cv.get(mode).map(|c| (name.as_str(), c)))
            .collect();
        // Chance is drawn on each variant's own rows; the first variant's stands for all.
        let chance = models[0].1;
        let diag = summaries
            .iter()
            .find_map(|(_, s, _)| s.get(mode))
            .map_or(f64::NAN, |s| s.model.image_diagonal_px);
        figure3b(&format!("{title}, {mode}"), &models, chance, diag)
            .save(&out.join(format!("figure3b_{mode}.png")))?;
        figure3c(&format!("{title}, {mode}"), &models, chance)
            .save(&out.join(format!("figure3c_{mode}.png")))?;
    }
    headline_figure(&summaries, &modes, title).save(&out.join("headline.png"))?;
    // Per-variant figures of the compared stage (the D = 2 descriptor
    // scatter of Figure 4a/b) are copied beside the comparison.
    for v in variants {
        let scatter = v.dir.join("figure4_scatter.png");
        if scatter.exists() {
            let to = out.join(format!("{}_figure4_scatter.png", v.name));
            let _ = std::fs::remove_file(&to);
            std::fs::copy(&scatter, &to).with_context(|| {
                format!("cannot copy {} to {}", scatter.display(), to.display())
            })?;
        }
    }

    Ok(summary_table(&summaries).markdown())
}

type Summaries = Vec<(String, BTreeMap<String, ModeSummary>, String)>;

/// The suite's headline (`headline.png`) from the variants' `summary.json`: per variant and mode
/// the fraction of matches under 13% of the image diagonal, chance beside each.
pub fn headline(variants: &[VariantResult], title: &str) -> Result<Figure> {
    let summaries = read_summaries(variants)?;
    let modes = summaries.iter().flat_map(|(_, s, _)| s.keys().cloned()).collect();
    Ok(headline_figure(&summaries, &modes, title))
}

fn headline_figure(
    summaries: &Summaries,
    modes: &std::collections::BTreeSet<String>,
    title: &str,
) -> Figure {
    // The headline per variant: fraction of matches under 13% of the diagonal, each mode's dot
    // beside the others' (equal values would hide one another) with its chance, on the
    // variant's own rows, a dashed bar in the mode's colour under it; the legend in empty
    // columns on the right.
    let names: Vec<String> = summaries.iter().map(|(name, _, _)| name.clone()).collect();
    let n = names.len();
    let mut x = Axis::categories("variant (in suite order)", names);
    x.range.1 += HEADLINE_LEGEND_COLUMNS as f64;
    let mut h = Panel::new(
        &format!("{title}: matches under 13% of the image diagonal"),
        x,
        Axis::linear("fraction of matches", (0.0, 1.0)),
    )
    .legend(Legend::UpperRight);
    let spread = 0.8 / modes.len().max(1) as f64;
    for (k, mode) in modes.iter().enumerate() {
        let color = PALETTE[k % PALETTE.len()];
        let dx = (k as f64 - (modes.len() as f64 - 1.0) / 2.0) * spread;
        let at = |f: &dyn Fn(&ModeSummary) -> f64| {
            summaries
                .iter()
                .enumerate()
                .filter_map(|(i, (_, s, _))| s.get(mode).map(|x| (i as f64, f(x))))
                .collect::<Vec<_>>()
        };
        let dots = at(&|x| under_13(&x.model, false)).into_iter().map(|(i, y)| (i + dx, y));
        h = h.with(Series::dots(mode, color, 6, dots.collect()));
        for (i, y) in at(&|x| under_13(&x.chance, true)) {
            let bar = vec![(i + dx - 0.45 * spread, y), (i + dx + 0.45 * spread, y)];
            h = h.with(Series { name: String::new(), color, mark: Mark::Dashed, points: bar });
        }
    }
    // the chance bars' one legend entry (a series with no points draws only that)
    h = h.with(Series::chance("dashed: chance, a random pixel on the object", Vec::new()));
    let width = (HEADLINE_MARGINS_PX + 170 * (n as u32 + HEADLINE_LEGEND_COLUMNS)).max(900);
    Figure::single(h, width, 580)
}

fn read_summaries(variants: &[VariantResult]) -> Result<Summaries> {
    variants
        .iter()
        .map(|v| Ok((v.name.clone(), read(&v.dir.join("summary.json"))?, v.digest.clone())))
        .collect()
}

/// The comparison table of the variants' evaluations, one row per variant
/// and mode, chance beside each metric (from their `summary.json` only:
/// what `compare` writes, without its figures).
pub fn table(variants: &[VariantResult]) -> Result<Table> {
    Ok(summary_table(&read_summaries(variants)?))
}

fn summary_table(summaries: &Summaries) -> Table {
    let mut t = Table::new(&[
        "variant",
        "mode",
        "matches",
        "median pixel error",
        "chance (object)",
        "under 13% of diagonal",
        "chance (object)",
        "median fraction closer (object)",
        "chance",
        "area above 3D-error CDF",
        "chance (object)",
        "evaluate digest",
    ]);
    for (name, s, digest) in summaries {
        for (mode, x) in s {
            let (m, c) = (&x.model, &x.chance);
            t.rows.push(vec![
                name.clone(),
                mode.clone(),
                m.matches.to_string(),
                format!("{:.1} px", m.median_pixel_match_error_l2),
                format!("{:.1} px", c.median_pixel_match_error_l2_masked),
                format!("{:.1}%", 100.0 * under_13(m, false)),
                format!("{:.1}%", 100.0 * under_13(c, true)),
                format!("{:.4}", m.median_fraction_pixels_closer_than_ground_truth_masked),
                format!("{:.4}", c.median_fraction_pixels_closer_than_ground_truth_masked),
                format!("{:.4}", m.area_above_3d_error_cdf),
                format!("{:.4}", c.area_above_3d_error_cdf_masked),
                digest[..12.min(digest.len())].to_string(),
            ]);
        }
    }
    t
}
