//! Grasp results as people read them: the success rule ([`verdict`]), the per-method summary
//! the `grasp` stage writes (`summary.json`, [`summarize`]), its success chart with 95% intervals, and a suite's comparison of grasp
//! variants (the chart over variants and a table). The random point is the grasp's chance and
//! the oracle (the true point handed to the same planner and hand) its ceiling, so both stand
//! beside the descriptor in every chart and table.

use anyhow::{Context, Result};
use don_chart::{Axis, Figure, Legend, PALETTE, Panel, Series};
use serde::{Deserialize, Serialize};
use std::path::Path;

/// One method's trials: the fractions found, planned, held, on target and successful.
#[derive(Clone, Debug, Serialize, Deserialize, PartialEq)]
pub struct MethodSummary {
    pub method: String,
    pub trials: usize,
    pub success_rate: f64,
    pub found_rate: f64,
    pub planned_rate: f64,
    pub held_rate: f64,
    pub on_target_rate: f64,
    /// Median 3D error of the predicted point over trials with one (metres).
    pub median_error_m: f64,
}

/// The truth's verdict on one executed grasp.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Verdict {
    pub on_target: bool,
    pub success: bool,
}

/// The grasp success rule (§5.4: the specified point, grasped): on target when a pad's contact
/// lies within `on_target_m` of the true point (`contact_distance_m`: the nearest pad contact's
/// distance; NaN, no contact, is never on target), a success when on target and the object is
/// still held at the end of the hold. Held off target, or on target but dropped, is no success.
pub fn verdict(held: bool, contact_distance_m: f64, on_target_m: f64) -> Verdict {
    let on_target = contact_distance_m <= on_target_m;
    Verdict { on_target, success: held && on_target }
}

/// One trial of one method, as its summary counts it.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct TrialScore<'a> {
    pub method: &'a str,
    pub found: bool,
    pub planned: bool,
    pub held: bool,
    pub on_target: bool,
    pub success: bool,
    /// Metres from the method's point to the true point (NaN: no point).
    pub error_m: f64,
}

/// Per method (in `methods`' order): its trials and the fractions found, planned, held, on
/// target and successful (0 for a method without trials); the median error over the trials
/// with a point.
pub fn summarize(methods: &[&str], trials: &[TrialScore<'_>]) -> Vec<MethodSummary> {
    methods
        .iter()
        .map(|&m| {
            let r: Vec<&TrialScore<'_>> = trials.iter().filter(|t| t.method == m).collect();
            let n = r.len().max(1) as f64;
            let rate = |f: &dyn Fn(&TrialScore<'_>) -> bool| {
                r.iter().map(|x| f(x) as u8 as f64).sum::<f64>() / n
            };
            MethodSummary {
                method: m.to_string(),
                trials: r.len(),
                success_rate: rate(&|x| x.success),
                found_rate: rate(&|x| x.found),
                planned_rate: rate(&|x| x.planned),
                held_rate: rate(&|x| x.held),
                on_target_rate: rate(&|x| x.on_target),
                median_error_m: crate::metrics::median(
                    r.iter().map(|x| x.error_m).filter(|e| e.is_finite()),
                ),
            }
        })
        .collect()
}

/// Wilson 95% interval of a success rate `p` over `n` trials.
pub fn wilson(p: f64, n: f64) -> (f64, f64) {
    let z = 1.96f64;
    let d = 1.0 + z * z / n;
    let c = (p + z * z / (2.0 * n)) / d;
    let h = z * (p * (1.0 - p) / n + z * z / (4.0 * n * n)).sqrt() / d;
    ((c - h).max(0.0), (c + h).min(1.0))
}

/// Success rate per method (a dot with its 95% interval), methods side by side within each
/// group (a grasp artifact, or a suite's variant).
pub fn success_chart(groups: &[(String, Vec<MethodSummary>)], title: &str) -> Result<Figure> {
    let names: Vec<String> = groups.iter().map(|(g, _)| g.clone()).collect();
    let methods: Vec<String> = groups
        .first()
        .map(|(_, s)| s.iter().map(|m| m.method.clone()).collect())
        .unwrap_or_default();
    let n = groups.iter().flat_map(|(_, s)| s.iter().map(|m| m.trials)).max().unwrap_or(0);
    let x_title = if groups.len() == 1 {
        "the methods, left to right: ".to_string() + &methods.join(", ")
    } else {
        "variant (methods side by side: ".to_string() + &methods.join(", ") + ")"
    };
    let mut panel = Panel::new(
        &format!("{title} (up to {n} trials per method; bars: 95% interval)"),
        Axis::categories(&x_title, names),
        Axis::linear("success rate (held and on target)", (0.0, 1.0)),
    )
    .legend(Legend::UpperRight);
    let width = 0.6 / methods.len().max(1) as f64;
    for (k, method) in methods.iter().enumerate() {
        let color = PALETTE[k % PALETTE.len()];
        let dx = (k as f64 - (methods.len() as f64 - 1.0) / 2.0) * width;
        let mut dots = Vec::new();
        for (g, (_, summaries)) in groups.iter().enumerate() {
            let Some(s) = summaries.iter().find(|s| &s.method == method) else { continue };
            let (lo, hi) = wilson(s.success_rate, s.trials.max(1) as f64);
            let x = g as f64 + dx;
            panel = panel.with(Series::line("", color, vec![(x, lo), (x, hi)]));
            dots.push((x, s.success_rate));
        }
        panel = panel.with(Series::dots(method, color, 6, dots));
    }
    Ok(Figure::single(panel, (360 + 220 * groups.len() as u32).min(1600), 460))
}

/// A suite's grasp variants: `success.png` over the variants and the markdown table.
pub fn compare(
    variants: &[crate::suite::VariantResult],
    title: &str,
    out: &Path,
) -> Result<String> {
    let groups = read_groups(variants)?;
    success_chart(&groups, &format!("{title}: grasp success"))?.save(&out.join("success.png"))?;
    Ok(groups_table(variants, &groups).markdown())
}

/// The grasp variants' table (what `compare` writes, without the chart), one row per variant and method.
pub fn table(variants: &[crate::suite::VariantResult]) -> Result<crate::suite::Table> {
    Ok(groups_table(variants, &read_groups(variants)?))
}

fn read_groups(
    variants: &[crate::suite::VariantResult],
) -> Result<Vec<(String, Vec<MethodSummary>)>> {
    variants
        .iter()
        .map(|v| {
            let path = v.dir.join("summary.json");
            let s: Vec<MethodSummary> = serde_json::from_slice(
                &std::fs::read(&path).with_context(|| format!("cannot read {}", path.display()))?,
            )
            .with_context(|| format!("{} is not a grasp output", path.display()))?;
            Ok((v.name.clone(), s))
        })
        .collect()
}

fn groups_table(
    variants: &[crate::suite::VariantResult],
    groups: &[(String, Vec<MethodSummary>)],
) -> crate::suite::Table {
    let mut t = crate::suite::Table::new(&[
        "variant",
        "method",
        "trials",
        "success (95% interval)",
        "found",
        "planned",
        "held",
        "on target",
        "median 3D error of the point",
        "grasp digest",
    ]);
    let pct = |x: f64| format!("{:.0}%", 100.0 * x);
    for (v, (_, s)) in variants.iter().zip(groups) {
        for m in s {
            let (lo, hi) = wilson(m.success_rate, m.trials.max(1) as f64);
            t.rows.push(vec![
                v.name.clone(),
                m.method.clone(),
                m.trials.to_string(),
                format!("{} ({}–{})", pct(m.success_rate), pct(lo), pct(hi)),
                pct(m.found_rate),
                pct(m.planned_rate),
                pct(m.held_rate),
                pct(m.on_target_rate),
                format!("{:.1} cm", 100.0 * m.median_error_m),
                v.digest[..12.min(v.digest.len())].to_string(),
            ]);
        }
    }
    t
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn wilson_interval_matches_hand_computed_values() {
        // 5 of 10: centre (0.5 + 1.9208/10) / 1.38416 = 0.5, half-width 1.96·√(0.025 + 0.009604)/1.38416 = 0.2634.
        let (lo, hi) = wilson(0.5, 10.0);
        assert!((lo - 0.2366).abs() < 1e-3 && (hi - 0.7634).abs() < 1e-3, "{lo} {hi}");
        // 0 of 50: [0, 3.8416/53.8416 = 0.0713].
        let (lo, hi) = wilson(0.0, 50.0);
        assert!(lo == 0.0 && (hi - 0.0713).abs() < 1e-3, "{lo} {hi}");
    }

    #[test]
    fn the_suite_table_is_the_one_compare_writes() {
        let dir = std::env::temp_dir().join(format!("don-grasp-table-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let m = MethodSummary {
            method: "descriptor".into(),
            trials: 10,
            success_rate: 0.5,
            found_rate: 0.9,
            planned_rate: 0.8,
            held_rate: 0.7,
            on_target_rate: 0.6,
            median_error_m: 0.0123,
        };
        std::fs::write(dir.join("summary.json"), serde_json::to_vec(&[m]).unwrap()).unwrap();
        let v = [crate::suite::VariantResult {
            name: "v".into(),
            dir: dir.clone(),
            digest: "0123456789abcdef".into(),
        }];
        let md = compare(&v, "t", &dir).unwrap();
        assert_eq!(table(&v).unwrap().markdown(), md);
        assert_eq!(
            md.lines().nth(2),
            Some(
                "| v | descriptor | 10 | 50% (24%–76%) | 90% | 80% | 70% | 60% | 1.2 cm | 0123456789ab |"
            )
        );
        std::fs::remove_dir_all(&dir).unwrap();
    }
}
