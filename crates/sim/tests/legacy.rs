//! `variation = none` with the joint-space path is collect v1's world: the same spec gives the
//! same bytes as the code before scene variation and gaze planning existed. The digests in
//! `tests/data/v1_scenes.blake3` were recorded by that code (commit 6b06ade) on x86_64 with
//! Mesa llvmpipe; a renderer or MuJoCo of another build may differ in the last bits of RGB.
use don_sim::{ScanSpec, Variation, scan_scene};
use don_vocab::Object;

mod common;
use common::*;

/// The recorded specs: a caterpillar alone, and two objects with clutter and a miscalibrated rig.
fn v1_specs() -> Vec<(&'static str, ScanSpec)> {
    let v1 = ScanSpec { variation: Variation::None, keep_in_view: false, ..Default::default() };
    vec![
        (
            "a",
            ScanSpec {
                objects: vec![Object::Caterpillar],
                frames: 6,
                width: 96,
                height: 72,
                seed: 5,
                scene_index: 5,
                azimuth_span_deg: 240.0,
                ..v1.clone()
            },
        ),
        (
            "b",
            ScanSpec {
                objects: vec![Object::Mug1, Object::Shoe3],
                clutter: 1,
                frames: 4,
                width: 80,
                height: 64,
                seed: 1001,
                scene_index: 1001,
                extrinsic_error_m: 0.002,
                extrinsic_error_deg: 0.3,
                calibration_seed: 9,
                ..v1
            },
        ),
    ]
}

/// "HASH  NAME/PATH" lines of every file of the scans, sorted by path.
fn digests() -> String {
    let mut out = String::new();
    for (name, spec) in v1_specs() {
        let dir = tmp_dir(&format!("v1_{name}"));
        scan_scene(&spec, &dir, &mut |_, _| {}).unwrap();
        for f in files(&dir) {
            let h = blake3::hash(&std::fs::read(dir.join(&f)).unwrap());
            out.push_str(&format!("{}  {name}/{}\n", h.to_hex(), f.display()));
        }
        let _ = std::fs::remove_dir_all(&dir);
    }
    out
}

#[test]
fn variation_none_reproduces_v1_scenes_byte_for_byte() {
    let got = digests();
    if std::env::var_os("DON_SIM_PRINT_DIGESTS").is_some() {
        print!("{got}");
    }
    let want = include_str!("data/v1_scenes.blake3");
    for (g, w) in got.lines().zip(want.lines()) {
        assert_eq!(g, w, "a file differs from the v1 scene");
    }
    assert_eq!(got.lines().count(), want.lines().count(), "a different set of files");
}
