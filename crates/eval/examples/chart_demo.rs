//! Draws a sample CDF chart to /tmp/chart_demo.png (to look at the plotter).
use don_eval::metrics::cdf;
use don_eval::plot::{Chart, PALETTE};
fn main() {
    let a: Vec<f64> = (0..200).map(|i| (i as f64 / 200.0).powi(2) * 0.3).collect();
    let b: Vec<f64> = (0..200).map(|i| (i as f64 / 200.0) * 0.3).collect();
    Chart::new("Figure 3b: normalised pixel error", "normalised pixel error (l2 / diagonal)", "fraction of matches", (0.0, 0.3), (0.0, 1.0))
        .line("standard-SO", cdf(&a))
        .line("Schmidt", cdf(&b))
        .save(std::path::Path::new("/tmp/chart_demo.png"))
        .unwrap();
    let pts: Vec<(f64, f64)> = (0..500).map(|i| ((i as f64 * 0.37).sin(), (i as f64 * 0.91).cos())).collect();
    Chart::new("descriptors (D=2)", "d0", "d1", (-1.2, 1.2), (-1.2, 1.2)).scatter("mug", pts, PALETTE[1], 2.0).save(std::path::Path::new("/tmp/scatter_demo.png")).unwrap();
}
