//! Fuse and mask quality on a collect artifact's scans, as the fuse and
//! mask stages compute them, with the fuse report's edge band and a
//! breakdown of the errors at silhouettes (where they come from).
//!
//! ```text
//! cargo run --release -p don-geometry --example scan_quality -- COLLECT_ARTIFACT/scenes [SCENE ...] [--voxel M] …
//! ```
//! Reads `docs/scene-format.md` folders, ground truth (gt/) included: this
//! is a measurement, never part of a pipeline. Every parameter is fuse's
//! and mask's default unless a flag sets it: the libraries' own
//! (`TsdfParams::DEFAULT`, `MaskParams::DEFAULT`, `RaycastParams`), which
//! the stages declare, and the fuse stage's box; `--help` lists the flags
//! (`--dump DIR` writes each frame's rendered depth, `DIR/SCENE/NNNNNN.png`
//! at 0.1 mm, and mask, `NNNNNN_mask.png`, for `open3d_scans.py`).

use don_geometry::camera::{Intrinsics, Pose, pose_from_rows};
use don_geometry::image::{DepthImage, MaskImage, read_depth_png, read_mask_png, write_depth_png};
use don_geometry::mask::{MaskParams, render_mask, segment_objects};
use don_geometry::quality::{
    EDGE_BAND_PX, EDGE_JUMP_M, ErrorStats, ObjectDepth, depth_edge_band, error_stats, mask_iou,
};
use don_geometry::raycast::{RaycastParams, render_depth};
use don_geometry::tsdf::{Aabb, TsdfParams, TsdfVolume};
use rayon::prelude::*;
use std::path::{Path, PathBuf};
use std::time::Instant;

/// Flags for experiments; each unset one is the stages' default.
#[derive(clap::Parser)]
struct Args {
    /// A collect artifact's `scenes/` folder.
    root: PathBuf,
    /// The scenes to measure (folder names); none: all.
    scenes: Vec<String>,
    /// Voxel edge, metres (`TsdfParams::voxel_size`).
    #[arg(long)]
    voxel: Option<f64>,
    /// Truncation, metres (`TsdfParams::truncation`).
    #[arg(long)]
    trunc: Option<f64>,
    /// Depth jump of an occluding edge, metres (`TsdfParams::edge_jump`; inf: no filter).
    #[arg(long)]
    edge_jump: Option<f64>,
    /// Pixels beside such an edge also left out (`TsdfParams::edge_margin_px`).
    #[arg(long)]
    edge_margin: Option<u32>,
    /// Weight 1 behind the surface too (plain Curless & Levoy; `TsdfParams::behind_falloff`).
    #[arg(long)]
    no_falloff: bool,
    /// Voxels behind the surface at full weight (`TsdfParams::behind_full_weight`).
    #[arg(long)]
    full_weight: Option<f64>,
    /// The ray caster's longest step, voxels (`RaycastParams::max_step_voxels`).
    #[arg(long)]
    max_step: Option<f32>,
    /// `MaskParams::render_min_height`, metres.
    #[arg(long)]
    render_min_height: Option<f64>,
    /// `MaskParams::min_height`, metres.
    #[arg(long)]
    min_height: Option<f64>,
    /// `MaskParams::grow_min_height`, metres.
    #[arg(long)]
    grow_min_height: Option<f64>,
    /// `MaskParams::dilation`, metres.
    #[arg(long)]
    dilation: Option<f64>,
    /// The fused box, x0,y0,z0,x1,y1,z1 metres (default: the fuse stage's).
    #[arg(long = "box", value_delimiter = ',', num_args = 6)]
    workspace: Option<Vec<f64>>,
    /// Integrate every n-th frame (the fuse stage's `frame_stride`).
    #[arg(long, default_value_t = 1)]
    stride: usize,
    /// Experiment: the principal point moved by dx,dy pixels (a pixel-centre convention check).
    #[arg(long, value_delimiter = ',', num_args = 2, allow_negative_numbers = true)]
    shift: Option<Vec<f64>>,
    /// Experiment: fuse the noiseless depth (what the representation and the ray caster lose
    /// without the sensor's errors).
    #[arg(long)]
    fuse_truth: bool,
    /// Writes each frame's rendered depth and mask here.
    #[arg(long)]
    dump: Option<String>,
}

/// The fuse stage's default box (`src/stages/fuse.rs`, which this crate cannot read): collect's
/// clear square.
const FUSE_BOX: [f64; 6] = [0.26, -0.36, -0.04, 0.98, 0.36, 0.40];

fn camera(dir: &Path) -> Intrinsics {
    let v: serde_json::Value =
        serde_json::from_slice(&std::fs::read(dir.join("camera.json")).unwrap()).unwrap();
    let f = |k: &str| v[k].as_f64().unwrap();
    Intrinsics::new(f("width") as u32, f("height") as u32, f("fx"), f("fy"), f("cx"), f("cy"))
}

fn poses(path: &Path) -> Vec<Pose> {
    let v: serde_json::Value = serde_json::from_slice(&std::fs::read(path).unwrap()).unwrap();
    v["frames"]
        .as_array()
        .unwrap()
        .iter()
        .map(|f| {
            let m: [[f64; 4]; 4] = serde_json::from_value(f["camera_to_world"].clone()).unwrap();
            pose_from_rows(&m).unwrap()
        })
        .collect()
}

fn mm(s: &Option<ErrorStats>) -> String {
    s.map_or("-".into(), |s| format!("median {:.2} p95 {:.2} mm", 1e3 * s.median, 1e3 * s.p95))
}

/// Signed errors of the rendering on object pixels of the edge band that are
/// off by more than 5 mm: too far (the ray passed the object's rim and met
/// what lies behind) or too near (a skirt or bulge in front of the surface).
#[derive(Default)]
struct Signs {
    far: usize,
    near: usize,
    band: usize,
    /// Of the too-far pixels: the volume has a non-positive trilinear sample
    /// within [−4, +8] mm of the true surface along the ray (the ray caster
    /// passed a crossing), only positive ones (fusion lost the surface), or
    /// none observed there.
    far_crossing_missed: usize,
    far_volume_positive: usize,
    far_unobserved: usize,
}

impl Signs {
    /// Counts one frame's pixels near true depth edges on the object.
    fn add_frame(
        &mut self,
        vol: &TsdfVolume,
        k: &Intrinsics,
        pose: &Pose,
        (z, obj): &(DepthImage, MaskImage),
        rendered: &DepthImage,
    ) {
        let band = depth_edge_band(z, EDGE_JUMP_M, EDGE_BAND_PX);
        for px in 0..z.data.len() {
            if obj.data[px] > 0 && z.data[px] > 0.0 && band[px] {
                self.band += 1;
                let r = rendered.data[px];
                if r > 0.0 && r - z.data[px] > 0.005 {
                    self.far += 1;
                    let (x, y) = ((px % k.width as usize) as f64, (px / k.width as usize) as f64);
                    let (mut neg, mut seen) = (false, false);
                    for s in -4..=8 {
                        let zz = z.data[px] as f64 + 0.001 * s as f64;
                        if let Some(f) = vol.sample(&(*pose * k.backproject(x, y, zz))) {
                            seen = true;
                            neg |= f <= 0.0;
                        }
                    }
                    match (neg, seen) {
                        (true, _) => self.far_crossing_missed += 1,
                        (false, true) => self.far_volume_positive += 1,
                        _ => self.far_unobserved += 1,
                    }
                } else if r > 0.0 && z.data[px] - r > 0.005 {
                    self.near += 1;
                }
            }
        }
    }
}

/// Masks as the mask stage makes them, against the truth's: each frame's IoU
/// (returned), and the wrong pixels by kind and height (printed); the masks
/// into `dump` when given.
fn mask_quality(
    vol: &TsdfVolume,
    k: &Intrinsics,
    recorded: &[Pose],
    truth: &[(DepthImage, MaskImage)],
    rendered: &[DepthImage],
    ray: &RaycastParams,
    args: &Args,
    dump: Option<String>,
) -> Vec<f64> {
    let d = MaskParams::DEFAULT;
    let mp = MaskParams {
        render_min_height: args.render_min_height.unwrap_or(d.render_min_height),
        dilation: args.dilation.or(d.dilation),
        min_height: args.min_height.unwrap_or(d.min_height),
        grow_min_height: args.grow_min_height.unwrap_or(d.grow_min_height),
        ..d
    };
    let seg = segment_objects(vol, &mp).unwrap();
    let mut ious = Vec::new();
    let (mut missed, mut extra, mut wrong_on_rim, mut extra_low) = (0usize, 0usize, 0usize, 0usize);
    // Wrong pixels by height above the table (mm, 15 = 15 and more): extras at their rendered point, misses at the true one.
    let (mut extra_h, mut missed_h) = ([0usize; 16], [0usize; 16]);
    for i in 0..recorded.len() {
        let m = render_mask(vol, &seg, k, &recorded[i], ray);
        if let Some(d) = &dump {
            don_geometry::image::write_mask_png(format!("{d}/{i:06}_mask.png"), &m).unwrap();
        }
        let obj = &truth[i].1;
        ious.extend(mask_iou(&m, obj));
        let (w, h) = (k.width as usize, k.height as usize);
        let fg = |x: usize, y: usize| obj.data[y * w + x] > 0;
        for y in 0..h {
            for x in 0..w {
                let (a, b) = (m.data[y * w + x] > 0, fg(x, y));
                if a == b {
                    continue;
                }
                if a {
                    extra += 1;
                    // Height of the rendered hit above the table (z ≈ 0).
                    let d = rendered[i].data[y * w + x];
                    if d > 0.0 {
                        let p = recorded[i] * k.backproject(x as f64, y as f64, d as f64);
                        extra_low += (p.z < 0.01) as usize;
                        extra_h[((p.z * 1000.0).max(0.0) as usize).min(15)] += 1;
                    }
                } else {
                    missed += 1;
                    let z = truth[i].0.data[y * w + x];
                    if z > 0.0 {
                        let p = recorded[i] * k.backproject(x as f64, y as f64, z as f64);
                        missed_h[((p.z * 1000.0).max(0.0) as usize).min(15)] += 1;
                    }
                }
                // On the true silhouette: a 4-neighbour of the other label.
                let rim = [(1i64, 0i64), (-1, 0), (0, 1), (0, -1)].iter().any(|&(dx, dy)| {
                    let (nx, ny) = (x as i64 + dx, y as i64 + dy);
                    nx >= 0
                        && ny >= 0
                        && (nx as usize) < w
                        && (ny as usize) < h
                        && fg(nx as usize, ny as usize) != b
                });
                wrong_on_rim += rim as usize;
            }
        }
    }
    let st = error_stats(ious.iter().copied()).unwrap();
    println!(
        "  {} component(s) above the table: {:?}",
        seg.components.len(),
        seg.components.iter().map(|c| (c.voxels, c.min, c.max)).collect::<Vec<_>>()
    );
    let good = ious.iter().filter(|&&x| x >= 0.95).count() as f64 / ious.len() as f64;
    let wrong = (missed + extra).max(1) as f64;
    println!(
        "  mask IoU median {:.4}, {:.0}% of frames ≥ 0.95; wrong pixels: {:.0}% missed, {:.0}% extra ({:.0}% of extras below 1 cm), {:.0}% on the true silhouette",
        st.median,
        100.0 * good,
        100.0 * missed as f64 / wrong,
        100.0 * extra as f64 / wrong,
        100.0 * extra_low as f64 / extra.max(1) as f64,
        100.0 * wrong_on_rim as f64 / wrong
    );
    println!(
        "  extras by rendered height (mm): {extra_h:?}\n  misses by true height (mm):     {missed_h:?}"
    );
    ious
}

fn main() {
    let args = <Args as clap::Parser>::parse();
    let root = args.root.clone();
    let mut scenes = args.scenes.clone();
    if scenes.is_empty() {
        scenes = std::fs::read_dir(&root)
            .unwrap()
            .map(|e| e.unwrap().file_name().into_string().unwrap())
            .collect();
        scenes.sort();
    }
    let tp = tsdf_params(&args);
    let stride = args.stride;
    let b = args.workspace.clone().unwrap_or(FUSE_BOX.to_vec());
    let workspace = Aabb::new([b[0], b[1], b[2]], [b[3], b[4], b[5]]);
    let dump = args.dump.clone();
    // as the fuse stage renders: 0.2 m beyond its max_depth
    let ray = RaycastParams {
        max_depth: tp.max_depth + 0.2,
        max_step_voxels: args.max_step.unwrap_or(RaycastParams::default().max_step_voxels),
        ..RaycastParams::default()
    };
    println!("{tp:?}");
    let (mut all, mut all_iou) = (ObjectDepth::default(), Vec::new());
    let (mut t_int, mut t_ray) = (0.0, 0.0);
    for name in &scenes {
        let Scan { k, recorded, raw, truth } = read_scan(&root.join(name), &args);
        let n = recorded.len();
        let mut vol = TsdfVolume::new(workspace, tp).unwrap();
        let t = Instant::now();
        let fuse_truth = args.fuse_truth;
        for i in (0..n).step_by(stride) {
            vol.integrate(if fuse_truth { &truth[i].0 } else { &raw[i] }, &k, &recorded[i])
                .unwrap();
        }
        t_int += t.elapsed().as_secs_f64();
        let t = Instant::now();
        let rendered: Vec<DepthImage> =
            recorded.iter().map(|p| render_depth(&vol, &k, p, &ray)).collect();
        t_ray += t.elapsed().as_secs_f64();
        if let Some(d) = &dump {
            std::fs::create_dir_all(format!("{d}/{name}")).unwrap();
        }
        let mut q = ObjectDepth::default();
        let mut signs = Signs::default();
        for i in 0..n {
            q.add_frame(&truth[i].0, &truth[i].1, &rendered[i], &raw[i]);
            signs.add_frame(&vol, &k, &recorded[i], &truth[i], &rendered[i]);
            if let Some(d) = &dump {
                write_depth_png(format!("{d}/{name}/{i:06}.png"), &rendered[i], 0.0001).unwrap();
            }
        }
        print_scene(name, &q, &signs);
        all.extend(&q);
        all_iou.extend(mask_quality(
            &vol,
            &k,
            &recorded,
            &truth,
            &rendered,
            &ray,
            &args,
            dump.as_deref().map(|d| format!("{d}/{name}")),
        ));
    }
    let s = all.summary();
    let st = error_stats(all_iou.iter().copied()).unwrap();
    println!(
        "all: object {} (raw {}), holes {:.3}%; near edges {} (raw {}); away {}; mask IoU median {:.4}, {:.0}% ≥ 0.95; integrate {:.2} s, ray cast {:.2} s",
        mm(&s.rendered_depth_error_on_object_m),
        mm(&s.raw_depth_error_on_object_m),
        100.0 * s.hole_fraction_on_visible_object,
        mm(&s.near_depth_edges.rendered_m),
        mm(&s.near_depth_edges.raw_m),
        mm(&s.away_from_depth_edges.rendered_m),
        st.median,
        100.0 * all_iou.iter().filter(|&&x| x >= 0.95).count() as f64 / all_iou.len() as f64,
        t_int,
        t_ray
    );
}

/// The fusion's params: each unset flag the library's default.
fn tsdf_params(args: &Args) -> TsdfParams {
    let d = TsdfParams::DEFAULT;
    TsdfParams {
        voxel_size: args.voxel.unwrap_or(d.voxel_size),
        truncation: args.trunc.unwrap_or(d.truncation),
        edge_jump: args.edge_jump.unwrap_or(d.edge_jump),
        edge_margin_px: args.edge_margin.unwrap_or(d.edge_margin_px),
        behind_falloff: !args.no_falloff,
        behind_full_weight: args.full_weight.unwrap_or(d.behind_full_weight),
        ..d
    }
}

/// One scene's scan: the camera (its principal point moved by `--shift`), the recorded poses,
/// the sensor's depth and the truth's depth and object mask per frame.
struct Scan {
    k: Intrinsics,
    recorded: Vec<Pose>,
    raw: Vec<DepthImage>,
    truth: Vec<(DepthImage, MaskImage)>,
}

fn read_scan(dir: &Path, args: &Args) -> Scan {
    let mut k = camera(dir);
    if let Some(d) = &args.shift {
        k = Intrinsics::new(k.width, k.height, k.fx, k.fy, k.cx + d[0], k.cy + d[1]);
    }
    let recorded = poses(&dir.join("poses.json"));
    let n = recorded.len();
    let raw: Vec<DepthImage> = (0..n)
        .into_par_iter()
        .map(|i| read_depth_png(dir.join(format!("images/{i:06}_depth.png")), 0.001).unwrap())
        .collect();
    let truth: Vec<(DepthImage, MaskImage)> = (0..n)
        .into_par_iter()
        .map(|i| {
            (
                read_depth_png(dir.join(format!("gt/{i:06}_depth.png")), 0.0001).unwrap(),
                read_mask_png(dir.join(format!("gt/{i:06}_object.png"))).unwrap(),
            )
        })
        .collect();
    Scan { k, recorded, raw, truth }
}

/// One scene's depth errors (on the object, near edges and away) and where the errors at
/// silhouettes come from.
fn print_scene(name: &str, q: &ObjectDepth, signs: &Signs) {
    let s = q.summary();
    println!(
        "scene {name}: object {} (raw {}), holes {:.3}%\n  near edges ({:.0}% of pixels): {} (raw {}), holes {:.3}%; >5 mm too far {:.1}% (volume: crossing passed {:.0}%, positive {:.0}%, unobserved {:.0}%), too near {:.1}%\n  away: {} (raw {})",
        mm(&s.rendered_depth_error_on_object_m),
        mm(&s.raw_depth_error_on_object_m),
        100.0 * s.hole_fraction_on_visible_object,
        100.0 * s.near_depth_edges.pixels as f64
            / (s.near_depth_edges.pixels + s.away_from_depth_edges.pixels) as f64,
        mm(&s.near_depth_edges.rendered_m),
        mm(&s.near_depth_edges.raw_m),
        100.0 * s.near_depth_edges.hole_fraction,
        100.0 * signs.far as f64 / signs.band as f64,
        100.0 * signs.far_crossing_missed as f64 / signs.far.max(1) as f64,
        100.0 * signs.far_volume_positive as f64 / signs.far.max(1) as f64,
        100.0 * signs.far_unobserved as f64 / signs.far.max(1) as f64,
        100.0 * signs.near as f64 / signs.band as f64,
        mm(&s.away_from_depth_edges.rendered_m),
        mm(&s.away_from_depth_edges.raw_m),
    );
}
