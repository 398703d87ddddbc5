#!/usr/bin/env python3
"""Open3D reference for benches/tsdf.rs: the same frames through Open3D.

Usage:
    cargo bench -p don-geometry --bench tsdf -- --dump /tmp/don-bench   # writes the frames
    python3 crates/geometry/benches/open3d_reference.py /tmp/don-bench

Needs `pip install open3d-cpu==0.19.0 numpy` (0.19 has a working legacy
ScalableTSDFVolume; 0.20 needs Debian's libusb-1.0-0 and its
ScalableTSDFVolume integrates nothing). Times, on frames already in memory:
  * legacy ScalableTSDFVolume integration (Open3D's fastest CPU path),
  * tensor VoxelBlockGrid integration (block resolution 16 and 8),
  * VoxelBlockGrid ray casting of a depth image for every frame, from all
    allocated blocks (a rendering of the reconstruction, as in don),
and the rendered depth's error against the analytic truth on object pixels.
"""
import json
import os
import sys
import time

import numpy as np
import open3d as o3d
import open3d.core as o3c


def load(dirname):
    cam = json.load(open(os.path.join(dirname, "camera.json")))
    bench = json.load(open(os.path.join(dirname, "bench.json")))
    frames = json.load(open(os.path.join(dirname, "poses.json")))["frames"]
    poses = [np.array(f["camera_to_world"], dtype=np.float64) for f in frames]
    depth = [np.asarray(o3d.io.read_image(os.path.join(dirname, "depth", f"{i:06d}.png"))) for i in range(len(poses))]
    return cam, bench, poses, depth


def stats(errs):
    errs = np.sort(np.asarray(errs))
    return float(np.median(errs)), float(errs[int(round((len(errs) - 1) * 0.95))])


def main():
    dirname = sys.argv[1] if len(sys.argv) > 1 else "/tmp/don-bench"
    cam, bench, poses, depth_np = load(dirname)
    n = len(poses)
    w, h = cam["width"], cam["height"]
    vs, trunc, dmax = bench["voxel_size"], bench["truncation"], bench["max_depth"]
    print(f"open3d {o3d.__version__}, {n} frames {w}x{h}, voxel {vs} m, truncation {trunc} m")
    extr = [np.linalg.inv(p) for p in poses]  # world → camera

    # --- legacy ScalableTSDFVolume -----------------------------------------
    intr = o3d.camera.PinholeCameraIntrinsic(w, h, cam["fx"], cam["fy"], cam["cx"], cam["cy"])
    color = o3d.geometry.Image(np.zeros((h, w, 3), np.uint8))
    vol = o3d.pipelines.integration.ScalableTSDFVolume(
        voxel_length=vs, sdf_trunc=trunc, color_type=o3d.pipelines.integration.TSDFVolumeColorType.NoColor
    )
    t_legacy = c_legacy = 0.0
    for d, e in zip(depth_np, extr):
        # The RGBD wrapper (uint16 → float metres) is built outside the timing.
        r = o3d.geometry.RGBDImage.create_from_color_and_depth(
            color, o3d.geometry.Image(d), depth_scale=1000.0, depth_trunc=dmax, convert_rgb_to_intensity=False
        )
        t, c = time.perf_counter(), time.process_time()
        vol.integrate(r, intr, e)
        t_legacy += time.perf_counter() - t
        c_legacy += time.process_time() - c
    print(f"ScalableTSDFVolume integrate: {t_legacy:.3f} s wall, {c_legacy:.2f} s CPU ({1e3 * t_legacy / n:.2f} ms/frame)")
    del vol

    # --- tensor VoxelBlockGrid ---------------------------------------------
    dev = o3c.Device("CPU:0")
    K = o3c.Tensor(np.array([[cam["fx"], 0, cam["cx"]], [0, cam["fy"], cam["cy"]], [0, 0, 1]]), o3c.float64)
    depth_t = [o3d.t.geometry.Image(o3c.Tensor(d)) for d in depth_np]
    ext_t = [o3c.Tensor(e, o3c.float64) for e in extr]
    mult = trunc / vs
    results = {}
    for res in (16, 8):
        vbg = o3d.t.geometry.VoxelBlockGrid(
            attr_names=("tsdf", "weight"),
            attr_dtypes=(o3c.float32, o3c.float32),
            attr_channels=((1), (1)),
            voxel_size=vs,
            block_resolution=res,
            block_count=60000 if res == 8 else 20000,
            device=dev,
        )
        t, c = time.perf_counter(), time.process_time()
        for d, e in zip(depth_t, ext_t):
            blocks = vbg.compute_unique_block_coordinates(d, K, e, 1000.0, dmax, trunc_voxel_multiplier=mult)
            vbg.integrate(blocks, d, K, e, 1000.0, dmax, trunc_voxel_multiplier=mult)
        t_int = time.perf_counter() - t
        c_int = time.process_time() - c
        print(f"VoxelBlockGrid (block {res}) integrate: {t_int:.3f} s wall, {c_int:.2f} s CPU ({1e3 * t_int / n:.2f} ms/frame), "
              f"{vbg.hashmap().size()} blocks")
        results[res] = (vbg, t_int)

    # --- ray casting (VoxelBlockGrid, block 16: Open3D's default) ------------
    vbg = results[16][0]
    hm = vbg.hashmap()
    all_blocks = hm.key_tensor()[hm.active_buf_indices().to(o3c.int64)]
    errs, noisy_errs = [], []
    holes = obj = 0
    t_ray = c_ray = 0.0
    for i, e in enumerate(ext_t):
        t, c = time.perf_counter(), time.process_time()
        out = vbg.ray_cast(
            block_coords=all_blocks, intrinsic=K, extrinsic=e, width=w, height=h,
            render_attributes=["depth"], depth_scale=1000.0, depth_min=0.1, depth_max=dmax,
            weight_threshold=1.0, trunc_voxel_multiplier=mult, range_map_down_factor=8,
        )
        rendered = out["depth"].numpy()[:, :, 0] / 1000.0
        t_ray += time.perf_counter() - t
        c_ray += time.process_time() - c
        gt = np.asarray(o3d.io.read_image(os.path.join(dirname, "gt_depth", f"{i:06d}.png"))).astype(np.float64) * 1e-4
        ids = np.asarray(o3d.io.read_image(os.path.join(dirname, "gt_object", f"{i:06d}.png")))
        sel = (ids > 0) & (gt > 0)
        obj += int(sel.sum())
        ok = sel & (rendered > 0)
        holes += int((sel & ~(rendered > 0)).sum())
        errs.append(np.abs(rendered[ok] - gt[ok]))
        raw = depth_np[i].astype(np.float64) * 1e-3
        okr = sel & (raw > 0)
        noisy_errs.append(np.abs(raw[okr] - gt[okr]))
    m, p95 = stats(np.concatenate(errs))
    nm, np95 = stats(np.concatenate(noisy_errs))
    print(f"VoxelBlockGrid ray_cast: {t_ray:.3f} s wall, {c_ray:.2f} s CPU for {n} depth images ({1e3 * t_ray / n:.2f} ms/image)")
    print(f"object-pixel depth error: rendered median {1e3 * m:.3f} mm p95 {1e3 * p95:.3f} mm, "
          f"holes {100.0 * holes / max(obj, 1):.3f}% ; raw noisy median {1e3 * nm:.3f} mm p95 {1e3 * np95:.3f} mm")


if __name__ == "__main__":
    main()
