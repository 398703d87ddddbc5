//! Grasp trials in simulated scenes (the `grasp` stage's work): per trial a new scene, the
//! pre-set views, and three methods handed to the same planner and executed by the hand:
//! the descriptor match, the oracle (the true target point) and a random point on the object.
//! The planner gets [`crate::DepthView`]s and descriptor images only; the truth (the target's
//! true point, the object's pixels for the random baseline, the outcome) stays here.

use crate::{DepthView, Gripper, Located, PlanParams, fuse, locate_by, plan_grasp};
use don_chart::Tile;
use don_dataset::truth::SceneTruth;
use don_eval::grasp::{MethodSummary, TrialScore, success_chart};
use don_eval::metrics::Descriptors;
use don_sim::ScanSpec;
use don_sim::trial::{TrialWorld, ViewPreset};
use don_vocab::{MatchFusion, SecondLook};
use nalgebra::Point3;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use serde::Serialize;

/// The methods compared in one run, in row order.
pub const METHODS: [&str; 3] = ["descriptor", "oracle", "random"];

/// One trial of one method.
#[derive(Clone, Debug, Serialize)]
pub struct TrialRow {
    pub trial: u64,
    pub scene: u64,
    pub method: &'static str,
    /// Whether any pinch can reach the target, from the scene's geometry at the trial's start
    /// (`TrialWorld::target_reachable`: not under its own object at the table), never from
    /// the outcome.
    pub reachable: u8,
    pub success: u8,
    pub match_found: u8,
    /// Best descriptor distance over the views (descriptor method; NaN otherwise).
    pub descriptor_distance: f32,
    pub predicted: [f64; 3],
    pub truth: [f64; 3],
    pub error_m: f64,
    pub planned: u8,
    /// The planned grasp: antipodality score (1 = both patches face the pads squarely) and
    /// the approach's tilt from straight down (degrees); NaN without a plan.
    pub antipodal: f64,
    pub tilt_deg: f64,
    /// Both pads touched the object once closed; pad-to-pad width then (metres); how far the
    /// touched link rose by the end of the hold (metres).
    pub pinched: u8,
    pub closed_width_m: f64,
    pub rise_m: f64,
    pub held: u8,
    pub on_target: u8,
    /// Nearest pad contact to the true point (NaN without contact).
    pub contact_distance_m: f64,
    /// The planned opening (pad to pad, metres; NaN without a plan).
    pub opening_m: f64,
    /// Per pad (left, right): the true point's distance to that pad's contact patch once
    /// closed (NaN where the pad touched nothing).
    pub pad_distance_m: [f64; 2],
    /// What moved (metres; NaN without a plan): the object while the open hand came down,
    /// while the pads closed, and the touched link in the hand from closing to the hold's end.
    pub approach_shift_m: f64,
    pub close_shift_m: f64,
    pub lift_slip_m: f64,
    /// Views the method located and planned in: the pre-set views the arm reached, and its
    /// second look's.
    pub views: usize,
}

/// The shape of don-sim's hand, the one that executes the trials' grasps.
pub fn simulated_gripper() -> Gripper {
    use don_sim::hand::{APPROACH_M, PAD_HALF, PALM_HALF, STROKE};
    Gripper { pad_half: PAD_HALF, palm_half: PALM_HALF, stroke: STROKE, approach_m: APPROACH_M }
}

/// How far from the workspace centre a trial scene drops its objects: collect's default 0.1 m
/// for one object, 0.1·√n m for a pile of n (four shoes do not settle on the table within
/// 0.1 m), at most the simulator's 0.3 m.
pub fn pile_radius_m(objects: usize) -> f64 {
    (0.1 * (objects.max(1) as f64).sqrt()).min(0.3)
}

/// What the trials need besides the scenes.
pub struct TrialSetup<'a> {
    pub object_index: usize,
    pub keypoint: &'a str,
    pub reference: &'a [f32],
    pub threshold: f32,
    /// How the views' matches make the descriptor method's point.
    pub fusion: MatchFusion,
    /// The pre-set views the arm records in every trial.
    pub views: ViewPreset,
    /// What follows each method's point in the pre-set views: with a second look the arm
    /// records the same views aimed at that point and the planner's cloud fuses all of them (a
    /// target at a view's edge, or beside the workspace, is then seen whole); `Rematch` also
    /// matches the descriptor again over all the views.
    pub second_look: SecondLook,
    pub plan: PlanParams,
    pub gripper: Gripper,
    /// On-target: a pad contact within this distance of the true point (metres).
    pub on_target_m: f64,
    pub seed: u64,
    /// Where to write each trial's contact sheet (`trial_NNNN.png`), with the reference tile
    /// that heads every sheet (the reference image with the click marked); None: no sheets.
    pub sheets: Option<(std::path::PathBuf, don_chart::Tile)>,
}

pub(crate) fn depth_view(o: &don_sim::trial::Observation) -> DepthView {
    DepthView {
        k: o.k,
        camera_to_world: o.camera_to_world,
        depth_m: o.depth_mm.iter().map(|&d| d as f32 * 1e-3).collect(),
    }
}

/// The frame of a scene that sees `keypoint` of the object best and the pixel there: the
/// user's click ([`SceneTruth::best_keypoint_view`]).
pub fn reference_pixel(
    truth: &SceneTruth,
    object: &str,
    keypoint: &don_sim::Keypoint,
) -> anyhow::Result<Option<(usize, u32, u32)>> {
    let Some(k) = truth.keypoint(object, keypoint) else {
        anyhow::bail!("the reference scene has no link {object}/{}", keypoint.link)
    };
    truth.best_keypoint_view(&k)
}

/// Runs every scene's trials; `describe(rgb, width, height)` gives a view's descriptors.
pub fn run_trials(
    specs: &[ScanSpec],
    setup: &TrialSetup,
    describe: &mut dyn FnMut(&[u8], u32, u32) -> anyhow::Result<Descriptors>,
    progress: &mut dyn FnMut(u64, u64),
) -> anyhow::Result<Vec<TrialRow>> {
    let mut rows = Vec::new();
    for (t, spec) in specs.iter().enumerate() {
        // phase times go to the stage log (stderr), never into the files
        let clock = std::time::Instant::now();
        let mut trial = TrialWorld::new(spec)?;
        let settled = trial.world.state();
        let world_s = clock.elapsed().as_secs_f64();
        let (seen, truth) = trial.observe(&setup.views.viewpoints(spec.workspace_center))?;
        let views: Vec<DepthView> = seen.iter().map(depth_view).collect();
        let views_s = clock.elapsed().as_secs_f64() - world_s;
        let descriptors = seen
            .iter()
            .map(|o| describe(&o.rgb, o.k.width, o.k.height))
            .collect::<anyhow::Result<Vec<_>>>()?;
        let describe_s = clock.elapsed().as_secs_f64() - world_s - views_s;
        let (mut plan_s, mut execute_s, mut look_s) = (0.0, 0.0, 0.0);
        let (true_point, _, _) = trial
            .world
            .keypoint_in_world(setup.object_index, setup.keypoint)
            .ok_or_else(|| anyhow::anyhow!("object has no keypoint {}", setup.keypoint))?;
        let true_point = Point3::from(true_point);
        let reachable = trial.target_reachable(setup.object_index, setup.keypoint).unwrap_or(true);
        let workspace = Point3::new(spec.workspace_center[0], spec.workspace_center[1], 0.0);
        let fuse_views = |v: &[DepthView]| fuse(v, &workspace, 0.5, 0.4, 0.004);
        let cloud = fuse_views(&views);
        let object_id = (setup.object_index + 1) as u16;
        let located = locate_by(
            setup.fusion,
            &views,
            &descriptors,
            &cloud,
            setup.reference,
            setup.threshold,
            11,
            setup.plan.table_z,
        );
        let mut grasps = Vec::new();
        // each method's second look, for the sheet
        let mut second_looks = Vec::new();
        for (m, method) in METHODS.into_iter().enumerate() {
            // each method its own stream: the oracle's and random's grasps do not depend on
            // where the descriptor's led, so variants that change only the descriptor share them
            let mut rng = ChaCha8Rng::seed_from_u64(
                setup.seed ^ (t as u64).wrapping_mul(0x9E37_79B9_7F4A_7C15),
            );
            rng.set_stream(m as u64);
            let (mut point, mut found, mut distance) = match method {
                "descriptor" => descriptor_point(&located),
                "oracle" => (Some(true_point), true, f32::NAN),
                _ => {
                    // a uniformly random object pixel with a depth reading, in a random view
                    let on: Vec<(usize, usize)> = (0..views.len())
                        .flat_map(|v| (0..truth[v].object.len()).map(move |i| (v, i)))
                        .filter(|&(v, i)| {
                            truth[v].object[i] == object_id && views[v].depth_m[i] > 0.0
                        })
                        .collect();
                    if on.is_empty() {
                        (None, false, f32::NAN)
                    } else {
                        let (v, i) = on[rng.random_range(0..on.len())];
                        let w = views[v].k.width as usize;
                        (
                            Some(views[v].world_point(
                                (i % w) as f64,
                                (i / w) as f64,
                                views[v].depth_m[i] as f64,
                            )),
                            true,
                            f32::NAN,
                        )
                    }
                }
            };
            // the second look: the views again, aimed at this method's point, for the planner's
            // cloud (and, to rematch, the descriptor's match again over all views)
            let (mut look_views, mut look_rgb) = (Vec::new(), Vec::new());
            let method_cloud = match point {
                Some(p) if setup.second_look != SecondLook::None => {
                    let t_look = std::time::Instant::now();
                    trial.world.restore(&settled);
                    let (again, _) = trial.observe(&setup.views.viewpoints_at(&p.coords))?;
                    let rematch =
                        method == "descriptor" && setup.second_look == SecondLook::Rematch;
                    let mut all_descriptors =
                        if rematch { descriptors.clone() } else { Vec::new() };
                    for o in again {
                        if rematch {
                            all_descriptors.push(describe(&o.rgb, o.k.width, o.k.height)?);
                        }
                        look_views.push(depth_view(&o));
                        look_rgb.push(o.rgb);
                    }
                    let all_views: Vec<DepthView> =
                        views.iter().chain(&look_views).cloned().collect();
                    let cloud = fuse_views(&all_views);
                    if rematch {
                        (point, found, distance) = descriptor_point(&locate_by(
                            setup.fusion,
                            &all_views,
                            &all_descriptors,
                            &cloud,
                            setup.reference,
                            setup.threshold,
                            11,
                            setup.plan.table_z,
                        ));
                    }
                    look_s += t_look.elapsed().as_secs_f64();
                    Some(cloud)
                }
                _ => None,
            };
            let method_cloud = method_cloud.as_ref().unwrap_or(&cloud);
            let mut row = TrialRow {
                trial: t as u64,
                scene: spec.scene_index,
                method,
                reachable: reachable as u8,
                success: 0,
                match_found: found as u8,
                descriptor_distance: distance,
                predicted: point.map(|p| [p.x, p.y, p.z]).unwrap_or([f64::NAN; 3]),
                truth: [true_point.x, true_point.y, true_point.z],
                error_m: point.map(|p| (p - true_point).norm()).unwrap_or(f64::NAN),
                planned: 0,
                antipodal: f64::NAN,
                tilt_deg: f64::NAN,
                pinched: 0,
                closed_width_m: f64::NAN,
                rise_m: f64::NAN,
                held: 0,
                on_target: 0,
                contact_distance_m: f64::NAN,
                opening_m: f64::NAN,
                pad_distance_m: [f64::NAN; 2],
                approach_shift_m: f64::NAN,
                close_shift_m: f64::NAN,
                lift_slip_m: f64::NAN,
                views: views.len() + look_views.len(),
            };
            let t_plan = std::time::Instant::now();
            let grasp = point
                .and_then(|p| plan_grasp(method_cloud, &p, &setup.gripper, &setup.plan, &mut rng));
            plan_s += t_plan.elapsed().as_secs_f64();
            grasps.push(grasp.clone());
            if let Some(g) = grasp {
                // each method grasps the scene as it settled
                let t_exec = std::time::Instant::now();
                trial.world.restore(&settled);
                let out = trial.world.execute_grasp(&g.tcp, g.opening_m, object_id);
                execute_s += t_exec.elapsed().as_secs_f64();
                let near = out.distance_to_patch(&[true_point.x, true_point.y, true_point.z]);
                row.planned = 1;
                row.antipodal = g.antipodal;
                row.tilt_deg = (g.tcp.rotation * nalgebra::Vector3::z())
                    .dot(&-nalgebra::Vector3::z())
                    .clamp(-1.0, 1.0)
                    .acos()
                    .to_degrees();
                row.pinched = out.pinched as u8;
                row.closed_width_m = out.closed_width_m;
                row.rise_m = out.rise_m;
                row.held = out.held as u8;
                row.contact_distance_m = if near.is_finite() { near } else { f64::NAN };
                row.opening_m = g.opening_m;
                row.pad_distance_m = out
                    .pad_distance_to(&[true_point.x, true_point.y, true_point.z])
                    .map(|d| if d.is_finite() { d } else { f64::NAN });
                row.approach_shift_m = out.approach_shift_m;
                row.close_shift_m = out.close_shift_m;
                row.lift_slip_m = out.lift_slip_m;
                let verdict = don_eval::grasp::verdict(out.held, near, setup.on_target_m);
                row.on_target = verdict.on_target as u8;
                row.success = verdict.success as u8;
            }
            rows.push(row);
            second_looks.push((method, look_rgb, look_views));
        }
        if let Some((dir, reference)) = &setup.sheets {
            let outcome: Vec<String> = rows[rows.len() - METHODS.len()..]
                .iter()
                .map(|r| {
                    format!(
                        "{} {}",
                        r.method,
                        if r.success == 1 {
                            "success"
                        } else if r.held == 1 {
                            "held off target"
                        } else if r.pinched == 1 {
                            "dropped"
                        } else if r.planned == 1 {
                            "closed on nothing"
                        } else if r.match_found == 1 {
                            "no grasp"
                        } else {
                            "not found"
                        }
                    )
                })
                .collect();
            let mut tiles = vec![Tile {
                caption: reference.caption.clone(),
                width: reference.width,
                height: reference.height,
                rgb: reference.rgb.clone(),
            }];
            for (i, (o, view)) in seen.iter().zip(&views).enumerate() {
                let best = located.per_view().iter().find(|m| m.view == i);
                tiles.push(crate::sheet::view_tile(
                    &format!("view {i}"),
                    &o.rgb,
                    view,
                    Some(&descriptors[i]),
                    setup.reference,
                    setup.threshold,
                    best,
                    &true_point,
                    &grasps,
                ));
            }
            for (method, rgb, look) in &second_looks {
                for (j, (rgb, view)) in rgb.iter().zip(look).enumerate() {
                    tiles.push(crate::sheet::view_tile(
                        &format!("{method}'s second look {j}"),
                        rgb,
                        view,
                        None,
                        setup.reference,
                        setup.threshold,
                        None,
                        &true_point,
                        &grasps,
                    ));
                }
            }
            let title = format!("trial {t} (scene {}): {}", spec.scene_index, outcome.join(", "));
            don_chart::sheet(&title, &tiles, 3, &sheet_legend())?
                .save(&dir.join(format!("trial_{t:04}.png")))?;
        }
        eprintln!(
            "trial {t} (scene {}): world and settling {world_s:.2} s, {} views {views_s:.2} s, descriptors {describe_s:.2} s, second looks {look_s:.2} s, \
             planning {plan_s:.2} s, execution {execute_s:.2} s, total {:.2} s",
            spec.scene_index,
            views.len(),
            clock.elapsed().as_secs_f64()
        );
        progress(t as u64 + 1, specs.len() as u64);
    }
    Ok(rows)
}

/// The descriptor method's point, whether it was found, and its best descriptor distance.
fn descriptor_point(located: &Located) -> (Option<Point3<f64>>, bool, f32) {
    match located {
        Located::Found { point, best, .. } => (Some(*point), true, best.distance),
        l @ Located::NotFound { .. } => (None, false, l.best_distance()),
    }
}

/// What a sheet's marks mean.
fn sheet_legend() -> Vec<(don_chart::Rgb, &'static str)> {
    use crate::sheet::{HEAT, MATCH, MATCH_OVER, METHOD_COLOURS, TRUTH};
    vec![
        (HEAT, "tint: the view's nearest tenth to the target"),
        (MATCH, "best match under the threshold"),
        (MATCH_OVER, "best match over the threshold"),
        (TRUTH, "ring: the true target point"),
        (METHOD_COLOURS[0], "descriptor's grasp (pads' closing line)"),
        (METHOD_COLOURS[1], "oracle's grasp"),
        (METHOD_COLOURS[2], "random point's grasp"),
    ]
}

/// One method's summary with reachability said apart: how many of its trials' targets a pinch
/// could reach (decided before any grasp) and its success over those alone.
#[derive(Clone, Debug, Serialize)]
pub struct ReachSummary {
    #[serde(flatten)]
    pub summary: MethodSummary,
    pub reachable_trials: usize,
    pub success_rate_reachable: f64,
}

/// Per method: [`summarize`] and its success over the reachable trials.
pub fn summarize_reach(rows: &[TrialRow]) -> Vec<ReachSummary> {
    summarize(rows)
        .into_iter()
        .map(|summary| {
            let r: Vec<&TrialRow> =
                rows.iter().filter(|r| r.method == summary.method && r.reachable == 1).collect();
            let success = r.iter().map(|x| x.success as f64).sum::<f64>() / r.len().max(1) as f64;
            ReachSummary { reachable_trials: r.len(), success_rate_reachable: success, summary }
        })
        .collect()
}

/// Per method: trials, and the fractions found, planned, held, on target and successful
/// (`don_eval::grasp::summarize`, beside the success rule it counts).
pub fn summarize(rows: &[TrialRow]) -> Vec<MethodSummary> {
    let scores: Vec<TrialScore<'_>> = rows
        .iter()
        .map(|r| TrialScore {
            method: r.method,
            found: r.match_found == 1,
            planned: r.planned == 1,
            held: r.held == 1,
            on_target: r.on_target == 1,
            success: r.success == 1,
            error_m: r.error_m,
        })
        .collect();
    don_eval::grasp::summarize(&METHODS, &scores)
}

/// `trials.csv`, `summary.json`, `headline.txt` and `success.png` (success rate per method,
/// with 95 % Wilson intervals) in `out`.
pub fn write_outputs(rows: &[TrialRow], out: &std::path::Path, title: &str) -> anyhow::Result<()> {
    let mut csv = String::from(
        "trial,scene,method,reachable,success,match_found,descriptor_distance,pred_x,pred_y,pred_z,true_x,true_y,true_z,error_m,planned,antipodal,tilt_deg,pinched,closed_width_m,rise_m,held,on_target,contact_distance_m,opening_m,pad_left_m,pad_right_m,approach_shift_m,close_shift_m,lift_slip_m,views\n",
    );
    for r in rows {
        csv += &format!(
            "{},{},{},{},{},{},{},{},{},{},{},{},{},{},{},{},{},{},{},{},{},{},{},{},{},{},{},{},{},{}\n",
            r.trial,
            r.scene,
            r.method,
            r.reachable,
            r.success,
            r.match_found,
            r.descriptor_distance,
            r.predicted[0],
            r.predicted[1],
            r.predicted[2],
            r.truth[0],
            r.truth[1],
            r.truth[2],
            r.error_m,
            r.planned,
            r.antipodal,
            r.tilt_deg,
            r.pinched,
            r.closed_width_m,
            r.rise_m,
            r.held,
            r.on_target,
            r.contact_distance_m,
            r.opening_m,
            r.pad_distance_m[0],
            r.pad_distance_m[1],
            r.approach_shift_m,
            r.close_shift_m,
            r.lift_slip_m,
            r.views
        );
    }
    std::fs::write(out.join("trials.csv"), csv)?;
    let reach = summarize_reach(rows);
    std::fs::write(out.join("summary.json"), serde_json::to_vec_pretty(&reach)?)?;
    let summary = summarize(rows);
    let line = |s: &ReachSummary| {
        format!(
            "{} {:.0}% ({} trials; {:.0}% of the {} reachable)",
            s.summary.method,
            100.0 * s.summary.success_rate,
            s.summary.trials,
            100.0 * s.success_rate_reachable,
            s.reachable_trials
        )
    };
    let headline = format!(
        "grasp {title}: success {}\n",
        reach.iter().map(line).collect::<Vec<_>>().join(", ")
    );
    std::fs::write(out.join("headline.txt"), &headline)?;
    success_chart(&[(title.to_string(), summary)], &format!("grasp success, {title}"))?
        .save(&out.join("success.png"))
}
