//! Damped-least-squares inverse kinematics of the camera frame on MuJoCo Jacobians.
//!
//! Each iteration: error e = [p* − p; w·log(R* Rᵀ)] (world frame, w = 0.3 m/rad), step
//! Δq = Jᵀ(JJᵀ + λ²I)⁻¹e plus a null-space pull toward [`Q_REST`], clipped to 0.25 rad per
//! joint, then q is clamped to the joint limits (less 0.5°). Restarts from the given start,
//! the rest posture and seeded random postures (alternately near the rest posture and
//! anywhere within the limits).

use crate::world::{Q_REST, World, joint_limits};
use nalgebra::{Isometry3, SMatrix, SVector, UnitQuaternion};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

/// Accepted IK error: position (m) and rotation (rad). Tighter than the 1 mm / 0.5° contract.
pub const POS_TOL: f64 = 2e-4;
pub const ROT_TOL: f64 = 0.1 * std::f64::consts::PI / 180.0;

#[derive(Clone, Copy, Debug)]
pub struct IkSolution {
    pub q: [f64; 7],
    pub pos_err: f64,
    pub rot_err: f64,
    pub iterations: usize,
}

/// Position and rotation error between the camera pose and `target`.
pub fn pose_error(
    pose: &Isometry3<f64>,
    target: &Isometry3<f64>,
) -> (SVector<f64, 3>, SVector<f64, 3>) {
    let ep = target.translation.vector - pose.translation.vector;
    let er: UnitQuaternion<f64> = target.rotation * pose.rotation.inverse();
    (ep, er.scaled_axis())
}

fn clamp_limits(q: &mut [f64; 7]) {
    let margin = 0.5f64.to_radians();
    for (k, (lo, hi)) in joint_limits().iter().enumerate() {
        q[k] = q[k].clamp(lo + margin, hi - margin);
    }
}

/// One DLS descent from `q0`. Leaves the world at the final configuration.
pub fn descend(
    world: &mut World,
    target: &Isometry3<f64>,
    q0: [f64; 7],
    max_iter: usize,
) -> IkSolution {
    const W_ROT: f64 = 0.3;
    let mut q = q0;
    clamp_limits(&mut q);
    let mut it = 0;
    loop {
        world.set_arm(&q);
        let (ep, er) = pose_error(&world.camera_pose(), target);
        let (pe, re) = (ep.norm(), er.norm());
        if (pe < POS_TOL * 0.25 && re < ROT_TOL * 0.25) || it >= max_iter {
            return IkSolution { q, pos_err: pe, rot_err: re, iterations: it };
        }
        it += 1;
        let mut j = world.camera_jacobian();
        for c in 0..7 {
            for r in 3..6 {
                j[(r, c)] *= W_ROT;
            }
        }
        let e = SVector::<f64, 6>::new(ep.x, ep.y, ep.z, W_ROT * er.x, W_ROT * er.y, W_ROT * er.z);
        let err = e.norm();
        let lambda2 = (0.02 * err).powi(2) + 1e-6;
        let jjt = j * j.transpose() + SMatrix::<f64, 6, 6>::identity() * lambda2;
        let Some(inv) = jjt.try_inverse() else {
            return IkSolution { q, pos_err: pe, rot_err: re, iterations: it };
        };
        let jp = j.transpose() * inv; // 7×6 damped pseudo-inverse
        let mut dq = jp * e;
        let rest = SVector::<f64, 7>::from_fn(|k, _| Q_REST[k] - q[k]);
        let null = SMatrix::<f64, 7, 7>::identity() - jp * j;
        dq += null * rest * 0.05;
        let m = dq.amax();
        if m > 0.25 {
            dq *= 0.25 / m;
        }
        for k in 0..7 {
            q[k] += dq[k];
        }
        clamp_limits(&mut q);
    }
}

/// Solves for the camera pose `target`, trying `start`, the rest posture and `restarts` random
/// postures (seeded by `seed`). None when no attempt converges within tolerance.
pub fn solve(
    world: &mut World,
    target: &Isometry3<f64>,
    start: [f64; 7],
    restarts: usize,
    seed: u64,
) -> Option<IkSolution> {
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let lim = joint_limits();
    let mut starts = vec![start, Q_REST];
    for r in 0..restarts {
        // alternate: near the rest posture, anywhere within the limits
        starts.push(std::array::from_fn(|k| {
            let (lo, hi) = lim[k];
            if r % 2 == 0 {
                (Q_REST[k] + rng.random_range(-1.2..1.2)).clamp(lo, hi)
            } else {
                rng.random_range(lo..hi)
            }
        }));
    }
    for s in starts {
        let sol = descend(world, target, s, 150);
        if sol.pos_err < POS_TOL && sol.rot_err < ROT_TOL {
            world.set_arm(&sol.q);
            return Some(sol);
        }
    }
    None
}
