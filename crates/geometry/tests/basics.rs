//! Unit-level checks of the camera model, image I/O, plane fitting,
//! downsampling, marching cubes and PLY, against hand-made truth.

use don_geometry::camera::{
    Intrinsics, look_at, pose_from_rows, pose_to_rows, rotation_angle, translation_distance,
};
use don_geometry::downsample::{DownsampleParams, downsample_poses};
use don_geometry::image::{Image, decode_png_u16, depth_from_u16, depth_to_u16, encode_png_u16};
use don_geometry::mesh::{TriangleMesh, marching_cubes};
use don_geometry::plane::{RansacParams, fit_plane};
use don_geometry::quality::{PointIndex, error_stats, mask_iou, match_labels};
use nalgebra::{Isometry3, Point3, Translation3, UnitQuaternion, Vector3};
use std::collections::HashMap;

#[test]
fn projection_round_trips_and_scaling_keeps_the_field_of_view() {
    let k = Intrinsics::carmine_640x480();
    let p = Point3::new(0.1, -0.05, 0.8);
    let q = k.project(&p).unwrap();
    let back = k.backproject(q.x, q.y, p.z);
    assert!((back - p).norm() < 1e-12);
    assert!(k.project(&Point3::new(0.0, 0.0, -1.0)).is_none());
    // The principal point and the image corners map to the same rays at half size.
    let h = k.scaled(320, 240);
    let r_full = k.ray(-0.5, -0.5); // top-left corner of the image
    let r_half = h.ray(-0.5, -0.5);
    assert!((r_full - r_half).norm() < 1e-12, "{r_full} vs {r_half}");
    assert!((k.ray(k.cx, k.cy) - h.ray(h.cx, h.cy)).norm() < 1e-12);
    assert_eq!(k.pixel_of(&Point3::new(0.0, 0.0, 1.0)), Some((319, 236)));
}

#[test]
fn poses_round_trip_through_rows_and_bad_matrices_are_refused() {
    let pose = Isometry3::from_parts(
        Translation3::new(0.3, -0.2, 0.9),
        UnitQuaternion::from_euler_angles(0.3, -1.1, 2.0),
    );
    let rows = pose_to_rows(&pose);
    let back = pose_from_rows(&rows).unwrap();
    assert!(translation_distance(&pose, &back) < 1e-12 && rotation_angle(&pose, &back) < 1e-9);
    let mut bad = rows;
    bad[3] = [0.0, 0.0, 0.1, 1.0];
    assert!(pose_from_rows(&bad).is_err());
    let mut scaled = rows;
    for r in scaled.iter_mut().take(3) {
        for x in r.iter_mut().take(3) {
            *x *= 1.1;
        }
    }
    assert!(pose_from_rows(&scaled).is_err());
    let mut mirrored = rows;
    for r in mirrored.iter_mut().take(3) {
        r[0] = -r[0];
    }
    assert!(pose_from_rows(&mirrored).is_err());
    // look_at: OpenCV frame, z towards the target, image-down ≈ world −z.
    let eye = Point3::new(0.5, 0.0, 0.5);
    let p = look_at(&eye, &Point3::origin(), &Vector3::z()).unwrap();
    let z = p.rotation * Vector3::z();
    assert!((z - (Point3::origin() - eye).normalize()).norm() < 1e-12);
    assert!((p.rotation * Vector3::y()).z < 0.0);
    assert!((p * Point3::new(0.0, 0.0, eye.coords.norm()) - Point3::origin()).norm() < 1e-12);
}

#[test]
fn sixteen_bit_png_round_trips_and_depth_quantises() {
    let img = Image::from_vec(3, 2, vec![0u16, 1, 255, 256, 40_000, 65_535]).unwrap();
    let png = encode_png_u16(&img).unwrap();
    assert_eq!(decode_png_u16(&png).unwrap(), img);
    // 16-bit PNG samples are big-endian: check the raw IDAT-free way by decoding.
    let depth = Image::from_vec(4, 1, vec![0.0f32, 0.5004, 1.2346, 70.0]).unwrap();
    let mm = depth_to_u16(&depth, 0.001);
    assert_eq!(mm.data, vec![0, 500, 1235, 0], "0 stays missing, > 65.535 m is unrepresentable");
    let back = depth_from_u16(&mm, 0.001);
    assert!((back.data[2] - 1.235).abs() < 1e-6);
    assert!(Image::<u16>::from_vec(2, 2, vec![0; 3]).is_err());
}

#[test]
fn plane_fit_recovers_a_tilted_plane_among_outliers() {
    // Plane through (0,0,0.1) with normal tilted 10° about x, 60 % inliers with
    // 1 mm noise, 40 % outliers uniform in a box, plus a second smaller plane.
    let n = Vector3::new(0.0, (10f64).to_radians().sin(), (10f64).to_radians().cos());
    let (u, v) = (Vector3::x(), n.cross(&Vector3::x()));
    let c = Vector3::new(0.0, 0.0, 0.1);
    let mut s = 12345u64;
    let mut rnd = || {
        s = s.wrapping_mul(6364136223846793005).wrapping_add(1442695040888963407);
        (s >> 11) as f64 / (1u64 << 53) as f64
    };
    let mut pts = Vec::new();
    for _ in 0..6000 {
        let (a, b, e) = (rnd() - 0.5, rnd() - 0.5, (rnd() - 0.5) * 0.002);
        pts.push(Point3::from(c + u * a + v * b + n * e));
    }
    for _ in 0..3000 {
        pts.push(Point3::new(rnd() - 0.5, rnd() - 0.5, rnd() * 0.5));
    }
    for _ in 0..1000 {
        pts.push(Point3::new(rnd() * 0.2, rnd() * 0.2, 0.3)); // a shelf
    }
    let fit = fit_plane(&pts, &RansacParams::default()).unwrap();
    let angle = fit.plane.normal.angle(&n).to_degrees();
    let off = fit.plane.signed_distance(&Point3::from(c));
    println!("{fit:?} angle {angle}° offset {off}");
    assert!(angle < 0.2, "normal off by {angle}°");
    assert!(off.abs() < 0.0005, "offset {off}");
    assert!(fit.plane.normal.z > 0.0, "oriented along up");
    assert!(fit.inliers >= 6000 && fit.inliers < 6300, "inliers {}", fit.inliers);
    // Nothing admissible when the only plane is vertical.
    let wall: Vec<Point3<f64>> = (0..500)
        .map(|i| Point3::new(0.0, (i % 25) as f64 * 0.01, (i / 25) as f64 * 0.01))
        .collect();
    assert!(fit_plane(&wall, &RansacParams::default()).is_none());
}

#[test]
fn downsampling_keeps_frames_that_differ_in_translation_or_rotation() {
    let at = |x: f64, yaw_deg: f64| {
        Isometry3::from_parts(
            Translation3::new(x, 0.0, 0.0),
            UnitQuaternion::from_euler_angles(0.0, 0.0, yaw_deg.to_radians()),
        )
    };
    let poses = vec![
        at(0.00, 0.0),   // 0 kept (first)
        at(0.02, 2.0),   // 1 close to 0 in both → dropped
        at(0.06, 0.0),   // 2 ≥ 5 cm from 0 → kept
        at(0.04, 0.0),   // 3 < 5 cm from 0 and 2, same rotation → dropped
        at(0.00, 12.0),  // 4 same place as 0 but rotated 12° → kept
        at(0.03, 6.0),   // 5 < 5 cm and < 10° from 0, 2 and 4 → dropped
        at(0.11, 0.0),   // 6 5 cm from 2 → kept
        at(0.105, 25.0), // 7 near 6 but 25° → kept
    ];
    let kept = downsample_poses(&poses, &DownsampleParams::default());
    assert_eq!(kept, vec![0, 2, 4, 6, 7]);
    // Loose thresholds keep everything, strict ones only the first.
    assert_eq!(
        downsample_poses(&poses, &DownsampleParams { min_translation: 0.0, min_rotation_deg: 0.0 })
            .len(),
        8
    );
    assert_eq!(
        downsample_poses(
            &poses,
            &DownsampleParams { min_translation: 1.0, min_rotation_deg: 90.0 }
        ),
        vec![0]
    );
    assert!(downsample_poses(&[], &DownsampleParams::default()).is_empty());
}

fn sphere_mesh() -> (TriangleMesh, f64) {
    let (r, h) = (0.3, 0.05); // radius 0.3, spacing 0.05 (≈ 6 cells per radius)
    let c = [0.017, -0.011, 0.004];
    let sdf = |v: [i32; 3]| {
        let p = [v[0] as f64 * h - c[0], v[1] as f64 * h - c[1], v[2] as f64 * h - c[2]];
        Some(((p[0] * p[0] + p[1] * p[1] + p[2] * p[2]).sqrt() - r) as f32)
    };
    let mesh = marching_cubes(
        [-9, -9, -9],
        [9, 9, 9],
        sdf,
        |p| Point3::new(p[0] * h as f32, p[1] * h as f32, p[2] * h as f32),
        f32::INFINITY,
    );
    (mesh, h)
}

#[test]
fn marching_cubes_of_a_sphere_is_closed_accurate_and_outward() {
    let (mesh, h) = sphere_mesh();
    let c = Vector3::new(0.017f32, -0.011, 0.004);
    // Closed 2-manifold: every edge in exactly two triangles, once each way; Euler characteristic 2.
    let mut edges: HashMap<(u32, u32), i32> = HashMap::new();
    for t in &mesh.triangles {
        for k in 0..3 {
            let (a, b) = (t[k], t[(k + 1) % 3]);
            *edges.entry((a.min(b), a.max(b))).or_default() += if a < b { 1 } else { -1 };
        }
    }
    let mut count: HashMap<(u32, u32), usize> = HashMap::new();
    for t in &mesh.triangles {
        for k in 0..3 {
            let (a, b) = (t[k], t[(k + 1) % 3]);
            *count.entry((a.min(b), a.max(b))).or_default() += 1;
        }
    }
    assert!(count.values().all(|&n| n == 2), "open or non-manifold edges");
    assert!(edges.values().all(|&s| s == 0), "inconsistent orientation");
    let euler = mesh.vertices.len() as i64 - count.len() as i64 + mesh.triangles.len() as i64;
    assert_eq!(euler, 2);
    // Vertices within a fraction of the spacing of the sphere; normals point out.
    let err =
        error_stats(mesh.vertices.iter().map(|p| (((p.coords - c).norm() - 0.3) as f64).abs()))
            .unwrap();
    assert!(err.max < 0.1 * h, "{err:?}");
    for t in &mesh.triangles {
        let [a, b, cc] = t.map(|i| mesh.vertices[i as usize]);
        let n = (b - a).cross(&(cc - a));
        assert!(n.dot(&(a.coords - c)) > 0.0, "inward-facing triangle");
    }
    // Area close to 4πr².
    let area = mesh.area();
    assert!((area / (4.0 * std::f64::consts::PI * 0.09) - 1.0).abs() < 0.03, "area {area}");
}

#[test]
fn marching_cubes_handles_every_sign_pattern_of_a_cube_watertightly() {
    // Random ±1 fields on a 6³ grid exercise all 256 cases, ambiguous faces included;
    // the surface must be closed except where it leaves the grid.
    let mut s = 99u64;
    let mut vals = vec![0f32; 7 * 7 * 7];
    for v in vals.iter_mut() {
        s = s.wrapping_mul(6364136223846793005).wrapping_add(1442695040888963407);
        *v =
            if (s >> 33) & 1 == 0 { -1.0 } else { 1.0 } * (0.2 + ((s >> 40) & 0xff) as f32 / 255.0);
    }
    let value = |v: [i32; 3]| {
        if v.iter().any(|&x| !(0..7).contains(&x)) {
            return None;
        }
        // Outer shell positive so the surface closes inside the grid.
        if v.iter().any(|&x| x == 0 || x == 6) {
            return Some(1.0);
        }
        Some(vals[(v[0] + 7 * (v[1] + 7 * v[2])) as usize])
    };
    let mesh =
        marching_cubes([0; 3], [6; 3], value, |p| Point3::new(p[0], p[1], p[2]), f32::INFINITY);
    let mut count: HashMap<(u32, u32), usize> = HashMap::new();
    for t in &mesh.triangles {
        for k in 0..3 {
            let (a, b) = (t[k], t[(k + 1) % 3]);
            *count.entry((a.min(b), a.max(b))).or_default() += 1;
        }
    }
    assert!(mesh.triangles.len() > 100);
    assert!(
        count.values().all(|&n| n == 2),
        "{} edges not shared by exactly two triangles",
        count.values().filter(|&&n| n != 2).count()
    );
}

#[test]
fn ply_round_trips_in_binary_and_ascii() {
    let (mut mesh, _) = sphere_mesh();
    mesh.compute_normals();
    mesh.colors = (0..mesh.vertices.len()).map(|i| [(i % 256) as u8, 7, 200]).collect();
    for binary in [true, false] {
        let mut buf = Vec::new();
        mesh.write_ply(&mut buf, binary).unwrap();
        let text = String::from_utf8_lossy(&buf);
        let end = text.find("end_header\n").unwrap();
        let header = &text[..end];
        assert!(header.contains(&format!("element vertex {}", mesh.vertices.len())));
        assert!(header.contains(&format!("element face {}", mesh.triangles.len())));
        assert!(header.contains(if binary { "binary_little_endian" } else { "format ascii" }));
        let back = TriangleMesh::read_ply(std::io::Cursor::new(&buf)).unwrap();
        assert_eq!(back.triangles, mesh.triangles);
        assert_eq!(back.colors, mesh.colors);
        if binary {
            assert_eq!(back, mesh);
        } else {
            for (a, b) in back.vertices.iter().zip(&mesh.vertices) {
                assert!((a - b).norm() < 1e-6);
            }
        }
    }
    assert!(
        TriangleMesh::read_ply(std::io::Cursor::new(
            b"ply\nformat binary_big_endian 1.0\nend_header\n"
        ))
        .is_err()
    );
}

#[test]
fn quality_metrics_on_hand_made_inputs() {
    let e = error_stats((1..=100).map(|x| x as f64)).unwrap();
    assert_eq!((e.count, e.median, e.p95, e.max), (100, 51.0, 95.0, 100.0));
    let a = Image::from_vec(4, 1, vec![0u16, 1, 1, 2]).unwrap();
    let b = Image::from_vec(4, 1, vec![0u16, 5, 0, 7]).unwrap();
    assert_eq!(mask_iou(&a, &b), Some(2.0 / 3.0));
    let m = match_labels(&a, &b);
    assert_eq!(m.len(), 2);
    assert_eq!((m[0].truth_id, m[0].pred_id, m[0].iou), (5, Some(1), 0.5));
    assert_eq!((m[1].truth_id, m[1].pred_id, m[1].iou), (7, Some(2), 1.0));
    let idx = PointIndex::new(vec![Point3::new(0.0, 0.0, 0.0), Point3::new(1.0, 0.0, 0.0)], 0.1);
    assert!(
        (idx.nearest_within_cell(&Point3::new(0.95, 0.03, 0.0)).unwrap()
            - (0.05f64 * 0.05 + 0.03 * 0.03).sqrt())
        .abs()
            < 1e-12
    );
    assert!(idx.nearest_within_cell(&Point3::new(0.5, 0.0, 0.0)).is_none());
}
