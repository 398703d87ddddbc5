//! The project's one chart engine: figures of one or more stacked panels,
//! each with a title, titled axes, readable ticks and a legend, drawn by
//! `plotters` into a bitmap and written as PNG.
//!
//! Text is drawn with DejaVu Sans embedded in the binary (the `dejavu`
//! crate, through plotters' `ab_glyph` backend), so no system font is
//! needed and a chart is the same bytes on every machine.
//!
//! Every series is clipped to its panel's axis ranges (lines are cut where
//! they leave the box, not pinned to its border), so a curve that runs past
//! the right edge ends there instead of drawing a false vertical line.
//!
//! Pure Rust: `don` (suite figures), `don-eval` and `don-learn` all link it.

use anyhow::{Context, Result, bail};
pub use don_geometry::image::RgbImage;
use plotters::coord::Shift;
use plotters::coord::ranged1d::{AsRangedCoord, ValueFormatter};
use plotters::prelude::*;
use std::path::Path;
use std::sync::Once;

pub type Rgb = [u8; 3];

/// Distinct colours for series (colour-blind-safe Okabe–Ito order).
pub const PALETTE: &[Rgb] = &[
    [0, 114, 178],
    [213, 94, 0],
    [0, 158, 115],
    [204, 121, 167],
    [230, 159, 0],
    [86, 180, 233],
    [0, 0, 0],
];

/// The colour of every chance baseline (drawn dashed).
pub const CHANCE_GREY: Rgb = [128, 128, 128];

/// The font family every text uses (registered from the embedded font).
const FAMILY: &str = "sans-serif";

/// How a series is drawn.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Mark {
    Line,
    Dashed,
    /// Filled discs of this radius in pixels.
    Dots(u32),
}

#[derive(Debug, Clone)]
pub struct Series {
    pub name: String,
    pub color: Rgb,
    pub mark: Mark,
    pub points: Vec<(f64, f64)>,
}

impl Series {
    pub fn line(name: &str, color: Rgb, points: Vec<(f64, f64)>) -> Series {
        Series { name: name.into(), color, mark: Mark::Line, points }
    }
    /// A chance baseline: grey, dashed.
    pub fn chance(name: &str, points: Vec<(f64, f64)>) -> Series {
        Series { name: name.into(), color: CHANCE_GREY, mark: Mark::Dashed, points }
    }
    pub fn dots(name: &str, color: Rgb, radius: u32, points: Vec<(f64, f64)>) -> Series {
        Series { name: name.into(), color, mark: Mark::Dots(radius), points }
    }
}

#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Scale {
    Linear,
    /// Base-10 logarithmic (y axes only); values ≤ 0 leave gaps.
    Log,
}

#[derive(Debug, Clone)]
pub struct Axis {
    /// The axis title, with its unit.
    pub title: String,
    pub range: (f64, f64),
    pub scale: Scale,
    /// Category names at x = 0, 1, … in place of numeric ticks.
    pub categories: Option<Vec<String>>,
}

impl Axis {
    pub fn linear(title: &str, range: (f64, f64)) -> Axis {
        Axis { title: title.into(), range, scale: Scale::Linear, categories: None }
    }
    pub fn log(title: &str, range: (f64, f64)) -> Axis {
        Axis { title: title.into(), range, scale: Scale::Log, categories: None }
    }
    /// Categories at 0..n (the range is set to [-0.5, n - 0.5]).
    pub fn categories(title: &str, names: Vec<String>) -> Axis {
        Axis {
            title: title.into(),
            range: (-0.5, names.len() as f64 - 0.5),
            scale: Scale::Linear,
            categories: Some(names),
        }
    }
}

#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Legend {
    UpperLeft,
    UpperRight,
    LowerLeft,
    LowerRight,
}

#[derive(Debug, Clone)]
pub struct Panel {
    pub title: String,
    pub x: Axis,
    pub y: Axis,
    pub series: Vec<Series>,
    pub legend: Legend,
}

impl Panel {
    pub fn new(title: &str, x: Axis, y: Axis) -> Panel {
        Panel { title: title.into(), x, y, series: Vec::new(), legend: Legend::LowerRight }
    }
    pub fn with(mut self, s: Series) -> Panel {
        self.series.push(s);
        self
    }
    pub fn legend(mut self, at: Legend) -> Panel {
        self.legend = at;
        self
    }
    /// The next palette colour (for a series added after `self.series`).
    pub fn next_color(&self) -> Rgb {
        PALETTE[self.series.iter().filter(|s| s.color != CHANCE_GREY).count() % PALETTE.len()]
    }
}

/// Panels stacked top to bottom under one title.
#[derive(Debug, Clone)]
pub struct Figure {
    pub title: String,
    pub width: u32,
    pub height: u32,
    pub panels: Vec<Panel>,
}

/// Where a panel's plot box landed, to map data to pixels (for tests).
#[derive(Debug, Clone, PartialEq)]
pub struct PlotBox {
    pub x_px: (i32, i32),
    pub y_px: (i32, i32),
    pub x_range: (f64, f64),
    pub y_range: (f64, f64),
    pub y_scale: Scale,
}

impl PlotBox {
    /// The pixel where data point (x, y) lands.
    pub fn to_pixel(&self, x: f64, y: f64) -> (i32, i32) {
        let t = |v: f64, s: Scale| if s == Scale::Log { v.log10() } else { v };
        let fx = (x - self.x_range.0) / (self.x_range.1 - self.x_range.0);
        let (y0, y1) = (t(self.y_range.0, self.y_scale), t(self.y_range.1, self.y_scale));
        let fy = (t(y, self.y_scale) - y0) / (y1 - y0);
        let px = self.x_px.0 as f64 + fx * (self.x_px.1 - self.x_px.0) as f64;
        let py = self.y_px.1 as f64 - fy * (self.y_px.1 - self.y_px.0) as f64;
        (px.round() as i32, py.round() as i32)
    }
    pub fn contains(&self, (x, y): (i32, i32)) -> bool {
        (self.x_px.0..=self.x_px.1).contains(&x) && (self.y_px.0..=self.y_px.1).contains(&y)
    }
}

/// A rendered figure or sheet: its picture (geometry's `RgbImage`, whose interleaved bytes
/// plotters' bitmap backend draws into) and each panel's plot box (a sheet has none).
#[derive(Debug)]
pub struct Rendered {
    pub image: RgbImage,
    pub boxes: Vec<PlotBox>,
}

impl Rendered {
    pub fn pixel(&self, x: i32, y: i32) -> Rgb {
        self.image.get(x as u32, y as u32)
    }
    pub fn save(&self, path: &Path) -> Result<()> {
        write_png(path, self.image.width, self.image.height, self.image.rgb_bytes())
    }
}

/// Writes 8-bit RGB bytes as a PNG.
pub fn write_png(path: &Path, width: u32, height: u32, rgb: &[u8]) -> Result<()> {
    let f =
        std::fs::File::create(path).with_context(|| format!("cannot create {}", path.display()))?;
    let mut enc = png::Encoder::new(std::io::BufWriter::new(f), width, height);
    enc.set_color(png::ColorType::Rgb);
    enc.set_depth(png::BitDepth::Eight);
    let mut w = enc.write_header()?;
    w.write_image_data(rgb)?;
    w.finish()?;
    Ok(())
}

fn register_font() {
    static ONCE: Once = Once::new();
    ONCE.call_once(|| {
        // The embedded font is valid TrueType; failing here is a build defect.
        plotters::style::register_font(FAMILY, FontStyle::Normal, dejavu::sans::regular())
            .map_err(|_| ())
            .expect("the embedded DejaVu Sans loads");
    });
}

fn color(c: Rgb) -> RGBColor {
    RGBColor(c[0], c[1], c[2])
}

/// Tick labels: short decimals, scientific only for very small or large values.
pub fn tick_label(v: f64) -> String {
    tick_label_in(v, 0.0)
}

/// [`tick_label`] on an axis of extent `span`: a tick within round-off of
/// zero (plotters' steps leave e.g. 2.7e-20) is labelled 0.
pub fn tick_label_in(v: f64, span: f64) -> String {
    let a = v.abs();
    if v == 0.0 || a < 1e-9 * span {
        "0".into()
    } else if !(1e-3..1e5).contains(&a) {
        // Three significant digits, trailing zeros dropped: 6e-4, not 6.00e-4 or 5.9999e-4.
        let s = format!("{v:.2e}");
        let (m, e) = s.split_once('e').unwrap_or((&s, "0"));
        format!("{}e{e}", m.trim_end_matches('0').trim_end_matches('.'))
    } else {
        let s = format!("{v:.4}");
        s.trim_end_matches('0').trim_end_matches('.').to_string()
    }
}

impl Figure {
    pub fn new(title: &str, width: u32, height: u32) -> Figure {
        Figure { title: title.into(), width, height, panels: Vec::new() }
    }
    pub fn panel(mut self, p: Panel) -> Figure {
        self.panels.push(p);
        self
    }
    /// A figure of one panel whose title is the figure's.
    pub fn single(p: Panel, width: u32, height: u32) -> Figure {
        Figure { title: String::new(), width, height, panels: vec![p] }
    }

    pub fn render(&self) -> Result<Rendered> {
        register_font();
        if self.panels.is_empty() {
            bail!("figure `{}` has no panel", self.title);
        }
        for p in &self.panels {
            let (x, y) = (&p.x, &p.y);
            if x.scale == Scale::Log {
                bail!("panel `{}`: a log-scaled x axis is not supported", p.title);
            }
            if !(x.range.1 > x.range.0)
                || !(y.range.1 > y.range.0)
                || (y.scale == Scale::Log && y.range.0 <= 0.0)
            {
                bail!(
                    "panel `{}`: empty or invalid axis range x {:?}, y {:?}",
                    p.title,
                    x.range,
                    y.range
                );
            }
        }
        let (w, h) = (self.width, self.height);
        let mut image = RgbImage::filled(w, h, [255; 3]);
        let mut boxes = Vec::new();
        {
            let root = BitMapBackend::with_buffer(image.data.as_flattened_mut(), (w, h))
                .into_drawing_area();
            root.fill(&WHITE).map_err(plot_err)?;
            let body = if self.title.is_empty() {
                root.clone()
            } else {
                root.titled(&self.title, (FAMILY, 24).into_font().color(&BLACK))
                    .map_err(plot_err)?
            };
            let areas = body.split_evenly((self.panels.len(), 1));
            for (p, area) in self.panels.iter().zip(&areas) {
                let (lo, hi) = p.y.range;
                let b = match p.y.scale {
                    Scale::Linear => draw_panel(area, p, lo..hi)?,
                    Scale::Log => draw_panel(area, p, (lo..hi).log_scale())?,
                };
                boxes.push(b);
            }
            root.present().map_err(plot_err)?;
        }
        Ok(Rendered { image, boxes })
    }

    pub fn save(&self, path: &Path) -> Result<()> {
        self.render()?.save(path)
    }
}

fn plot_err<E: std::fmt::Debug>(e: E) -> anyhow::Error {
    anyhow::anyhow!("drawing a chart: {e:?}")
}

fn draw_panel<Y>(area: &DrawingArea<BitMapBackend<'_>, Shift>, p: &Panel, y: Y) -> Result<PlotBox>
where
    Y: AsRangedCoord<Value = f64>,
    Y::CoordDescType: ValueFormatter<f64>,
{
    let mut chart = ChartBuilder::on(area)
        .caption(&p.title, (FAMILY, 19).into_font())
        .margin(12)
        .x_label_area_size(52)
        .y_label_area_size(78)
        .build_cartesian_2d(p.x.range.0..p.x.range.1, y)
        .map_err(plot_err)?;
    let label = (FAMILY, 15).into_font();
    let desc = (FAMILY, 16).into_font();
    let cats = p.x.categories.clone();
    let x_fmt = move |v: &f64| match &cats {
        Some(names) => {
            let i = v.round();
            if (v - i).abs() < 1e-6 && i >= 0.0 {
                names.get(i as usize).cloned().unwrap_or_default()
            } else {
                String::new()
            }
        }
        None => tick_label_in(*v, (p.x.range.1 - p.x.range.0).abs()),
    };
    let y_span = (p.y.range.1 - p.y.range.0).abs();
    let y_fmt = move |v: &f64| tick_label_in(*v, y_span);
    let mut mesh = chart.configure_mesh();
    mesh.x_desc(&p.x.title)
        .y_desc(&p.y.title)
        .label_style(label)
        .axis_desc_style(desc)
        .x_label_formatter(&x_fmt)
        .y_label_formatter(&y_fmt)
        .light_line_style(RGBColor(240, 240, 240))
        .bold_line_style(RGBColor(215, 215, 215));
    match &p.x.categories {
        // One tick per category (and none between), over the axis's whole range (which may
        // hold empty columns beyond the names)
        Some(_) => mesh.x_labels(2 * (p.x.range.1 - p.x.range.0).round() as usize + 1),
        None => mesh.x_labels(8),
    };
    mesh.y_labels(7).draw().map_err(plot_err)?;

    let log_y = p.y.scale == Scale::Log;
    let to_plot = |(x, y): (f64, f64)| (x, if log_y { y.log10() } else { y });
    let from_plot = |(x, y): (f64, f64)| (x, if log_y { 10f64.powf(y) } else { y });
    let bounds = (to_plot((p.x.range.0, p.y.range.0)), to_plot((p.x.range.1, p.y.range.1)));
    for s in &p.series {
        let c = color(s.color);
        let style = ShapeStyle { color: c.to_rgba(), filled: true, stroke_width: 2 };
        let pieces: Vec<Vec<(f64, f64)>> = match s.mark {
            Mark::Dots(_) => {
                vec![s.points.iter().copied().filter(|&q| inside(to_plot(q), bounds)).collect()]
            }
            _ => clip_polyline(&s.points.iter().map(|&q| to_plot(q)).collect::<Vec<_>>(), bounds)
                .into_iter()
                .map(|v| v.into_iter().map(from_plot).collect())
                .collect(),
        };
        let named = !s.name.is_empty();
        // A series wholly outside the box still gets its legend entry.
        let pieces = if pieces.is_empty() { vec![Vec::new()] } else { pieces };
        for (i, piece) in pieces.into_iter().enumerate() {
            let a = match s.mark {
                Mark::Line => chart.draw_series(LineSeries::new(piece, style)).map_err(plot_err)?,
                Mark::Dashed => chart
                    .draw_series(DashedLineSeries::new(piece, 8, 5, style))
                    .map_err(plot_err)?,
                Mark::Dots(r) => chart
                    .draw_series(piece.into_iter().map(|q| Circle::new(q, r, c.filled())))
                    .map_err(plot_err)?,
            };
            if i > 0 || !named {
                continue;
            }
            let thick = style.stroke_width(3);
            let a = a.label(&s.name);
            match s.mark {
                Mark::Line => {
                    a.legend(move |(x, y)| PathElement::new(vec![(x, y), (x + 24, y)], thick))
                }
                Mark::Dashed => a.legend(move |(x, y)| {
                    EmptyElement::at((x, y))
                        + PathElement::new(vec![(0, 0), (9, 0)], thick)
                        + PathElement::new(vec![(15, 0), (24, 0)], thick)
                }),
                Mark::Dots(_) => a.legend(move |(x, y)| Circle::new((x + 12, y), 5, c.filled())),
            };
        }
    }
    if p.series.iter().any(|s| !s.name.is_empty()) {
        let pos = match p.legend {
            Legend::UpperLeft => SeriesLabelPosition::UpperLeft,
            Legend::UpperRight => SeriesLabelPosition::UpperRight,
            Legend::LowerLeft => SeriesLabelPosition::LowerLeft,
            Legend::LowerRight => SeriesLabelPosition::LowerRight,
        };
        chart
            .configure_series_labels()
            .position(pos)
            .margin(10)
            .legend_area_size(32)
            .label_font((FAMILY, 15).into_font())
            .background_style(WHITE.mix(0.9))
            .border_style(RGBColor(160, 160, 160))
            .draw()
            .map_err(plot_err)?;
    }
    let (xr, yr) = chart.plotting_area().get_pixel_range();
    Ok(PlotBox {
        x_px: (xr.start, xr.end - 1),
        y_px: (yr.start, yr.end - 1),
        x_range: p.x.range,
        y_range: p.y.range,
        y_scale: p.y.scale,
    })
}

fn inside((x, y): (f64, f64), ((x0, y0), (x1, y1)): ((f64, f64), (f64, f64))) -> bool {
    x.is_finite() && y.is_finite() && x >= x0 && x <= x1 && y >= y0 && y <= y1
}

/// The parts of a polyline inside the box (Liang–Barsky per segment);
/// non-finite points break the line.
pub fn clip_polyline(
    points: &[(f64, f64)],
    ((x0, y0), (x1, y1)): ((f64, f64), (f64, f64)),
) -> Vec<Vec<(f64, f64)>> {
    let mut out: Vec<Vec<(f64, f64)>> = Vec::new();
    let mut open = false;
    let finite = |q: &(f64, f64)| q.0.is_finite() && q.1.is_finite();
    for w in points.windows(2) {
        let (a, b) = (w[0], w[1]);
        if !finite(&a) || !finite(&b) {
            open = false;
            continue;
        }
        let (dx, dy) = (b.0 - a.0, b.1 - a.1);
        let (mut t0, mut t1) = (0.0f64, 1.0f64);
        let mut keep = true;
        for (pk, qk) in [(-dx, a.0 - x0), (dx, x1 - a.0), (-dy, a.1 - y0), (dy, y1 - a.1)] {
            if pk == 0.0 {
                if qk < 0.0 {
                    keep = false;
                }
            } else {
                let r = qk / pk;
                if pk < 0.0 {
                    t0 = t0.max(r);
                } else {
                    t1 = t1.min(r);
                }
            }
        }
        if !keep || t0 > t1 {
            open = false;
            continue;
        }
        let p = (a.0 + t0 * dx, a.1 + t0 * dy);
        let q = (a.0 + t1 * dx, a.1 + t1 * dy);
        if open && t0 == 0.0 {
            out.last_mut().expect("an open piece").push(q);
        } else {
            out.push(vec![p, q]);
        }
        open = t1 == 1.0;
    }
    if points.len() == 1 && finite(&points[0]) && inside(points[0], ((x0, y0), (x1, y1))) {
        out.push(vec![points[0]]);
    }
    out
}

/// A range covering the finite `values` with `pad` (a fraction of the span) on each side.
pub fn padded_range(values: impl IntoIterator<Item = f64>, pad: f64) -> (f64, f64) {
    let (lo, hi) = values
        .into_iter()
        .filter(|v| v.is_finite())
        .fold((f64::INFINITY, f64::NEG_INFINITY), |(a, b), v| (a.min(v), b.max(v)));
    if !lo.is_finite() {
        return (0.0, 1.0);
    }
    let span = (hi - lo).max(1e-9 * lo.abs().max(1.0));
    (lo - pad * span, hi + pad * span)
}

/// A log-axis range covering the positive finite `values`, out to whole powers of ten.
pub fn log_range(values: impl IntoIterator<Item = f64>) -> (f64, f64) {
    let (lo, hi) = values
        .into_iter()
        .filter(|v| v.is_finite() && *v > 0.0)
        .fold((f64::INFINITY, f64::NEG_INFINITY), |(a, b), v| (a.min(v), b.max(v)));
    if !lo.is_finite() {
        return (0.1, 1.0);
    }
    let (a, b) = (lo.log10().floor(), hi.log10().ceil());
    (10f64.powf(a), 10f64.powf(if b > a { b } else { a + 1.0 }))
}

/// The height of one line of a [`sheet`]'s captions, px.
const CAPTION_LINE: u32 = 18;

/// `text` in lines of at most `width` px in `font`, broken between words (a word wider than
/// the width keeps a line of its own).
fn wrap(text: &str, width: u32, font: &TextStyle) -> Vec<String> {
    let fits = |s: &str| font.font.box_size(s).map(|(w, _)| w <= width).unwrap_or(true);
    let mut lines: Vec<String> = Vec::new();
    for word in text.split_whitespace() {
        match lines.last_mut() {
            Some(line) if fits(&format!("{line} {word}")) => {
                line.push(' ');
                line.push_str(word);
            }
            _ => lines.push(word.to_string()),
        }
    }
    lines
}

/// One picture of a [`sheet`] with its caption.
#[derive(Clone, Debug)]
pub struct Tile {
    pub caption: String,
    pub image: RgbImage,
}

/// A contact sheet: a title, tiles in rows of `columns` each under its caption, and a legend
/// of coloured keys under them (what the marks drawn into the tiles mean).
pub fn sheet(
    title: &str,
    tiles: &[Tile],
    columns: usize,
    legend: &[(Rgb, &str)],
) -> Result<Rendered> {
    register_font();
    if tiles.is_empty() || columns == 0 {
        bail!("sheet `{title}` has no tiles");
    }
    let cell_w = tiles.iter().map(|t| t.image.width).max().unwrap_or(0) + 12;
    // A caption wider than its tile wraps onto more lines (it would run into the next tile's),
    // and every row's caption band is as tall as the longest caption's.
    let caption = (FAMILY, 14).into_font().color(&BLACK);
    let captions: Vec<Vec<String>> =
        tiles.iter().map(|t| wrap(&t.caption, cell_w - 6, &caption)).collect();
    let lines = captions.iter().map(Vec::len).max().unwrap_or(1).max(1) as u32;
    let band = 4 + CAPTION_LINE * lines;
    let cell_h = tiles.iter().map(|t| t.image.height).max().unwrap_or(0) + 6 + band;
    let rows = tiles.len().div_ceil(columns) as u32;
    let (top, legend_h) = (40u32, 26 * legend.len().div_ceil(3).max(1) as u32 + 10);
    let (w, h) = (cell_w * columns.min(tiles.len()) as u32 + 12, top + rows * cell_h + legend_h);
    let mut image = RgbImage::filled(w, h, [255; 3]);
    let rgb = image.data.as_flattened_mut();
    let origin =
        |i: usize| (12 + (i % columns) as u32 * cell_w, top + (i / columns) as u32 * cell_h + band);
    for (i, t) in tiles.iter().enumerate() {
        let img = &t.image;
        if img.data.len() != (img.width * img.height) as usize {
            bail!(
                "sheet `{title}`: tile `{}` has {} pixels for {}×{}",
                t.caption,
                img.data.len(),
                img.width,
                img.height
            );
        }
        let (x0, y0) = origin(i);
        let (tw, src) = ((img.width * 3) as usize, img.rgb_bytes());
        for y in 0..img.height {
            let (from, dst) = (y as usize * tw, (((y0 + y) * w + x0) * 3) as usize);
            rgb[dst..dst + tw].copy_from_slice(&src[from..from + tw]);
        }
    }
    {
        let root = BitMapBackend::with_buffer(rgb, (w, h)).into_drawing_area();
        root.draw_text(title, &(FAMILY, 22).into_font().color(&BLACK), (12, 10))
            .map_err(plot_err)?;
        for (i, text) in captions.iter().enumerate() {
            let (x0, y0) = origin(i);
            for (k, line) in text.iter().enumerate() {
                let y = y0 - band + 4 + CAPTION_LINE * k as u32;
                root.draw_text(line, &caption, (x0 as i32, y as i32)).map_err(plot_err)?;
            }
        }
        let y_legend = (top + rows * cell_h + 4) as i32;
        let key_w = (w as i32 - 24) / 3;
        for (i, (c, text)) in legend.iter().enumerate() {
            let (x, y) = (12 + (i % 3) as i32 * key_w, y_legend + (i / 3) as i32 * 26);
            root.draw(&Rectangle::new([(x, y + 3), (x + 14, y + 17)], color(*c).filled()))
                .map_err(plot_err)?;
            root.draw(&Rectangle::new([(x, y + 3), (x + 14, y + 17)], BLACK.stroke_width(1)))
                .map_err(plot_err)?;
            root.draw_text(text, &(FAMILY, 14).into_font().color(&BLACK), (x + 20, y + 3))
                .map_err(plot_err)?;
        }
        root.present().map_err(plot_err)?;
    }
    Ok(Rendered { image, boxes: Vec::new() })
}
