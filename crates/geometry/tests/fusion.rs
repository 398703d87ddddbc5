//! End-to-end checks of fusion, ray casting, meshing and masking against an
//! analytic scene (independent truth from `synthetic`, exact ray–primitive
//! intersection): a 0.8 × 0.6 m table with a sphere, a turned box and a
//! cylinder, 30 noisy 320×240 frames from a robot-like orbit.

#![allow(clippy::needless_range_loop)]

use don_geometry::camera::{Intrinsics, Pose};
use don_geometry::image::{DepthImage, MaskImage, depth_from_u16, depth_to_u16};
use don_geometry::mask::{MaskParams, Segmentation, render_depth_and_mask, segment_objects};
use don_geometry::mesh::TriangleMesh;
use don_geometry::quality::{depth_report, error_stats, mask_iou, match_labels, mesh_to_surface};
use don_geometry::raycast::{RaycastParams, render_depth};
use don_geometry::synthetic::{DepthNoise, SyntheticScene, orbit_poses};
use don_geometry::tsdf::{Aabb, TsdfParams, TsdfVolume};
use nalgebra::Point3;
use std::sync::OnceLock;

struct Frame {
    pose: Pose,
    truth: DepthImage,
    ids: MaskImage,
    noisy: DepthImage,
}

struct Fixture {
    scene: SyntheticScene,
    k: Intrinsics,
    frames: Vec<Frame>,
    vol: TsdfVolume,
    seg: Segmentation,
    rendered: Vec<(DepthImage, MaskImage)>,
}

fn fixture() -> &'static Fixture {
    static F: OnceLock<Fixture> = OnceLock::new();
    F.get_or_init(|| {
        let scene = SyntheticScene::tabletop();
        let k = Intrinsics::carmine_640x480().scaled(320, 240);
        let noise = DepthNoise::default();
        let frames: Vec<Frame> =
            orbit_poses(30, Point3::new(0.0, 0.0, 0.05), (0.45, 0.7), (30.0, 70.0), 7)
                .into_iter()
                .enumerate()
                .map(|(i, pose)| {
                    let (truth, ids) = scene.render(&k, &pose);
                    // Through uint16 millimetres, as the sensor files are.
                    let noisy =
                        depth_from_u16(&depth_to_u16(&noise.apply(&truth, i as u64), 0.001), 0.001);
                    Frame { pose, truth, ids, noisy }
                })
                .collect();
        let ws = Aabb::new([-0.45, -0.35, -0.05], [0.45, 0.35, 0.3]);
        let mut vol = TsdfVolume::new(ws, TsdfParams::default()).unwrap();
        for f in &frames {
            vol.integrate(&f.noisy, &k, &f.pose).unwrap();
        }
        let seg = segment_objects(&vol, &MaskParams::default()).unwrap();
        let rp = RaycastParams::default();
        let rendered =
            frames.iter().map(|f| render_depth_and_mask(&vol, &seg, &k, &f.pose, &rp)).collect();
        Fixture { scene, k, frames, vol, seg, rendered }
    })
}

fn object_pixels(f: &Frame) -> Vec<bool> {
    f.ids.data.iter().zip(&f.truth.data).map(|(&id, &d)| id > 0 && d > 0.0).collect()
}

#[test]
fn rendered_depth_matches_truth_on_objects_and_beats_raw_depth() {
    let fx = fixture();
    let (mut fused, mut raw) = (Vec::new(), Vec::new());
    let (mut px, mut holes) = (0, 0);
    for (f, (depth, _)) in fx.frames.iter().zip(&fx.rendered) {
        let sel = object_pixels(f);
        let r = depth_report(depth, &f.truth, Some(&sel));
        px += r.pixels;
        holes += r.holes;
        for i in 0..sel.len() {
            if sel[i] && depth.data[i] > 0.0 {
                fused.push((depth.data[i] - f.truth.data[i]).abs() as f64);
            }
            if sel[i] && f.noisy.data[i] > 0.0 {
                raw.push((f.noisy.data[i] - f.truth.data[i]).abs() as f64);
            }
        }
    }
    let fused = error_stats(fused).unwrap();
    let raw = error_stats(raw).unwrap();
    let hole_frac = holes as f64 / px as f64;
    println!("object pixels {px}: fused {fused:?}\nraw {raw:?}\nholes {hole_frac:.5}");
    assert!(px > 50_000, "object pixels: {px}");
    assert!(fused.median < 0.002, "median {}", fused.median);
    assert!(fused.p95 < 0.005, "p95 {}", fused.p95);
    assert!(hole_frac < 0.005, "holes {hole_frac}");
    // Better than the raw sensor depth in the median and the p95. (Not in the
    // mean: ~1 % of object pixels sit within a fraction of a pixel of a
    // silhouette, where the rendered ray grazes past the reconstruction and
    // meets the table centimetres behind; the sensor has holes there instead.)
    assert!(fused.median < 0.5 * raw.median, "median {} vs raw {}", fused.median, raw.median);
    assert!(fused.p95 < raw.p95, "p95 {} vs raw {}", fused.p95, raw.p95);
}

#[test]
fn rendered_depth_of_the_table_is_complete() {
    // Where the truth sees the table (away from object silhouettes), the
    // rendering has depth and it is accurate: a hole-free, globally
    // consistent depth image (paper, Appendix B).
    let fx = fixture();
    let mut errs = Vec::new();
    let (mut px, mut holes) = (0, 0);
    for (f, (depth, _)) in fx.frames.iter().zip(&fx.rendered) {
        let (w, h) = (f.ids.width as i64, f.ids.height as i64);
        for v in 2..h - 2 {
            for u in 2..w - 2 {
                let i = (v * w + u) as usize;
                let near_edge = (-2..=2).any(|dv| {
                    (-2..=2).any(|du| {
                        f.ids.data[((v + dv) * w + u + du) as usize] != 0
                            || f.truth.data[((v + dv) * w + u + du) as usize] == 0.0
                    })
                });
                if near_edge {
                    continue;
                }
                px += 1;
                if depth.data[i] > 0.0 {
                    errs.push((depth.data[i] - f.truth.data[i]).abs() as f64);
                } else {
                    holes += 1;
                }
            }
        }
    }
    let e = error_stats(errs).unwrap();
    println!("table pixels {px}, holes {holes}, {e:?}");
    assert!((holes as f64) < 0.005 * px as f64);
    assert!(e.median < 0.001 && e.p95 < 0.003, "{e:?}");
}

#[test]
fn masks_from_the_reconstruction_match_truth() {
    let fx = fixture();
    let mut ious: Vec<f64> =
        fx.frames.iter().zip(&fx.rendered).filter_map(|(f, (_, m))| mask_iou(m, &f.ids)).collect();
    ious.sort_by(f64::total_cmp);
    let median = ious[ious.len() / 2];
    println!("mask IoU: min {:.3} median {median:.3} max {:.3}", ious[0], ious[ious.len() - 1]);
    assert!(median >= 0.95, "median IoU {median}");
    assert!(ious[0] >= 0.85, "worst IoU {}", ious[0]);
}

#[test]
fn each_object_gets_its_own_component() {
    let fx = fixture();
    println!("table {:?}\ncomponents {:?}", fx.seg.table, fx.seg.components);
    assert_eq!(fx.seg.components.len(), 3, "three objects on the table");
    // Table plane recovered: z = 0 with normal +z.
    let n = fx.seg.table.plane.normal;
    assert!(n.z > 0.9999, "normal {n:?}");
    assert!(fx.seg.table.plane.offset.abs() < 0.001, "offset {}", fx.seg.table.plane.offset);
    // Each ground-truth object maps to one distinct component, with a good IoU, in every frame.
    let mut mapping = std::collections::HashMap::new();
    let mut per_object: Vec<f64> = Vec::new();
    for (f, (_, m)) in fx.frames.iter().zip(&fx.rendered) {
        for lm in match_labels(m, &f.ids) {
            if lm.truth_pixels < 200 {
                continue; // barely visible
            }
            let pred = lm.pred_id.expect("object visible but unlabelled");
            let prev = *mapping.entry(lm.truth_id).or_insert(pred);
            assert_eq!(prev, pred, "object {} labelled {prev} and {pred}", lm.truth_id);
            per_object.push(lm.iou);
        }
    }
    let mut ids: Vec<u16> = mapping.values().copied().collect();
    ids.sort();
    ids.dedup();
    assert_eq!(ids.len(), 3, "mapping {mapping:?}");
    per_object.sort_by(f64::total_cmp);
    let med = per_object[per_object.len() / 2];
    println!("per-object IoU: min {:.3} median {med:.3}", per_object[0]);
    assert!(med >= 0.93, "per-object median IoU {med}");
}

#[test]
fn mesh_vertices_lie_on_the_true_surface() {
    let fx = fixture();
    let vs = fx.vol.voxel_size();
    let mesh = fx.vol.extract_mesh(3.0 * vs as f32);
    assert!(mesh.triangles.len() > 10_000, "{} triangles", mesh.triangles.len());
    let d = mesh_to_surface(&mesh, |p| fx.scene.distance(p));
    let within = d.iter().filter(|&&x| x <= vs).count() as f64 / d.len() as f64;
    let e = error_stats(d).unwrap();
    println!(
        "mesh: {} vertices, {} triangles, {e:?}, within 1 voxel {within:.4}",
        mesh.vertices.len(),
        mesh.triangles.len()
    );
    assert!(e.median < 0.25 * vs, "{e:?}");
    assert!(within > 0.98, "within one voxel: {within}");
    // Normals point out of objects / up from the table: towards +z on the table top.
    let up = mesh
        .vertices
        .iter()
        .zip(&mesh.normals)
        .filter(|(p, _)| p.z.abs() < 0.002 && p.x.abs() < 0.3 && (p.x - 0.0).abs() > 0.2)
        .filter(|(_, n)| n.z > 0.9)
        .count();
    assert!(up > 100);
}

#[test]
fn volume_and_mesh_round_trip_through_files() {
    let fx = fixture();
    let dir = std::env::temp_dir().join(format!("don-geometry-test-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let path = dir.join("volume.tsdf");
    fx.vol.save(&path).unwrap();
    let back = TsdfVolume::load(&path).unwrap();
    assert_eq!(back.meta(), fx.vol.meta());
    let rp = RaycastParams::default();
    let f = &fx.frames[3];
    assert_eq!(
        render_depth(&back, &fx.k, &f.pose, &rp),
        render_depth(&fx.vol, &fx.k, &f.pose, &rp)
    );

    let mut mesh = fx.vol.extract_mesh(0.012);
    fx.seg.colorize(&fx.vol, &mut mesh);
    let ply = dir.join("mesh.ply");
    mesh.save_ply(&ply).unwrap();
    let bytes = std::fs::read(&ply).unwrap();
    let header = String::from_utf8_lossy(&bytes[..400.min(bytes.len())]).to_string();
    assert!(header.contains(&format!("element vertex {}\n", mesh.vertices.len())), "{header}");
    assert!(header.contains(&format!("element face {}\n", mesh.triangles.len())), "{header}");
    let read = TriangleMesh::load_ply(&ply).unwrap();
    assert_eq!(read, mesh);
    std::fs::remove_dir_all(&dir).unwrap();
}

/// An object's flat part, lower than `min_height` and reaching farther from
/// its body than the label growth, is the object's all the same (the
/// quickstart caterpillar's low parts in scene 1): the components take in
/// the reconstruction's inside (distance ≤ 0) above `grow_min_height`,
/// which the table's top layer of voxels, in front of it, is not.
#[test]
fn a_flat_part_below_min_height_keeps_its_objects_label() {
    use don_geometry::synthetic::{SceneObject, Shape};
    use nalgebra::Vector3;
    let body = SceneObject {
        id: 1,
        shape: Shape::Cuboid {
            center: Point3::new(-0.03, 0.0, 0.03),
            half: Vector3::new(0.04, 0.04, 0.03),
            yaw: 0.0,
        },
    };
    // 6 mm tall (under min_height: no seeds), 9 cm long: the growth reaches 2 cm of it.
    let flat = SceneObject {
        id: 2,
        shape: Shape::Cuboid {
            center: Point3::new(0.055, 0.0, 0.003),
            half: Vector3::new(0.045, 0.02, 0.003),
            yaw: 0.0,
        },
    };
    let scene = SyntheticScene::on_table([body, flat]);
    let k = Intrinsics::carmine_640x480().scaled(320, 240);
    let poses = orbit_poses(16, Point3::new(0.0, 0.0, 0.02), (0.45, 0.6), (35.0, 70.0), 3);
    let mut vol =
        TsdfVolume::new(Aabb::new([-0.3, -0.25, -0.04], [0.3, 0.25, 0.2]), TsdfParams::default())
            .unwrap();
    let frames: Vec<(Pose, MaskImage)> = poses
        .iter()
        .enumerate()
        .map(|(i, p)| {
            let (truth, ids) = scene.render(&k, p);
            vol.integrate(&DepthNoise::default().apply(&truth, i as u64), &k, p).unwrap();
            (*p, ids)
        })
        .collect();
    // Of the flat part's visible pixels, the share labelled as the body.
    let share = |params: &MaskParams| {
        let seg = segment_objects(&vol, params).unwrap();
        let (mut same, mut all) = (0usize, 0usize);
        for (p, ids) in &frames {
            let (_, m) = render_depth_and_mask(&vol, &seg, &k, p, &RaycastParams::default());
            let body_label =
                match_labels(&m, ids).into_iter().find(|l| l.truth_id == 1).and_then(|l| l.pred_id);
            for (&t, &l) in ids.data.iter().zip(&m.data) {
                if t == 2 {
                    all += 1;
                    same += (Some(l) == body_label && l != 0) as usize;
                }
            }
        }
        same as f64 / all as f64
    };
    let grown = share(&MaskParams::default());
    let seeds_only = share(&MaskParams {
        grow_min_height: MaskParams::default().min_height,
        ..MaskParams::default()
    });
    println!("flat part labelled as its body: {grown:.3} (seeds and growth only: {seeds_only:.3})");
    assert!(grown > 0.8, "{grown}");
    assert!(seeds_only < 0.5, "{seeds_only}");
}
