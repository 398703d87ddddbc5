//! Scan planning (viewpoints → IK waypoints → continuous joint trajectory) and the frame loop
//! that renders, applies the sensor model and writes a scene folder.

use crate::ik;
use crate::output::{self, ContactSheet, mat4};
use crate::render::{RenderedFrame, Renderer};
use crate::sensor::SensorModel;
use crate::spec::{ScanSpec, SceneSummary, SimError};
use crate::world::{Q_REST, World, joint_limits, recorded_flange_from_camera};
use anyhow::Context;
use don_dataset::scene::{CameraFile, DEPTH_SCALE};
use nalgebra::{Isometry3, Matrix3, Rotation3, Translation3, UnitQuaternion, Vector3};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use serde_json::json;
use std::path::Path;
use std::sync::atomic::{AtomicBool, Ordering};

/// Camera pose at `eye` looking at `target`, image "down" toward world −z where possible,
/// rolled by `roll` about the optical axis. Camera-to-world, OpenCV axes.
pub fn look_at(eye: Vector3<f64>, target: Vector3<f64>, roll: f64) -> Isometry3<f64> {
    let z = (target - eye).normalize();
    let down = Vector3::new(0.0, 0.0, -1.0);
    let mut y = down - z * down.dot(&z);
    if y.norm() < 1e-6 {
        // looking straight down: image down points away from the robot base
        y = Vector3::new(eye.x, eye.y, 0.0);
        if y.norm() < 1e-6 {
            y = Vector3::x();
        }
        y -= z * y.dot(&z);
    }
    let y = y.normalize();
    let x = y.cross(&z);
    let (c, s) = (roll.cos(), roll.sin());
    let (xr, yr) = (x * c + y * s, -x * s + y * c);
    let m = Matrix3::from_columns(&[xr, yr, z]);
    Isometry3::from_parts(
        Translation3::from(eye),
        UnitQuaternion::from_rotation_matrix(&Rotation3::from_matrix_unchecked(m)),
    )
}

/// A planned scan.
#[derive(Clone, Debug)]
pub struct Trajectory {
    /// Arm configuration per frame.
    pub frames: Vec<[f64; 7]>,
    pub waypoints: Vec<[f64; 7]>,
    pub planned: usize,
    pub skipped: usize,
    pub frames_near_contact: usize,
}

fn lerp7(a: &[f64; 7], b: &[f64; 7], t: f64) -> [f64; 7] {
    std::array::from_fn(|k| a[k] + (b[k] - a[k]) * t)
}

fn catmull(p0: &[f64; 7], p1: &[f64; 7], p2: &[f64; 7], p3: &[f64; 7], t: f64) -> [f64; 7] {
    let (t2, t3) = (t * t, t * t * t);
    let lim = joint_limits();
    std::array::from_fn(|k| {
        let v = 0.5
            * (2.0 * p1[k]
                + (-p0[k] + p2[k]) * t
                + (2.0 * p0[k] - 5.0 * p1[k] + 4.0 * p2[k] - p3[k]) * t2
                + (-p0[k] + 3.0 * p1[k] - 3.0 * p2[k] + p3[k]) * t3);
        v.clamp(lim[k].0, lim[k].1)
    })
}

fn joint_dist(a: &[f64; 7], b: &[f64; 7]) -> f64 {
    (0..7).map(|k| (a[k] - b[k]).powi(2)).sum::<f64>().sqrt()
}

fn segment_clear(world: &mut World, a: &[f64; 7], b: &[f64; 7]) -> bool {
    let steps =
        ((0..7).map(|k| (a[k] - b[k]).abs()).fold(0.0, f64::max) / 0.04).ceil().max(1.0) as usize;
    for s in 1..=steps {
        world.set_arm(&lerp7(a, b, s as f64 / steps as f64));
        if !world.arm_clear() {
            return false;
        }
    }
    true
}

/// A viewpoint of the scan: the camera `dist` from the point `look` at azimuth `az` and
/// elevation `el` (world frame, about `look`), rolled by `roll` about its optical axis. Paths
/// between viewpoints interpolate these numbers, so every pose on them gazes at a look point.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Viewpoint {
    pub look: Vector3<f64>,
    pub az: f64,
    pub el: f64,
    pub dist: f64,
    pub roll: f64,
}

impl Viewpoint {
    pub fn eye(&self) -> Vector3<f64> {
        self.look
            + self.dist
                * Vector3::new(
                    self.el.cos() * self.az.cos(),
                    self.el.cos() * self.az.sin(),
                    self.el.sin(),
                )
    }

    /// Camera-to-world pose (OpenCV axes).
    pub fn pose(&self) -> Isometry3<f64> {
        look_at(self.eye(), self.look, self.roll)
    }
}

/// Viewpoints around the objects in scan order: spread over the azimuth span, sweeping up and
/// down in elevation, at random distances, gazing at jittered points near the objects, with a
/// random-walk roll. Draws from `rng` in a fixed order.
pub fn viewpoints(world: &World, spec: &ScanSpec, rng: &mut ChaCha8Rng) -> Vec<Viewpoint> {
    let gaze = gaze_point(world, spec);
    let n = spec.waypoint_count();
    let az0 = (-gaze.y).atan2(-gaze.x);
    let span = spec.azimuth_span_deg.to_radians();
    let (emin, emax) = (spec.elevation_min_deg.to_radians(), spec.elevation_max_deg.to_radians());
    let cycles = (n as f64 / 8.0).max(1.0).round();
    let phase = rng.random_range(0.0..std::f64::consts::TAU);
    let roll_max = spec.roll_max_deg.to_radians();
    let mut roll: f64 = rng.random_range(-0.5..0.5) * roll_max;
    let mut out = Vec::with_capacity(n);
    for k in 0..n {
        let frac = (k as f64 + 0.5) / n as f64;
        let az = az0 - span / 2.0 + span * frac + rng.random_range(-0.3..0.3) * span / n as f64;
        let wave = 0.5 + 0.5 * (std::f64::consts::TAU * cycles * frac + phase).sin();
        let el = (emin + (emax - emin) * wave + rng.random_range(-0.08..0.08)).clamp(emin, emax);
        let dist = rng.random_range(spec.camera_distance_min_m..=spec.camera_distance_max_m);
        let look = gaze
            + Vector3::new(
                rng.random_range(-0.03..0.03),
                rng.random_range(-0.03..0.03),
                rng.random_range(-0.015..0.015),
            );
        roll = (roll + rng.random_range(-0.6..0.6)).clamp(-roll_max, roll_max);
        out.push(Viewpoint { look, az, el, dist, roll });
    }
    out
}

/// The point the scan looks at: the objects' centre, its height kept within 2–15 cm.
fn gaze_point(world: &World, spec: &ScanSpec) -> Vector3<f64> {
    let c = world.objects_center().unwrap_or([
        spec.workspace_center[0],
        spec.workspace_center[1],
        0.05,
    ]);
    Vector3::new(c[0], c[1], c[2].clamp(0.02, 0.15))
}

/// Plans the scan: [`plan_in_view`] when `spec.keep_in_view`, else [`plan_joint_spline`].
pub fn plan(
    world: &mut World,
    spec: &ScanSpec,
    rng: &mut ChaCha8Rng,
) -> Result<Trajectory, SimError> {
    let vps = viewpoints(world, spec, rng);
    if spec.keep_in_view {
        plan_in_view(world, spec, &vps)
    } else {
        plan_joint_spline(world, spec, &vps)
    }
}

/// IK for each viewpoint (skipping unreachable or colliding ones, and those whose straight
/// joint-space segment from the last reached one collides), then a Catmull–Rom joint-space
/// trajectory through the reached waypoints with `spec.frames` samples spaced evenly in
/// joint-space arc length. Collect v1's planner: between waypoints far apart in joint space the
/// spline may turn the camera away from the objects.
pub fn plan_joint_spline(
    world: &mut World,
    spec: &ScanSpec,
    vps: &[Viewpoint],
) -> Result<Trajectory, SimError> {
    let n = vps.len();
    let mut waypoints: Vec<[f64; 7]> = Vec::new();
    let mut prev = Q_REST;
    for (k, vp) in vps.iter().enumerate() {
        let Some(sol) =
            ik::solve(world, &vp.pose(), prev, 3, World::seed_mix(spec.seed, "ik") ^ k as u64)
        else {
            continue;
        };
        world.set_arm(&sol.q);
        if !world.arm_clear() {
            continue;
        }
        if let Some(last) = waypoints.last()
            && !segment_clear(world, &last.clone(), &sol.q)
        {
            continue;
        }
        waypoints.push(sol.q);
        prev = sol.q;
    }
    let needed = if spec.frames <= 1 { 1 } else { 2 };
    if waypoints.len() < needed {
        return Err(SimError::NoReachableViewpoints { planned: n, reached: waypoints.len() });
    }
    let skipped = n - waypoints.len();
    // frames evenly in arc length (plus a constant per segment so short moves still get time)
    let m = waypoints.len();
    let mut cum = vec![0.0];
    for i in 0..m.saturating_sub(1) {
        cum.push(cum[i] + joint_dist(&waypoints[i], &waypoints[i + 1]) + 0.05);
    }
    let total = *cum.last().unwrap();
    let f = spec.frames;
    let mut frames = Vec::with_capacity(f);
    let mut near = 0;
    for j in 0..f {
        if m == 1 {
            frames.push(waypoints[0]);
            continue;
        }
        let s = if f == 1 { 0.0 } else { total * j as f64 / (f - 1) as f64 };
        let i = cum.windows(2).position(|w| s <= w[1]).unwrap_or(m - 2);
        let t = ((s - cum[i]) / (cum[i + 1] - cum[i])).clamp(0.0, 1.0);
        let p0 = waypoints[i.saturating_sub(1)];
        let p3 = waypoints[(i + 2).min(m - 1)];
        let mut q = catmull(&p0, &waypoints[i], &waypoints[i + 1], &p3, t);
        world.set_arm(&q);
        if !world.arm_clear() {
            q = lerp7(&waypoints[i], &waypoints[i + 1], t);
            world.set_arm(&q);
            if !world.arm_clear() {
                near += 1;
            }
        }
        frames.push(q);
    }
    Ok(Trajectory { frames, waypoints, planned: n, skipped, frames_near_contact: near })
}

/// Camera motion per tracking step of [`plan_in_view`]: translation (m) and rotation (rad).
const STEP_M: f64 = 0.01;
const STEP_RAD: f64 = 0.035;
/// Largest change of any joint in one tracking step; more means IK left for another branch.
const MAX_JOINT_STEP: f64 = 0.25;
/// IK accuracy a tracking step needs. Poses are recorded by forward kinematics, so the target
/// only steers the view: 1 mm and 0.5° keep the look point within a few pixels.
const TRACK_POS_TOL: f64 = 1e-3;
const TRACK_ROT_TOL: f64 = 0.5 * std::f64::consts::PI / 180.0;
/// Share of the image width and height kept free on every side around the objects' centre.
pub const VIEW_MARGIN: f64 = 0.1;

/// True when the world point `p` is in front of the camera at `pose` and projects inside the
/// image less [`VIEW_MARGIN`] on every side.
pub fn in_view(pose: &Isometry3<f64>, k: &crate::spec::Intrinsics, p: &Vector3<f64>) -> bool {
    let c = pose.inverse_transform_point(&nalgebra::Point3::from(*p));
    let (w, h) = (k.width as f64, k.height as f64);
    match k.project(&c) {
        Some(q) => {
            let (u, v) = (q.x, q.y);
            c.z > 0.05
                && u >= VIEW_MARGIN * w
                && u <= (1.0 - VIEW_MARGIN) * w
                && v >= VIEW_MARGIN * h
                && v <= (1.0 - VIEW_MARGIN) * h
        }
        None => false,
    }
}

fn catmull1(p0: f64, p1: f64, p2: f64, p3: f64, t: f64) -> f64 {
    let (t2, t3) = (t * t, t * t * t);
    0.5 * (2.0 * p1
        + (-p0 + p2) * t
        + (2.0 * p0 - 5.0 * p1 + 4.0 * p2 - p3) * t2
        + (-p0 + 3.0 * p1 - 3.0 * p2 + p3) * t3)
}

/// The viewpoint at `t` ∈ [0, 1] between `v[1]` and `v[2]` (Catmull–Rom with neighbours `v[0]`,
/// `v[3]`), kept within the declared ranges.
fn between(v: [&Viewpoint; 4], t: f64, spec: &ScanSpec) -> Viewpoint {
    let f = |g: fn(&Viewpoint) -> f64| catmull1(g(v[0]), g(v[1]), g(v[2]), g(v[3]), t);
    let roll_max = spec.roll_max_deg.to_radians();
    Viewpoint {
        look: Vector3::new(f(|p| p.look.x), f(|p| p.look.y), f(|p| p.look.z)),
        az: f(|p| p.az),
        el: f(|p| p.el)
            .clamp(spec.elevation_min_deg.to_radians(), spec.elevation_max_deg.to_radians()),
        dist: f(|p| p.dist).clamp(spec.camera_distance_min_m, spec.camera_distance_max_m),
        roll: f(|p| p.roll).clamp(-roll_max, roll_max),
    }
}

/// One configuration on a tracked path and its camera pose.
#[derive(Clone, Copy)]
struct Sample {
    q: [f64; 7],
    pose: Isometry3<f64>,
}

/// The camera at the arm's current configuration is clear of the table and objects and sees
/// `centre`.
fn view_ok(world: &mut World, k: &crate::spec::Intrinsics, centre: &Vector3<f64>) -> bool {
    world.arm_clear() && in_view(&world.camera_pose(), k, centre)
}

/// Follows the gaze path from `v[1]` to `v[2]` from configuration `q0`, solving IK every
/// [`STEP_M`]/[`STEP_RAD`] of camera motion. None as soon as a step fails: IK does not
/// converge, a joint jumps, the arm comes near the table or an object, or the objects' centre
/// leaves the view.
fn track(
    world: &mut World,
    spec: &ScanSpec,
    v: [&Viewpoint; 4],
    q0: [f64; 7],
    centre: &Vector3<f64>,
) -> Option<Vec<Sample>> {
    let k = spec.intrinsics();
    let (mut len, mut rot) = (0.0, 0.0);
    let mut last = v[1].pose();
    for i in 1..=16 {
        let p = between(v, i as f64 / 16.0, spec).pose();
        len += (p.translation.vector - last.translation.vector).norm();
        rot += (last.rotation.inverse() * p.rotation).angle();
        last = p;
    }
    let steps = (len / STEP_M).max(rot / STEP_RAD).ceil().max(1.0) as usize;
    let mut q = q0;
    let mut out = Vec::with_capacity(steps);
    for s in 1..=steps {
        let target = between(v, s as f64 / steps as f64, spec).pose();
        let sol = ik::descend(world, &target, q, 40);
        if sol.pos_err > TRACK_POS_TOL || sol.rot_err > TRACK_ROT_TOL {
            return None;
        }
        if (0..7).any(|j| (sol.q[j] - q[j]).abs() > MAX_JOINT_STEP) || !view_ok(world, &k, centre) {
            return None;
        }
        q = sol.q;
        out.push(Sample { q, pose: world.camera_pose() });
    }
    Some(out)
}

/// Gaze-constrained planning: the arm follows paths between successive viewpoints on which the
/// camera keeps gazing at a look point ([`Viewpoint`] interpolated by Catmull–Rom), solving IK
/// per step and checking clearance and that the objects stay in view. A viewpoint the path
/// cannot reach is approached directly by IK instead (a move that records nothing) or skipped
/// when unreachable. Frames are spread evenly along the recorded paths in camera motion
/// (metres + 0.3 m/rad), each interpolated between two neighbouring checked configurations and
/// checked again (else the nearer one is used), so no frame looks away or collides.
pub fn plan_in_view(
    world: &mut World,
    spec: &ScanSpec,
    vps: &[Viewpoint],
) -> Result<Trajectory, SimError> {
    let n = vps.len();
    let k = spec.intrinsics();
    let c = world.objects_center().unwrap_or([
        spec.workspace_center[0],
        spec.workspace_center[1],
        0.05,
    ]);
    let centre = Vector3::new(c[0], c[1], c[2]);
    // samples of the recorded paths; `starts[i]`: sample i begins a path (reached by a jump)
    let mut samples: Vec<Sample> = Vec::new();
    let mut starts: Vec<bool> = Vec::new();
    let mut waypoints: Vec<[f64; 7]> = Vec::new();
    // (viewpoint the arm stands at, the one before it on this path)
    let mut at: Option<(usize, usize)> = None;
    for b in 0..n {
        if let Some((a, before)) = at {
            let next = &vps[(b + 1).min(n - 1)];
            let q0 = samples.last().map(|s| s.q).unwrap_or(Q_REST);
            if let Some(path) =
                track(world, spec, [&vps[before], &vps[a], &vps[b], next], q0, &centre)
            {
                starts.extend(std::iter::repeat_n(false, path.len()));
                samples.extend(path);
                waypoints.push(samples.last().unwrap().q);
                at = Some((b, a));
                continue;
            }
        }
        // start a new path at b when IK reaches it (from the last configuration, as a real arm
        // would move there between recordings)
        let prev = samples.last().map(|s| s.q).unwrap_or(Q_REST);
        let Some(sol) =
            ik::solve(world, &vps[b].pose(), prev, 3, World::seed_mix(spec.seed, "ik") ^ b as u64)
        else {
            continue;
        };
        world.set_arm(&sol.q);
        if !view_ok(world, &k, &centre) {
            continue;
        }
        samples.push(Sample { q: sol.q, pose: world.camera_pose() });
        starts.push(true);
        waypoints.push(sol.q);
        at = Some((b, b));
    }
    let needed = if spec.frames <= 1 { 1 } else { 2 };
    if samples.len() < needed || waypoints.len() < needed {
        return Err(SimError::NoReachableViewpoints { planned: n, reached: waypoints.len() });
    }
    // arc length along the recorded paths; a jump adds nothing
    let mut cum = vec![0.0];
    for i in 1..samples.len() {
        let (a, b) = (&samples[i - 1].pose, &samples[i].pose);
        let d = if starts[i] {
            0.0
        } else {
            (b.translation.vector - a.translation.vector).norm()
                + 0.3 * (a.rotation.inverse() * b.rotation).angle()
        };
        cum.push(cum[i - 1] + d);
    }
    let total = *cum.last().unwrap();
    let f = spec.frames;
    let m = samples.len();
    let mut frames = Vec::with_capacity(f);
    let mut near = 0;
    for j in 0..f {
        let x = if f == 1 { 0.0 } else { j as f64 / (f - 1) as f64 };
        if total <= 1e-9 {
            // only isolated viewpoints: spread the frames over them
            frames.push(samples[(x * (m - 1) as f64).round() as usize].q);
            continue;
        }
        let s = total * x;
        let i = cum.windows(2).position(|w| s <= w[1]).unwrap_or(m - 2);
        let t = if cum[i + 1] > cum[i] {
            ((s - cum[i]) / (cum[i + 1] - cum[i])).clamp(0.0, 1.0)
        } else {
            1.0
        };
        let mut q = lerp7(&samples[i].q, &samples[i + 1].q, t);
        world.set_arm(&q);
        if !view_ok(world, &k, &centre) {
            q = if t < 0.5 && !starts[i + 1] { samples[i].q } else { samples[i + 1].q };
            world.set_arm(&q);
            if !world.arm_clear() {
                near += 1;
            }
        }
        frames.push(q);
    }
    let skipped = n - waypoints.len();
    Ok(Trajectory { frames, waypoints, planned: n, skipped, frames_near_contact: near })
}

/// Per-frame results that come back from the workers (summed in frame order at the end).
struct FrameStats {
    index: usize,
    valid: f64,
    objects: f64,
    thumbs: Option<(Vec<u8>, Vec<u8>)>,
}

/// Everything a worker needs to turn a rendered frame into files.
struct FrameCtx<'a> {
    dir: &'a Path,
    k: crate::spec::Intrinsics,
    sensor: SensorModel,
    sensor_seed: u64,
    geom_body: Vec<usize>,
    body_object: Vec<u16>,
    body_link: Vec<u16>,
    sheet_frames: Vec<usize>,
    range: (f64, f64),
    /// The day's camera response per channel (None: RGB as rendered).
    response: Option<[[u8; 256]; 3]>,
}

/// Sensor model, ground-truth images and PNG files of one frame (runs on a worker thread).
fn process_frame(
    c: &FrameCtx,
    index: usize,
    mut frame: RenderedFrame,
) -> anyhow::Result<FrameStats> {
    let (w, h) = (c.k.width, c.k.height);
    let npx = (w * h) as usize;
    let mut depth_mm = Vec::new();
    // the depth sensor sees the scene, not the colour camera's exposure
    c.sensor.apply(
        &frame.depth,
        &frame.rgb,
        &c.k,
        c.sensor_seed ^ (index as u64) << 20,
        &mut depth_mm,
    );
    if let Some(t) = &c.response {
        crate::variation::apply_tables(t, &mut frame.rgb);
    }
    let mut gt_depth = vec![0u16; npx];
    let mut object = vec![0u16; npx];
    let mut link = vec![0u16; npx];
    let mut obj_px = 0usize;
    for p in 0..npx {
        let z = frame.depth[p] as f64;
        gt_depth[p] = if z > 0.0 && z * 1e4 < 65535.0 { (z * 1e4).round() as u16 } else { 0 };
        let g = frame.geom[p];
        if g >= 0 {
            let b = c.geom_body[g as usize];
            object[p] = c.body_object[b];
            link[p] = c.body_link[b];
            obj_px += (object[p] > 0) as usize;
        }
    }
    let i = index;
    output::write_rgb8(&c.dir.join(format!("images/{i:06}_rgb.png")), w, h, &frame.rgb)?;
    output::write_gray16(&c.dir.join(format!("images/{i:06}_depth.png")), w, h, &depth_mm)?;
    output::write_gray16(&c.dir.join(format!("gt/{i:06}_depth.png")), w, h, &gt_depth)?;
    output::write_gray16(&c.dir.join(format!("gt/{i:06}_object.png")), w, h, &object)?;
    output::write_gray16(&c.dir.join(format!("gt/{i:06}_link.png")), w, h, &link)?;
    let thumbs = if c.sheet_frames.contains(&i) {
        let mut sheet = ContactSheet::new(w, h);
        sheet.add(w as usize, h as usize, &frame.rgb, &depth_mm, c.range);
        sheet.cells.pop()
    } else {
        None
    };
    Ok(FrameStats {
        index,
        valid: depth_mm.iter().filter(|&&d| d > 0).count() as f64 / npx as f64,
        objects: obj_px as f64 / npx as f64,
        thumbs,
    })
}

/// Frame-processing threads beside the render thread (sensor model, PNG encoding). The output
/// does not depend on this number.
const WORKERS: usize = 2;

/// Where a scan of `spec` finds its objects once they have settled (its random drop, or its
/// `start_configuration`), without scanning: [`World::object_configuration`].
pub fn settled_configuration(spec: &ScanSpec) -> anyhow::Result<Vec<f64>> {
    if let Some(c) = &spec.start_configuration {
        return Ok(c.clone());
    }
    crate::validate(spec)?;
    let mut world = World::with_objects(spec)?;
    let mut rng = ChaCha8Rng::seed_from_u64(World::seed_mix(spec.seed, "scene"));
    world.drop_and_settle(spec, &mut rng)?;
    Ok(world.object_configuration())
}

/// Runs a whole scan into `dir` (see the crate docs for the layout).
pub fn scan(
    spec: &ScanSpec,
    dir: &Path,
    progress: &mut dyn FnMut(usize, usize),
) -> anyhow::Result<SceneSummary> {
    crate::validate(spec)?;
    let t0 = std::time::Instant::now();
    let mut world = World::with_objects(spec)?;
    let mut rng = ChaCha8Rng::seed_from_u64(World::seed_mix(spec.seed, "scene"));
    let drop_retries = match &spec.start_configuration {
        Some(c) => {
            world.set_object_configuration(c)?;
            0
        }
        None => world.drop_and_settle(spec, &mut rng)?,
    };
    let t_settle = t0.elapsed();
    let traj = plan(&mut world, spec, &mut rng)?;
    // Phase times go to the stage log (stderr), never into the files.
    eprintln!(
        "scene {}: world and settling {:.2} s, trajectory planning {:.2} s",
        spec.scene_index,
        t_settle.as_secs_f64(),
        (t0.elapsed() - t_settle).as_secs_f64()
    );
    let rig = Rig {
        sensor: SensorModel::carmine(spec.depth_min_m, spec.depth_max_m, spec.depth_noise),
        recorded_ext: recorded_flange_from_camera(
            spec.extrinsic_error_m,
            spec.extrinsic_error_deg,
            spec.calibration_seed,
        ),
    };
    std::fs::create_dir_all(dir.join("images"))
        .with_context(|| format!("create {}", dir.display()))?;
    std::fs::create_dir_all(dir.join("gt"))?;
    let recording = record(&mut world, spec, dir, &traj, &rig, progress)?;
    write_scene(dir, spec, &world, &traj, &rig, recording, drop_retries)
}

/// The scan's sensor and the flange-to-camera extrinsic its poses are recorded with (the
/// declared calibration error in it).
struct Rig {
    sensor: SensorModel,
    recorded_ext: Isometry3<f64>,
}

/// What the frame loop recorded: per-frame results in frame order, the true and recorded
/// camera poses, and the camera's path length (metres).
struct Recording {
    stats: Vec<FrameStats>,
    true_poses: Vec<Isometry3<f64>>,
    recorded_poses: Vec<Isometry3<f64>>,
    path: f64,
}

/// The frame loop: renders every frame of `traj` on this thread and hands it to the workers,
/// which write its files.
fn record(
    world: &mut World,
    spec: &ScanSpec,
    dir: &Path,
    traj: &Trajectory,
    rig: &Rig,
    progress: &mut dyn FnMut(usize, usize),
) -> anyhow::Result<Recording> {
    let k = spec.intrinsics();
    let (w, h) = (spec.width, spec.height);
    let recorded_ext = rig.recorded_ext;
    let model = world.data.model().clone();
    let mut renderer = Renderer::new(&model, w, h)?;
    let f = traj.frames.len();
    let sheet_frames: Vec<usize> = {
        let n = f.min(12);
        (0..n).map(|i| if n == 1 { 0 } else { i * (f - 1) / (n - 1) }).collect()
    };
    let ctx = FrameCtx {
        dir,
        k,
        sensor: rig.sensor.clone(),
        sensor_seed: World::seed_mix(spec.seed, "sensor"),
        geom_body: model.geom_bodyid().iter().map(|&b| b as usize).collect(),
        body_object: world.body_object.clone(),
        body_link: world.body_link.clone(),
        sheet_frames,
        range: (spec.depth_min_m, spec.depth_max_m),
        response: world.day.as_ref().map(|d| d.camera.tables()),
    };
    let mut true_poses = Vec::with_capacity(f);
    let mut recorded_poses = Vec::with_capacity(f);
    let mut path = 0.0;

    // render on this thread (the GL context lives here); workers take frames from a bounded
    // queue, so at most a few frames are in memory
    let (tx, rx) = std::sync::mpsc::sync_channel::<(usize, RenderedFrame)>(WORKERS + 1);
    let rx = std::sync::Mutex::new(rx);
    let (stx, srx) = std::sync::mpsc::channel::<anyhow::Result<FrameStats>>();
    let mut stats: Vec<FrameStats> = Vec::with_capacity(f);
    let failed = AtomicBool::new(false);
    let result: anyhow::Result<()> = std::thread::scope(|s| {
        for _ in 0..WORKERS {
            let (rx, stx, ctx, failed) = (&rx, stx.clone(), &ctx, &failed);
            s.spawn(move || {
                // after a failure keep draining the queue so the render thread never blocks
                loop {
                    let job = rx.lock().unwrap_or_else(|e| e.into_inner()).recv();
                    let Ok((i, frame)) = job else { break };
                    if failed.load(Ordering::Relaxed) {
                        continue;
                    }
                    let r = process_frame(ctx, i, frame);
                    if r.is_err() {
                        failed.store(true, Ordering::Relaxed);
                    }
                    let _ = stx.send(r);
                }
            });
        }
        drop(stx);
        let mut render_loop = || -> anyhow::Result<()> {
            for (i, q) in traj.frames.iter().enumerate() {
                world.set_arm(q);
                let pose = world.camera_pose();
                let rec = world.flange_pose() * recorded_ext;
                if let Some(last) = true_poses.last() {
                    let last: &Isometry3<f64> = last;
                    path += (pose.translation.vector - last.translation.vector).norm();
                }
                let mut frame = RenderedFrame::default();
                renderer.render(&mut world.data, &pose, &k, true, &mut frame)?;
                true_poses.push(pose);
                recorded_poses.push(rec);
                if failed.load(Ordering::Relaxed) || tx.send((i, frame)).is_err() {
                    break;
                }
                // report frames the workers have finished
                while let Ok(r) = srx.try_recv() {
                    stats.push(r?);
                    progress(stats.len(), f);
                }
            }
            Ok(())
        };
        let rendered = render_loop();
        drop(tx);
        for r in srx.iter() {
            let r = r?;
            stats.push(r);
            progress(stats.len(), f);
        }
        rendered?;
        anyhow::ensure!(stats.len() == f, "only {} of {f} frames were written", stats.len());
        Ok(())
    });
    result?;
    drop(renderer);
    stats.sort_by_key(|s| s.index);
    Ok(Recording { stats, true_poses, recorded_poses, path })
}

/// The scene's files beside the frames (camera, poses, objects, links, gt/meta.json, the
/// contact sheet), and its summary.
fn write_scene(
    dir: &Path,
    spec: &ScanSpec,
    world: &World,
    traj: &Trajectory,
    rig: &Rig,
    mut recording: Recording,
    drop_retries: usize,
) -> anyhow::Result<SceneSummary> {
    let (w, h) = (spec.width, spec.height);
    let f = traj.frames.len();
    let mut sheet = ContactSheet::new(w, h);
    let (mut valid_sum, mut obj_sum) = (0.0, 0.0);
    for st in &mut recording.stats {
        valid_sum += st.valid;
        obj_sum += st.objects;
        if let Some(t) = st.thumbs.take() {
            sheet.cells.push(t);
        }
    }

    let poses_json = |poses: &[Isometry3<f64>]| json!({ "frames": poses.iter().enumerate().map(|(i, p)| json!({"index": i, "camera_to_world": mat4(p)})).collect::<Vec<_>>() });
    // as a JSON value, whose keys sort: collect v1's camera.json byte for byte
    let camera = CameraFile { intrinsics: spec.intrinsics(), depth_scale: DEPTH_SCALE };
    output::write_json(&dir.join("camera.json"), &serde_json::to_value(camera)?)?;
    output::write_json(&dir.join("poses.json"), &poses_json(&recording.recorded_poses))?;
    output::write_json(&dir.join("objects.json"), &world.objects)?;
    output::write_json(&dir.join("gt/poses.json"), &poses_json(&recording.true_poses))?;
    let link_poses = world.link_poses();
    let links: Vec<_> = world
        .links
        .iter()
        .zip(&link_poses)
        .map(|(l, p)| json!({"link": l.link, "object": l.object, "name": l.name, "world_from_link": mat4(p)}))
        .collect();
    output::write_json(&dir.join("gt/links.json"), &links)?;
    let summary = SceneSummary {
        scene_index: spec.scene_index,
        frames: f,
        width: w,
        height: h,
        objects: world.objects.clone(),
        links: world.links.len(),
        waypoints_planned: traj.planned,
        waypoints_reached: traj.waypoints.len(),
        waypoints_skipped: traj.skipped,
        drop_retries,
        camera_path_m: recording.path,
        frames_near_contact: traj.frames_near_contact,
        valid_depth_fraction: valid_sum / f.max(1) as f64,
        object_pixel_fraction: obj_sum / f.max(1) as f64,
    };
    let meta = meta_json(spec, world, traj, rig, &summary)?;
    output::write_json(&dir.join("gt/meta.json"), &meta)?;
    sheet.write(&dir.join("contact_sheet.png"))?;
    Ok(summary)
}

/// `gt/meta.json`: the scene's spec, summary, lighting, extrinsics, joint path, sensor and day.
fn meta_json(
    spec: &ScanSpec,
    world: &World,
    traj: &Trajectory,
    rig: &Rig,
    summary: &SceneSummary,
) -> anyhow::Result<serde_json::Value> {
    let (sensor, recorded_ext) = (&rig.sensor, rig.recorded_ext);
    let mut meta = json!({
            "depth_scale": 0.0001,
            "depth_note": "noiseless depth along the optical axis from the renderer (no sensor range limits); 0 = nothing hit or beyond 6.5535 m",
            "object_note": "gt/NNNNNN_object.png: object id (objects.json), 0 = table, robot, room; gt/NNNNNN_link.png: link id (gt/links.json)",
            "scene_index": spec.scene_index,
            "seed": spec.seed,
            "spec": spec_json(spec),
            "summary": summary,
            "lighting": &world.lighting,
            "flange_from_camera_true": mat4(&crate::world::flange_from_camera()),
            "flange_from_camera_recorded": mat4(&recorded_ext),
            "joint_names": (1..=7).map(|k| format!("iiwa_joint_{k}")).collect::<Vec<_>>(),
            "joint_positions": traj.frames,
            "ik_waypoints": traj.waypoints,
            "sensor": {
                "model": "structured light, Carmine 1.09-like (see don_sim::sensor)",
                "enabled": spec.depth_noise,
                "range_m": [spec.depth_min_m, spec.depth_max_m],
                "baseline_m": sensor.baseline_m,
                "disparity_step_px_at_640": sensor.subpixel,
            },
    });
    if let Some(day) = &world.day {
        meta["variation"] = serde_json::to_value(day)?;
    }
    Ok(meta)
}

/// The spec as `gt/meta.json` records it; a v1 scene's without the fields v1 did not have, so
/// its file stays byte for byte what collect v1 wrote.
fn spec_json(spec: &ScanSpec) -> serde_json::Value {
    let mut v = serde_json::to_value(spec).expect("a spec serializes");
    if let Some(m) = v.as_object_mut() {
        if spec.variation == crate::variation::Variation::None {
            m.remove("variation");
            m.remove("variation_split");
        }
        if !spec.keep_in_view {
            m.remove("keep_in_view");
        }
    }
    v
}
