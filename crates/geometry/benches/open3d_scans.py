#!/usr/bin/env python3
"""Open3D on a collect artifact's scans, beside don's rendering of the same frames.

Usage:
    cargo run --release -p don-geometry --example scan_quality -- COLLECT/scenes --dump /tmp/don-render
    python3 crates/geometry/benches/open3d_scans.py COLLECT/scenes /tmp/don-render [SCENE ...] [--voxel M] [--trunc M]

Needs `pip install open3d-cpu==0.19.0 numpy` (see open3d_reference.py).
Per scene: Open3D's tensor VoxelBlockGrid (the fuse stage's 3 mm voxels,
1.5 cm truncation, 1.4 m range; --voxel and --trunc, metres, as
scan_quality's) integrates every frame of sensor depth with
its recorded pose (timed); its marching-cubes mesh is rendered into every
frame by ray casting (RaycastingScene), and so is its volume (VoxelBlockGrid
ray_cast). Errors against the noiseless truth on the object's pixels, all
and apart within 2 px of a depth edge of the truth (2 cm steps, as
`don_geometry::quality::depth_edge_band`) and away from edges, for Open3D's
two renderings, don's (read from the dump) and the raw sensor.
"""
import json
import os
import sys
import time

import numpy as np
import open3d as o3d
import open3d.core as o3c

def flag(name, default):
    """`--name VALUE` in the arguments (removed from them), else the default."""
    if name in sys.argv:
        i = sys.argv.index(name)
        value = float(sys.argv[i + 1])
        del sys.argv[i:i + 2]
        return value
    return default


VOXEL, TRUNC, DMAX = flag("--voxel", 0.003), flag("--trunc", 0.015), 1.4


def edge_band(z, jump=0.02, radius=2):
    """Pixels within `radius` (chessboard) of a pair of 4-neighbours that differ by > jump or in validity."""
    e = np.zeros(z.shape, bool)
    for a, b, sa, sb in [(z[:, :-1], z[:, 1:], np.s_[:, :-1], np.s_[:, 1:]), (z[:-1, :], z[1:, :], np.s_[:-1, :], np.s_[1:, :])]:
        d = ((a > 0) != (b > 0)) | ((a > 0) & (np.abs(a - b) > jump))
        e[sa] |= d
        e[sb] |= d
    band = np.zeros_like(e)
    h, w = z.shape
    for dy in range(-radius, radius + 1):
        for dx in range(-radius, radius + 1):
            src = e[max(0, dy):h + min(0, dy), max(0, dx):w + min(0, dx)]
            band[max(0, -dy):h + min(0, -dy), max(0, -dx):w + min(0, -dx)] |= src
    return band


def stats(errs):
    if len(errs) == 0:
        return "-"
    e = np.sort(np.asarray(errs))
    return f"median {1e3 * np.median(e):.2f} p95 {1e3 * e[int(round((len(e) - 1) * 0.95))]:.2f} mm"


def main():
    root, dump = sys.argv[1], sys.argv[2]
    scenes = sys.argv[3:] or sorted(os.listdir(root))
    dev = o3c.Device("CPU:0")
    names = ["o3d_mesh", "o3d_volume", "don", "raw"]
    total = {n: {"near": [], "away": [], "holes_near": 0, "holes_away": 0} for n in names}
    pix = {"near": 0, "away": 0}
    t_total = 0.0
    for s in scenes:
        d = os.path.join(root, s)
        cam = json.load(open(os.path.join(d, "camera.json")))
        w, h = cam["width"], cam["height"]
        K = np.array([[cam["fx"], 0, cam["cx"]], [0, cam["fy"], cam["cy"]], [0, 0, 1]], np.float64)
        poses = [np.array(f["camera_to_world"], np.float64) for f in json.load(open(os.path.join(d, "poses.json")))["frames"]]
        n = len(poses)
        depth = [o3d.t.geometry.Image(o3c.Tensor(np.asarray(o3d.io.read_image(os.path.join(d, "images", f"{i:06d}_depth.png"))))) for i in range(n)]
        Kt = o3c.Tensor(K)
        ext = [o3c.Tensor(np.linalg.inv(p)) for p in poses]
        vbg = o3d.t.geometry.VoxelBlockGrid(attr_names=("tsdf", "weight"), attr_dtypes=(o3c.float32, o3c.float32),
                                            attr_channels=((1), (1)), voxel_size=VOXEL, block_resolution=16,
                                            block_count=40000, device=dev)
        mult = TRUNC / VOXEL
        t = time.perf_counter()
        for dd, e in zip(depth, ext):
            blocks = vbg.compute_unique_block_coordinates(dd, Kt, e, 1000.0, DMAX, trunc_voxel_multiplier=mult)
            vbg.integrate(blocks, dd, Kt, e, 1000.0, DMAX, trunc_voxel_multiplier=mult)
        t_int = time.perf_counter() - t
        t_total += t_int
        mesh = vbg.extract_triangle_mesh(weight_threshold=1.0)
        rs = o3d.t.geometry.RaycastingScene()
        rs.add_triangles(mesh)
        hm = vbg.hashmap()
        all_blocks = hm.key_tensor()[hm.active_buf_indices().to(o3c.int64)]
        per = {nm: {"near": [], "away": [], "holes_near": 0, "holes_away": 0} for nm in names}
        for i in range(n):
            gt = np.asarray(o3d.io.read_image(os.path.join(d, "gt", f"{i:06d}_depth.png"))).astype(np.float64) * 1e-4
            ids = np.asarray(o3d.io.read_image(os.path.join(d, "gt", f"{i:06d}_object.png")))
            band = edge_band(gt)
            sel = (ids > 0) & (gt > 0)
            # Rays through pixel centres at integer coordinates (docs/scene-format.md;
            # create_rays_pinhole puts them at +0.5), directions with camera z = 1,
            # so t_hit is the depth.
            uu, vv = np.meshgrid(np.arange(w), np.arange(h))
            dc = np.stack([(uu - K[0, 2]) / K[0, 0], (vv - K[1, 2]) / K[1, 1], np.ones_like(uu, dtype=np.float64)], -1)
            dw = dc @ poses[i][:3, :3].T
            org = np.broadcast_to(poses[i][:3, 3], dw.shape)
            rays = o3c.Tensor(np.concatenate([org, dw], -1).astype(np.float32))
            r = rs.cast_rays(rays)["t_hit"].numpy()
            mesh_depth = np.where(np.isfinite(r), r, 0.0)
            vol = vbg.ray_cast(block_coords=all_blocks, intrinsic=Kt, extrinsic=ext[i], width=w, height=h,
                               render_attributes=["depth"], depth_scale=1000.0, depth_min=0.1, depth_max=DMAX + 0.2,
                               weight_threshold=1.0, trunc_voxel_multiplier=mult, range_map_down_factor=8)
            vol_depth = vol["depth"].numpy()[:, :, 0] / 1000.0
            don = np.asarray(o3d.io.read_image(os.path.join(dump, s, f"{i:06d}.png"))).astype(np.float64) * 1e-4
            raw = depth[i].as_tensor().numpy()[:, :].reshape(h, w).astype(np.float64) * 1e-3
            for nm, img in zip(names, [mesh_depth, vol_depth, don, raw]):
                for side, m in [("near", sel & band), ("away", sel & ~band)]:
                    ok = m & (img > 0)
                    per[nm][side].append(np.abs(img[ok] - gt[ok]))
                    per[nm]["holes_" + side] += int((m & ~(img > 0)).sum())
            pix["near"] += int((sel & band).sum())
            pix["away"] += int((sel & ~band).sum())
        print(f"scene {s}: Open3D VoxelBlockGrid integrate {t_int:.2f} s ({n} frames), mesh {len(mesh.triangle.indices)} triangles")
        for nm in names:
            near, away = np.concatenate(per[nm]["near"]), np.concatenate(per[nm]["away"])
            print(f"  {nm:10s} object {stats(np.concatenate([near, away]))}; near edges {stats(near)}; away {stats(away)}")
            for k in ["near", "away"]:
                total[nm][k].append(np.concatenate(per[nm][k]))
                total[nm]["holes_" + k] += per[nm]["holes_" + k]
    print(f"all scenes: Open3D integrate {t_total:.2f} s")
    for nm in names:
        near, away = np.concatenate(total[nm]["near"]), np.concatenate(total[nm]["away"])
        holes = total[nm]["holes_near"] + total[nm]["holes_away"]
        print(f"  {nm:10s} object {stats(np.concatenate([near, away]))}, holes {100.0 * holes / (pix['near'] + pix['away']):.3f}%; "
              f"near edges {stats(near)}; away {stats(away)}")


if __name__ == "__main__":
    main()
