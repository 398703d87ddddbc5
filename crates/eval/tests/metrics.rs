//! Metrics on synthetic descriptor fields whose best match is known by
//! construction, and summaries checked against hand-computed values.

use don_eval::figures::ModeCurves;
use don_eval::heldout::ModeSummary;
use don_eval::metrics::{
    CSV_COLUMNS, Descriptors, FrameB, MatchRow, area_above_cdf, chance_match_at, evaluate_match,
    fraction_below, median, summarize, to_csv,
};
use don_geometry::rng::SplitMix64;

const W: u32 = 40;
const H: u32 = 30;

/// A field where every pixel has a distinct descriptor: (x, y) of the pixel it depicts.
fn field(shift: (i32, i32)) -> Descriptors {
    let mut data = Vec::new();
    for y in 0..H as i32 {
        for x in 0..W as i32 {
            data.push((x - shift.0) as f32);
            data.push((y - shift.1) as f32);
        }
    }
    Descriptors::new(W, H, 2, data)
}

fn plane_points(p: u32) -> Option<[f64; 3]> {
    // B sees a fronto-parallel plane at 1 m, 1 mm per pixel.
    Some([(p % W) as f64 * 0.001, (p / W) as f64 * 0.001, 1.0])
}

#[test]
fn a_perfect_field_has_zero_error() {
    let a = field((0, 0));
    let b = field((0, 0));
    let mask = vec![true; (W * H) as usize];
    let fb = FrameB { descriptors: &b, mask: &mask, points: &plane_points, tie_salt: 0 };
    for p in [0, 17, 615, W * H - 1] {
        let r = evaluate_match(&a, p, &fb, p);
        assert_eq!(r.pixel_match_error_l2, 0.0);
        assert_eq!(r.norm_diff_descriptor, 0.0);
        assert_eq!(r.norm_diff_pred_3d, 0.0);
        assert_eq!(r.fraction_pixels_closer_than_ground_truth, 0.0);
        assert_eq!(r.pixel_match_error_l2_masked, 0.0);
    }
}

#[test]
fn a_shifted_field_errs_by_the_shift() {
    // B's field is A's moved by (3, 4) pixels, but the true correspondence is
    // the same pixel: the best match is 3 right, 4 down, 5 px off.
    let a = field((0, 0));
    let b = field((3, 4));
    let mask = vec![true; (W * H) as usize];
    let fb = FrameB { descriptors: &b, mask: &mask, points: &plane_points, tie_salt: 0 };
    let p = 10 * W + 10;
    let r = evaluate_match(&a, p, &fb, p);
    assert_eq!(r.pixel_match_error_l2, 5.0);
    assert_eq!(r.pixel_match_error_l1, 7.0);
    assert!((r.norm_diff_pred_3d - 0.005).abs() < 1e-12);
    // d_a(p) = (10, 10); at the truth d_b = (7, 6), distance 5: pixels closer than 5
    // to (10,10) in B are those (x, y) with (x-3-10)²+(y-4-10)² < 25: a disc of
    // radius 5 without its rim, fully inside the image: 69 lattice points. Its rim holds
    // 12 lattice points ((±5, 0), (0, ±5), (±3, ±4), (±4, ±3)), the truth among them:
    // the other 11 tie with it and count half (the truth's mid-rank).
    let n = (W * H) as f64;
    assert!(
        (r.fraction_pixels_closer_than_ground_truth - 74.5 / n).abs() < 1e-12,
        "{}",
        r.fraction_pixels_closer_than_ground_truth * n
    );
    // Restricted to a mask that excludes the true best match, the masked best is elsewhere.
    let mut mask = vec![false; (W * H) as usize];
    mask[p as usize] = true;
    mask[(p + 1) as usize] = true;
    let fb = FrameB { descriptors: &b, mask: &mask, points: &plane_points, tie_salt: 0 };
    let r = evaluate_match(&a, p, &fb, p);
    // Of p and p+1, p+1 (d = (8,6), dist² 20) is closer to (10,10) than p (dist² 25).
    assert_eq!(r.pixel_match_error_l2_masked, 1.0);
    assert_eq!(r.fraction_pixels_closer_than_ground_truth_masked, 0.5);
}

#[test]
fn summaries_match_hand_computation() {
    assert_eq!(median([3.0, 1.0, 2.0]), 2.0);
    assert_eq!(median([4.0, 1.0, 2.0, 3.0]), 2.5);
    assert_eq!(median([f64::NAN, 1.0]), 1.0);
    assert_eq!(fraction_below(&[0.1, 0.2, 0.3, 0.4], 0.25), 0.5);
    // errors 0, 0.05, 0.2 (capped at 0.1), NaN (counts as 0.1): (0 + 0.5 + 1 + 1) / 4
    assert!((area_above_cdf(&[0.0, 0.05, 0.2, f64::NAN], 0.1) - 0.625).abs() < 1e-12);

    let a = field((0, 0));
    let b = field((3, 4));
    let mask = vec![true; (W * H) as usize];
    let fb = FrameB { descriptors: &b, mask: &mask, points: &plane_points, tie_salt: 0 };
    let rows: Vec<_> = [5 * W + 5, 10 * W + 10, 20 * W + 20]
        .iter()
        .map(|&p| evaluate_match(&a, p, &fb, p))
        .collect();
    let s = summarize(&rows, W, H, 0.01);
    assert_eq!(s.image_diagonal_px, 50.0);
    assert_eq!(s.median_pixel_match_error_l2, 5.0);
    // 5 px of a 50 px diagonal is 10%: below 13%, not below 10%.
    let at = |t: f64| s.fraction_below_normalised_error.iter().find(|(x, _)| *x == t).unwrap().1;
    assert_eq!(at(0.13), 1.0);
    assert_eq!(at(0.10), 0.0);
    assert!((s.area_above_3d_error_cdf - 0.5).abs() < 1e-9, "{}", s.area_above_3d_error_cdf);
}

#[test]
fn csv_has_the_authors_columns_in_every_row() {
    let a = field((0, 0));
    let b = field((1, 0));
    let mask = vec![true; (W * H) as usize];
    let fb = FrameB { descriptors: &b, mask: &mask, points: &plane_points, tie_salt: 0 };
    let rows: Vec<_> =
        (0..5).map(|i| (vec![format!("{i}")], evaluate_match(&a, 100 + i, &fb, 100 + i))).collect();
    let csv = to_csv(&rows, &["pair"]);
    let lines: Vec<&str> = csv.lines().collect();
    assert_eq!(lines.len(), 6);
    let header: Vec<&str> = lines[0].split(',').collect();
    assert_eq!(header[0], "pair");
    assert_eq!(&header[1..], CSV_COLUMNS);
    for (i, l) in lines[1..].iter().enumerate() {
        let cells: Vec<&str> = l.split(',').collect();
        assert_eq!(cells.len(), header.len());
        let col = header.iter().position(|h| *h == "pixel_match_error_l2").unwrap();
        assert_eq!(cells[col].parse::<f64>().unwrap(), rows[i].1.pixel_match_error_l2);
    }
}

/// Chance on a hand-made 5 × 1 image: the truth is pixel 1, the mask is
/// pixels 1, 2, 3. A random pick on the mask errs by 0, 1 or 2 px (mean 1);
/// one anywhere in the image by 1, 0, 1, 2 or 3 px (mean 7/5). Under
/// uninformative descriptors the fraction of mask pixels closer than the
/// truth is 0, 1/3 or 2/3 (mean 1/3), of all pixels 0, …, 4/5 (mean 2/5).
/// B sees a plane 1 mm per pixel, so 3D errors are the pixel errors in mm;
/// B's descriptor of pixel x is x and the query is 1, so the picked
/// pixel's descriptor distance is its pixel error.
#[test]
fn chance_on_a_hand_made_case_has_the_hand_computed_expectations() {
    let a = Descriptors::new(1, 1, 1, vec![1.0]);
    let b = Descriptors::new(5, 1, 1, (0..5).map(|x| x as f32).collect());
    let mask = [false, true, true, true, false];
    let on_mask = [1, 2, 3];
    let points = |p: u32| Some([p as f64 * 0.001, 0.0, 1.0]);
    let fb = FrameB { descriptors: &b, mask: &mask, points: &points, tie_salt: 0 };
    let mut rng = SplitMix64::new(7);
    let rows: Vec<MatchRow> = (0..40_000)
        .map(|_| chance_match_at(&a, 0, &fb, 1, &on_mask, &mut |n| rng.below(n)).0)
        .collect();
    let mean = |f: fn(&MatchRow) -> f64| rows.iter().map(f).sum::<f64>() / rows.len() as f64;
    let near = |got: f64, want: f64| assert!((got - want).abs() < 0.02, "{got} vs {want}");
    near(mean(|r| r.pixel_match_error_l2_masked), 1.0);
    near(mean(|r| r.pixel_match_error_l2), 1.4);
    near(mean(|r| r.fraction_pixels_closer_than_ground_truth_masked), 1.0 / 3.0);
    near(mean(|r| r.fraction_pixels_closer_than_ground_truth), 0.4);
    near(1000.0 * mean(|r| r.norm_diff_pred_3d_masked), 1.0);
    for r in &rows {
        assert!(
            [0.0, 1.0, 2.0].contains(&r.pixel_match_error_l2_masked),
            "a masked pick lies on the mask"
        );
        assert_eq!(r.norm_diff_descriptor_masked, r.pixel_match_error_l2_masked);
        assert_eq!(r.norm_diff_descriptor_ground_truth, 0.0);
        assert!(
            [0.0, 1.0 / 3.0, 2.0 / 3.0]
                .contains(&r.fraction_pixels_closer_than_ground_truth_masked)
        );
    }
    // Each value is drawn about equally often: the pick is uniform.
    for e in [0.0, 1.0, 2.0] {
        let share = rows.iter().filter(|r| r.pixel_match_error_l2_masked == e).count() as f64
            / rows.len() as f64;
        near(share, 1.0 / 3.0);
    }
    // The same seed draws the same rows; no mask leaves the masked columns empty.
    let mut again = SplitMix64::new(7);
    assert_eq!(chance_match_at(&a, 0, &fb, 1, &on_mask, &mut |n| again.below(n)).0, rows[0]);
    assert!(
        chance_match_at(&a, 0, &fb, 1, &[], &mut |n| again.below(n))
            .0
            .pixel_match_error_l2_masked
            .is_nan()
    );
}

#[test]
fn a_suite_comparison_draws_every_variant_and_tabulates_it() {
    let dir = tempfile::tempdir().unwrap();
    let mut variants = Vec::new();
    for (i, name) in ["standard-SO", "Schmidt"].iter().enumerate() {
        let d = dir.path().join(name);
        std::fs::create_dir_all(&d).unwrap();
        let errors: Vec<f64> = (0..50).map(|k| k as f64 * 0.004 * (i + 1) as f64).collect();
        let rows: Vec<_> = errors.iter().map(|_| exact_row()).collect();
        // Chance errs by 20 px, half the 40 × 30 image's 50 px diagonal, on every row.
        let chance: Vec<_> = rows
            .iter()
            .map(|r| MatchRow {
                pixel_match_error_l2: 20.0,
                pixel_match_error_l2_masked: 20.0,
                fraction_pixels_closer_than_ground_truth_masked: 0.5,
                ..r.clone()
            })
            .collect();
        let summary = ModeSummary {
            model: summarize(&rows, 40, 30, 0.1),
            chance: summarize(&chance, 40, 30, 0.1),
        };
        std::fs::write(
            d.join("summary.json"),
            serde_json::to_vec(&serde_json::json!({ "across_scene": summary })).unwrap(),
        )
        .unwrap();
        std::fs::write(
            d.join("cdf.json"),
            serde_json::to_vec(
                &serde_json::json!({ "across_scene": ModeCurves::of(&rows, &chance, 50.0) }),
            )
            .unwrap(),
        )
        .unwrap();
        variants.push(don_eval::suite::VariantResult {
            name: name.to_string(),
            dir: d,
            digest: format!("{i:064}"),
        });
    }
    let out = dir.path().join("out");
    std::fs::create_dir_all(&out).unwrap();
    let table = don_eval::suite::compare(&variants, "test", &out).unwrap();
    for f in ["figure3b_across_scene.png", "figure3c_across_scene.png", "headline.png"] {
        assert!(out.join(f).exists(), "{f}");
    }
    assert_eq!(
        table
            .lines()
            .filter(|l| l.starts_with("| standard-SO") || l.starts_with("| Schmidt"))
            .count(),
        2,
        "{table}"
    );
    assert!(table.contains("100.0%"), "all-zero errors are all under 13%: {table}");
    assert!(table.contains("| 20.0 px | 100.0% | 0.0% |"), "chance beside the model: {table}");
    // `table` (what `don view` shows) is the same table, cell by cell.
    let cells = don_eval::suite::table(&variants).unwrap();
    assert_eq!(cells.markdown(), table);
    assert_eq!(cells.rows.len(), 2);
    assert_eq!(
        (cells.rows[0][0].as_str(), cells.rows[0][2].as_str(), cells.header.len()),
        ("standard-SO", "50", 12)
    );
}

#[test]
fn the_headline_puts_chance_and_the_truth_beside_each_number() {
    let row = |l2: f64, l2_masked: f64, closer: f64| MatchRow {
        pixel_match_error_l2: l2,
        pixel_match_error_l1: l2,
        norm_diff_descriptor: 0.0,
        norm_diff_descriptor_ground_truth: 0.0,
        norm_diff_pred_3d: 0.0,
        fraction_pixels_closer_than_ground_truth: closer,
        pixel_match_error_l2_masked: l2_masked,
        pixel_match_error_l1_masked: l2_masked,
        norm_diff_descriptor_masked: 0.0,
        norm_diff_pred_3d_masked: 0.0,
        fraction_pixels_closer_than_ground_truth_masked: closer,
    };
    // 40 × 30 image, 50 px diagonal: 5 px is 10% (under 13%), 20 px is 40%.
    let model = [row(5.0, 5.0, 0.01), row(5.0, 5.0, 0.02), row(30.0, 30.0, 0.03)];
    let chance = [row(40.0, 20.0, 0.5), row(40.0, 20.0, 0.4), row(40.0, 5.0, 0.6)];
    let s = ModeSummary {
        model: summarize(&model, 40, 30, 0.1),
        chance: summarize(&chance, 40, 30, 0.1),
    };
    let h = don_eval::heldout::headline("across_scene", 1, &s);
    for part in [
        "median pixel error 5.0 px (chance: random pixel on the object 20.0 px, in the image 40.0 px; truth 0 px)",
        "66.7% under 13% of the diagonal (chance on the object 33.3%; truth 100%",
        "closer than the truth 0.0200 (chance 0.5000; truth 0)",
    ] {
        assert!(h.contains(part), "{part}\nnot in\n{h}");
    }
}

/// A match found exactly: every error and distance 0.
fn exact_row() -> MatchRow {
    MatchRow {
        pixel_match_error_l2: 0.0,
        pixel_match_error_l1: 0.0,
        norm_diff_descriptor: 0.0,
        norm_diff_descriptor_ground_truth: 0.0,
        norm_diff_pred_3d: 0.0,
        fraction_pixels_closer_than_ground_truth: 0.0,
        pixel_match_error_l2_masked: 0.0,
        pixel_match_error_l1_masked: 0.0,
        norm_diff_descriptor_masked: 0.0,
        norm_diff_pred_3d_masked: 0.0,
        fraction_pixels_closer_than_ground_truth_masked: 0.0,
    }
}

/// Two modes whose fractions are equal both show on the suite's headline (one dot drawn over
/// the other hid the keypoints' behind the seen keypoints'), each beside its chance: in the
/// band of rows at the fraction 1.0 over the variant's column, both modes' colours are drawn.
#[test]
fn the_headline_shows_two_modes_with_equal_fractions_apart() {
    // every match exact (all under 13%), chance 20 px off on a 50 px diagonal (none under it)
    let model = vec![exact_row(); 10];
    let chance: Vec<MatchRow> = model
        .iter()
        .map(|r| MatchRow {
            pixel_match_error_l2: 20.0,
            pixel_match_error_l2_masked: 20.0,
            ..r.clone()
        })
        .collect();
    let s = ModeSummary {
        model: summarize(&model, 40, 30, 0.1),
        chance: summarize(&chance, 40, 30, 0.1),
    };
    let dir = tempfile::tempdir().unwrap();
    let summary = serde_json::json!({ "keypoints": s, "keypoints_seen": s });
    std::fs::write(dir.path().join("summary.json"), serde_json::to_vec(&summary).unwrap()).unwrap();
    let v = don_eval::suite::VariantResult {
        name: "one".into(),
        dir: dir.path().to_path_buf(),
        digest: "0".repeat(64),
    };
    let figure = don_eval::suite::headline(&[v], "test").unwrap().render().unwrap();
    let plot = &figure.boxes[0];
    let (x0, y) = plot.to_pixel(-0.5, 1.0);
    let (x1, _) = plot.to_pixel(0.5, 1.0);
    let drawn = |c: [u8; 3]| {
        (x0..x1)
            .any(|x| (y - 8..=y + 8).any(|yy| plot.contains((x, yy)) && figure.pixel(x, yy) == c))
    };
    for (k, mode) in ["keypoints", "keypoints_seen"].iter().enumerate() {
        assert!(drawn(don_chart::PALETTE[k]), "{mode}'s dot is not drawn at 1.0");
    }
}
