//! Variation between scenes: held-out days are new days, tables differ between days, edge
//! things are never objects; and every frame of a scan sees the object.
use don_sim::render::{RenderedFrame, Renderer};
use don_sim::scan::look_at;
use don_sim::variation::{CLEAR_HALF_M, Day, DistractorKind, Split};
use don_sim::world::World;
use don_sim::{ScanSpec, Variation, scan_scene};
use don_vocab::Object;
use nalgebra::{Point3, Vector3};
use std::collections::HashSet;

mod common;
use common::*;

/// What a day shows, by content rather than by catalogue number: the cover's texture bytes
/// (`textures` keeps them per cover number: a cover is a pure function of it), each thing's
/// shape and colours, the lights' numbers.
fn shown(
    day: &Day,
    textures: &mut std::collections::HashMap<usize, blake3::Hash>,
) -> (blake3::Hash, Vec<String>, String) {
    let cover = *textures
        .entry(day.cover.number)
        .or_insert_with(|| blake3::hash(day.cover.image().rgb_bytes()));
    let things = day
        .things
        .iter()
        .map(|p| {
            let t = &p.thing;
            format!("{:?} {:?} {:?} {:?} {}", t.kind, t.size, t.colour, t.accent, t.seed)
        })
        .collect();
    let lights = serde_json::to_string(&day.lighting(1.0, [0.62, 0.0, 0.05]).lights).unwrap();
    (cover, things, lights)
}

#[test]
fn heldout_days_show_no_cover_thing_or_light_of_a_training_day() {
    // scenes as collect numbers them: training from 0, held out from 1000 (the default split)
    let days = |range: std::ops::Range<u64>| -> Vec<Day> {
        range
            .map(|i| {
                Day::draw(
                    don_sim::texture::hash_str(&format!("scene/{i}")),
                    Split::of_scene(i),
                    [0.62, 0.0],
                )
            })
            .collect()
    };
    let (train, held) = (days(0..300), days(1000..1300));
    assert!(
        train.iter().all(|d| d.split == Split::Train)
            && held.iter().all(|d| d.split == Split::Heldout)
    );
    let mut textures = std::collections::HashMap::new();
    let mut sets = |days: &[Day]| {
        let (mut c, mut t, mut l) = (HashSet::new(), HashSet::new(), HashSet::new());
        for d in days {
            let (cover, things, lights) = shown(d, &mut textures);
            c.insert(cover);
            t.extend(things);
            l.insert(lights);
        }
        (c, t, l)
    };
    let (tc, tt, tl) = sets(&train);
    let (hc, ht, hl) = sets(&held);
    assert!(tc.is_disjoint(&hc), "a held-out cover also covers a training table");
    assert!(tt.is_disjoint(&ht), "a held-out edge thing also stands in a training scene");
    assert!(tl.is_disjoint(&hl), "a held-out light rig also lights a training scene");
    // the days do vary: 300 draws see most of each catalogue part (15 held-out covers, 20
    // things, 10 rigs; 45, 60, 30 for training)
    assert!(
        hc.len() >= 12 && ht.len() >= 16 && hl.len() >= 8,
        "held out: {} covers, {} things, {} rigs",
        hc.len(),
        ht.len(),
        hl.len()
    );
    assert!(
        tc.len() >= 36 && tt.len() >= 48 && tl.len() >= 24,
        "training: {} covers, {} things, {} rigs",
        tc.len(),
        tt.len(),
        tl.len()
    );
}

/// The table as the camera sees it from one fixed pose in the world of `spec` (objects are
/// still parked off the table), after the day's camera gains: RGB of table pixels, None
/// elsewhere.
fn table_view(spec: &ScanSpec) -> Vec<Option<[f64; 3]>> {
    let mut world = World::with_objects(spec).unwrap();
    let model = world.data.model().clone();
    let table = model
        .name_to_id(don_sim::mujoco_rs::prelude::MjtObjBase::mjOBJ_GEOM, "table")
        .unwrap() as i32;
    let mut ren = Renderer::new(&model, spec.width, spec.height).unwrap();
    let pose = look_at(Vector3::new(0.3, 0.05, 0.5), Vector3::new(0.68, 0.0, 0.0), 0.0);
    let mut frame = RenderedFrame::default();
    ren.render(&mut world.data, &pose, &spec.intrinsics(), true, &mut frame).unwrap();
    if let Some(d) = &world.day {
        don_sim::variation::apply_tables(&d.camera.tables(), &mut frame.rgb);
    }
    (0..frame.geom.len())
        .map(|p| {
            (frame.geom[p] == table).then(|| std::array::from_fn(|c| frame.rgb[3 * p + c] as f64))
        })
        .collect()
}

/// Mean over pixels that are table in both views and over channels of |z_a − z_b|, where z is
/// the pixel's value standardised per channel over the common table pixels: a change of
/// brightness or colour balance alone gives 0, two unrelated patterns 2/√π ≈ 1.13.
fn pattern_difference(a: &[Option<[f64; 3]>], b: &[Option<[f64; 3]>]) -> (f64, usize) {
    let both: Vec<([f64; 3], [f64; 3])> =
        a.iter().zip(b).filter_map(|(x, y)| Some(((*x)?, (*y)?))).collect();
    let n = both.len() as f64;
    let mut total = 0.0;
    for c in 0..3 {
        let stats = |f: &dyn Fn(&([f64; 3], [f64; 3])) -> f64| {
            let m = both.iter().map(f).sum::<f64>() / n;
            let sd = (both.iter().map(|p| (f(p) - m).powi(2)).sum::<f64>() / n).sqrt().max(1e-3);
            (m, sd)
        };
        let (ma, sa) = stats(&|p| p.0[c]);
        let (mb, sb) = stats(&|p| p.1[c]);
        total +=
            both.iter().map(|p| ((p.0[c] - ma) / sa - (p.1[c] - mb) / sb).abs()).sum::<f64>() / n;
    }
    (total / 3.0, both.len())
}

#[test]
fn tables_of_two_days_differ_more_than_lighting_makes_one_table_differ() {
    let spec = |seed: u64, variation: Variation| ScanSpec {
        width: 160,
        height: 120,
        seed,
        variation,
        ..ScanSpec::new(&[Object::Mug0])
    };
    // control: collect v1's wood in two scenes, lit differently
    let (v1a, v1b) = (table_view(&spec(1, Variation::None)), table_view(&spec(2, Variation::None)));
    let (same, n) = pattern_difference(&v1a, &v1b);
    assert!(n > 160 * 120 / 3, "the pose sees the table ({n} pixels)");
    // lab days whose covers differ (the first four distinct covers among seeds 1, 2, ...)
    let mut covers = Vec::new();
    let mut views = Vec::new();
    for seed in 1.. {
        let s = spec(seed, Variation::Lab);
        let cover = Day::draw(s.seed, s.variation_split, s.workspace_center).cover.number;
        if !covers.contains(&cover) {
            covers.push(cover);
            views.push(table_view(&s));
        }
        if views.len() == 4 {
            break;
        }
    }
    // Threshold 0.8: standardised values of two independent patterns differ by 1.13 on
    // average, of patterns with correlation ρ by 1.13·√(1 − ρ); 0.8 means ρ < 0.5 — the
    // covers look unrelated even after removing exposure, white balance and light level.
    for i in 0..4 {
        for j in i + 1..4 {
            let (d, n) = pattern_difference(&views[i], &views[j]);
            println!(
                "covers {} and {}: {d:.2} over {n} pixels (one wood, two scenes: {same:.2})",
                covers[i], covers[j]
            );
            assert!(
                n > 160 * 120 / 4,
                "covers {} and {}: the table is hidden ({n} pixels)",
                covers[i],
                covers[j]
            );
            assert!(
                d > 0.8,
                "covers {} and {}: tables differ by only {d:.2} (the same wood under other lights: {same:.2})",
                covers[i],
                covers[j]
            );
        }
    }
    assert!(
        same < 0.4,
        "one wood under two rigs differs by {same:.2}: the measure sees lighting, not the table"
    );
}

/// Scans of collect's default ranges at a small size: (frames, frames with object pixels).
fn coverage(objects: &[Object], seed: u64, frames: usize) -> (usize, usize, std::path::PathBuf) {
    let spec = ScanSpec {
        frames,
        width: 96,
        height: 72,
        seed,
        scene_index: seed,
        azimuth_span_deg: 240.0,
        ..ScanSpec::new(objects)
    };
    let names: Vec<&str> = objects.iter().map(|o| o.name()).collect();
    let dir = tmp_dir(&format!("cov_{}_{seed}", names.join("_")));
    scan_scene(&spec, &dir, &mut |_, _| {}).unwrap();
    let seen = (0..frames)
        .filter(|i| read_png16(&dir.join(format!("gt/{i:06}_object.png"))).2.iter().any(|&v| v > 0))
        .count();
    (frames, seen, dir)
}

#[test]
fn every_class_stays_in_view() {
    use Object::*;
    for (k, obj) in [Mug3, Shoe1, Hat4, Caterpillar, PlainBlock, CerealBox].into_iter().enumerate()
    {
        let (frames, seen, dir) = coverage(&[obj], 40 + k as u64, 30);
        assert!(seen as f64 >= 0.95 * frames as f64, "{obj}: {seen} of {frames} frames see it");
        let _ = std::fs::remove_dir_all(dir);
    }
}

#[test]
fn edge_things_are_seen_but_never_labelled_objects() {
    // a day with a monitor on the far edge, scanned from low down on the robot's side
    let spec = |seed| ScanSpec {
        frames: 12,
        width: 128,
        height: 96,
        seed,
        elevation_min_deg: 25.0,
        elevation_max_deg: 40.0,
        azimuth_span_deg: 120.0,
        ..ScanSpec::new(&[Object::Shoe2])
    };
    let monitor = |s: &ScanSpec| {
        Day::draw(s.seed, s.variation_split, s.workspace_center)
            .things
            .iter()
            .any(|p| p.thing.kind == DistractorKind::MonitorStand)
    };
    let spec = (1..).map(spec).find(monitor).unwrap();
    let dir = tmp_dir("things");
    scan_scene(&spec, &dir, &mut |_, _| {}).unwrap();
    let meta = read_json(&dir.join("gt/meta.json"));
    assert!(meta["variation"]["things"].as_array().unwrap().len() >= 2);
    let poses = read_json(&dir.join("gt/poses.json"));
    let k = spec.intrinsics();
    let c = spec.workspace_center;
    let (mut things_seen, mut object_px) = (0, 0);
    for i in 0..spec.frames {
        let (_, _, depth) = read_png16(&dir.join(format!("gt/{i:06}_depth.png")));
        let (_, _, object) = read_png16(&dir.join(format!("gt/{i:06}_object.png")));
        let pose = iso_from_json(&poses["frames"][i]["camera_to_world"]);
        for p in 0..depth.len() {
            // beyond the gripper's fingers, which the camera sees up close
            if depth[p] < 3000 {
                continue;
            }
            let (u, v) = ((p % k.width as usize) as f64, (p / k.width as usize) as f64);
            let x = pose * Point3::from(k.backproject(u, v, depth[p] as f64 * 1e-4).coords);
            let outside =
                (x.x - c[0]).abs().max((x.y - c[1]).abs()) > CLEAR_HALF_M && x.x - c[0] > -0.25;
            let on_table =
                x.x < don_sim::world::TABLE_X.1 && x.y.abs() < don_sim::world::TABLE_HALF_Y;
            if object[p] > 0 {
                object_px += 1;
                assert!(
                    !outside,
                    "frame {i}: object pixel at ({:.2}, {:.2}, {:.2}), where only edge things stand",
                    x.x, x.y, x.z
                );
            } else if outside && on_table && x.z > 0.01 {
                things_seen += 1;
            }
        }
    }
    assert!(object_px > 0);
    assert!(things_seen > 200, "edge things were hardly seen ({things_seen} pixels)");
    let _ = std::fs::remove_dir_all(dir);
}
