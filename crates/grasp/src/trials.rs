//! Grasp trials in simulated scenes (the `grasp` stage's work): per trial a new scene, the
//! pre-set views, and three methods handed to the same planner and executed by the hand:
//! the descriptor match, the oracle (the true target point) and a random point on the object.
//! The planner gets [`crate::DepthView`]s and descriptor images only; the truth (the target's
//! true point, the object's pixels for the random baseline, the outcome) stays here.

use crate::{
    DepthView, Grasp, Gripper, Located, PlanParams, PointCloud, SearchRegion, fuse, locate_by,
    plan_grasp,
};
use don_chart::Tile;
use don_dataset::truth::SceneTruth;
use don_eval::grasp::{MethodSummary, TrialScore, success_chart};
use don_eval::metrics::Descriptors;
use don_sim::ScanSpec;
use don_sim::hand::{GraspOutcome, WorldState};
use don_sim::trial::{Observation, TrialWorld, ViewPreset, ViewTruth};
use don_vocab::{GraspMethod, Keypoint, MatchFusion, SecondLook};
use nalgebra::Point3;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use serde::Serialize;

/// One trial of one method.
#[derive(Clone, Debug, Serialize)]
pub struct TrialRow {
    pub trial: u64,
    pub scene: u64,
    pub method: GraspMethod,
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
    pub keypoint: Keypoint,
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

/// The target descriptor of several clicks (the same keypoint clicked in several reference
/// scenes): their mean, so no one configuration's view of the part decides it; one click's own
/// descriptor to the bit.
pub fn mean_descriptor<'a>(clicks: impl Iterator<Item = &'a [f32]>) -> Vec<f32> {
    let mut sum: Vec<f32> = Vec::new();
    let mut n = 0;
    for c in clicks {
        sum.resize(c.len(), 0.0);
        sum.iter_mut().zip(c).for_each(|(s, x)| *s += x);
        n += 1;
    }
    sum.iter().map(|s| s / n as f32).collect()
}

/// A view's descriptors from its RGB, width and height (the model; a test's stand-in).
pub type Describe<'a> = dyn FnMut(&[u8], u32, u32) -> anyhow::Result<Descriptors> + 'a;

/// Runs every scene's trials, `threads` scenes at a time; `describe(rgb, width, height)` gives
/// a view's descriptors and is only ever called on the calling thread (the model stays there;
/// the other threads send it their views). Each trial has its own world, renderer and random
/// streams and the rows come back in trial order, so they do not depend on `threads`.
pub fn run_trials(
    specs: &[ScanSpec],
    setup: &TrialSetup,
    threads: usize,
    describe: &mut Describe,
    progress: &mut dyn FnMut(u64, u64),
) -> anyhow::Result<Vec<TrialRow>> {
    let total = specs.len() as u64;
    if threads.min(specs.len()) <= 1 {
        let mut rows = Vec::new();
        for (t, spec) in specs.iter().enumerate() {
            let (trial_rows, log) = run_trial(t, spec, setup, describe)?;
            eprintln!("{log}");
            rows.extend(trial_rows);
            progress(t as u64 + 1, total);
        }
        return Ok(rows);
    }
    use std::sync::atomic::{AtomicBool, AtomicUsize, Ordering};
    use std::sync::mpsc;
    enum Message {
        Describe(Vec<u8>, u32, u32, mpsc::Sender<anyhow::Result<Descriptors>>),
        Done(usize, anyhow::Result<(Vec<TrialRow>, String)>),
    }
    let (next, failed) = (AtomicUsize::new(0), AtomicBool::new(false));
    let (sender, inbox) = mpsc::channel::<Message>();
    let mut by_trial: Vec<Option<Vec<TrialRow>>> = vec![None; specs.len()];
    let mut first_error = None;
    std::thread::scope(|scope| {
        for _ in 0..threads.min(specs.len()) {
            let (sender, next, failed) = (sender.clone(), &next, &failed);
            scope.spawn(move || {
                let mut remote = |rgb: &[u8], w: u32, h: u32| {
                    let (reply, answer) = mpsc::channel();
                    sender
                        .send(Message::Describe(rgb.to_vec(), w, h, reply))
                        .map_err(|_| anyhow::anyhow!("the describing thread stopped"))?;
                    answer.recv().map_err(|_| anyhow::anyhow!("the describing thread stopped"))?
                };
                while !failed.load(Ordering::Relaxed) {
                    let t = next.fetch_add(1, Ordering::Relaxed);
                    let Some(spec) = specs.get(t) else { break };
                    let result = run_trial(t, spec, setup, &mut remote);
                    failed.fetch_or(result.is_err(), Ordering::Relaxed);
                    if sender.send(Message::Done(t, result)).is_err() {
                        break;
                    }
                }
            });
        }
        // the inbox closes once every worker has dropped its sender
        drop(sender);
        let mut finished = 0;
        for message in inbox {
            match message {
                Message::Describe(rgb, w, h, reply) => {
                    let _ = reply.send(describe(&rgb, w, h));
                }
                Message::Done(t, Ok((rows, log))) => {
                    eprintln!("{log}");
                    by_trial[t] = Some(rows);
                    finished += 1;
                    progress(finished, total);
                }
                Message::Done(t, Err(e)) => {
                    first_error.get_or_insert(
                        e.context(format!("trial {t} (scene {})", specs[t].scene_index)),
                    );
                }
            }
        }
    });
    if let Some(e) = first_error {
        return Err(e);
    }
    Ok(by_trial.into_iter().flatten().flatten().collect())
}

/// One scene's trials, every method's, and the log line of its phase times.
fn run_trial(
    t: usize,
    spec: &ScanSpec,
    setup: &TrialSetup,
    describe: &mut Describe,
) -> anyhow::Result<(Vec<TrialRow>, String)> {
    // phase times go to the stage log (stderr), never into the files
    let clock = std::time::Instant::now();
    let mut times = PhaseTimes::default();
    let mut scene = TrialScene::new(spec, setup, describe, &clock, &mut times)?;
    let mut rows = Vec::new();
    let mut grasps = Vec::new();
    // each method's second look, for the sheet
    let mut second_looks = Vec::new();
    for (m, &method) in GraspMethod::ALL.iter().enumerate() {
        // each method its own stream: the oracle's and random's grasps do not depend on
        // where the descriptor's led, so variants that change only the descriptor share them
        let mut rng =
            ChaCha8Rng::seed_from_u64(setup.seed ^ (t as u64).wrapping_mul(0x9E37_79B9_7F4A_7C15));
        rng.set_stream(m as u64);
        let mut aim = scene.first_point(method, &mut rng);
        let t_look = std::time::Instant::now();
        let look = scene.second_look(setup, method, &mut aim, describe)?;
        if look.cloud.is_some() {
            times.look_s += t_look.elapsed().as_secs_f64();
        }
        let mut row = TrialRow::before_grasp(t, spec, method, &scene, &aim, look.views.len());
        let t_plan = std::time::Instant::now();
        let cloud = look.cloud.as_ref().unwrap_or(&scene.cloud);
        let grasp =
            aim.point.and_then(|p| plan_grasp(cloud, &p, &setup.gripper, &setup.plan, &mut rng));
        times.plan_s += t_plan.elapsed().as_secs_f64();
        grasps.push(grasp.clone());
        if let Some(g) = grasp {
            // each method grasps the scene as it settled
            let t_exec = std::time::Instant::now();
            scene.trial.world.restore_exactly(&scene.settled);
            let out = scene.trial.world.execute_grasp(&g.tcp, g.opening_m, scene.object_id);
            times.execute_s += t_exec.elapsed().as_secs_f64();
            row.record(&g, &out, &scene.true_point, setup.on_target_m);
        }
        rows.push(row);
        second_looks.push((method, look));
    }
    if let Some((dir, reference)) = &setup.sheets {
        let path = dir.join(format!("trial_{t:04}.png"));
        let outcomes: Vec<String> =
            rows.iter().map(|r| format!("{} {}", r.method, r.outcome())).collect();
        let title = format!("trial {t} (scene {}): {}", spec.scene_index, outcomes.join(", "));
        write_sheet(&path, &title, reference, setup, &scene, &grasps, &second_looks)?;
    }
    let log = format!(
        "trial {t} (scene {}): world and settling {:.2} s, {} views {:.2} s, descriptors {:.2} s, second looks {:.2} s, \
         planning {:.2} s, execution {:.2} s, total {:.2} s",
        spec.scene_index,
        times.world_s,
        scene.views.len(),
        times.views_s,
        times.describe_s,
        times.look_s,
        times.plan_s,
        times.execute_s,
        clock.elapsed().as_secs_f64()
    );
    Ok((rows, log))
}

/// Seconds of a trial's phases (for the log).
#[derive(Default)]
struct PhaseTimes {
    world_s: f64,
    views_s: f64,
    describe_s: f64,
    look_s: f64,
    plan_s: f64,
    execute_s: f64,
}

/// One trial scene as every method meets it: the world as it settled, the pre-set views (the
/// robot's, their descriptors and the truth's), the target's true point and the descriptor's
/// match in those views.
struct TrialScene {
    trial: TrialWorld,
    settled: WorldState,
    seen: Vec<Observation>,
    truth: Vec<ViewTruth>,
    views: Vec<DepthView>,
    descriptors: Vec<Descriptors>,
    true_point: Point3<f64>,
    reachable: bool,
    workspace: Point3<f64>,
    cloud: PointCloud,
    located: Located,
    object_id: u16,
}

/// Where a method aims: its point (None: not found), whether it was found, and the best
/// descriptor distance (descriptor method; NaN otherwise).
struct Aim {
    point: Option<Point3<f64>>,
    found: bool,
    distance: f32,
}

/// A method's second look: the views aimed at its point, their RGB (for the sheet) and the
/// cloud of all views (None: no second look).
struct SecondLookViews {
    views: Vec<DepthView>,
    rgb: Vec<Vec<u8>>,
    cloud: Option<PointCloud>,
}

impl TrialScene {
    fn new(
        spec: &ScanSpec,
        setup: &TrialSetup,
        describe: &mut Describe,
        clock: &std::time::Instant,
        times: &mut PhaseTimes,
    ) -> anyhow::Result<TrialScene> {
        let mut trial = TrialWorld::new(spec)?;
        let settled = trial.world.state();
        times.world_s = clock.elapsed().as_secs_f64();
        let (seen, truth) = trial.observe(&setup.views.viewpoints(spec.workspace_center))?;
        let views: Vec<DepthView> = seen.iter().map(depth_view).collect();
        times.views_s = clock.elapsed().as_secs_f64() - times.world_s;
        let descriptors = seen
            .iter()
            .map(|o| describe(&o.rgb, o.k.width, o.k.height))
            .collect::<anyhow::Result<Vec<_>>>()?;
        times.describe_s = clock.elapsed().as_secs_f64() - times.world_s - times.views_s;
        let (true_point, _, _) = trial
            .world
            .keypoint_in_world(setup.object_index, setup.keypoint)
            .ok_or_else(|| anyhow::anyhow!("object has no keypoint {}", setup.keypoint))?;
        let true_point = Point3::from(true_point);
        let reachable = trial.target_reachable(setup.object_index, setup.keypoint).unwrap_or(true);
        let workspace = Point3::new(spec.workspace_center[0], spec.workspace_center[1], 0.0);
        let cloud = fuse_views(&views, &workspace);
        let located = locate_in(setup, &workspace, &views, &descriptors, &cloud);
        Ok(TrialScene {
            trial,
            settled,
            seen,
            truth,
            views,
            descriptors,
            true_point,
            reachable,
            workspace,
            cloud,
            located,
            object_id: (setup.object_index + 1) as u16,
        })
    }

    /// The method's point in the pre-set views.
    fn first_point(&self, method: GraspMethod, rng: &mut ChaCha8Rng) -> Aim {
        let (point, found, distance) = match method {
            GraspMethod::Descriptor => descriptor_point(&self.located),
            GraspMethod::Oracle => (Some(self.true_point), true, f32::NAN),
            GraspMethod::Random => {
                let point = self.random_point(rng);
                (point, point.is_some(), f32::NAN)
            }
        };
        Aim { point, found, distance }
    }

    /// A uniformly random object pixel with a depth reading, in a random view.
    fn random_point(&self, rng: &mut ChaCha8Rng) -> Option<Point3<f64>> {
        let (views, truth) = (&self.views, &self.truth);
        let on: Vec<(usize, usize)> = (0..views.len())
            .flat_map(|v| (0..truth[v].object.len()).map(move |i| (v, i)))
            .filter(|&(v, i)| truth[v].object[i] == self.object_id && views[v].depth_m[i] > 0.0)
            .collect();
        if on.is_empty() {
            return None;
        }
        let (v, i) = on[rng.random_range(0..on.len())];
        let w = views[v].k.width as usize;
        Some(views[v].world_point((i % w) as f64, (i / w) as f64, views[v].depth_m[i] as f64))
    }

    /// The second look: the views again, aimed at this method's point, for the planner's cloud
    /// (and, to rematch, the descriptor's match again over all views, which moves `aim`).
    fn second_look(
        &mut self,
        setup: &TrialSetup,
        method: GraspMethod,
        aim: &mut Aim,
        describe: &mut Describe,
    ) -> anyhow::Result<SecondLookViews> {
        let mut look = SecondLookViews { views: Vec::new(), rgb: Vec::new(), cloud: None };
        let Some(p) = aim.point.filter(|_| setup.second_look != SecondLook::None) else {
            return Ok(look);
        };
        self.trial.world.restore_exactly(&self.settled);
        let (again, _) = self.trial.observe(&setup.views.viewpoints_at(&p.coords))?;
        let rematch = method == GraspMethod::Descriptor && setup.second_look == SecondLook::Rematch;
        let mut all_descriptors = if rematch { self.descriptors.clone() } else { Vec::new() };
        for o in again {
            if rematch {
                all_descriptors.push(describe(&o.rgb, o.k.width, o.k.height)?);
            }
            look.views.push(depth_view(&o));
            look.rgb.push(o.rgb);
        }
        let all_views: Vec<DepthView> = self.views.iter().chain(&look.views).cloned().collect();
        let cloud = fuse_views(&all_views, &self.workspace);
        if rematch {
            let (point, found, distance) = descriptor_point(&locate_in(
                setup,
                &self.workspace,
                &all_views,
                &all_descriptors,
                &cloud,
            ));
            *aim = Aim { point, found, distance };
        }
        look.cloud = Some(cloud);
        Ok(look)
    }
}

/// The views fused into the planner's cloud about the workspace.
fn fuse_views(views: &[DepthView], workspace: &Point3<f64>) -> PointCloud {
    fuse(views, workspace, 0.5, 0.4, 0.004)
}

/// The descriptor's point in these views, as the setup's fusion makes it, in the workspace
/// square about `workspace` on the setup's table.
fn locate_in(
    setup: &TrialSetup,
    workspace: &Point3<f64>,
    views: &[DepthView],
    descriptors: &[Descriptors],
    cloud: &PointCloud,
) -> Located {
    let region = SearchRegion::workspace([workspace.x, workspace.y], setup.plan.table_z);
    let (reference, threshold) = (setup.reference, setup.threshold);
    locate_by(setup.fusion, views, descriptors, cloud, reference, threshold, 11, &region)
}

impl TrialRow {
    /// The row of a method's aim, before any grasp: nothing planned, held or measured yet.
    fn before_grasp(
        t: usize,
        spec: &ScanSpec,
        method: GraspMethod,
        scene: &TrialScene,
        aim: &Aim,
        look_views: usize,
    ) -> TrialRow {
        let truth = scene.true_point;
        TrialRow {
            trial: t as u64,
            scene: spec.scene_index,
            method,
            reachable: scene.reachable as u8,
            success: 0,
            match_found: aim.found as u8,
            descriptor_distance: aim.distance,
            predicted: aim.point.map(|p| [p.x, p.y, p.z]).unwrap_or([f64::NAN; 3]),
            truth: [truth.x, truth.y, truth.z],
            error_m: aim.point.map(|p| (p - truth).norm()).unwrap_or(f64::NAN),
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
            views: scene.views.len() + look_views,
        }
    }

    /// The planned grasp and what the hand did with it, scored by the truth.
    fn record(&mut self, g: &Grasp, out: &GraspOutcome, truth: &Point3<f64>, on_target_m: f64) {
        let truth = [truth.x, truth.y, truth.z];
        let near = out.distance_to_patch(&truth);
        self.planned = 1;
        self.antipodal = g.antipodal;
        self.tilt_deg = (g.tcp.rotation * nalgebra::Vector3::z())
            .dot(&-nalgebra::Vector3::z())
            .clamp(-1.0, 1.0)
            .acos()
            .to_degrees();
        self.pinched = out.pinched as u8;
        self.closed_width_m = out.closed_width_m;
        self.rise_m = out.rise_m;
        self.held = out.held as u8;
        self.contact_distance_m = if near.is_finite() { near } else { f64::NAN };
        self.opening_m = g.opening_m;
        self.pad_distance_m =
            out.pad_distance_to(&truth).map(|d| if d.is_finite() { d } else { f64::NAN });
        self.approach_shift_m = out.approach_shift_m;
        self.close_shift_m = out.close_shift_m;
        self.lift_slip_m = out.lift_slip_m;
        let verdict = don_eval::grasp::verdict(out.held, near, on_target_m);
        self.on_target = verdict.on_target as u8;
        self.success = verdict.success as u8;
    }

    /// What became of it, in the sheet's words.
    fn outcome(&self) -> &'static str {
        if self.success == 1 {
            "success"
        } else if self.held == 1 {
            "held off target"
        } else if self.pinched == 1 {
            "dropped"
        } else if self.planned == 1 {
            "closed on nothing"
        } else if self.match_found == 1 {
            "no grasp"
        } else {
            "not found"
        }
    }
}

/// A trial's contact sheet: the reference tile, each pre-set view with its heatmap and best
/// match, then each method's second look, all with the true point and every method's grasp.
fn write_sheet(
    path: &std::path::Path,
    title: &str,
    reference: &Tile,
    setup: &TrialSetup,
    scene: &TrialScene,
    grasps: &[Option<Grasp>],
    second_looks: &[(GraspMethod, SecondLookViews)],
) -> anyhow::Result<()> {
    let mut tiles = vec![reference.clone()];
    for (i, (o, view)) in scene.seen.iter().zip(&scene.views).enumerate() {
        let best = scene.located.per_view().iter().find(|m| m.view == i);
        tiles.push(crate::sheet::view_tile(
            &format!("view {i}"),
            &o.rgb,
            view,
            Some(&scene.descriptors[i]),
            setup.reference,
            setup.threshold,
            best,
            &scene.true_point,
            grasps,
        ));
    }
    for (method, look) in second_looks {
        for (j, (rgb, view)) in look.rgb.iter().zip(&look.views).enumerate() {
            tiles.push(crate::sheet::view_tile(
                &format!("{method}'s second look {j}"),
                rgb,
                view,
                None,
                setup.reference,
                setup.threshold,
                None,
                &scene.true_point,
                grasps,
            ));
        }
    }
    don_chart::sheet(title, &tiles, 3, &sheet_legend())?.save(path)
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
            let r: Vec<&TrialRow> = rows
                .iter()
                .filter(|r| r.method.name() == summary.method && r.reachable == 1)
                .collect();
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
            method: r.method.name(),
            found: r.match_found == 1,
            planned: r.planned == 1,
            held: r.held == 1,
            on_target: r.on_target == 1,
            success: r.success == 1,
            error_m: r.error_m,
        })
        .collect();
    let methods: Vec<&str> = GraspMethod::ALL.iter().map(|m| m.name()).collect();
    don_eval::grasp::summarize(&methods, &scores)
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

#[cfg(test)]
mod tests {
    use super::mean_descriptor;

    #[test]
    fn several_clicks_make_their_mean_and_one_click_is_its_own() {
        let clicks: [&[f32]; 3] = [&[0.1, -0.5, 2.0], &[0.3, 0.5, 1.0], &[0.2, 0.0, 0.0]];
        let mean = mean_descriptor(clicks.into_iter());
        for (m, want) in mean.iter().zip([0.2f32, 0.0, 1.0]) {
            assert!((m - want).abs() < 1e-6, "{mean:?}");
        }
        let one: &[f32] = &[0.123_456_7, -3.3, 1e-7];
        assert_eq!(mean_descriptor([one].into_iter()), one.to_vec());
    }
}
