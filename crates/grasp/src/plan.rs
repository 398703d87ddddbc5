//! Geometric grasp planning on the fused cloud (Appendix C): sample grasps centred on the
//! target point, prune those in collision, score antipodality, keep the best.

use crate::cloud::PointCloud;
use nalgebra::{Isometry3, Matrix3, Point3, Rotation3, Translation3, UnitQuaternion, Vector3};
use rand::Rng;
use serde::Serialize;

/// A parallel gripper's shape, in its hand frame (origin midway between the pads' centres, z
/// the approach, x the closing axis; pad inner faces at x = ±opening/2).
#[derive(Clone, Copy, Debug)]
pub struct Gripper {
    /// Pad half sizes: thickness (x), width (y), length (z).
    pub pad_half: [f64; 3],
    /// Palm half sizes; the palm sits behind the pads (z < −pad_half.z).
    pub palm_half: [f64; 3],
    /// Largest opening per finger (metres).
    pub stroke: f64,
    /// How far back along the approach the straight-line approach starts (metres).
    pub approach_m: f64,
}

/// How grasps are sampled and scored.
#[derive(Clone, Copy, Debug)]
pub struct PlanParams {
    /// Candidate grasps sampled about the target.
    pub samples: usize,
    /// Largest angle between the approach and straight down (degrees).
    pub cone_deg: f64,
    /// The table plane's height (world z, metres; the robot knows its table): points within
    /// [`TABLE_BAND_M`] of it are table, never grasped, and no part of the gripper may go below it.
    pub table_z: f64,
    /// Clearance kept between the gripper and any point (metres).
    pub clearance_m: f64,
    /// Opening beyond the clearance on each side, as far as the stroke allows, so the pads come
    /// down clear of a rounded part whose widest point the views see at a graze (metres; swept
    /// like the rest).
    pub opening_margin_m: f64,
    /// Score lost per 2 cm between the target and the nearer predicted contact.
    pub target_weight: f64,
    /// Score lost at the widest opening (in proportion below it): of the pinches that reach the
    /// target, the narrowest holds one part; a pad on the caterpillar's tip and the other two or
    /// three segments along squeezes a chain that buckles out of the pads or folds into a pinch
    /// of the end segment's sides (docs/grasping.md).
    pub opening_weight: f64,
    /// Fewest cloud points between the pads.
    pub min_points: usize,
    /// Least antipodality of a grasp worth executing (a diagonal pinch of a box slips).
    pub min_antipodal: f64,
    /// How deep the pads' first contact reaches into what lies between them (metres): the
    /// points within this of each side's extreme are what a pad touches, whose normals make the
    /// antipodality and whose nearest point the predicted contact. 3 mm (grasp v19; 5 mm
    /// before): the rubber gives about 1 mm a side at the grip's force, the cloud's cells are
    /// 4 mm, and a deeper band reads a small round part's flanks as what the pad presses (a
    /// perfect pinch of a ball of radius r scores 1 − band / 2r: the caterpillar's 6 mm ear
    /// ball 0.58 at 5 mm, so near the least antipodality that the cloud's noise fails most
    /// pinches of it, 0.75 at 3 mm; docs/grasping.md).
    pub contact_band_m: f64,
    /// Least alignment, on each side apart, of the touched points' normals with the closing
    /// axis (the cosine of the angle between them): a pad that meets a rounded end with its edge
    /// pushes along a slanted normal and squeezes it out of the pinch when the slant passes
    /// the friction angle (45° for the pads' μ = 1). 0: not checked.
    pub min_side_alignment: f64,
    /// Largest offset of the target from the pads' centre line across their width, as a
    /// fraction of the half width: 0 centres the pads' width on the target.
    pub width_offset: f64,
    /// Score lost per radian of the approach's tilt from straight down: a steep approach
    /// lays the pads' length along a part's height, so the contact is tall and holds the
    /// torque of what hangs from it.
    pub tilt_weight: f64,
    /// Where a point lies in the palm's way at the grasp (a rim the pads reach down over, into
    /// an opening or behind a wall), hold the hand back along the approach, once, till the palm
    /// clears it, as long as the target stays between the pads. Off by default: on the
    /// caterpillar it lets the pads pinch a segment's top, which squeezes out (docs/grasping.md,
    /// grasp v18).
    pub palm_hold_back: bool,
    /// What lies between the pads no thicker than this (metres) is a wall: where one pad
    /// meets only its top, the face it will press is the seen face's other side (a shoe's
    /// heel counter seen from behind; the robot's views are all on one side). 0 (the default):
    /// never.
    pub thin_wall_m: f64,
}

impl Default for PlanParams {
    fn default() -> Self {
        PlanParams {
            samples: 2000,
            cone_deg: 60.0,
            table_z: 0.0,
            clearance_m: 0.002,
            opening_margin_m: 0.0,
            target_weight: 0.25,
            opening_weight: 0.2,
            min_points: 6,
            min_antipodal: 0.5,
            contact_band_m: 0.003,
            min_side_alignment: 0.0,
            width_offset: 0.0,
            tilt_weight: 0.0,
            palm_hold_back: false,
            thin_wall_m: 0.0,
        }
    }
}

/// The thickest wall [`PlanParams::thin_wall_m`] is set to where the planner reaches over rims
/// (the grasp stage's `reach_over_rims`): a shoe's counter is 5 mm, its quarters with the lining
/// under 1 cm.
pub const RIM_WALL_M: f64 = 0.01;

/// A side whose touched points face its pad less than this on average (the mean cosine) sees
/// none of the face it will press: what it meets faces up or away ([`PlanParams::thin_wall_m`]).
const UNSEEN_FACE_ALIGNMENT: f64 = 0.25;

/// Cloud points this close above the table plane are the table's (metres): a voxel and the
/// sensor's noise.
pub const TABLE_BAND_M: f64 = 0.004;

/// Whether a cloud point is the table's (within [`TABLE_BAND_M`] of the plane `table_z`).
pub fn on_table(p: &Point3<f64>, table_z: f64) -> bool {
    p.z < table_z + TABLE_BAND_M
}

/// The chosen grasp.
#[derive(Clone, Debug, Serialize)]
pub struct Grasp {
    /// Hand frame in the world at the closing pose.
    #[serde(skip)]
    pub tcp: Isometry3<f64>,
    /// Pad-to-pad opening for the approach (metres).
    pub opening_m: f64,
    /// Antipodality − target_weight × (contact distance / 2 cm) − opening_weight × (opening /
    /// the widest).
    pub score: f64,
    /// 1: both contact patches face the pads squarely (mean over the two patches of the
    /// normals' component along the closing axis).
    pub antipodal: f64,
    /// Distance from the target to the nearer predicted contact (metres).
    pub contact_distance_m: f64,
    /// Candidates that passed the collision and content checks.
    pub feasible: usize,
}

/// The corners of both pads at `open` and of the palm, in the hand frame.
fn box_corners(pad: [f64; 3], open: f64, palm: [f64; 3]) -> impl Iterator<Item = Point3<f64>> {
    [(pad, open + pad[0], 0.0), (palm, 0.0, -pad[2] - palm[2])].into_iter().flat_map(
        move |(half, cx, cz)| {
            (0..8).flat_map(move |c| {
                let sx = if c & 1 == 0 { -1.0 } else { 1.0 };
                let sy = if c & 2 == 0 { -1.0 } else { 1.0 };
                let sz = if c & 4 == 0 { -1.0 } else { 1.0 };
                [-1.0, 1.0].map(|side| {
                    Point3::new(side * cx + sx * half[0], sy * half[1], cz + sz * half[2])
                })
            })
        },
    )
}

/// The hand frame with approach `a` and closing axis `x` (both unit, orthogonal) at `p`.
fn hand_frame(p: &Point3<f64>, a: &Vector3<f64>, x: &Vector3<f64>) -> Isometry3<f64> {
    let y = a.cross(x);
    let r = Rotation3::from_matrix_unchecked(Matrix3::from_columns(&[*x, y, *a]));
    Isometry3::from_parts(Translation3::from(p.coords), UnitQuaternion::from_rotation_matrix(&r))
}

/// The best collision-free grasp of `cloud` centred on `target`, or None when every sampled
/// candidate collides, is too wide for the stroke, holds too few points or is not antipodal
/// enough.
pub fn plan_grasp(
    cloud: &PointCloud,
    target: &Point3<f64>,
    gripper: &Gripper,
    params: &PlanParams,
    rng: &mut impl Rng,
) -> Option<Grasp> {
    let reach = gripper.approach_m
        + 2.0 * gripper.palm_half[2]
        + 2.0 * gripper.pad_half[2]
        + gripper.palm_half[0]
        + 0.02;
    // the table is a known plane, checked exactly below; its points are left out
    let near: Vec<usize> = (0..cloud.points.len())
        .filter(|&i| {
            !on_table(&cloud.points[i], params.table_z) && (cloud.points[i] - target).norm() < reach
        })
        .collect();
    let hand = Hand { gripper, params };
    let mut best: Option<Grasp> = None;
    let mut feasible = 0;
    let mut local = Vec::with_capacity(near.len());
    for _ in 0..params.samples {
        let candidate = Candidate::sample(target, gripper, params, rng);
        let Some((tcp, open)) = hand.fit(cloud, &near, target, &candidate, &mut local) else {
            continue;
        };
        if hand.approach_hits(&local, open) {
            continue;
        }
        feasible += 1;
        let Some((antipodal, contact_distance_m)) =
            hand.contacts(cloud, &near, &local, &tcp, target)
        else {
            continue;
        };
        let score = antipodal
            - params.target_weight * contact_distance_m / 0.02
            - params.opening_weight * open / gripper.stroke
            - params.tilt_weight * candidate.tilt;
        if best.as_ref().is_none_or(|b| score > b.score) {
            best = Some(Grasp {
                tcp,
                opening_m: 2.0 * open,
                score,
                antipodal,
                contact_distance_m,
                feasible: 0,
            });
        }
    }
    best.map(|g| Grasp { feasible, ..g })
}

/// A sampled candidate: the approach `a`, the closing axis `x`, the approach's tilt from
/// straight down (and its cosine), and the hand frame's first placement about the target.
struct Candidate {
    a: Vector3<f64>,
    x: Vector3<f64>,
    tilt: f64,
    cos_tilt: f64,
    tcp: Isometry3<f64>,
}

impl Candidate {
    /// Draws, in this order, the tilt, the azimuth, the closing axis, the depth along the pads
    /// and the offset across their width.
    fn sample(
        target: &Point3<f64>,
        gripper: &Gripper,
        params: &PlanParams,
        rng: &mut impl Rng,
    ) -> Candidate {
        let pad = gripper.pad_half;
        // approach: tilt from straight down uniform in angle (denser near vertical than area-
        // uniform: steep approaches clear the palm most often), azimuth and closing axis uniform
        let tilt = rng.random_range(0.0..=params.cone_deg.to_radians());
        let (sz, cz) = tilt.sin_cos();
        let phi = rng.random_range(0.0..std::f64::consts::TAU);
        let a = Vector3::new(sz * phi.cos(), sz * phi.sin(), -cz);
        let helper = if a.x.abs() < 0.9 { Vector3::x() } else { Vector3::y() };
        let e1 = a.cross(&helper).normalize();
        let e2 = a.cross(&e1);
        let psi = rng.random_range(0.0..std::f64::consts::PI);
        let x = e1 * psi.cos() + e2 * psi.sin();
        // the target between the pads, within their middle half along the approach
        let depth = rng.random_range(-0.5..0.5) * pad[2];
        let across = if params.width_offset > 0.0 {
            rng.random_range(-params.width_offset..params.width_offset) * pad[1]
        } else {
            0.0
        };
        let tcp = hand_frame(&(target + a * depth + a.cross(&x) * across), &a, &x);
        Candidate { a, x, tilt, cos_tilt: cz, tcp }
    }
}

/// The gripper with the planner's margins: what lies between its pads, what it sweeps.
struct Hand<'a> {
    gripper: &'a Gripper,
    params: &'a PlanParams,
}

impl Hand<'_> {
    /// Between the pads at the grasp (hand frame).
    fn between(&self, q: &Point3<f64>) -> bool {
        let pad = self.gripper.pad_half;
        q.y.abs() <= pad[1] && q.z.abs() <= pad[2] && q.x.abs() <= self.gripper.stroke
    }

    /// The approach's far end along z (hand frame): where the pads' tips start.
    fn z_back(&self) -> f64 {
        -self.gripper.pad_half[2] - self.gripper.approach_m
    }

    /// In the column the pads sweep through on the approach, whose widest point decides the
    /// opening (the cloud is a surface seen from one side: a face's sliver between the pads
    /// says nothing of the object behind it, the column does).
    fn in_column(&self, q: &Point3<f64>) -> bool {
        let (pad, m) = (self.gripper.pad_half, self.params.clearance_m);
        q.y.abs() <= pad[1] + m
            && q.z <= pad[2] + m
            && q.z >= self.z_back() - m
            && q.x.abs() <= self.gripper.stroke
    }

    /// The candidate's pads re-centred (twice) on what lies between them along the closing
    /// axis, so a target on an edge is pinched with the part it belongs to, opened to what the
    /// column needs plus the margin, and held back along the approach once where the
    /// fingertips would reach below the table: the hand frame and half the opening, or None
    /// when too few points lie between the pads, the stroke is too short or the target leaves
    /// the pads' length. `local` is left holding the near points in the returned frame.
    fn fit(
        &self,
        cloud: &PointCloud,
        near: &[usize],
        target: &Point3<f64>,
        c: &Candidate,
        local: &mut Vec<Point3<f64>>,
    ) -> Option<(Isometry3<f64>, f64)> {
        let (g, params) = (self.gripper, self.params);
        let (pad, palm, m) = (g.pad_half, g.palm_half, params.clearance_m);
        let mut tcp = c.tcp;
        // a palm that would strike what the pads reach over (a rim) holds the hand back first,
        // so the pads are fitted to what lies between them at the depth they can reach
        if params.palm_hold_back {
            let inv = tcp.inverse();
            local.clear();
            local.extend(near.iter().map(|&i| inv * cloud.points[i]));
            let back = self.palm_depth(local);
            if back > 0.0 {
                tcp = tcp * Translation3::new(0.0, 0.0, -back - 0.001);
            }
        }
        for round in 0..2 {
            let (mut lo, mut hi, mut count) = (f64::INFINITY, f64::NEG_INFINITY, 0);
            for pass in 0..3 {
                let inv = tcp.inverse();
                local.clear();
                local.extend(near.iter().map(|&i| inv * cloud.points[i]));
                (lo, hi, count) = (f64::INFINITY, f64::NEG_INFINITY, 0);
                for q in local.iter() {
                    if self.in_column(q) {
                        lo = lo.min(q.x);
                        hi = hi.max(q.x);
                    }
                    count += self.between(q) as usize;
                }
                let shift = (lo + hi) / 2.0;
                if count == 0 || pass == 2 || shift.abs() < 0.001 {
                    break;
                }
                tcp = hand_frame(&(tcp * Point3::new(shift, 0.0, 0.0)), &c.a, &c.x);
            }
            let open = (-lo).max(hi) + m;
            if count < params.min_points
                || open > g.stroke
                || (tcp.inverse() * target).z.abs() > 0.8 * pad[2]
            {
                return None;
            }
            // the margin as far as the stroke allows: a part that barely fits is still pinched
            let open = (open + params.opening_margin_m).min(g.stroke);
            // the table: pads and palm at the grasp (the approach's lowest pose) keep clear of
            // it; fingertips that would reach below it are held back along the approach once
            let low =
                box_corners(pad, open, palm).map(|c| (tcp * c).z).fold(f64::INFINITY, f64::min);
            let table_back = if low >= params.table_z + m {
                0.0
            } else {
                (params.table_z + m - low) / c.cos_tilt.max(0.1) + 0.001
            };
            if table_back == 0.0 {
                return Some((tcp, open));
            }
            if round == 1 {
                break;
            }
            tcp = tcp * Translation3::new(0.0, 0.0, -table_back);
        }
        None
    }

    /// How far the palm at the grasp reaches into what lies in its box (`local`, hand frame):
    /// 0 when clear, else how far back along the approach it must be held to clear it.
    fn palm_depth(&self, local: &[Point3<f64>]) -> f64 {
        let (pad, palm, m) =
            (self.gripper.pad_half, self.gripper.palm_half, self.params.clearance_m);
        let bottom = -pad[2] + m;
        local
            .iter()
            .filter(|q| {
                q.x.abs() <= palm[0] + m
                    && q.y.abs() <= palm[1] + m
                    && q.z <= bottom
                    && q.z >= bottom - 2.0 * palm[2] - 2.0 * m
            })
            .map(|q| bottom - q.z)
            .fold(0.0, f64::max)
    }

    /// Whether the swept volumes of the approach, pads and palm from approach_m back to the
    /// grasp at half-opening `open`, hold any near point (`local`, hand frame); the column's
    /// extreme points sit m inside the pads' faces.
    fn approach_hits(&self, local: &[Point3<f64>], open: f64) -> bool {
        let (pad, palm, m) =
            (self.gripper.pad_half, self.gripper.palm_half, self.params.clearance_m);
        let z_back = self.z_back();
        local.iter().any(|q| {
            let in_pads = q.x.abs() > open - m / 2.0
                && q.x.abs() <= open + 2.0 * pad[0] + m
                && q.y.abs() <= pad[1] + m
                && q.z >= z_back - m
                && q.z <= pad[2] + m;
            let in_palm = q.x.abs() <= palm[0] + m
                && q.y.abs() <= palm[1] + m
                && q.z >= z_back - 2.0 * palm[2] - m
                && q.z <= -pad[2] + m;
            in_pads || in_palm
        })
    }

    /// The contact patches, the points each pad meets first at the grasp, and how squarely
    /// they face it: the antipodality and the predicted contact's distance to the target, or
    /// None when not antipodal enough (in the mean or on either side).
    fn contacts(
        &self,
        cloud: &PointCloud,
        near: &[usize],
        local: &[Point3<f64>],
        tcp: &Isometry3<f64>,
        target: &Point3<f64>,
    ) -> Option<(f64, f64)> {
        let params = self.params;
        let inv = tcp.inverse();
        let (lo, hi) = local
            .iter()
            .filter(|q| self.between(q))
            .fold((f64::INFINITY, f64::NEG_INFINITY), |(l, h), q| (l.min(q.x), h.max(q.x)));
        let band = params.contact_band_m;
        let (mut ql, mut nl, mut cl) = (0.0, 0usize, Vector3::zeros());
        let (mut qr, mut nr, mut cr) = (0.0, 0usize, Vector3::zeros());
        for (q, &i) in local.iter().zip(near) {
            if !self.between(q) {
                continue;
            }
            let n = inv.rotation * cloud.normals[i];
            if q.x <= lo + band {
                ql += (-n.x).max(0.0);
                nl += 1;
                cl += cloud.points[i].coords;
            }
            if q.x >= hi - band {
                qr += n.x.max(0.0);
                nr += 1;
                cr += cloud.points[i].coords;
            }
        }
        // the mean of both sides: the far side is often seen at a graze or not at all, so its
        // normals are the noisier
        let (mut al, mut ar) = (ql / nl as f64, qr / nr as f64);
        // a wall thinner than `thin_wall_m` seen from one side and over its top: where one
        // pad meets only the top (nothing faces it) its face lies below the top, unseen, and
        // is the seen face's other side
        if params.thin_wall_m > 0.0 && hi - lo <= params.thin_wall_m {
            if al < UNSEEN_FACE_ALIGNMENT {
                al = ar;
            } else if ar < UNSEEN_FACE_ALIGNMENT {
                ar = al;
            }
        }
        let antipodal = (al + ar) / 2.0;
        if antipodal < params.min_antipodal || al.min(ar) < params.min_side_alignment {
            return None;
        }
        let (cl, cr) = (Point3::from(cl / nl as f64), Point3::from(cr / nr as f64));
        Some((antipodal, (cl - target).norm().min((cr - target).norm())))
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::SeedableRng;

    /// Three 1.8 cm balls in a row along x, 3 cm apart, resting on the table, as views from
    /// above see them (the surface above a fifth of their height, not inside a neighbour),
    /// sampled every 5°, with outward normals.
    fn chain_of_balls() -> (PointCloud, f64) {
        let r = 0.018;
        let centres: Vec<Point3<f64>> =
            (0..3).map(|k| Point3::new(0.03 * k as f64, 0.0, r)).collect();
        let mut cloud = PointCloud::default();
        for c in &centres {
            for i in 0..36 {
                for j in 0..72 {
                    let (theta, phi) =
                        ((i as f64 + 0.5) * 5f64.to_radians(), j as f64 * 5f64.to_radians());
                    let n =
                        Vector3::new(theta.sin() * phi.cos(), theta.sin() * phi.sin(), theta.cos());
                    let p = c + n * r;
                    if p.z < 0.2 * r || centres.iter().any(|o| o != c && (p - o).norm() < r) {
                        continue;
                    }
                    cloud.points.push(p);
                    cloud.normals.push(n);
                }
            }
        }
        (cloud, r)
    }

    /// The target at the first ball's outer pole: the pinch that reaches it narrowest is across
    /// that ball (its 3.6 cm and the clearance); one pad on the pole and the other beyond the
    /// second ball also reaches it, its predicted contact nearer the pole (here 0.2 cm against
    /// 0.7), so without the opening's weight it wins (score 0.81 against 0.78), and squeezes a
    /// chain. With the weight the planner pinches the one ball.
    #[test]
    fn the_narrower_of_two_pinches_that_reach_the_target_wins() {
        let (cloud, r) = chain_of_balls();
        let target = Point3::new(-r, 0.0, r);
        let gripper = crate::trials::simulated_gripper();
        let plan = |opening_weight: f64| {
            let params = PlanParams { opening_weight, ..Default::default() };
            plan_grasp(
                &cloud,
                &target,
                &gripper,
                &params,
                &mut rand_chacha::ChaCha8Rng::seed_from_u64(7),
            )
            .expect("a grasp of the first ball")
        };
        let one_ball = 2.0 * r + 0.01;
        let g = plan(PlanParams::default().opening_weight);
        assert!(
            g.opening_m < one_ball,
            "default weight: opening {:.3} m, wider than one ball ({one_ball:.3} m): {g:?}",
            g.opening_m
        );
        let g = plan(0.0);
        assert!(
            g.opening_m > one_ball,
            "no weight: opening {:.3} m: the chain's pinch should have won here, or this test shows nothing: {g:?}",
            g.opening_m
        );
    }
}
