//! The grasping hand's model: its dimensions, its bodies, joints and servos as MJCF, and their
//! ids in a compiled model. The world is built with it ([`crate::world`]); what the hand does in
//! a grasp is [`crate::hand`], which drives a built world.

use crate::rig::FINGER_STROKE;
use mujoco_rs::prelude::*;
use std::fmt::Write;

/// Half sizes of a finger pad: thickness along the closing axis, width, length along the approach.
pub const PAD_HALF: [f64; 3] = [0.009, 0.012, 0.03];
/// Half sizes of the palm (the WSG 50 body), behind the pads along −z.
pub const PALM_HALF: [f64; 3] = [0.073, 0.025, 0.036];
/// Stroke per finger (metres): the pads open to 2 × this (110 mm).
pub const STROKE: f64 = FINGER_STROKE;
/// Grip force limit per finger (newtons; the WSG 50 grips with up to 80 N); the compliant hand
/// grips with it at any width ([`GRIP_CMD`]).
pub const FORCE_LIMIT_N: f64 = 40.0;
/// MuJoCo's noslip iterations during a grasp's lift and hold. Its soft contacts let a pinched
/// light link creep out of the pads (on validation scenes the oracle held 6 of 15 planned grasps
/// of the caterpillar's tail: docs/grasping.md); drops, settling and closing keep the plain
/// solver, so the trial scenes and the pinches are the same with or without it.
pub const NOSLIP_ITERATIONS: i32 = 5;
/// Where the hand waits while the arm's camera looks (out of reach of everything).
pub const PARK: [f64; 3] = [-1.0, 0.0, 2.0];
/// Approach distance: the hand starts this far back along its approach axis (metres).
pub const APPROACH_M: f64 = 0.10;
/// Lift after closing (metres) and how long the lifted object is held (seconds).
pub const LIFT_M: f64 = 0.10;
pub const HOLD_S: f64 = 1.0;

/// Position gain of the finger servos (N/m) and the command that closes them: below the joint
/// limit, so a finger on an object pushes with min(gain × (q + 3 cm), the force limit).
pub(crate) const KP: f64 = 800.0;
pub(crate) const CLOSE_CMD: f64 = -0.03;
/// How fast each finger's command closes (m/s; the pads approach each other at twice this): a
/// WSG 50 grips at up to 0.42 m/s, parts at about a quarter of that.
pub const CLOSE_SPEED: f64 = 0.1;
/// The compliant hand's command once its fingers have closed: so far past the pads' meeting
/// (KP × 0.2 m = 160 N, four times the limit) that the servo pushes with the force limit at any
/// width, as a WSG 50 grips with its set force once it touches. Held at [`CLOSE_CMD`] (grasp
/// v15–v16) a finger pushed with KP × (q − CLOSE_CMD), below the limit on any part narrower
/// than 4 cm (35 N on a 2.8 cm heel, measured), and a limit of 80 N was out of reach within the
/// stroke (docs/grasping.md, grasp v17).
pub const GRIP_CMD: f64 = -0.2;
/// How long the closed grip settles before the lift (seconds).
pub(crate) const SQUEEZE_S: f64 = 0.2;

/// The pads' rubber: a layer [`PAD_RUBBER_M`] thick over each finger's rigid backing, modelled as
/// a bed of independent springs (a Winkler foundation) of [`PAD_CELLS`] cells, each a box on a
/// slide joint along the closing axis with stiffness E·A/t, so a pad pressed on a curved part
/// conforms by the depth its stiffness predicts and touches it over a patch (a rigid pad touches
/// a rounded heel at one point, about which the shoe turns out of the pinch: docs/grasping.md).
pub const PAD_RUBBER_M: f64 = 0.004;
/// Young's modulus of the pads' rubber (pascals): soft silicone finger pads (Shore ~20A) are
/// 0.3–1 MPa; under the 40 N grip a 2 cm-radius heel sinks about 2 mm into 4 mm of it.
pub const PAD_MODULUS_PA: f64 = 0.5e6;
/// Cells per pad across its width (y) and along its length (z).
pub const PAD_CELLS: [usize; 2] = [4, 10];
/// Gap between neighbouring cells (metres), so cells slide without touching.
const CELL_GAP_M: f64 = 0.0003;
/// How far a cell may sink into its pad before it meets the backing (metres).
pub const CELL_TRAVEL_M: f64 = PAD_RUBBER_M - 0.0005;
/// A cell's inertia along its slide: its rubber's mass is a fraction of a gram; the armature
/// keeps the spring's period (2π·√(m/k), 13 ms) well above the 2 ms step, as explicit springs
/// need.
const CELL_ARMATURE: f64 = 0.02;

/// One cell's half sizes (thickness, width, length) and its spring stiffness (N/m): E·A/t.
pub fn pad_cell() -> ([f64; 3], f64) {
    let w = 2.0 * PAD_HALF[1] / PAD_CELLS[0] as f64;
    let l = 2.0 * PAD_HALF[2] / PAD_CELLS[1] as f64;
    (
        [PAD_RUBBER_M / 2.0, (w - CELL_GAP_M) / 2.0, (l - CELL_GAP_M) / 2.0],
        PAD_MODULUS_PA * w * l / PAD_RUBBER_M,
    )
}

/// The centres (y, z) of a pad's cells in its finger's frame, row by row along the length.
pub fn pad_cell_centres() -> Vec<[f64; 2]> {
    let w = 2.0 * PAD_HALF[1] / PAD_CELLS[0] as f64;
    let l = 2.0 * PAD_HALF[2] / PAD_CELLS[1] as f64;
    (0..PAD_CELLS[1])
        .flat_map(|j| {
            (0..PAD_CELLS[0]).map(move |i| {
                [-PAD_HALF[1] + (i as f64 + 0.5) * w, -PAD_HALF[2] + (j as f64 + 0.5) * l]
            })
        })
        .collect()
}

/// Which hand a grasp world has.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Hand {
    /// Collect's rearranging hand (collect v4 on): rigid pads and a step command that closes
    /// them, in a world without objects' `grasp_geoms`, so rearranged scans keep their bytes.
    Rigid,
    /// The grasp trials' hand (grasp v15 on): pads of rubber cells ([`PAD_CELLS`]), fingers that
    /// close at [`CLOSE_SPEED`], and objects' grasp-only collision geometry (the caterpillar's
    /// antennae).
    Compliant,
}

/// The hand's body, joints, actuators and pad geoms in a compiled model.
#[derive(Clone, Debug)]
pub struct HandIds {
    pub kind: Hand,
    pub mocap: usize,
    /// The wrist's free joint (qpos: position then quaternion; 6 dofs).
    pub free_qpos: usize,
    pub free_dof: usize,
    pub finger_qpos: [usize; 2],
    pub finger_dof: [usize; 2],
    pub actuators: [usize; 2],
    /// Each pad's geoms: its backing, then its rubber cells in [`pad_cell_centres`]' order.
    pub pads: [Vec<usize>; 2],
    /// Each pad's cells' slide joints (qpos addresses; a cell pressed in by d has qpos d).
    pub cell_qpos: [Vec<usize>; 2],
}

impl HandIds {
    pub(crate) fn find(model: &MjModel, kind: Hand) -> anyhow::Result<HandIds> {
        let id = |t: MjtObjBase, n: &str| {
            model.name_to_id(t, n).ok_or_else(|| anyhow::anyhow!("model has no {n}"))
        };
        let target = id(MjtObjBase::mjOBJ_BODY, "hand_target")?;
        let mocap = model.body_mocapid()[target];
        anyhow::ensure!(mocap >= 0, "the hand's target is not a mocap body");
        let free = id(MjtObjBase::mjOBJ_JOINT, "hand_free")?;
        let mut ids = HandIds {
            kind,
            mocap: mocap as usize,
            free_qpos: model.jnt_qposadr()[free] as usize,
            free_dof: model.jnt_dofadr()[free] as usize,
            finger_qpos: [0; 2],
            finger_dof: [0; 2],
            actuators: [0; 2],
            pads: [Vec::new(), Vec::new()],
            cell_qpos: [Vec::new(), Vec::new()],
        };
        for (k, side) in ["left", "right"].iter().enumerate() {
            let j = id(MjtObjBase::mjOBJ_JOINT, &format!("hand_{side}"))?;
            ids.finger_qpos[k] = model.jnt_qposadr()[j] as usize;
            ids.finger_dof[k] = model.jnt_dofadr()[j] as usize;
            ids.actuators[k] = id(MjtObjBase::mjOBJ_ACTUATOR, &format!("hand_{side}"))?;
            ids.pads[k].push(id(MjtObjBase::mjOBJ_GEOM, &format!("hand_pad_{side}"))?);
            for c in 0..if kind == Hand::Compliant { pad_cell_centres().len() } else { 0 } {
                ids.pads[k].push(id(MjtObjBase::mjOBJ_GEOM, &format!("hand_cell_{side}_{c}"))?);
                ids.cell_qpos[k].push(
                    model.jnt_qposadr()
                        [id(MjtObjBase::mjOBJ_JOINT, &format!("hand_cell_{side}_{c}"))?]
                        as usize,
                );
            }
        }
        Ok(ids)
    }
}

fn hand_geom(name: &str, size: [f64; 3], pos: [f64; 3], rgba: &str) -> String {
    format!(
        "<geom name=\"{name}\" type=\"box\" size=\"{:.4} {:.4} {:.4}\" pos=\"{:.4} {:.4} {:.4}\" rgba=\"{rgba}\" \
         contype=\"1\" conaffinity=\"1\" group=\"3\" condim=\"4\" friction=\"1 0.02 0.002\"/>",
        size[0], size[1], size[2], pos[0], pos[1], pos[2]
    )
}

/// The hand's `<body>` (a child of the world body).
pub(crate) fn body_mjcf(kind: Hand) -> String {
    let mut s = String::new();
    let park = format!("{} {} {}", PARK[0], PARK[1], PARK[2]);
    let _ = writeln!(s, "<body name=\"hand_target\" mocap=\"true\" pos=\"{park}\"/>");
    let _ = writeln!(
        s,
        "<body name=\"hand\" pos=\"{park}\" gravcomp=\"1\">\n<freejoint name=\"hand_free\"/>\n\
         <inertial pos=\"0 0 {:.4}\" mass=\"1.0\" diaginertia=\"0.002 0.002 0.002\"/>",
        -PAD_HALF[2] - PALM_HALF[2]
    );
    s.push_str(&hand_geom(
        "hand_palm",
        PALM_HALF,
        [0.0, 0.0, -PAD_HALF[2] - PALM_HALF[2]],
        "0.3 0.3 0.32 1",
    ));
    s.push('\n');
    let (cell, stiffness) = pad_cell();
    let rubber = if kind == Hand::Compliant { PAD_RUBBER_M } else { 0.0 };
    let backing = [PAD_HALF[0] - rubber / 2.0, PAD_HALF[1], PAD_HALF[2]];
    for (side, sign) in [("left", -1.0), ("right", 1.0)] {
        let _ = writeln!(
            s,
            "<body name=\"hand_finger_{side}\" gravcomp=\"1\">\n\
             <joint name=\"hand_{side}\" type=\"slide\" axis=\"{sign} 0 0\" range=\"0 {STROKE}\" damping=\"12\" armature=\"0.001\"/>\n\
             <inertial pos=\"{x:.4} 0 0\" mass=\"0.05\" diaginertia=\"1e-5 1e-5 1e-5\"/>\n{}",
            hand_geom(
                &format!("hand_pad_{side}"),
                backing,
                [sign * (rubber + backing[0]), 0.0, 0.0],
                "0.2 0.2 0.22 1"
            ),
            x = sign * PAD_HALF[0],
        );
        // the rubber: cells whose inner faces rest at x = 0 (the pad's face), each pressed back
        // along the closing axis against its spring; contype 2 with conaffinity 0 touches
        // objects and the table (conaffinity 3), never another cell, the fingers or the arm
        for (c, [y, z]) in
            pad_cell_centres().into_iter().enumerate().filter(|_| kind == Hand::Compliant)
        {
            let _ = writeln!(
                s,
                "<body name=\"hand_cell_{side}_{c}\" pos=\"{:.5} {y:.5} {z:.5}\" gravcomp=\"1\">\n\
                 <joint name=\"hand_cell_{side}_{c}\" type=\"slide\" axis=\"{sign} 0 0\" range=\"0 {CELL_TRAVEL_M:.5}\" \
                 stiffness=\"{stiffness:.2}\" springref=\"0\" damping=\"8\" armature=\"{CELL_ARMATURE}\"/>\n\
                 <geom name=\"hand_cell_{side}_{c}\" type=\"box\" size=\"{:.5} {:.5} {:.5}\" mass=\"0.0002\" rgba=\"0.15 0.15 0.15 1\" \
                 contype=\"2\" conaffinity=\"0\" group=\"3\" condim=\"4\" friction=\"1 0.02 0.002\"/>\n</body>",
                sign * cell[0],
                cell[0],
                cell[1],
                cell[2],
            );
        }
        s.push_str("</body>\n");
    }
    s.push_str("</body>\n");
    s
}

/// The hand's contact exclusion and finger servos (children of `<mujoco>`).
pub(crate) fn extra_mjcf(kind: Hand) -> String {
    // the pads' cells make hundreds of contacts at a pinch: a larger arena than MuJoCo's default
    let arena = if kind == Hand::Compliant { "<size memory=\"64M\"/>\n" } else { "" };
    let mut s = String::from(arena);
    s.push_str(
        "<contact><exclude body1=\"hand_finger_left\" body2=\"hand_finger_right\"/></contact>\n\
         <equality><weld body1=\"hand_target\" body2=\"hand\" solref=\"0.01 1\"/></equality>\n<actuator>\n",
    );
    for side in ["left", "right"] {
        let _ = writeln!(
            s,
            "<position name=\"hand_{side}\" joint=\"hand_{side}\" kp=\"{KP}\" ctrlrange=\"{lo} {STROKE}\" \
             forcerange=\"-{FORCE_LIMIT_N} {FORCE_LIMIT_N}\"/>",
            lo = if kind == Hand::Compliant { GRIP_CMD } else { CLOSE_CMD }
        );
    }
    s.push_str("</actuator>\n");
    s
}
