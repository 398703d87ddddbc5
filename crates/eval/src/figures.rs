//! The paper's figures, for one evaluation or a suite's comparison, on
//! `don-chart`: Figure 3b (CDF of the normalised pixel error), Figure 3c
//! (CDF of the fraction of object pixels closer than the truth), each with
//! chance dashed in grey, and the D = 2 descriptor scatter of Figure 4.

use crate::metrics::{MatchRow, cdf};
use don_chart::{Axis, Figure, Legend, PALETTE, Panel, Series};
use serde::{Deserialize, Serialize};
use std::collections::BTreeMap;

/// One mode's per-match values behind the CDFs (`cdf.json`): the model's,
/// and chance's on the same rows.
#[derive(Debug, Clone, Default, Serialize, Deserialize, PartialEq)]
pub struct ModeCurves {
    /// Pixel error / image diagonal of the best match over the whole image.
    pub normalised_pixel_error: Vec<f64>,
    /// Fraction of object pixels closer than the truth.
    pub fraction_closer_masked: Vec<f64>,
    /// Chance: a random pixel on B's object mask.
    #[serde(default)]
    pub chance_normalised_pixel_error_masked: Vec<f64>,
    /// Chance: a random pixel anywhere in B.
    #[serde(default)]
    pub chance_normalised_pixel_error: Vec<f64>,
    /// Chance: uninformative descriptors (a uniform rank on the mask).
    #[serde(default)]
    pub chance_fraction_closer_masked: Vec<f64>,
}

impl ModeCurves {
    pub fn of(rows: &[MatchRow], chance: &[MatchRow], diagonal_px: f64) -> ModeCurves {
        let col = |rs: &[MatchRow], f: fn(&MatchRow) -> f64| rs.iter().map(f).collect::<Vec<f64>>();
        let norm = |rs: &[MatchRow], f: fn(&MatchRow) -> f64| {
            col(rs, f).into_iter().map(|e| e / diagonal_px).collect()
        };
        ModeCurves {
            normalised_pixel_error: norm(rows, |r| r.pixel_match_error_l2),
            fraction_closer_masked: col(rows, |r| {
                r.fraction_pixels_closer_than_ground_truth_masked
            }),
            chance_normalised_pixel_error_masked: norm(chance, |r| r.pixel_match_error_l2_masked),
            chance_normalised_pixel_error: norm(chance, |r| r.pixel_match_error_l2),
            chance_fraction_closer_masked: col(chance, |r| {
                r.fraction_pixels_closer_than_ground_truth_masked
            }),
        }
    }
}

/// Chance beside the whole-image chance: a lighter grey, also dashed.
const CHANCE_IMAGE_GREY: [u8; 3] = [185, 185, 185];

/// Figure 3b: one curve per (name, curves), and `chance`'s two baselines.
pub fn figure3b(
    title: &str,
    models: &[(&str, &ModeCurves)],
    chance: &ModeCurves,
    diagonal_px: f64,
) -> Figure {
    let mut p = Panel::new(
        &format!("{title}: normalised pixel error of the best match"),
        Axis::linear(
            &format!("pixel error / image diagonal (diagonal = {diagonal_px:.0} px)"),
            (0.0, 0.5),
        ),
        Axis::linear("fraction of matches (cumulative)", (0.0, 1.0)),
    )
    .legend(Legend::LowerRight);
    for (i, (name, c)) in models.iter().enumerate() {
        p = p.with(Series::line(name, PALETTE[i % PALETTE.len()], cdf(&c.normalised_pixel_error)));
    }
    p = p.with(Series::chance(
        "chance: random pixel on the object",
        cdf(&chance.chance_normalised_pixel_error_masked),
    ));
    let mut image = Series::chance(
        "chance: random pixel in the image",
        cdf(&chance.chance_normalised_pixel_error),
    );
    image.color = CHANCE_IMAGE_GREY;
    Figure::single(p.with(image), 900, 580)
}

/// Figure 3c: one curve per (name, curves), and chance (uninformative descriptors).
pub fn figure3c(title: &str, models: &[(&str, &ModeCurves)], chance: &ModeCurves) -> Figure {
    let mut p = Panel::new(
        &format!("{title}: object pixels closer to the query than the truth"),
        Axis::linear("fraction of object pixels closer than the true match", (0.0, 1.0)),
        Axis::linear("fraction of matches (cumulative)", (0.0, 1.0)),
    )
    .legend(Legend::LowerRight);
    for (i, (name, c)) in models.iter().enumerate() {
        p = p.with(Series::line(name, PALETTE[i % PALETTE.len()], cdf(&c.fraction_closer_masked)));
    }
    Figure::single(
        p.with(Series::chance(
            "chance: uninformative descriptors",
            cdf(&chance.chance_fraction_closer_masked),
        )),
        900,
        580,
    )
}

/// Figure 4a/b: D = 2 descriptors of object pixels, one colour per object.
pub fn scatter(by_object: BTreeMap<String, Vec<(f64, f64)>>) -> Figure {
    let all: Vec<f64> = by_object.values().flatten().flat_map(|&(x, y)| [x, y]).collect();
    let range = don_chart::padded_range(all, 0.05);
    let mut p = Panel::new(
        "descriptors of object pixels (D = 2)",
        Axis::linear("descriptor dimension 0 (unitless)", range),
        Axis::linear("descriptor dimension 1 (unitless)", range),
    )
    .legend(Legend::UpperLeft);
    for (i, (name, pts)) in by_object.into_iter().enumerate() {
        p = p.with(Series::dots(&name, PALETTE[i % PALETTE.len()], 2, pts));
    }
    Figure::single(p, 760, 760)
}
