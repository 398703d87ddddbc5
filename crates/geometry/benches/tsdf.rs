//! TSDF benchmark: integration and ray casting of synthetic 640×480 frames.
//!
//! `cargo bench -p don-geometry --bench tsdf [-- FLAGS]` (release; `-- --help` lists them).
//! Every parameter is the fuse stage's default (`TsdfParams::DEFAULT`, `RaycastParams`) unless
//! a flag sets it (timings before issue 34 were taken at `--voxel 0.004 --trunc 0.02` and a
//! 3 m max depth); `--repeat N` integrates and ray casts all frames N times (a fresh volume
//! each time) and reports the best and median wall time; `--dump DIR` also writes the frames
//! for `open3d_reference.py`: `DIR/depth/NNNNNN.png` (noisy, uint16 mm),
//! `DIR/gt_depth/NNNNNN.png` (noiseless, uint16 0.1 mm), `DIR/gt_object/NNNNNN.png` (ids),
//! `DIR/poses.json`, `DIR/camera.json`, `DIR/bench.json`.

use don_geometry::camera::{Intrinsics, Pose, pose_to_rows};
use don_geometry::image::{Image, depth_from_u16, depth_to_u16, write_depth_png, write_png_u16};
use don_geometry::raycast::{RaycastParams, render_depth};
use don_geometry::synthetic::{DepthNoise, SyntheticScene, orbit_poses};
use don_geometry::tsdf::{Aabb, TsdfParams, TsdfVolume};
use nalgebra::Point3;
use rayon::prelude::*;
use std::time::Instant;

/// The bench's flags; each unset one is the fuse stage's default.
#[derive(clap::Parser)]
struct Args {
    /// Frames to generate, integrate and ray cast.
    #[arg(long, default_value_t = 300)]
    frames: usize,
    /// Voxel edge, metres (`TsdfParams::voxel_size`).
    #[arg(long)]
    voxel: Option<f64>,
    /// Truncation, metres (`TsdfParams::truncation`).
    #[arg(long)]
    trunc: Option<f64>,
    /// `TsdfParams::edge_margin_px`, to time earlier settings.
    #[arg(long)]
    edge_margin: Option<u32>,
    /// `RaycastParams::max_step_voxels` (inf: unbounded steps), to time earlier settings.
    #[arg(long)]
    max_step: Option<f32>,
    /// Integrate and ray cast all frames this many times.
    #[arg(long, default_value_t = 1)]
    repeat: usize,
    /// Writes the frames for `open3d_reference.py` here.
    #[arg(long)]
    dump: Option<String>,
    /// Integration only.
    #[arg(long)]
    no_raycast: bool,
    /// What `cargo bench` passes a harness-less bench.
    #[arg(long, hide = true)]
    bench: bool,
}

fn vm_hwm_kib() -> Option<u64> {
    let s = std::fs::read_to_string("/proc/self/status").ok()?;
    s.lines().find(|l| l.starts_with("VmHWM:"))?.split_whitespace().nth(1)?.parse().ok()
}

/// CPU seconds (user + system, all threads) of this process so far.
fn cpu_s() -> f64 {
    let s = std::fs::read_to_string("/proc/self/stat").unwrap_or_default();
    let after = s.rsplit_once(')').map(|x| x.1).unwrap_or("");
    let f: Vec<&str> = after.split_whitespace().collect();
    // fields 14 and 15 of stat(5) are at 11 and 12 after the command name
    let ticks: f64 = f.get(11).and_then(|x| x.parse::<f64>().ok()).unwrap_or(0.0)
        + f.get(12).and_then(|x| x.parse::<f64>().ok()).unwrap_or(0.0);
    ticks / 100.0
}

fn pct(v: &mut [f32], q: f64) -> f64 {
    v.sort_unstable_by(|a, b| a.total_cmp(b));
    if v.is_empty() {
        return f64::NAN;
    }
    v[((v.len() - 1) as f64 * q).round() as usize] as f64
}

/// Best and median of some timings.
fn best_median(v: &mut [f64]) -> (f64, f64) {
    v.sort_unstable_by(|a, b| a.total_cmp(b));
    (v[0], v[v.len() / 2])
}

/// The scene's poses, camera and fusion settings beside the dumped frames, for Open3D.
fn dump_scene(dir: &str, poses: &[Pose], k: &Intrinsics, voxel: f64, trunc: f64, workspace: &Aabb) {
    let frames_json: Vec<String> = poses
        .iter()
        .enumerate()
        .map(|(i, p)| format!("{{\"index\": {i}, \"camera_to_world\": {:?}}}", pose_to_rows(p)))
        .collect();
    std::fs::write(
        format!("{dir}/poses.json"),
        format!("{{\"frames\": [{}]}}", frames_json.join(", ")),
    )
    .unwrap();
    std::fs::write(
        format!("{dir}/camera.json"),
        format!(
            "{{\"width\": {}, \"height\": {}, \"fx\": {}, \"fy\": {}, \"cx\": {}, \"cy\": {}, \"depth_scale\": 0.001}}",
            k.width, k.height, k.fx, k.fy, k.cx, k.cy
        ),
    )
    .unwrap();
    std::fs::write(
        format!("{dir}/bench.json"),
        format!("{{\"voxel_size\": {voxel}, \"truncation\": {trunc}, \"workspace_min\": {:?}, \"workspace_max\": {:?}, \"max_depth\": {}}}", workspace.min, workspace.max, TsdfParams::DEFAULT.max_depth),
    )
    .unwrap();
}

/// Renders every pose from the volume `repeat` times and times it; the last
/// round's object-pixel depth error beside the raw frames'.
fn raycast(
    vol: &TsdfVolume,
    k: &Intrinsics,
    poses: &[Pose],
    scene: &SyntheticScene,
    frames: &[Image<u16>],
    repeat: usize,
    max_step: Option<f32>,
) {
    let n = poses.len();
    let d = RaycastParams::default();
    let rp = RaycastParams { max_step_voxels: max_step.unwrap_or(d.max_step_voxels), ..d };
    let mut ray_walls = Vec::new();
    let (mut t_ray, mut c_ray) = (0.0, 0.0);
    let mut err_obj = Vec::new();
    let mut err_noisy = Vec::new();
    let (mut holes, mut obj_px) = (0usize, 0usize);
    for rep in 0..repeat {
        t_ray = 0.0;
        c_ray = 0.0;
        for (i, p) in poses.iter().enumerate() {
            let t = Instant::now();
            let c = cpu_s();
            let r = render_depth(vol, k, p, &rp);
            t_ray += t.elapsed().as_secs_f64();
            c_ray += cpu_s() - c;
            if rep + 1 < repeat {
                continue;
            }
            let (gt, ids) = scene.render(k, p);
            for j in 0..gt.data.len() {
                if ids.data[j] > 0 && gt.data[j] > 0.0 {
                    obj_px += 1;
                    if r.data[j] > 0.0 {
                        err_obj.push((r.data[j] - gt.data[j]).abs());
                    } else {
                        holes += 1;
                    }
                    let nz = frames[i].data[j];
                    if nz > 0 {
                        err_noisy.push((nz as f32 * 0.001 - gt.data[j]).abs());
                    }
                }
            }
        }
        ray_walls.push(t_ray);
    }
    if repeat > 1 {
        let (best, med) = best_median(&mut ray_walls);
        println!("raycast over {repeat} runs: best {best:.3} s, median {med:.3} s wall");
    }
    println!(
        "raycast: {:.3} s wall, {:.2} s CPU for {n} depth images ({:.2} ms/image)",
        t_ray,
        c_ray,
        1e3 * t_ray / n as f64
    );
    let (m, p95) = (pct(&mut err_obj, 0.5), pct(&mut err_obj, 0.95));
    let (nm, np95) = (pct(&mut err_noisy, 0.5), pct(&mut err_noisy, 0.95));
    println!(
        "object-pixel depth error: rendered median {:.3} mm p95 {:.3} mm, holes {:.3}% ; raw noisy median {:.3} mm p95 {:.3} mm",
        m * 1e3,
        p95 * 1e3,
        100.0 * holes as f64 / obj_px.max(1) as f64,
        nm * 1e3,
        np95 * 1e3
    );
}

fn main() {
    if std::env::args().any(|a| a == "--list") {
        return; // cargo bench probes harness=false benches with --list in some setups
    }
    let args = <Args as clap::Parser>::parse();
    let d = TsdfParams::DEFAULT;
    let n = args.frames;
    let voxel = args.voxel.unwrap_or(d.voxel_size);
    let trunc = args.trunc.unwrap_or(d.truncation);
    let dump = args.dump.clone();
    let k = Intrinsics::carmine_640x480();
    let scene = SyntheticScene::tabletop();
    let poses = orbit_poses(n, Point3::new(0.0, 0.0, 0.05), (0.45, 0.8), (25.0, 75.0), 2024);
    let noise = DepthNoise::default();
    let workspace = Aabb::new([-0.5, -0.5, -0.1], [0.5, 0.5, 0.4]);
    println!("threads: {}", rayon::current_num_threads());
    if let Some(dir) = &dump {
        for sub in ["depth", "gt_depth", "gt_object"] {
            std::fs::create_dir_all(format!("{dir}/{sub}")).unwrap();
        }
    }

    let t = Instant::now();
    let frames: Vec<Image<u16>> = poses
        .par_iter()
        .enumerate()
        .map(|(i, p)| {
            let (gt, ids) = scene.render(&k, p);
            let noisy = depth_to_u16(&noise.apply(&gt, i as u64), 0.001);
            if let Some(dir) = &dump {
                write_png_u16(format!("{dir}/depth/{i:06}.png"), &noisy).unwrap();
                write_depth_png(format!("{dir}/gt_depth/{i:06}.png"), &gt, 0.0001).unwrap();
                write_png_u16(format!("{dir}/gt_object/{i:06}.png"), &ids).unwrap();
            }
            noisy
        })
        .collect();
    println!("generated {n} frames {}x{} in {:.2} s", k.width, k.height, t.elapsed().as_secs_f64());
    if let Some(dir) = &dump {
        dump_scene(dir, &poses, &k, voxel, trunc, &workspace);
    }
    let hwm_frames = vm_hwm_kib().unwrap_or(0);

    let params = TsdfParams {
        voxel_size: voxel,
        truncation: trunc,
        edge_margin_px: args.edge_margin.unwrap_or(d.edge_margin_px),
        ..d
    };
    let repeat = args.repeat.max(1);
    let mut int_walls = Vec::new();
    let (mut vol, mut t_int, mut c_int, mut updates) =
        (TsdfVolume::new(workspace, params).unwrap(), 0.0, 0.0, 0u64);
    for _ in 0..repeat {
        vol = TsdfVolume::new(workspace, params).unwrap();
        let t = Instant::now();
        let c = cpu_s();
        updates = 0;
        for (f, p) in frames.iter().zip(&poses) {
            let d = depth_from_u16(f, 0.001);
            updates += vol.integrate(&d, &k, p).unwrap().voxels_updated;
        }
        t_int = t.elapsed().as_secs_f64();
        c_int = cpu_s() - c;
        int_walls.push(t_int);
    }
    let hwm_int = vm_hwm_kib().unwrap_or(0);
    if repeat > 1 {
        let (best, med) = best_median(&mut int_walls);
        println!(
            "integrate over {repeat} runs: best {best:.3} s, median {med:.3} s wall ({:.0} M updates/s at best)",
            updates as f64 / best / 1e6
        );
    }
    println!(
        "integrate: {:.3} s wall, {:.2} s CPU for {n} frames ({:.2} ms/frame), {:.1} M voxel updates, {:.0} M updates/s",
        t_int,
        c_int,
        1e3 * t_int / n as f64,
        updates as f64 / 1e6,
        updates as f64 / t_int / 1e6
    );
    println!(
        "volume: {} bricks, {:.1} MB; VmHWM {:.0} MB after generating frames (frames alone {:.0} MB), {:.0} MB after integration",
        vol.blocks_allocated(),
        vol.memory_bytes() as f64 / 1e6,
        hwm_frames as f64 / 1024.0,
        (n * k.pixel_count() * 2) as f64 / 1e6,
        hwm_int as f64 / 1024.0
    );

    if args.no_raycast {
        return;
    }
    raycast(&vol, &k, &poses, &scene, &frames, repeat, args.max_step);
    println!("VmHWM at end: {:.0} MB", vm_hwm_kib().unwrap_or(0) as f64 / 1024.0);
}
