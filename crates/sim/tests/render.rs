//! Rendered images against independent geometry: ray casting, the known box shape, projection
//! of world points through the recorded pose and K.
use don_sim::render::{RenderedFrame, Renderer};
use don_sim::world::World;
use don_sim::{ScanSpec, object_info, scan, scan_scene};
use don_vocab::Object;
use nalgebra::{Point3, Vector3};
use rand::SeedableRng;

mod common;
use common::*;

#[test]
fn rendered_depth_agrees_with_ray_casting() {
    let spec = ScanSpec {
        objects: vec![Object::Mug1, Object::Caterpillar, Object::CerealBox],
        frames: 6,
        width: 160,
        height: 120,
        seed: 5,
        waypoints: 12,
        ..Default::default()
    };
    let mut world = World::with_objects(&spec).unwrap();
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(5);
    world.drop_and_settle(&spec, &mut rng).unwrap();
    let traj = scan::plan(&mut world, &spec, &mut rng).unwrap();
    let model = world.data.model().clone();
    let mut ren = Renderer::new(&model, spec.width, spec.height).unwrap();
    let k = spec.intrinsics();
    let mut frame = RenderedFrame::default();
    let (mut compared, mut object_hits) = (0, 0);
    for q in traj.frames.iter().step_by(2) {
        world.set_arm(q);
        let pose = world.camera_pose();
        ren.render(&mut world.data, &pose, &k, true, &mut frame).unwrap();
        for v in (2..spec.height as usize - 2).step_by(5) {
            for u in (2..spec.width as usize - 2).step_by(5) {
                let i = v * spec.width as usize + u;
                let rendered = frame.depth[i] as f64;
                let ray = world.ray_depth(&pose, &k, u as f64, v as f64);
                match ray {
                    Some(z) if z < don_sim::render::ZFAR => {
                        assert!(
                            rendered > 0.0,
                            "ray hit at {z} m, render saw nothing at ({u},{v})"
                        );
                        // skip pixels at depth discontinuities (a neighbour differs by > 1 cm)
                        let nb = [i - 1, i + 1, i - spec.width as usize, i + spec.width as usize];
                        if nb.iter().any(|&j| (frame.depth[j] as f64 - rendered).abs() > 0.01) {
                            continue;
                        }
                        // on a steep surface (a standing mug's wall seen edge-on) a few
                        // hundredths of a pixel between raster and ray sampling show as depth
                        let slope = nb
                            .iter()
                            .map(|&j| (frame.depth[j] as f64 - rendered).abs())
                            .fold(0.0, f64::max);
                        assert!(
                            (rendered - z).abs() < 2e-4 + 0.05 * slope,
                            "pixel ({u},{v}): render {rendered} vs ray {z}, {slope} m to a neighbour"
                        );
                        compared += 1;
                        let g = frame.geom[i];
                        assert!(g >= 0, "a hit pixel must have a geom id");
                        let b = model.geom_bodyid()[g as usize] as usize;
                        if world.body_object[b] > 0 {
                            object_hits += 1;
                        }
                    }
                    _ => assert!(
                        rendered == 0.0 || rendered as f64 > 3.0,
                        "render {rendered} where the ray saw nothing"
                    ),
                }
            }
        }
    }
    assert!(compared > 500, "compared {compared}");
    assert!(object_hits > 20, "objects hit {object_hits}");
}

#[test]
fn world_points_project_where_they_are_rendered() {
    let dir = tmp_dir("proj");
    let spec = ScanSpec {
        objects: vec![Object::CerealBox],
        frames: 5,
        width: 160,
        height: 120,
        seed: 11,
        depth_noise: false,
        ..Default::default()
    };
    scan_scene(&spec, &dir, &mut |_, _| {}).unwrap();
    let cam = read_json(&dir.join("camera.json"));
    let (fx, fy, cx, cy) = (
        cam["fx"].as_f64().unwrap(),
        cam["fy"].as_f64().unwrap(),
        cam["cx"].as_f64().unwrap(),
        cam["cy"].as_f64().unwrap(),
    );
    let k = spec.intrinsics();
    assert_eq!((fx, fy, cx, cy), (k.fx, k.fy, k.cx, k.cy));
    assert!((fx - 533.64 / 4.0).abs() < 1e-9 && (cx - ((319.41 + 0.5) / 4.0 - 0.5)).abs() < 1e-9);
    let poses = read_json(&dir.join("poses.json"));
    let gt_poses = read_json(&dir.join("gt/poses.json"));
    let links = read_json(&dir.join("gt/links.json"));
    assert_eq!(links.as_array().unwrap().len(), 1);
    assert_eq!(links[0]["name"], "cereal_box/body");
    let world_from_box = iso_from_json(&links[0]["world_from_link"]);
    let info = object_info(Object::CerealBox);
    let h = info.half_extents;
    let (w, hh) = (spec.width as usize, spec.height as usize);
    let (mut on_surface, mut projected) = (0, 0);
    for f in 0..spec.frames {
        let rec = iso_from_json(&poses["frames"][f]["camera_to_world"]);
        let truth = iso_from_json(&gt_poses["frames"][f]["camera_to_world"]);
        // zero calibration error: recorded = true
        assert!((rec.translation.vector - truth.translation.vector).norm() < 1e-12);
        let (_, _, depth) = read_png16(&dir.join(format!("gt/{f:06}_depth.png")));
        let (_, _, obj) = read_png16(&dir.join(format!("gt/{f:06}_object.png")));
        let (_, _, link) = read_png16(&dir.join(format!("gt/{f:06}_link.png")));
        // (a) every box pixel back-projects (K, recorded pose, gt depth) onto the box surface
        for v in 0..hh {
            for u in 0..w {
                let i = v * w + u;
                if obj[i] != 1 {
                    continue;
                }
                assert_eq!(link[i], 1);
                let z = depth[i] as f64 * 1e-4;
                assert!(z > 0.0);
                let pc = Point3::new((u as f64 - cx) / fx * z, (v as f64 - cy) / fy * z, z);
                let pl = world_from_box.inverse() * (rec * pc) - Vector3::from(info.center);
                let d = (0..3).map(|a| pl[a].abs() - h[a]).fold(f64::NEG_INFINITY, f64::max);
                assert!(d.abs() < 1e-3, "frame {f} pixel ({u},{v}) lies {d} m off the box surface");
                on_surface += 1;
            }
        }
        // (b) points on the box faces project through K and the recorded pose to pixels that
        //     show the box (when the rendered depth there says the point is visible)
        for axis in 0..3 {
            for sign in [-1.0, 1.0] {
                for a in 1..6 {
                    for b in 1..6 {
                        let mut p = [0.0; 3];
                        p[axis] = sign * h[axis];
                        p[(axis + 1) % 3] = h[(axis + 1) % 3] * (a as f64 / 3.0 - 1.0);
                        p[(axis + 2) % 3] = h[(axis + 2) % 3] * (b as f64 / 3.0 - 1.0);
                        let pw = world_from_box
                            * Point3::new(
                                p[0] + info.center[0],
                                p[1] + info.center[1],
                                p[2] + info.center[2],
                            );
                        let pc = rec.inverse() * pw;
                        if pc.z <= 0.0 {
                            continue;
                        }
                        let (u, v) = (fx * pc.x / pc.z + cx, fy * pc.y / pc.z + cy);
                        let (ui, vi) = (u.round() as i64, v.round() as i64);
                        if ui < 0 || vi < 0 || ui >= w as i64 || vi >= hh as i64 {
                            continue;
                        }
                        let i = vi as usize * w + ui as usize;
                        // visible: the rendered depth at that pixel matches the point's depth
                        // (within the surface slope over half a pixel)
                        let z = depth[i] as f64 * 1e-4;
                        if (z - pc.z).abs() > 0.004 {
                            continue;
                        }
                        assert_eq!(
                            obj[i], 1,
                            "frame {f}: box point projects to ({u:.2},{v:.2}) which shows object {}",
                            obj[i]
                        );
                        projected += 1;
                    }
                }
            }
        }
    }
    assert!(on_surface > 300, "only {on_surface} box pixels");
    assert!(projected > 30, "only {projected} visible projected points");
    let _ = std::fs::remove_dir_all(&dir);
}
