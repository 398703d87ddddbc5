//! A contact sheet of a log's surveyed frames: each frame's RGB beside its
//! depth (grey, near bright, no reading black, on one scale for the sheet),
//! captioned with the log's frame id, its median depth and the camera's
//! height above the table plane (`cam … up`), so a wrong unit or a blank frame shows at
//! a glance.

use crate::Log;
use don_geometry::survey::Survey;

/// The sheet (tiles in rows of two frames: RGB, depth).
pub fn survey_sheet(
    log: &Log,
    survey: &Survey,
    title: &str,
) -> anyhow::Result<don_chart::Rendered> {
    let (lo, hi) = {
        let mut m: Vec<f64> = survey.frames.iter().filter_map(|f| f.median_m).collect();
        m.sort_by(f64::total_cmp);
        match (m.first(), m.last()) {
            (Some(a), Some(b)) => (0.5 * a, 1.5 * b),
            _ => (0.0, 1.0),
        }
    };
    let mut tiles = Vec::new();
    for f in &survey.frames {
        let frame = &log.frames[f.frame];
        let rgb = don_dataset::scene::read_rgb_png(&frame.rgb)?;
        let raw = don_geometry::image::read_png_u16(&frame.depth)
            .map_err(|e| anyhow::anyhow!("{}: {e}", frame.depth.display()))?;
        let grey = |v: u16| -> [u8; 3] {
            if v == 0 {
                return [0, 0, 0];
            }
            let t = ((v as f64 * log.depth_scale - lo) / (hi - lo).max(1e-9)).clamp(0.0, 1.0);
            let g = (235.0 - 200.0 * t) as u8;
            [g, g, g]
        };
        // Short: a caption is as wide as its tile (160 px at the least).
        let caption = match (f.median_m, f.camera_height_m) {
            (Some(m), Some(h)) => format!("{m:.2} m, cam {h:.2} m up"),
            (Some(m), None) => format!("depth {m:.2} m"),
            _ => "no depth reading".to_string(),
        };
        tiles.push(don_chart::Tile { caption: format!("log frame {}", frame.id), image: rgb });
        tiles.push(don_chart::Tile { caption, image: raw.map(grey) });
    }
    let scale = format!("depth grey {lo:.2} m (light) to {hi:.2} m (dark), black: no reading");
    don_chart::sheet(title, &tiles, 4, &[([0, 0, 0], scale.as_str())])
}
