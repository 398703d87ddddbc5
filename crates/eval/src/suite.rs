//! A suite's comparison across variants: one curve per variant on the
//! paper's figures, a table of summaries, from each variant's evaluate
//! artifact (`summary.json`, `cdf.json`).

use crate::metrics::cdf;
use crate::plot::Chart;
use anyhow::{Context, Result};
use std::collections::BTreeMap;
use std::fmt::Write as _;
use std::path::{Path, PathBuf};

/// A variant's evaluation: its name and the evaluate artifact folder.
pub struct VariantResult {
    pub name: String,
    pub dir: PathBuf,
    pub digest: String,
}

type Curves = BTreeMap<String, BTreeMap<String, Vec<f64>>>;

fn read<T: for<'de> serde::Deserialize<'de>>(p: &Path) -> Result<T> {
    serde_json::from_slice(&std::fs::read(p).with_context(|| format!("cannot read {}", p.display()))?).with_context(|| format!("{} is not an evaluate output", p.display()))
}

/// Write `figure3b_<mode>.png`, `figure3c_<mode>.png`, `headline.png`,
/// `<variant>_figure4_scatter.png` (where the variant has one) and return
/// the markdown table. Modes present in any variant are plotted.
pub fn compare(variants: &[VariantResult], title: &str, out: &Path) -> Result<String> {
    let mut curves: Vec<(String, Curves)> = Vec::new();
    let mut summaries: Vec<(String, BTreeMap<String, serde_json::Value>, String)> = Vec::new();
    for v in variants {
        curves.push((v.name.clone(), read(&v.dir.join("cdf.json"))?));
        summaries.push((v.name.clone(), read(&v.dir.join("summary.json"))?, v.digest.clone()));
    }
    let modes: std::collections::BTreeSet<String> = curves.iter().flat_map(|(_, c)| c.keys().cloned()).collect();
    for mode in &modes {
        let mut b = Chart::new(&format!("{title}: normalised pixel error ({mode})"), "pixel error / image diagonal", "fraction of matches", (0.0, 0.5), (0.0, 1.0));
        let mut c = Chart::new(&format!("{title}: object pixels closer than the truth ({mode})"), "fraction of object pixels", "fraction of matches", (0.0, 0.2), (0.0, 1.0));
        for (name, cv) in &curves {
            if let Some(m) = cv.get(mode) {
                b = b.line(name, cdf(m.get("normalised_pixel_error").map_or(&[][..], |v| v)));
                c = c.line(name, cdf(m.get("fraction_closer_masked").map_or(&[][..], |v| v)));
            }
        }
        b.save(&out.join(format!("figure3b_{mode}.png")))?;
        c.save(&out.join(format!("figure3c_{mode}.png")))?;
    }
    // The headline per variant: fraction of matches under 13% of the diagonal.
    let at13 = |s: &serde_json::Value| s["fraction_below_normalised_error"].as_array().and_then(|a| a.iter().find(|x| x[0].as_f64() == Some(0.13))).and_then(|x| x[1].as_f64()).unwrap_or(f64::NAN);
    let mut h = Chart::new(&format!("{title}: matches under 13% of the diagonal"), "variant (in suite order)", "fraction", (-0.5, variants.len() as f64 - 0.5), (0.0, 1.0));
    for mode in &modes {
        let pts: Vec<(f64, f64)> = summaries.iter().enumerate().filter_map(|(i, (_, s, _))| s.get(mode).map(|x| (i as f64, at13(x)))).collect();
        h = h.line(mode, pts);
    }
    h.save(&out.join("headline.png"))?;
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

    let mut md = String::from("| variant | mode | matches | median pixel error | under 13% of diagonal | median fraction closer (object) | area above 3D-error CDF | evaluate digest |\n|---|---|---|---|---|---|---|---|\n");
    for (name, s, digest) in &summaries {
        for (mode, x) in s {
            let f = |k: &str| x[k].as_f64().map_or("–".into(), |v| format!("{v:.4}"));
            let _ = writeln!(md, "| {name} | {mode} | {} | {} px | {:.1}% | {} | {} | {} |", x["matches"], f("median_pixel_match_error_l2"), 100.0 * at13(x), f("median_fraction_pixels_closer_than_ground_truth_masked"), f("area_above_3d_error_cdf"), &digest[..12.min(digest.len())]);
        }
    }
    Ok(md)
}
