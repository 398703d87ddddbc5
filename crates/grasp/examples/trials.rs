//! Grasp trials without a model, for timing and the machinery alone: the descriptor images
//! are the views' own RGB (so the "descriptor" method matches a colour, a weak baseline),
//! beside the oracle and random points.
//! `cargo run --release -p don-grasp --example trials -- OBJECT[,OTHER…] KEYPOINT N [FIRST_SCENE [AZIMUTHS_DEG,… ELEVATION_DEG]]` (the target is the first object;
//! several objects drop within 0.1·√n m, as the grasp stage's piles)
//! `DON_SHEETS=DIR` writes each trial's contact sheet; `DON_FUSION` is the match fusion (best_view, views_agree); `DON_SECOND_LOOK` the second look (none, cloud, rematch); `DON_TARGET_WEIGHT`, `DON_OPENING_WEIGHT`, `DON_CONE_DEG`, `DON_MIN_ANTIPODAL` and `DON_OPENING_MARGIN` override the planner's, to compare.
use don_eval::metrics::Descriptors;
use don_grasp::trials::{TrialSetup, run_trials};

fn main() -> anyhow::Result<()> {
    let args: Vec<String> = std::env::args().collect();
    let object = args.get(1).map(String::as_str).unwrap_or("caterpillar");
    let keypoint = args.get(2).map(String::as_str).unwrap_or("tail");
    let n: u64 = args.get(3).and_then(|s| s.parse().ok()).unwrap_or(3);
    let first: u64 = args.get(4).and_then(|s| s.parse().ok()).unwrap_or(3000);
    let d = don_sim::trial::ViewPreset::default();
    let azimuths_deg = args
        .get(5)
        .map(|s| s.split(',').map(|a| a.parse()).collect::<Result<Vec<f64>, _>>())
        .transpose()?
        .unwrap_or(d.azimuths_deg);
    let views = don_sim::trial::ViewPreset {
        azimuths_deg,
        elevation_deg: args.get(6).and_then(|s| s.parse().ok()).unwrap_or(d.elevation_deg),
    };
    let specs: Vec<don_sim::ScanSpec> = (first..first + n)
        .map(|i| don_sim::ScanSpec {
            objects: object.split(',').map(str::to_string).collect(),
            placement_radius_m: don_grasp::trials::pile_radius_m(object.split(',').count()),
            width: 320,
            height: 240,
            seed: i * 7919,
            scene_index: i,
            variation_split: don_sim::Split::of_scene(i),
            ..Default::default()
        })
        .collect();
    let reference = [0.5f32, 0.2, 0.1];
    let setup = TrialSetup {
        object_index: 0,
        keypoint,
        reference: &reference,
        threshold: 0.05,
        // DON_FUSION=views_agree: the views' agreement instead of the best view's match
        fusion: std::env::var("DON_FUSION")
            .ok()
            .map(|s| s.parse())
            .transpose()?
            .unwrap_or(don_vocab::MatchFusion::BestView),
        views,
        // DON_SECOND_LOOK=cloud (or rematch): the views again, aimed at each method's point
        second_look: std::env::var("DON_SECOND_LOOK")
            .ok()
            .map(|s| s.parse())
            .transpose()?
            .unwrap_or(don_vocab::SecondLook::None),
        // DON_TARGET_WEIGHT, DON_CONE_DEG: the planner's target_weight and cone_deg, to compare
        plan: {
            let d = don_grasp::PlanParams::default();
            let env = |name: &str, default: f64| {
                std::env::var(name).ok().and_then(|s| s.parse().ok()).unwrap_or(default)
            };
            don_grasp::PlanParams {
                target_weight: env("DON_TARGET_WEIGHT", d.target_weight),
                opening_weight: env("DON_OPENING_WEIGHT", d.opening_weight),
                cone_deg: env("DON_CONE_DEG", d.cone_deg),
                min_antipodal: env("DON_MIN_ANTIPODAL", d.min_antipodal),
                opening_margin_m: env("DON_OPENING_MARGIN", d.opening_margin_m),
                contact_band_m: env("DON_CONTACT_BAND", d.contact_band_m),
                min_side_alignment: env("DON_MIN_SIDE", d.min_side_alignment),
                width_offset: env("DON_WIDTH_OFFSET", d.width_offset),
                tilt_weight: env("DON_TILT_WEIGHT", d.tilt_weight),
                ..d
            }
        },
        gripper: don_grasp::trials::simulated_gripper(),
        on_target_m: 0.02,
        seed: 1,
        // DON_SHEETS=DIR: each trial's contact sheet there, headed by a blank tile
        sheets: std::env::var_os("DON_SHEETS").map(|d| {
            std::fs::create_dir_all(&d).ok();
            (
                std::path::PathBuf::from(d),
                don_chart::Tile {
                    caption: "no reference (colour matching)".into(),
                    width: 160,
                    height: 120,
                    rgb: vec![255; 160 * 120 * 3],
                },
            )
        }),
    };
    let mut describe = |rgb: &[u8], w: u32, h: u32| {
        Ok(Descriptors::new(w, h, 3, rgb.iter().map(|&c| c as f32 / 255.0).collect()))
    };
    let t0 = std::time::Instant::now();
    let rows = run_trials(&specs, &setup, &mut describe, &mut |d, t| {
        eprintln!("trial {d}/{t}: {:.1} s", t0.elapsed().as_secs_f64())
    })?;
    for r in &rows {
        println!(
            "{} {} reachable {} success {} found {} planned {} pinched {} opening {:.3} width {:.3} rise {:.3} held {} on_target {} error {:.3} contact {:.3} pads {:.3},{:.3} moved approach {:.3} close {:.3} lift {:.3} tilt {:.0} antipodal {:.2} views {} truth {:.3},{:.3},{:.3}",
            r.trial,
            r.method,
            r.reachable,
            r.success,
            r.match_found,
            r.planned,
            r.pinched,
            r.opening_m,
            r.closed_width_m,
            r.rise_m,
            r.held,
            r.on_target,
            r.error_m,
            r.contact_distance_m,
            r.pad_distance_m[0],
            r.pad_distance_m[1],
            r.approach_shift_m,
            r.close_shift_m,
            r.lift_slip_m,
            r.tilt_deg,
            r.antipodal,
            r.views,
            r.truth[0],
            r.truth[1],
            r.truth[2]
        );
    }
    println!("{}", serde_json::to_string_pretty(&don_grasp::trials::summarize_reach(&rows))?);
    println!("{:.2} s per trial (3 methods)", t0.elapsed().as_secs_f64() / n as f64);
    Ok(())
}
