use don_chart::{
    Axis, Figure, PALETTE, Panel, Series, clip_polyline, log_range, tick_label, tick_label_in,
};

fn count(img: &don_chart::Rendered, c: [u8; 3], keep: impl Fn(i32, i32) -> bool) -> usize {
    let mut n = 0;
    for y in 0..img.image.height as i32 {
        for x in 0..img.image.width as i32 {
            if img.pixel(x, y) == c && keep(x, y) {
                n += 1;
            }
        }
    }
    n
}

#[test]
fn a_line_is_cut_where_it_leaves_the_box_not_pinned_to_the_border() {
    // From (0, 0) to (2, 1) in the unit box: it leaves through x = 1 at y = 0.5.
    let pieces = clip_polyline(&[(0.0, 0.0), (2.0, 1.0), (3.0, 1.0)], ((0.0, 0.0), (1.0, 1.0)));
    assert_eq!(pieces, vec![vec![(0.0, 0.0), (1.0, 0.5)]]);
    // Out and back in: two pieces; a NaN breaks the line.
    let pieces = clip_polyline(
        &[(0.5, 0.5), (0.5, 2.0), (0.0, 0.0), (f64::NAN, 0.0), (0.0, 0.0), (0.1, 0.1)],
        ((0.0, 0.0), (1.0, 1.0)),
    );
    assert_eq!(
        pieces,
        vec![
            vec![(0.5, 0.5), (0.5, 1.0)],
            vec![(0.25, 1.0), (0.0, 0.0)],
            vec![(0.0, 0.0), (0.1, 0.1)]
        ]
    );
}

#[test]
fn a_chart_draws_its_series_where_the_data_says_and_nothing_outside_the_box() {
    // The diagonal, running on to x = 3 past the right edge at x = 1.
    let p = Panel::new(
        "CDF",
        Axis::linear("error (px)", (0.0, 1.0)),
        Axis::linear("fraction", (0.0, 1.0)),
    )
    .with(Series::line("", PALETTE[0], vec![(0.0, 0.0), (1.0, 1.0), (3.0, 1.0)]));
    let img = Figure::single(p, 400, 300).render().unwrap();
    let b = &img.boxes[0];
    let near = |(px, py): (i32, i32)| {
        (-2..=2).any(|d: i32| (-2..=2).any(|e: i32| img.pixel(px + d, py + e) == PALETTE[0]))
    };
    assert!(near(b.to_pixel(0.5, 0.5)), "the diagonal passes through (0.5, 0.5)");
    assert!(!near(b.to_pixel(0.5, 0.9)), "and not through (0.5, 0.9)");
    assert_eq!(
        count(&img, PALETTE[0], |x, y| !b.contains((x, y)) && x > b.x_px.1 + 2),
        0,
        "nothing right of the box"
    );
}

#[test]
fn a_chance_series_is_grey_and_dashed() {
    let p = Panel::new("CDF", Axis::linear("x (px)", (0.0, 1.0)), Axis::linear("y", (0.0, 1.0)))
        .with(Series::chance("", vec![(0.0, 0.5), (1.0, 0.5)]));
    let img = Figure::single(p, 400, 300).render().unwrap();
    let b = &img.boxes[0];
    let (_, y) = b.to_pixel(0.0, 0.5);
    // Along the line, grey and gaps alternate.
    let on: Vec<bool> = (b.x_px.0 + 2..b.x_px.1 - 2)
        .map(|x| (-1..=1).any(|e| img.pixel(x, y + e) == don_chart::CHANCE_GREY))
        .collect();
    let switches = on.windows(2).filter(|w| w[0] != w[1]).count();
    assert!(
        on.iter().filter(|v| **v).count() > on.len() / 3 && switches > 10,
        "dashed: {switches} switches"
    );
}

#[test]
fn ticks_read_as_short_numbers_and_log_ranges_cover_whole_decades() {
    assert_eq!(tick_label(0.0), "0");
    assert_eq!(tick_label(0.25), "0.25");
    assert_eq!(tick_label(1500.0), "1500");
    assert_eq!(tick_label(0.0001), "1e-4");
    // Steps of a learning-rate axis: round-off neither shows nor leaves a tiny non-zero.
    assert_eq!(tick_label(5.9999999999e-4), "6e-4");
    assert_eq!(tick_label(2.5e-4), "2.5e-4");
    assert_eq!(tick_label_in(2.71e-20, 1e-3), "0");
    assert_eq!(tick_label_in(2e-4, 1e-3), "2e-4");
    assert_eq!(log_range([0.02, 1.3, -1.0, f64::NAN]), (0.01, 10.0));
}

#[test]
fn a_figure_refuses_an_empty_range() {
    let p = Panel::new("t", Axis::linear("x", (1.0, 1.0)), Axis::linear("y", (0.0, 1.0)));
    assert!(
        Figure::single(p, 300, 200)
            .render()
            .unwrap_err()
            .to_string()
            .contains("invalid axis range")
    );
}

#[test]
fn a_caption_wider_than_its_tile_wraps_instead_of_running_into_the_next() {
    let grey = [0u8, 128, 255]; // no caption's ink has this colour
    let tile = |caption: &str| don_chart::Tile {
        caption: caption.into(),
        image: don_chart::RgbImage::filled(100, 40, grey),
    };
    let long = "reference: the mean of 10 clicks' descriptors; the first, scene 0, frame 36";
    let sheet = don_chart::sheet("t", &[tile(long), tile("")], 2, &[]).unwrap();
    let short = don_chart::sheet("t", &[tile("view 0"), tile("")], 2, &[]).unwrap();
    // Where each tile's image lies: its grey pixels' columns and first row.
    let (w, h) = (sheet.image.width as i32, sheet.image.height as i32);
    let grey_at = |x: i32, y: i32| sheet.pixel(x, y) == grey;
    let top = (0..h).find(|&y| (0..w).any(|x| grey_at(x, y))).unwrap();
    let first_right = (0..w).find(|&x| grey_at(x, top) && !grey_at(x + 1, top)).unwrap();
    let second_left = (first_right + 1..w).find(|&x| grey_at(x, top)).unwrap();
    // Nothing is drawn over the second tile's caption band (its own caption is empty)...
    let inked = |x0: i32, x1: i32| {
        (40..top).filter(|&y| (x0..x1).any(|x| sheet.pixel(x, y) != [255; 3])).collect::<Vec<_>>()
    };
    assert!(inked(first_right + 7, w).is_empty(), "the caption ran past its tile");
    // ...the first caption's ink spans more than one 18 px line, and the sheet grew to hold it.
    let rows = inked(0, first_right + 1);
    assert!(rows.last().unwrap() - rows.first().unwrap() > 18, "ink on rows {rows:?}");
    assert!(sheet.image.height > short.image.height);
    assert_eq!(second_left - first_right, 13, "the tiles' columns are where they were");
}
