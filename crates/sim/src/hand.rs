//! The grasping hand: a WSG 50–like parallel gripper (two position-controlled fingers with a
//! force limit) on a free-floating wrist (a MuJoCo mocap body), present only in grasp worlds
//! ([`World::with_objects_and_hand`]).
//!
//! The wrist is a free body welded (a soft equality constraint) to a mocap target that the
//! motion moves: a mocap body itself has no velocity, so pads attached to it would not drag
//! what they pinch through friction. Hand and fingers are gravity-compensated, as an arm's
//! controller would hold them.
//!
//! Why free-floating and not on the arm: the arm is a kinematic ghost (its geoms report contacts
//! but never push, see [`crate::world`]), which scans rely on and whose bytes collect v1 pins;
//! making it physical would change every scene. The wrist follows the straight-line approach,
//! close, lift and hold an arm would execute; grasps the arm could not reach are not filtered
//! (the planner's approach cone stays above the table, where the arm reaches: see `validate`).
//! Its geoms are in group 3, which neither the renderer nor ray casts draw, so it never
//! appears in a view.
//!
//! Hand frame (the tool centre point, TCP): origin midway between the finger pads' centres,
//! z the approach direction (palm → fingertips), x the closing axis. Each pad's inner face sits
//! at x = ∓q (q = that finger's joint, 0..[`STROKE`]).

pub use crate::gripper::{
    APPROACH_M, CELL_TRAVEL_M, CLOSE_SPEED, FORCE_LIMIT_N, GRIP_CMD, HOLD_S, Hand, HandIds, LIFT_M,
    NOSLIP_ITERATIONS, PAD_CELLS, PAD_HALF, PAD_MODULUS_PA, PAD_RUBBER_M, PALM_HALF, PARK, STROKE,
    pad_cell, pad_cell_centres,
};
pub(crate) use crate::gripper::{CLOSE_CMD, SQUEEZE_S};
use crate::world::{World, iso_from};
use mujoco_rs::prelude::*;
use nalgebra::{Isometry3, Translation3, Vector3};

/// What became of an executed grasp, seen by the simulator (ground truth).
#[derive(Clone, Debug, Default)]
pub struct GraspOutcome {
    /// World points where each pad (left, right) touched the object once closed (before the
    /// lift): its patch, of which MuJoCo reports the corners when a face presses a face.
    pub pad_contacts: [Vec<[f64; 3]>; 2],
    /// The closing axis in the world at the grasp.
    pub closing_axis: [f64; 3],
    /// Both pads touch the object after closing.
    pub pinched: bool,
    /// How far the touched link rose by the end of the hold (metres).
    pub rise_m: f64,
    /// Pinched, both pads still touching after the hold, and risen ≥ 80 % of the lift.
    pub held: bool,
    /// Finger opening (pad to pad) once closed, metres.
    pub closed_width_m: f64,
    /// How far the object moved while the open hand came down (the largest displacement of any
    /// of its links' origins, metres): a pad or the palm that struck it.
    pub approach_shift_m: f64,
    /// How far it moved while the pads closed (metres): pushed along by the first pad, or
    /// squeezed out of the pads.
    pub close_shift_m: f64,
    /// How far the touched link moved relative to the hand from closing to the end of the hold
    /// (metres): a hold that slips or swings in the pads.
    pub lift_slip_m: f64,
}

impl GraspOutcome {
    /// How far `target` lies from where the pads pressed: the least, over the pads that touched,
    /// of its distance to the convex patch their contact points span (a face pressed flat counts
    /// its middle, not only the corners MuJoCo reports). Infinite when nothing was touched.
    pub fn distance_to_patch(&self, target: &[f64; 3]) -> f64 {
        self.pad_distance_to(target).into_iter().fold(f64::INFINITY, f64::min)
    }

    /// Per pad, `target`'s distance to its convex contact patch (infinite where it touched
    /// nothing); [`GraspOutcome::distance_to_patch`] is the lesser.
    pub fn pad_distance_to(&self, target: &[f64; 3]) -> [f64; 2] {
        let n = Vector3::from(self.closing_axis).normalize();
        let helper = if n.x.abs() < 0.9 { Vector3::x() } else { Vector3::y() };
        let (e1, e2) = {
            let a = n.cross(&helper).normalize();
            (a, n.cross(&a))
        };
        let t = Vector3::from(*target);
        let mut best = [f64::INFINITY; 2];
        for (k, pad) in self.pad_contacts.iter().enumerate() {
            if pad.is_empty() {
                continue;
            }
            let pts: Vec<Vector3<f64>> = pad.iter().map(|p| Vector3::from(*p)).collect();
            let mean = pts.iter().sum::<Vector3<f64>>() / pts.len() as f64;
            let flat: Vec<[f64; 2]> =
                pts.iter().map(|p| [(p - mean).dot(&e1), (p - mean).dot(&e2)]).collect();
            let q = [(t - mean).dot(&e1), (t - mean).dot(&e2)];
            let along = (t - mean).dot(&n);
            best[k] = polygon_distance(&convex_hull(flat), q).hypot(along);
        }
        best
    }
}

/// The convex hull of points in a plane, counter-clockwise (Andrew's monotone chain).
fn convex_hull(mut p: Vec<[f64; 2]>) -> Vec<[f64; 2]> {
    p.sort_by(|a, b| a.partial_cmp(b).unwrap_or(std::cmp::Ordering::Equal));
    p.dedup_by(|a, b| (a[0] - b[0]).abs() < 1e-9 && (a[1] - b[1]).abs() < 1e-9);
    if p.len() < 3 {
        return p;
    }
    let cross = |o: [f64; 2], a: [f64; 2], b: [f64; 2]| {
        (a[0] - o[0]) * (b[1] - o[1]) - (a[1] - o[1]) * (b[0] - o[0])
    };
    let mut hull: Vec<[f64; 2]> = Vec::with_capacity(2 * p.len());
    for pass in 0..2 {
        let start = hull.len();
        let points: Box<dyn Iterator<Item = &[f64; 2]>> =
            if pass == 0 { Box::new(p.iter()) } else { Box::new(p.iter().rev()) };
        for &x in points {
            while hull.len() >= start + 2
                && cross(hull[hull.len() - 2], hull[hull.len() - 1], x) <= 0.0
            {
                hull.pop();
            }
            hull.push(x);
        }
        hull.pop();
    }
    hull
}

/// Distance from `q` to a convex polygon (counter-clockwise; 0 inside), a segment or a point.
fn polygon_distance(poly: &[[f64; 2]], q: [f64; 2]) -> f64 {
    let seg = |a: [f64; 2], b: [f64; 2]| {
        let (dx, dy) = (b[0] - a[0], b[1] - a[1]);
        let len2 = dx * dx + dy * dy;
        let s = if len2 > 0.0 {
            (((q[0] - a[0]) * dx + (q[1] - a[1]) * dy) / len2).clamp(0.0, 1.0)
        } else {
            0.0
        };
        (q[0] - a[0] - s * dx).hypot(q[1] - a[1] - s * dy)
    };
    let n = poly.len();
    if n == 1 {
        return seg(poly[0], poly[0]);
    }
    let inside = n >= 3
        && (0..n).all(|i| {
            let (a, b) = (poly[i], poly[(i + 1) % n]);
            (b[0] - a[0]) * (q[1] - a[1]) - (b[1] - a[1]) * (q[0] - a[0]) >= 0.0
        });
    if inside {
        0.0
    } else {
        (0..n).map(|i| seg(poly[i], poly[(i + 1) % n])).fold(f64::INFINITY, f64::min)
    }
}

#[cfg(test)]
mod tests {
    use super::GraspOutcome;

    /// A pad closed on a fixed 6 cm cylinder (axis along the pads' width) sinks by what its
    /// springs predict: a bed of cells of stiffness k, each pressed by the cylinder's depth
    /// at its nearest edge to the axis (d0 less the circle's sag R − √(R² − s²) there), carries
    /// the finger's force, F = Σ k·max(0, d0 − sag). Solved for d0 by hand's bisection from the
    /// actuator's force, against the cells' joint positions MuJoCo settled to.
    #[test]
    fn a_compliant_pad_conforms_to_a_cylinder_by_the_depth_its_stiffness_predicts() {
        use super::*;
        use crate::gripper::{body_mjcf, extra_mjcf};
        let r = 0.03;
        let p = PARK;
        let xml = format!(
            "<mujoco><option timestep=\"0.002\" integrator=\"implicitfast\" cone=\"elliptic\" impratio=\"2\"/>\
             <default><geom solref=\"0.004 1\" solimp=\"0.95 0.99 0.001\"/></default><worldbody>{}\
             <geom type=\"cylinder\" size=\"{r} 0.02\" pos=\"{} {} {}\" zaxis=\"0 1 0\" contype=\"1\" conaffinity=\"3\"/>\
             </worldbody>{}</mujoco>",
            body_mjcf(Hand::Compliant),
            p[0],
            p[1],
            p[2],
            extra_mjcf(Hand::Compliant)
        );
        let model =
            std::sync::Arc::new(MjModel::from_xml_string(&xml).expect("the pad test's model"));
        let h = HandIds::find(&model, Hand::Compliant).unwrap();
        let mut data = MjData::new(model.clone());
        for k in 0..2 {
            data.qpos_mut()[h.finger_qpos[k]] = STROKE;
            data.ctrl_mut()[h.actuators[k]] = CLOSE_CMD;
        }
        for _ in 0..1000 {
            data.step();
        }
        let (cell, k) = pad_cell();
        let centres = pad_cell_centres();
        let sag = |z: f64| {
            let s = (z.abs() - cell[2]).max(0.0);
            r - (r * r - s * s).sqrt()
        };
        for pad in 0..2 {
            let force = data.actuator_force()[h.actuators[pad]].abs();
            let carried =
                |d0: f64| centres.iter().map(|c| k * (d0 - sag(c[1])).max(0.0)).sum::<f64>();
            let (mut lo, mut hi) = (0.0, CELL_TRAVEL_M);
            for _ in 0..60 {
                let mid = (lo + hi) / 2.0;
                if carried(mid) < force { lo = mid } else { hi = mid }
            }
            let d0 = lo;
            for (c, [_, z]) in centres.iter().enumerate() {
                let expected = (d0 - sag(*z)).max(0.0);
                let measured = data.qpos()[h.cell_qpos[pad][c]];
                assert!(
                    (measured - expected).abs() < 0.15 * d0,
                    "pad {pad} cell {c} (z {:.1} mm): sank {:.3} mm, its stiffness predicts {:.3} mm (force {force:.1} N, d0 {:.3} mm)",
                    z * 1e3,
                    measured * 1e3,
                    expected * 1e3,
                    d0 * 1e3
                );
            }
            // the curvature must show: some cells pressed less than d0, some not at all
            let partly = centres.iter().filter(|c| sag(c[1]) > 0.0 && sag(c[1]) < d0).count();
            let untouched = centres.iter().filter(|c| sag(c[1]) >= d0).count();
            assert!(
                d0 > 0.0005 && partly > 0 && untouched > 0,
                "d0 {d0:.4} m, {partly} cells partly pressed, {untouched} untouched: the test shows no conforming"
            );
        }
    }

    /// A WSG 50 grips with its set force whatever the part's width: the compliant hand's fingers,
    /// closed as `close_fingers` closes them on fixed boxes 1.5, 3 and 8 cm wide, each push with
    /// the force limit (within 2 %). Before grasp v17 the command stopped at CLOSE_CMD and a
    /// finger pushed with KP × (q − CLOSE_CMD): about 30 and 36 N on the 1.5 and 3 cm boxes (the
    /// limit only on parts wider than 4 cm).
    #[test]
    fn the_compliant_grip_pushes_with_the_force_limit_at_any_width() {
        use super::*;
        use crate::gripper::{body_mjcf, extra_mjcf};
        for width in [0.015f64, 0.03, 0.08] {
            let p = PARK;
            let xml = format!(
                "<mujoco><option timestep=\"0.002\" integrator=\"implicitfast\" cone=\"elliptic\" impratio=\"2\"/>\
                 <default><geom solref=\"0.004 1\" solimp=\"0.95 0.99 0.001\"/></default><worldbody>{}\
                 <geom type=\"box\" size=\"{} 0.01 0.01\" pos=\"{} {} {}\" contype=\"1\" conaffinity=\"3\"/>\
                 </worldbody>{}</mujoco>",
                body_mjcf(Hand::Compliant),
                width / 2.0,
                p[0],
                p[1],
                p[2],
                extra_mjcf(Hand::Compliant)
            );
            let model =
                std::sync::Arc::new(MjModel::from_xml_string(&xml).expect("the grip test's model"));
            let h = HandIds::find(&model, Hand::Compliant).unwrap();
            let mut data = MjData::new(model.clone());
            let open = (width / 2.0 + 0.01).min(STROKE);
            for k in 0..2 {
                data.qpos_mut()[h.finger_qpos[k]] = open;
                data.ctrl_mut()[h.actuators[k]] = open;
            }
            // close_fingers' schedule: the command ramps at CLOSE_SPEED to CLOSE_CMD, then grips
            let dt = model.opt().timestep;
            let ramp = ((open - CLOSE_CMD) / CLOSE_SPEED / dt).ceil() as usize;
            for i in 1..=ramp {
                for k in 0..2 {
                    data.ctrl_mut()[h.actuators[k]] =
                        open - (open - CLOSE_CMD) * i as f64 / ramp as f64;
                }
                data.step();
            }
            for k in 0..2 {
                data.ctrl_mut()[h.actuators[k]] = GRIP_CMD;
            }
            for _ in 0..(SQUEEZE_S / dt) as usize {
                data.step();
            }
            for k in 0..2 {
                let force = data.actuator_force()[h.actuators[k]].abs();
                assert!(
                    (force - FORCE_LIMIT_N).abs() < 0.02 * FORCE_LIMIT_N,
                    "box {:.0} mm wide, finger {k}: pushes {force:.1} N, the limit is {FORCE_LIMIT_N} N",
                    width * 1e3
                );
            }
        }
    }

    #[test]
    fn a_pressed_face_counts_its_middle_and_a_point_contact_its_point() {
        // a pad pressing the face x = 0 with contacts at the corners of a 4 × 6 cm patch
        let face = GraspOutcome {
            pad_contacts: [
                vec![
                    [0.0, -0.02, -0.03],
                    [0.0, 0.02, -0.03],
                    [0.0, 0.02, 0.03],
                    [0.0, -0.02, 0.03],
                ],
                vec![],
            ],
            closing_axis: [1.0, 0.0, 0.0],
            ..Default::default()
        };
        assert_eq!(
            face.distance_to_patch(&[0.0, 0.0, 0.0]),
            0.0,
            "the face's centre is under the pad"
        );
        assert!(
            (face.distance_to_patch(&[0.0, 0.05, 0.0]) - 0.03).abs() < 1e-12,
            "3 cm beyond the patch's edge"
        );
        assert!(
            (face.distance_to_patch(&[0.01, 0.0, 0.0]) - 0.01).abs() < 1e-12,
            "1 cm in front of the face"
        );
        // one contact point: the plain distance (3-4-5)
        let point = GraspOutcome {
            pad_contacts: [vec![], vec![[0.0, 0.0, 0.0]]],
            closing_axis: [0.0, 0.0, 1.0],
            ..Default::default()
        };
        assert!((point.distance_to_patch(&[0.03, 0.04, 0.0]) - 0.05).abs() < 1e-12);
        assert_eq!(GraspOutcome::default().distance_to_patch(&[0.0; 3]), f64::INFINITY);
    }
}

/// Positions, velocities, controls and mocap poses: enough to put a world back as it was
/// (e.g. the settled scene before each method's grasp); with the solver's warm start,
/// activations and time, to put it back exactly ([`World::restore_exactly`]).
#[derive(Clone, Debug)]
pub struct WorldState {
    qpos: Vec<f64>,
    qvel: Vec<f64>,
    ctrl: Vec<f64>,
    mocap: Vec<([f64; 3], [f64; 4])>,
    warmstart: Vec<f64>,
    act: Vec<f64>,
    time: f64,
}

impl World {
    pub fn state(&self) -> WorldState {
        let d = &self.data;
        WorldState {
            qpos: d.qpos().to_vec(),
            qvel: d.qvel().to_vec(),
            ctrl: d.ctrl().to_vec(),
            mocap: d.mocap_pos().iter().zip(d.mocap_quat()).map(|(p, q)| (*p, *q)).collect(),
            warmstart: d.qacc_warmstart().to_vec(),
            act: d.act().to_vec(),
            time: d.time(),
        }
    }

    pub fn restore(&mut self, s: &WorldState) {
        self.data.qpos_mut().copy_from_slice(&s.qpos);
        self.data.qvel_mut().copy_from_slice(&s.qvel);
        self.data.ctrl_mut().copy_from_slice(&s.ctrl);
        for (k, (p, q)) in s.mocap.iter().enumerate() {
            self.data.mocap_pos_mut()[k] = *p;
            self.data.mocap_quat_mut()[k] = *q;
        }
        self.data.forward();
    }

    /// [`World::restore`], and the solver's warm start, the activations and the time, which a
    /// grasp changes and `restore` leaves as they are (applied forces and plugin state, which
    /// no grasp here sets, are not saved): the grasp trials use it so one method's grasp leaves
    /// no trace in the next's physics (their test asks the baselines' rows to the bit);
    /// `rearrange` keeps [`World::restore`], whose scenes collect pins.
    pub fn restore_exactly(&mut self, s: &WorldState) {
        self.data.act_mut().copy_from_slice(&s.act);
        self.data.set_time(s.time);
        self.restore(s);
        self.data.qacc_warmstart_mut().copy_from_slice(&s.warmstart);
    }

    fn hand(&self) -> &HandIds {
        self.hand.as_ref().expect("a grasp world (World::with_objects_and_hand)")
    }

    /// Sets the target the wrist is welded to (the wrist follows under physics).
    fn set_hand_pose(&mut self, tcp: &Isometry3<f64>) {
        let h = self.hand().clone();
        let (t, r) = (tcp.translation.vector, tcp.rotation);
        self.data.mocap_pos_mut()[h.mocap] = [t.x, t.y, t.z];
        self.data.mocap_quat_mut()[h.mocap] = [r.w, r.i, r.j, r.k];
    }

    /// Puts target and wrist at `tcp`, at rest, without simulating.
    fn teleport_hand(&mut self, tcp: &Isometry3<f64>) {
        let h = self.hand().clone();
        self.set_hand_pose(tcp);
        let (t, r) = (tcp.translation.vector, tcp.rotation);
        self.data.qpos_mut()[h.free_qpos..h.free_qpos + 7]
            .copy_from_slice(&[t.x, t.y, t.z, r.w, r.i, r.j, r.k]);
        self.data.qvel_mut()[h.free_dof..h.free_dof + 6].fill(0.0);
    }

    fn set_fingers(&mut self, cmd: f64) {
        let h = self.hand().clone();
        for a in h.actuators {
            self.data.ctrl_mut()[a] = cmd;
        }
    }

    /// Closes the fingers from `open` (each) where the hand is: the servos' command ramps down
    /// at [`CLOSE_SPEED`], so the pads meet the object at that speed rather than slam into it
    /// (a step command drove them at 3 m/s, which shoved a 350 g shoe 2–20 cm across the table
    /// before the second pad arrived: docs/grasping.md), then grips: the command steps to
    /// [`GRIP_CMD`], so each finger pushes with the force limit however wide the part (a WSG 50's
    /// grip at its set force), and settles [`SQUEEZE_S`].
    fn close_fingers(&mut self, open: f64) {
        let dt = self.model().opt().timestep;
        let pose = self.hand_target();
        let ramp = ((open - CLOSE_CMD) / CLOSE_SPEED / dt).ceil().max(1.0) as usize;
        for i in 1..=ramp {
            self.set_fingers(open - (open - CLOSE_CMD) * i as f64 / ramp as f64);
            self.set_hand_pose(&pose);
            self.hold_robot();
            self.data.step();
        }
        self.set_fingers(GRIP_CMD);
        self.move_hand(&pose, &pose, SQUEEZE_S);
    }

    /// Steps `seconds` of physics while the TCP moves in a straight line from `from` to `to`.
    fn move_hand(&mut self, from: &Isometry3<f64>, to: &Isometry3<f64>, seconds: f64) {
        let dt = self.model().opt().timestep;
        let n = (seconds / dt).ceil().max(1.0) as usize;
        for i in 1..=n {
            let s = i as f64 / n as f64;
            let p = from.translation.vector.lerp(&to.translation.vector, s);
            let r = from.rotation.slerp(&to.rotation, s);
            self.set_hand_pose(&Isometry3::from_parts(Translation3::from(p), r));
            self.hold_robot();
            self.data.step();
        }
    }

    /// Pad contacts with object `object` (id from 1): per pad, the contact points and the
    /// links touched.
    fn pad_contacts(&mut self, object: u16) -> [Vec<([f64; 3], u16)>; 2] {
        let h = self.hand().clone();
        self.data.fwd_position();
        let model = self.data.model();
        let gb = model.geom_bodyid();
        let mut out: [Vec<([f64; 3], u16)>; 2] = [Vec::new(), Vec::new()];
        for c in self.data.contact() {
            let (g0, g1) = (c.geom[0] as usize, c.geom[1] as usize);
            for (pad, other) in [(g0, g1), (g1, g0)] {
                if let Some(k) = h.pads.iter().position(|p| p.contains(&pad)) {
                    let b = gb[other] as usize;
                    if self.body_object[b] == object && c.dist < 0.002 {
                        out[k].push((c.pos, self.body_link[b]));
                    }
                }
            }
        }
        out
    }

    fn link_height(&self, link: u16) -> f64 {
        self.link_position(link).z
    }

    fn link_position(&self, link: u16) -> Vector3<f64> {
        let l = &self.links[link as usize - 1];
        iso_from(&self.data.xpos()[l.body], &self.data.xmat()[l.body]).translation.vector
    }

    /// The origins of object `object`'s links, in link order.
    fn object_link_positions(&self, object: u16) -> Vec<Vector3<f64>> {
        self.links
            .iter()
            .filter(|l| l.object == object)
            .map(|l| l.link)
            .collect::<Vec<_>>()
            .into_iter()
            .map(|k| self.link_position(k))
            .collect()
    }

    /// The hand's pose now (its free body, which follows the target).
    fn hand_pose(&self) -> Isometry3<f64> {
        let q = &self.data.qpos()[self.hand().free_qpos..self.hand().free_qpos + 7];
        Isometry3::from_parts(
            Translation3::new(q[0], q[1], q[2]),
            nalgebra::UnitQuaternion::from_quaternion(nalgebra::Quaternion::new(
                q[3], q[4], q[5], q[6],
            )),
        )
    }

    /// Executes a grasp on object `object` (id from 1): the TCP starts [`APPROACH_M`] back
    /// along its approach axis with the pads `opening_m` apart, moves in to `tcp`, closes with
    /// the force limit, lifts [`LIFT_M`] straight up and holds [`HOLD_S`].
    pub fn execute_grasp(
        &mut self,
        tcp: &Isometry3<f64>,
        opening_m: f64,
        object: u16,
    ) -> GraspOutcome {
        let h = self.hand().clone();
        let open = (opening_m / 2.0).clamp(0.0, STROKE);
        let pre = tcp * Translation3::new(0.0, 0.0, -APPROACH_M);
        self.teleport_hand(&pre);
        for k in 0..2 {
            self.data.qpos_mut()[h.finger_qpos[k]] = open;
            self.data.qvel_mut()[h.finger_dof[k]] = 0.0;
        }
        self.set_fingers(open);
        self.data.forward();
        let shift = |a: &[Vector3<f64>], b: &[Vector3<f64>]| {
            a.iter().zip(b).map(|(p, q)| (p - q).norm()).fold(0.0, f64::max)
        };
        let start = self.object_link_positions(object);
        self.move_hand(&pre, &pre, 0.05);
        self.move_hand(&pre, tcp, 0.4);
        let arrived = self.object_link_positions(object);
        if h.kind == Hand::Compliant {
            self.close_fingers(open);
        } else {
            self.set_fingers(CLOSE_CMD);
            self.move_hand(tcp, tcp, 0.6);
        }
        let closed = self.pad_contacts(object);
        let closed_at = self.object_link_positions(object);
        let mut out = GraspOutcome {
            pad_contacts: std::array::from_fn(|k| closed[k].iter().map(|(p, _)| *p).collect()),
            closing_axis: (tcp.rotation * Vector3::x()).into(),
            pinched: closed.iter().all(|c| !c.is_empty()),
            closed_width_m: self.data.qpos()[h.finger_qpos[0]] + self.data.qpos()[h.finger_qpos[1]],
            approach_shift_m: shift(&start, &arrived),
            close_shift_m: shift(&arrived, &closed_at),
            ..Default::default()
        };
        let Some(&(_, link)) = closed.iter().flatten().next() else { return out };
        let z0 = self.link_height(link);
        let in_hand = self.hand_pose().inverse() * nalgebra::Point3::from(self.link_position(link));
        let up = Translation3::new(0.0, 0.0, LIFT_M) * tcp;
        // the noslip pass only once closed: while closing, an object turns into the pads' line
        let mut lifting = MjModel::clone(self.data.model());
        lifting.opt_mut().noslip_iterations = NOSLIP_ITERATIONS;
        let plain = self.data.swap_model(std::sync::Arc::new(lifting));
        self.move_hand(tcp, &up, 0.5);
        self.move_hand(&up, &up, HOLD_S);
        self.data.swap_model(plain);
        out.rise_m = self.link_height(link) - z0;
        out.lift_slip_m = (self.hand_pose().inverse()
            * nalgebra::Point3::from(self.link_position(link))
            - in_hand)
            .norm();
        let after = self.pad_contacts(object);
        out.held = out.pinched && after.iter().all(|c| !c.is_empty()) && out.rise_m >= 0.8 * LIFT_M;
        out
    }

    /// Carries whatever the hand holds from where it is to `tcp` in a straight line over
    /// `seconds` (with the noslip pass, as in a grasp's lift).
    pub fn carry_hand(&mut self, tcp: &Isometry3<f64>, seconds: f64) {
        let from = self.hand_target();
        let mut carrying = MjModel::clone(self.data.model());
        carrying.opt_mut().noslip_iterations = NOSLIP_ITERATIONS;
        let plain = self.data.swap_model(std::sync::Arc::new(carrying));
        self.move_hand(&from, tcp, seconds);
        self.data.swap_model(plain);
    }

    /// The pose the wrist is driven to (where the hand is, once it has followed).
    pub fn hand_target(&self) -> Isometry3<f64> {
        let m = self.hand().mocap;
        let (p, q) = (self.data.mocap_pos()[m], self.data.mocap_quat()[m]);
        Isometry3::from_parts(
            Translation3::new(p[0], p[1], p[2]),
            nalgebra::UnitQuaternion::from_quaternion(nalgebra::Quaternion::new(
                q[0], q[1], q[2], q[3],
            )),
        )
    }

    /// Opens the fingers where the hand is and simulates `seconds` (the object falls free).
    pub fn release_hand(&mut self, seconds: f64) {
        let pose = self.hand_target();
        self.set_fingers(STROKE);
        self.move_hand(&pose, &pose, seconds);
    }

    /// Sends the hand back to [`PARK`] with open fingers, objects at rest where they are.
    pub fn park_hand(&mut self) {
        let park = Isometry3::from_parts(
            Translation3::from(Vector3::from(PARK)),
            nalgebra::UnitQuaternion::identity(),
        );
        self.teleport_hand(&park);
        self.set_fingers(STROKE);
        self.data.forward();
    }
}
