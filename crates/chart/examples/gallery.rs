//! Draws one of each kind of chart into the folder given (default /tmp/don-chart), to look at.
use don_chart::{Axis, Figure, Legend, PALETTE, Panel, Series};

fn main() -> anyhow::Result<()> {
    let out = std::path::PathBuf::from(std::env::args().nth(1).unwrap_or("/tmp/don-chart".into()));
    std::fs::create_dir_all(&out)?;
    let cdf = |f: &dyn Fn(f64) -> f64| {
        (0..=200).map(|i| (f(i as f64 / 200.0), i as f64 / 200.0)).collect::<Vec<_>>()
    };
    Figure::single(
        Panel::new(
            "Figure 3b: normalised pixel error (across scenes)",
            Axis::linear("pixel error / image diagonal (1 = 400 px)", (0.0, 0.5)),
            Axis::linear("fraction of matches", (0.0, 1.0)),
        )
        .with(Series::line("model", PALETTE[0], cdf(&|u| u * u * 0.8)))
        .with(Series::chance("chance: random pixel on the object", cdf(&|u| u * 0.9))),
        900,
        560,
    )
    .save(&out.join("cdf.png"))?;
    let steps = 2000;
    let loss: Vec<(f64, f64)> =
        (0..steps).map(|i| (i as f64, 1.3 * (-(i as f64) / 600.0).exp() + 0.02)).collect();
    let rate: Vec<(f64, f64)> =
        (0..steps).map(|i| (i as f64, 0.5 - 0.4 * (-(i as f64) / 500.0).exp())).collect();
    Figure::new("training curves", 900, 700)
        .panel(
            Panel::new(
                "losses",
                Axis::linear("step", (0.0, (steps - 1) as f64)),
                Axis::log("loss (log scale)", don_chart::log_range(loss.iter().map(|p| p.1))),
            )
            .with(Series::line("loss", PALETTE[0], loss))
            .legend(Legend::UpperRight),
        )
        .panel(
            Panel::new(
                "hard negatives",
                Axis::linear("step", (0.0, (steps - 1) as f64)),
                Axis::linear("fraction of non-matches", (0.0, 1.0)),
            )
            .with(Series::line("hard-negative rate", PALETTE[2], rate))
            .legend(Legend::UpperRight),
        )
        .save(&out.join("curves.png"))?;
    let pts: Vec<(f64, f64)> =
        (0..500).map(|i| ((i as f64 * 0.37).sin(), (i as f64 * 0.91).cos())).collect();
    Figure::single(
        Panel::new(
            "descriptors (D = 2)",
            Axis::linear("descriptor 0", (-1.2, 1.2)),
            Axis::linear("descriptor 1", (-1.2, 1.2)),
        )
        .with(Series::dots("mug", PALETTE[1], 2, pts))
        .legend(Legend::UpperLeft),
        700,
        700,
    )
    .save(&out.join("scatter.png"))?;
    Figure::single(
        Panel::new(
            "matches under 13% of the diagonal",
            Axis::categories(
                "variant",
                vec!["standard-SO".into(), "Schmidt".into(), "no-masking".into()],
            ),
            Axis::linear("fraction of matches", (0.0, 1.0)),
        )
        .with(Series::line("across_scene", PALETTE[0], vec![(0.0, 0.8), (1.0, 0.6), (2.0, 0.5)]))
        .with(Series::chance("chance", vec![(0.0, 0.5), (1.0, 0.5), (2.0, 0.5)])),
        900,
        560,
    )
    .save(&out.join("categories.png"))?;
    Ok(())
}
