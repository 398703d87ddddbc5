//! Times import of a 300-frame 640×480 log (issue 16's target: ≤ 5 s), in
//! the authors' layout (millimetres: copied) and as a plain folder with
//! 0.1 mm depth (converted), written here from a synthetic pattern.
//! `cargo run --release -p don-import --example import_time [FRAMES]`

use don_geometry::image::{Image, write_png_u16};
use don_import::{FolderLayout, read_log, write_scene};
use don_vocab::{LogLayout, PoseFormat};
use std::fmt::Write as _;
use std::time::Instant;

fn main() -> anyhow::Result<()> {
    let n: usize = std::env::args().nth(1).map_or(Ok(300), |s| s.parse())?;
    let (w, h) = (640u32, 480u32);
    let t = tempfile::tempdir()?;
    let (authors, folder) = (t.path().join("a/processed/images"), t.path().join("b"));
    for d in [authors.clone(), folder.join("rgb"), folder.join("depth")] {
        std::fs::create_dir_all(d)?;
    }
    let (mut yaml, mut tum) = (String::new(), String::new());
    for i in 0..n {
        // Texture and depth that change per pixel and frame, so PNG sizes are like a sensor's.
        let rgb = Image {
            width: w,
            height: h,
            data: (0..w * h)
                .map(|p| {
                    let (x, y) = (p % w, p / w);
                    [(x * 7 + i as u32) as u8, ((y * 5) ^ x) as u8, ((x * y) >> 4) as u8]
                })
                .collect(),
        };
        let depth = Image {
            width: w,
            height: h,
            data: (0..w * h)
                .map(|p| 500 + ((p * 2654435761u32) >> 26) as u16 + (p / w) as u16)
                .collect::<Vec<u16>>(),
        };
        don_dataset::scene::write_rgb_png(&authors.join(format!("{i:06}_rgb.png")), &rgb)?;
        write_png_u16(authors.join(format!("{i:06}_depth.png")), &depth)?;
        std::fs::copy(
            authors.join(format!("{i:06}_rgb.png")),
            folder.join(format!("rgb/{i:06}.png")),
        )?;
        write_png_u16(folder.join(format!("depth/{i:06}.png")), &depth.map(|v| v * 10))?;
        let x = i as f64 * 0.001;
        write!(
            yaml,
            "{i}:\n  camera_to_world:\n    quaternion: {{w: 1.0, x: 0.0, y: 0.0, z: 0.0}}\n    translation: {{x: {x}, y: 0.0, z: 0.6}}\n  depth_image_filename: {i:06}_depth.png\n  rgb_image_filename: {i:06}_rgb.png\n"
        )?;
        writeln!(tum, "{i}.0 {x} 0 0.6 0 0 0 1")?;
    }
    std::fs::write(authors.join("pose_data.yaml"), yaml)?;
    std::fs::write(
        authors.join("camera_info.yaml"),
        "camera_matrix:\n  data: [525.0, 0, 319.5, 0, 525.0, 239.5, 0, 0, 1]\nimage_height: 480\nimage_width: 640\n",
    )?;
    std::fs::write(folder.join("poses.txt"), tum)?;
    std::fs::write(
        folder.join("intrinsics.json"),
        r#"{"width": 640, "height": 480, "fx": 525.0, "fy": 525.0, "cx": 319.5, "cy": 239.5}"#,
    )?;
    let folder_layout = FolderLayout {
        pose_format: PoseFormat::Tum,
        depth_scale: 0.0001,
        ..FolderLayout::default()
    };
    for (name, root, layout) in [
        ("authors (copied)", t.path().join("a"), LogLayout::Authors),
        ("folder, 0.1 mm (converted)", folder.clone(), LogLayout::Folder),
    ] {
        let t0 = Instant::now();
        let log = read_log(&root, layout, &folder_layout).map_err(|e| anyhow::anyhow!("{e}"))?;
        let survey = don_import::survey_log(&log).map_err(|e| anyhow::anyhow!("{e}"))?;
        don_import::check_depth_units(&log, &survey, "declared")
            .map_err(|e| anyhow::anyhow!("{e}"))?;
        let s = write_scene(
            &log,
            &t.path().join(format!("out-{}", layout.name())).join("scenes/000000"),
            &["thing".into()],
        )?;
        println!(
            "{name}: {} frames {}×{} in {:.2} s ({} copied, {} converted) on {} threads",
            s.frames,
            s.width,
            s.height,
            t0.elapsed().as_secs_f64(),
            s.copied,
            s.converted,
            rayon::current_num_threads()
        );
    }
    Ok(())
}
