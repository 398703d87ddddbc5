//! The rig in MuJoCo: table, KUKA LBR iiwa 14–like arm, WSG 50–like gripper, wrist camera,
//! lights and the scene's objects, generated as MJCF text and compiled from a virtual file
//! system (procedural PNG textures ride along in it). [`World`] owns model and data and knows
//! which body is which link of which object.
//!
//! Conventions: world z up, table top at z = 0, robot base at the origin, objects in front of it
//! along +x. The camera site's frame is OpenCV's (x right, y down, z forward).
//!
//! Robot geoms have `margin = gap = 2 cm`: MuJoCo *reports* contacts within 2 cm of the table or
//! an object but never applies forces, so the arm is a kinematic ghost for the physics (objects
//! settle undisturbed) and a clearance check for the planner.

use crate::objects::{self, BodyNode, ObjectModel};
pub use crate::rig::{FINGER_STROKE, Light, Lighting, TABLE_HALF_Y, TABLE_X};
use crate::spec::{ObjectEntry, ScanSpec, SimError};
use crate::texture::{self, hash_str};
use crate::variation::{Day, Variation};
use mujoco_rs::mujoco_c::mjtNum;
use mujoco_rs::prelude::*;
use mujoco_rs::wrappers::mj_auxiliary::MjVfs;
use nalgebra::{Isometry3, Matrix3, Quaternion, Rotation3, Translation3, UnitQuaternion, Vector3};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use std::fmt::Write;
use std::sync::{Arc, Mutex};

/// Offsets along the chain (metres): base→J1, J1→J2, …, J6→J7, J7→flange (iiwa 14 R820).
pub const LINK_OFFSETS: [f64; 8] = [0.1575, 0.2025, 0.2045, 0.2155, 0.1845, 0.2155, 0.081, 0.045];
/// Joint limits (degrees, symmetric): ±170, ±120, ±170, ±120, ±170, ±120, ±175.
pub const JOINT_LIMITS_DEG: [f64; 7] = [170.0, 120.0, 170.0, 120.0, 170.0, 120.0, 175.0];
/// Joint axes in their link frames (J4 turns about −y as on the iiwa).
const JOINT_AXES: [[f64; 3]; 7] = [
    [0., 0., 1.],
    [0., 1., 0.],
    [0., 0., 1.],
    [0., -1., 0.],
    [0., 0., 1.],
    [0., 1., 0.],
    [0., 0., 1.],
];
const LINK_RADII: [f64; 7] = [0.07, 0.07, 0.065, 0.065, 0.06, 0.06, 0.045];
const LINK_MASS: [f64; 7] = [4.0, 4.0, 3.0, 2.7, 1.7, 1.8, 0.3];
/// Comfortable posture (radians) that IK's null space leans toward: elbow up, tool down.
pub const Q_REST: [f64; 7] = [0.0, 0.35, 0.0, -1.45, 0.0, 1.0, 0.0];
/// Finger opening held during scans (per finger, metres).
pub const FINGER_SCAN_OPENING: f64 = 0.03;

/// Joint limits in radians (lower, upper).
pub fn joint_limits() -> [(f64, f64); 7] {
    JOINT_LIMITS_DEG.map(|d| (-d.to_radians(), d.to_radians()))
}

/// The true camera extrinsic: pose of the optical frame (OpenCV axes) in the flange frame
/// (the WSG base body, at the iiwa flange). The Carmine sits on the +y side of the gripper,
/// looking along the tool axis, tilted 3° away from the fingers.
pub fn flange_from_camera() -> Isometry3<f64> {
    let rot = UnitQuaternion::from_euler_angles(
        (-3.0f64).to_radians(),
        0.8f64.to_radians(),
        0.4f64.to_radians(),
    );
    Isometry3::from_parts(Translation3::new(0.02, 0.055, 0.054), rot)
}

/// The extrinsic the robot *believes* (true extrinsic perturbed by a calibration error of the
/// given magnitudes, in a direction drawn from `calibration_seed`).
pub fn recorded_flange_from_camera(
    error_m: f64,
    error_deg: f64,
    calibration_seed: u64,
) -> Isometry3<f64> {
    let mut rng = ChaCha8Rng::seed_from_u64(calibration_seed ^ 0xCA11_B4A7_E000_0000);
    let mut unit = || -> Vector3<f64> {
        loop {
            let v = Vector3::new(
                rng.random_range(-1.0..1.0),
                rng.random_range(-1.0..1.0),
                rng.random_range(-1.0..1.0),
            );
            let n = v.norm();
            if n > 0.1 && n <= 1.0 {
                return v / n;
            }
        }
    };
    let dt = unit() * error_m;
    let dr = UnitQuaternion::from_scaled_axis(unit() * error_deg.to_radians());
    let err = Isometry3::from_parts(Translation3::from(dt), dr);
    flange_from_camera() * err
}

/// One rigid link of an object in the built world.
#[derive(Clone, Debug)]
pub struct LinkRef {
    /// Link id (from 1, in object order then link order), as in the gt link images.
    pub link: u16,
    /// Object id (from 1).
    pub object: u16,
    /// "caterpillar/seg_3".
    pub name: String,
    pub body: usize,
}

static COMPILE: Mutex<()> = Mutex::new(());

/// An object's root free joint and what placing it needs.
#[derive(Clone, Debug)]
struct Root {
    /// qpos address of the free joint.
    qpos: usize,
    /// Footprint radius about the root origin.
    radius: f64,
    /// Drop height that is safe in any orientation (jointed objects; collect v1's world).
    drop_radius: f64,
    /// A rigid object's vertices: the drop height for the orientation drawn.
    vertices: Option<std::sync::Arc<Vec<[f64; 3]>>>,
}

impl Root {
    /// How far the object reaches below and above its origin when rotated by `rot`. From the
    /// vertices where there are any and the world is varied: a mug dropped from its radius
    /// (11 cm) with a 14° tilt bounced onto its side in 11 of 12 scenes; collect v1's world
    /// keeps its bytes.
    fn reach(&self, rot: &UnitQuaternion<f64>, exact: bool) -> (f64, f64) {
        match (&self.vertices, exact) {
            (Some(vs), true) => vs.iter().fold((0.0f64, 0.0f64), |(lo, hi), v| {
                let z = (rot * Vector3::new(v[0], v[1], v[2])).z;
                (lo.max(-z), hi.max(z))
            }),
            _ => (self.drop_radius, self.drop_radius),
        }
    }
}

/// Model + data of the rig with a scene's objects.
pub struct World {
    pub data: MjData<Arc<MjModel>>,
    pub objects: Vec<ObjectEntry>,
    pub links: Vec<LinkRef>,
    /// Object id per body (0 = not an object).
    pub body_object: Vec<u16>,
    /// Link id per body (0 = not an object link).
    pub body_link: Vec<u16>,
    /// Robot bodies (arm links, gripper, fingers) — for clearance checks.
    pub robot_body: Vec<bool>,
    pub arm_qpos: [usize; 7],
    pub arm_dof: [usize; 7],
    pub finger_qpos: [usize; 2],
    pub camera_site: usize,
    pub flange_body: usize,
    /// Each object's root free joint and what placing it needs.
    object_roots: Vec<Root>,
    /// Ball joint qpos addresses (caterpillar).
    ball_qpos: Vec<usize>,
    pub lighting: Lighting,
    /// The scene's drawn cover, edge things, lights and camera gains (None: collect v1's world).
    pub day: Option<Day>,
    pub width: u32,
    pub height: u32,
    /// The grasping hand's ids (grasp worlds only).
    pub hand: Option<crate::gripper::HandIds>,
    /// Keypoints per object (object order).
    pub(crate) keypoints: Vec<Vec<objects::Keypoint>>,
}

fn fmt3(v: [f64; 3]) -> String {
    format!("{:.6} {:.6} {:.6}", v[0], v[1], v[2])
}

fn quat_str(q: &UnitQuaternion<f64>) -> String {
    format!("{:.9} {:.9} {:.9} {:.9}", q.w, q.i, q.j, q.k)
}

fn arm_xml() -> String {
    let mut s = String::new();
    let _ = writeln!(
        s,
        "<body name=\"iiwa_base\" pos=\"0 0 0\">\n<geom class=\"robot_vis\" type=\"cylinder\" size=\"0.11 {:.4}\" \
         pos=\"0 0 {:.4}\" material=\"robot_grey\"/>",
        LINK_OFFSETS[0] / 2.0,
        LINK_OFFSETS[0] / 2.0
    );
    for k in 0..7 {
        let len = LINK_OFFSETS[k + 1];
        let (lo, hi) = joint_limits()[k];
        let m = LINK_MASS[k];
        let r = LINK_RADII[k];
        let _ = writeln!(
            s,
            "<body name=\"iiwa_link_{n}\" pos=\"0 0 {off:.4}\">\n<joint name=\"iiwa_joint_{n}\" axis=\"{ax}\" range=\"{lo:.6} {hi:.6}\" armature=\"0.1\" damping=\"1\"/>\n\
             <inertial pos=\"0 0 {c:.4}\" mass=\"{m}\" diaginertia=\"{i:.5} {i:.5} {iz:.5}\"/>\n\
             <geom class=\"robot\" type=\"capsule\" fromto=\"0 0 0 0 0 {len:.4}\" size=\"{r}\" material=\"{mat}\"/>",
            n = k + 1,
            off = if k == 0 { LINK_OFFSETS[0] } else { LINK_OFFSETS[k] },
            ax = fmt3(JOINT_AXES[k]),
            c = len / 2.0,
            i = m * (3.0 * r * r + len * len) / 12.0,
            iz = m * r * r / 2.0,
            mat = if k % 2 == 0 { "robot_grey" } else { "robot_orange" },
        );
    }
    // gripper at the flange
    let cam = flange_from_camera();
    let _ = writeln!(
        s,
        "<body name=\"wsg_base\" pos=\"0 0 {fl:.4}\">\n\
         <inertial pos=\"0 0 0.036\" mass=\"1.2\" diaginertia=\"0.002 0.002 0.002\"/>\n\
         <geom class=\"robot\" type=\"box\" size=\"0.073 0.025 0.036\" pos=\"0 0 0.036\" material=\"gripper\"/>\n\
         <geom class=\"robot\" type=\"box\" size=\"0.09 0.0125 0.0175\" pos=\"0 0.0525 0.035\" material=\"camera_black\"/>\n\
         <geom class=\"robot_vis\" type=\"cylinder\" size=\"0.006 0.001\" pos=\"{cx:.4} 0.0525 0.0526\" rgba=\"0.1 0.1 0.3 1\"/>\n\
         <site name=\"camera\" pos=\"{cp}\" quat=\"{cq}\" size=\"0.005\"/>",
        fl = LINK_OFFSETS[7],
        cx = cam.translation.x,
        cp = fmt3([cam.translation.x, cam.translation.y, cam.translation.z]),
        cq = quat_str(&cam.rotation),
    );
    for (side, sign) in [("left", -1.0), ("right", 1.0)] {
        let _ = writeln!(
            s,
            "<body name=\"wsg_finger_{side}\" pos=\"{x:.4} 0 0.072\">\n\
             <joint name=\"wsg_{side}\" type=\"slide\" axis=\"{sign} 0 0\" range=\"0 {FINGER_STROKE}\" damping=\"5\"/>\n\
             <inertial pos=\"0 0 0.03\" mass=\"0.05\" diaginertia=\"1e-5 1e-5 1e-5\"/>\n\
             <geom class=\"robot\" type=\"box\" size=\"0.009 0.012 0.03\" pos=\"{gx:.4} 0 0.03\" material=\"gripper\"/>\n</body>",
            x = sign * 0.006,
            gx = sign * 0.009,
        );
    }
    s.push_str("</body>\n");
    for _ in 0..7 {
        s.push_str("</body>\n");
    }
    s.push_str("</body>\n");
    s
}

fn body_xml(
    out: &mut String,
    node: &BodyNode,
    prefix: &str,
    root_pose: Option<(&[f64; 3], &UnitQuaternion<f64>)>,
    hand: bool,
) {
    let name = format!("{prefix}{}", node.link);
    match root_pose {
        Some((p, q)) => {
            let _ = writeln!(
                out,
                "<body name=\"{name}\" pos=\"{}\" quat=\"{}\">",
                fmt3(*p),
                quat_str(q)
            );
            let _ = writeln!(out, "<freejoint name=\"{name}_free\"/>");
        }
        None => {
            let _ = writeln!(out, "<body name=\"{name}\" pos=\"{}\">", fmt3(node.pos));
        }
    }
    if let Some(j) = &node.joint {
        let j = j.replacen("<joint ", &format!("<joint name=\"{name}_joint\" "), 1);
        out.push_str(&j);
        out.push('\n');
    }
    let _ = writeln!(
        out,
        "<inertial pos=\"{}\" mass=\"{}\" diaginertia=\"{:.4e} {:.4e} {:.4e}\"/>",
        fmt3(node.com),
        node.mass,
        node.inertia[0].max(1e-7),
        node.inertia[1].max(1e-7),
        node.inertia[2].max(1e-7)
    );
    for g in &node.geoms {
        out.push_str(g);
        out.push('\n');
    }
    // a grasp world's extra collision geometry (scan worlds keep their bytes without it)
    for g in node.grasp_geoms.iter().filter(|_| hand) {
        out.push_str(g);
        out.push('\n');
    }
    for c in &node.children {
        body_xml(out, c, prefix, None, hand);
    }
    out.push_str("</body>\n");
}

fn collect_links(node: &BodyNode, out: &mut Vec<String>) {
    out.push(node.link.clone());
    for c in &node.children {
        collect_links(c, out);
    }
}

/// The complete MJCF text and its VFS files.
fn world_mjcf(
    spec: &ScanSpec,
    models: &[ObjectModel],
    lighting: &Lighting,
    day: Option<&Day>,
    hand: Option<crate::gripper::Hand>,
) -> (String, Vec<(String, Vec<u8>)>) {
    let mut files: Vec<(String, Vec<u8>)> = Vec::new();
    let mut assets = String::new();
    let (cover_name, cover, cover_mat) = match day {
        None => (
            "wood",
            texture::wood(11, [0.62, 0.45, 0.28]),
            "<material name=\"table_mat\" texture=\"wood\" texrepeat=\"5 5\" texuniform=\"true\" specular=\"0.2\" shininess=\"0.3\"/>\n".to_string(),
        ),
        Some(d) => (
            "cover",
            d.cover.image(),
            format!(
                "<material name=\"table_mat\" texture=\"cover\" texrepeat=\"{r} {r}\" texuniform=\"true\" specular=\"{:.3}\" shininess=\"{:.3}\"/>\n",
                d.cover.specular,
                d.cover.shininess,
                r = d.cover.repeat
            ),
        ),
    };
    let tiles = texture::tiles(12);
    let wall = texture::draw(64, 64, |u, v| {
        let n = texture::Noise { seed: 13 }.fbm(u, v, 8, 3);
        [0.75 + 0.1 * n, 0.74 + 0.1 * n, 0.7 + 0.1 * n]
    });
    for (name, img) in [(cover_name, &cover), ("tiles", &tiles), ("wall", &wall)] {
        let _ = writeln!(assets, "<texture name=\"{name}\" type=\"2d\" file=\"{name}.png\"/>");
        files.push((format!("{name}.png"), texture::png(img)));
    }
    assets.push_str(&cover_mat);
    assets.push_str(
        "<material name=\"table_edge\" rgba=\"0.45 0.32 0.2 1\"/>\n\
         <material name=\"floor_mat\" texture=\"tiles\" texrepeat=\"2 2\" texuniform=\"true\"/>\n\
         <material name=\"wall_mat\" texture=\"wall\" texrepeat=\"4 4\" texuniform=\"true\"/>\n\
         <material name=\"robot_grey\" rgba=\"0.82 0.82 0.8 1\" specular=\"0.4\"/>\n\
         <material name=\"robot_orange\" rgba=\"0.95 0.45 0.1 1\" specular=\"0.4\"/>\n\
         <material name=\"gripper\" rgba=\"0.3 0.3 0.32 1\"/>\n\
         <material name=\"camera_black\" rgba=\"0.08 0.08 0.08 1\"/>\n",
    );
    let (thing_assets, thing_geoms) = day.map(Day::things_mjcf).unwrap_or_default();
    assets.push_str(&thing_assets);
    let mut seen = std::collections::BTreeSet::new();
    for m in models {
        // one copy of the assets per distinct object (repeated names share them)
        let key = m.assets.split('"').nth(1).unwrap_or("").to_string();
        if seen.insert(key) {
            assets.push_str(&m.assets);
            files.extend(m.files.iter().cloned());
        }
    }
    let mut world = String::new();
    for l in &lighting.lights {
        let _ = writeln!(
            world,
            "<light pos=\"{}\" dir=\"{}\" diffuse=\"{}\" specular=\"{}\" castshadow=\"false\" cutoff=\"70\" exponent=\"2\"/>",
            fmt3(l.pos),
            fmt3(l.dir),
            fmt3(l.diffuse),
            fmt3(l.specular)
        );
    }
    world.push_str(
        "<geom name=\"table\" class=\"static\" type=\"plane\" pos=\"0.55 0 0\" size=\"0.7 0.9 0.05\" material=\"table_mat\"/>\n\
         <geom name=\"table_body\" class=\"scenery\" type=\"box\" pos=\"0.55 0 -0.0202\" size=\"0.7 0.9 0.02\" material=\"table_edge\"/>\n\
         <geom name=\"floor\" class=\"scenery\" type=\"plane\" pos=\"0.5 0 -0.76\" size=\"4 4 0.1\" material=\"floor_mat\"/>\n\
         <geom class=\"scenery\" type=\"box\" pos=\"3.5 0 0.5\" size=\"0.05 4 1.5\" material=\"wall_mat\"/>\n\
         <geom class=\"scenery\" type=\"box\" pos=\"-2.5 0 0.5\" size=\"0.05 4 1.5\" material=\"wall_mat\"/>\n\
         <geom class=\"scenery\" type=\"box\" pos=\"0.5 3.5 0.5\" size=\"4 0.05 1.5\" material=\"wall_mat\"/>\n\
         <geom class=\"scenery\" type=\"box\" pos=\"0.5 -3.5 0.5\" size=\"4 0.05 1.5\" material=\"wall_mat\"/>\n",
    );
    world.push_str(&thing_geoms);
    world.push_str(&arm_xml());
    // objects start parked in a row far away; `place_objects` puts them on the table via qpos
    for (k, m) in models.iter().enumerate() {
        let park = [10.0 + k as f64, 10.0, 1.0];
        body_xml(
            &mut world,
            &m.root,
            &format!("o{}_", k + 1),
            Some((&park, &UnitQuaternion::identity())),
            hand == Some(crate::gripper::Hand::Compliant),
        );
    }
    // the grasping hand only in grasp worlds, so scan worlds keep their bytes
    let (hand_body, hand_extra) = match hand {
        Some(h) => (crate::gripper::body_mjcf(h), crate::gripper::extra_mjcf(h)),
        None => (String::new(), String::new()),
    };
    world.push_str(&hand_body);
    let xml = format!(
        "<mujoco model=\"don_rig\">\n\
<compiler angle=\"radian\" autolimits=\"true\"/>\n\
<option timestep=\"0.002\" integrator=\"implicitfast\" cone=\"elliptic\" impratio=\"2\"/>\n\
<visual>\n<global offwidth=\"{w}\" offheight=\"{h}\"/>\n<quality offsamples=\"0\" shadowsize=\"256\"/>\n\
<headlight ambient=\"{ha:.3} {ha:.3} {ha:.3}\" diffuse=\"{hd:.3} {hd:.3} {hd:.3}\" specular=\"0.05 0.05 0.05\"/>\n\
<map znear=\"0.01\" zfar=\"20\"/>\n</visual>\n\
<default>\n<geom solref=\"0.004 1\" solimp=\"0.95 0.99 0.001\"/>\n\
<default class=\"robot\"><geom contype=\"2\" conaffinity=\"0\" margin=\"0.02\" gap=\"0.02\" group=\"1\"/></default>\n\
<default class=\"robot_vis\"><geom contype=\"0\" conaffinity=\"0\" group=\"1\"/></default>\n\
<default class=\"scenery\"><geom contype=\"0\" conaffinity=\"0\" group=\"2\"/></default>\n\
<default class=\"static\"><geom contype=\"1\" conaffinity=\"3\" group=\"2\" condim=\"6\" friction=\"0.8 0.02 0.002\"/></default>\n\
<default class=\"obj\"><geom contype=\"1\" conaffinity=\"3\" condim=\"6\" friction=\"0.9 0.02 0.002\" group=\"0\"/></default>\n\
<default class=\"obj_deco\"><geom contype=\"0\" conaffinity=\"0\" group=\"0\"/></default>\n\
<default class=\"obj_visual\"><geom contype=\"0\" conaffinity=\"0\" group=\"0\"/></default>\n\
<default class=\"obj_collision\"><geom contype=\"1\" conaffinity=\"3\" condim=\"6\" friction=\"0.9 0.02 0.002\" group=\"3\" rgba=\"0 0 0 0\"/></default>\n\
</default>\n<asset>\n{assets}</asset>\n<worldbody>\n{world}</worldbody>\n{hand_extra}</mujoco>\n",
        w = spec.width,
        h = spec.height,
        ha = lighting.headlight_ambient,
        hd = lighting.headlight_diffuse,
    );
    (xml, files)
}

/// Builds the object models of a spec (declared objects, then clutter).
pub(crate) fn object_models(spec: &ScanSpec) -> Vec<ObjectModel> {
    let mut out = Vec::new();
    for &object in &spec.objects {
        let m = if spec.variation == Variation::None {
            let mut m = objects::build_v1(object);
            objects::v1_physics(&mut m);
            m
        } else {
            objects::build(object)
        };
        out.push(m);
    }
    for k in 0..spec.clutter {
        out.push(objects::clutter(spec.seed, k));
    }
    out
}

/// World-frame pose from MuJoCo position and row-major rotation matrix.
pub fn iso_from(pos: &[f64; 3], mat: &[f64; 9]) -> Isometry3<f64> {
    let r = Matrix3::new(mat[0], mat[1], mat[2], mat[3], mat[4], mat[5], mat[6], mat[7], mat[8]);
    let rot = UnitQuaternion::from_rotation_matrix(&Rotation3::from_matrix_unchecked(r));
    Isometry3::from_parts(Translation3::new(pos[0], pos[1], pos[2]), rot)
}

impl World {
    /// The rig alone (no objects), for IK and kinematics.
    pub fn rig(width: u32, height: u32) -> anyhow::Result<World> {
        let spec = ScanSpec { objects: vec![], width, height, ..Default::default() };
        World::compile(&spec, &[], Lighting::sample(0, 0.0, [0.62, 0.0, 0.0]), None, None)
    }

    /// The rig with the spec's objects (parked off the table; see [`World::drop_and_settle`]).
    pub fn with_objects(spec: &ScanSpec) -> anyhow::Result<World> {
        World::build(spec, None)
    }

    /// As [`World::with_objects`], plus collect's rearranging hand ([`crate::hand::Hand::Rigid`]).
    pub fn with_objects_and_hand(spec: &ScanSpec) -> anyhow::Result<World> {
        World::build(spec, Some(crate::gripper::Hand::Rigid))
    }

    /// As [`World::with_objects`], plus the free-floating grasping hand of that kind ([`crate::hand`]).
    pub fn with_objects_and_hand_of(
        spec: &ScanSpec,
        hand: crate::gripper::Hand,
    ) -> anyhow::Result<World> {
        World::build(spec, Some(hand))
    }

    fn build(spec: &ScanSpec, hand: Option<crate::gripper::Hand>) -> anyhow::Result<World> {
        let models = object_models(spec);
        let target = [spec.workspace_center[0], spec.workspace_center[1], 0.05];
        let day = match spec.variation {
            Variation::None => None,
            Variation::Lab => {
                Some(Day::draw(spec.seed, spec.variation_split, spec.workspace_center))
            }
        };
        let lighting = match &day {
            Some(d) => d.lighting(spec.lighting_variation, target),
            None => Lighting::sample(spec.seed, spec.lighting_variation, target),
        };
        World::compile(spec, &models, lighting, day, hand)
    }

    fn compile(
        spec: &ScanSpec,
        models: &[ObjectModel],
        lighting: Lighting,
        day: Option<Day>,
        hand: Option<crate::gripper::Hand>,
    ) -> anyhow::Result<World> {
        let (xml, files) = world_mjcf(spec, models, &lighting, day.as_ref(), hand);
        let mut vfs = MjVfs::new();
        for (name, bytes) in &files {
            vfs.add_from_buffer(name, bytes).map_err(|e| anyhow::anyhow!("vfs {name}: {e:?}"))?;
        }
        vfs.add_from_buffer("rig.xml", xml.as_bytes())
            .map_err(|e| anyhow::anyhow!("vfs: {e:?}"))?;
        let model = {
            let _lock = COMPILE.lock().unwrap_or_else(|e| e.into_inner());
            MjModel::from_xml_vfs("rig.xml", &vfs)
                .map_err(|e| anyhow::anyhow!("MJCF compile failed: {e:?}"))?
        };
        let model = Arc::new(model);
        let id = |t: MjtObjBase, n: &str| {
            model.name_to_id(t, n).ok_or_else(|| anyhow::anyhow!("model has no {n}"))
        };
        let mut arm_qpos = [0; 7];
        let mut arm_dof = [0; 7];
        for k in 0..7 {
            let j = id(MjtObjBase::mjOBJ_JOINT, &format!("iiwa_joint_{}", k + 1))?;
            arm_qpos[k] = model.jnt_qposadr()[j] as usize;
            arm_dof[k] = model.jnt_dofadr()[j] as usize;
        }
        let mut finger_qpos = [0; 2];
        for (k, side) in ["left", "right"].iter().enumerate() {
            let j = id(MjtObjBase::mjOBJ_JOINT, &format!("wsg_{side}"))?;
            finger_qpos[k] = model.jnt_qposadr()[j] as usize;
        }
        let camera_site = id(MjtObjBase::mjOBJ_SITE, "camera")?;
        let flange_body = id(MjtObjBase::mjOBJ_BODY, "wsg_base")?;
        let nbody = model.ffi().nbody as usize;
        let mut robot_body = vec![false; nbody];
        for b in 0..nbody {
            let n = model.id_to_name(MjtObjBase::mjOBJ_BODY, b).unwrap_or("");
            robot_body[b] = n.starts_with("iiwa_link") || n.starts_with("wsg_");
        }
        let mut body_object = vec![0u16; nbody];
        let mut body_link = vec![0u16; nbody];
        let mut links = Vec::new();
        let mut objects_out = Vec::new();
        let mut object_roots = Vec::new();
        let mut ball_qpos = Vec::new();
        for (k, m) in models.iter().enumerate() {
            let oid = (k + 1) as u16;
            objects_out.push(ObjectEntry {
                id: oid as u32,
                name: m.info.name.clone(),
                class: m.info.class.clone(),
            });
            let mut names = Vec::new();
            collect_links(&m.root, &mut names);
            for (li, ln) in names.iter().enumerate() {
                let b = id(MjtObjBase::mjOBJ_BODY, &format!("o{oid}_{ln}"))?;
                let lid = (links.len() + 1) as u16;
                body_object[b] = oid;
                body_link[b] = lid;
                links.push(LinkRef {
                    link: lid,
                    object: oid,
                    name: format!("{}/{ln}", m.info.name),
                    body: b,
                });
                let jadr = model.body_jntadr()[b];
                if jadr >= 0 {
                    let q = model.jnt_qposadr()[jadr as usize] as usize;
                    if li == 0 {
                        object_roots.push(Root {
                            qpos: q,
                            radius: m.radius,
                            drop_radius: m.drop_radius,
                            vertices: m.vertices.clone(),
                        });
                    } else {
                        ball_qpos.push(q);
                    }
                }
            }
        }
        let hand = match hand {
            Some(h) => Some(crate::gripper::HandIds::find(&model, h)?),
            None => None,
        };
        let keypoints = models.iter().map(|m| m.keypoints.clone()).collect();
        let mut data = MjData::new(model.clone());
        for k in 0..7 {
            data.qpos_mut()[arm_qpos[k]] = Q_REST[k];
        }
        for k in 0..2 {
            data.qpos_mut()[finger_qpos[k]] = FINGER_SCAN_OPENING;
        }
        data.forward();
        Ok(World {
            data,
            objects: objects_out,
            links,
            body_object,
            body_link,
            robot_body,
            arm_qpos,
            arm_dof,
            finger_qpos,
            camera_site,
            flange_body,
            object_roots,
            ball_qpos,
            lighting,
            day,
            width: spec.width,
            height: spec.height,
            hand,
            keypoints,
        })
    }

    pub fn model(&self) -> &MjModel {
        self.data.model()
    }

    /// Arm joint angles.
    pub fn arm(&self) -> [f64; 7] {
        let q = self.data.qpos();
        std::array::from_fn(|k| q[self.arm_qpos[k]])
    }

    /// Sets the arm joints and recomputes kinematics (objects untouched).
    pub fn set_arm(&mut self, q: &[f64; 7]) {
        for k in 0..7 {
            self.data.qpos_mut()[self.arm_qpos[k]] = q[k];
        }
        self.data.kinematics();
        self.data.com_pos();
    }

    /// True camera pose (camera-to-world, OpenCV axes) from the camera site.
    pub fn camera_pose(&self) -> Isometry3<f64> {
        iso_from(&self.data.site_xpos()[self.camera_site], &self.data.site_xmat()[self.camera_site])
    }

    /// Flange (WSG base) pose from forward kinematics.
    pub fn flange_pose(&self) -> Isometry3<f64> {
        iso_from(&self.data.xpos()[self.flange_body], &self.data.xmat()[self.flange_body])
    }

    /// Camera site Jacobian restricted to the arm joints: rows 0..3 translation, 3..6 rotation.
    pub fn camera_jacobian(&self) -> nalgebra::SMatrix<f64, 6, 7> {
        let (jp, jr) = self.data.jac_site(true, true, self.camera_site);
        let nv = self.model().ffi().nv as usize;
        let mut j = nalgebra::SMatrix::<f64, 6, 7>::zeros();
        for k in 0..7 {
            let c = self.arm_dof[k];
            for r in 0..3 {
                j[(r, k)] = jp[r * nv + c];
                j[(r + 3, k)] = jr[r * nv + c];
            }
        }
        j
    }

    /// True when the robot keeps ≥ 2 cm from the table and every object (at the current arm
    /// configuration; runs collision detection).
    pub fn arm_clear(&mut self) -> bool {
        self.data.fwd_position();
        self.robot_contact_bodies().next().is_none()
    }

    /// The bodies in contact with the robot at its present posture, by name (robot body first).
    pub fn arm_contacts(&mut self) -> Vec<(String, String)> {
        self.data.fwd_position();
        let name = |b: usize| {
            self.data.model().id_to_name(MjtObjBase::mjOBJ_BODY, b).unwrap_or("world").to_string()
        };
        self.robot_contact_bodies().map(|(r, o)| (name(r), name(o))).collect()
    }

    /// (robot body, other body) of each contact of the last collision pass that touches the robot.
    fn robot_contact_bodies(&self) -> impl Iterator<Item = (usize, usize)> + '_ {
        let gb = self.data.model().geom_bodyid();
        self.data.contact().iter().filter_map(move |c| {
            let (b1, b2) = (gb[c.geom[0] as usize] as usize, gb[c.geom[1] as usize] as usize);
            if self.robot_body[b1] {
                Some((b1, b2))
            } else if self.robot_body[b2] {
                Some((b2, b1))
            } else {
                None
            }
        })
    }

    /// The objects' joint positions: each object's root pose (position, quaternion), then each
    /// ball joint's quaternion. The same layout in a scan world and a grasp world of one spec.
    pub fn object_configuration(&self) -> Vec<f64> {
        let q = self.data.qpos();
        let roots = self.object_roots.iter().flat_map(|r| q[r.qpos..r.qpos + 7].to_vec());
        roots.chain(self.ball_qpos.iter().flat_map(|&a| q[a..a + 4].to_vec())).collect()
    }

    /// Puts the objects at `configuration` ([`World::object_configuration`]), at rest.
    pub fn set_object_configuration(&mut self, configuration: &[f64]) -> Result<(), SimError> {
        let n = 7 * self.object_roots.len() + 4 * self.ball_qpos.len();
        if configuration.len() != n {
            return Err(SimError::InvalidParam {
                name: "start_configuration",
                message: format!(
                    "a configuration of these objects has {n} numbers, got {}",
                    configuration.len()
                ),
            });
        }
        let addresses: Vec<(usize, usize)> = self
            .object_roots
            .iter()
            .map(|r| (r.qpos, 7))
            .chain(self.ball_qpos.iter().map(|&a| (a, 4)))
            .collect();
        let mut at = 0;
        for (a, len) in addresses {
            self.data.qpos_mut()[a..a + len].copy_from_slice(&configuration[at..at + len]);
            at += len;
        }
        let nv = self.model().ffi().nv as usize;
        self.data.qvel_mut()[..nv].fill(0.0);
        self.data.forward();
        Ok(())
    }

    /// Drops the objects at random poses in the placement disc and simulates until they rest.
    /// Returns the number of repeated drops (an object that leaves the table forces a redo).
    pub fn drop_and_settle(
        &mut self,
        spec: &ScanSpec,
        rng: &mut ChaCha8Rng,
    ) -> Result<usize, SimError> {
        const TRIES: usize = 6;
        for attempt in 0..TRIES {
            self.place_objects(spec, rng);
            self.settle(spec.settle_seconds);
            if self.objects_on_table(spec) {
                return Ok(attempt);
            }
        }
        Err(SimError::ObjectsLeftTable { tries: TRIES })
    }

    fn place_objects(&mut self, spec: &ScanSpec, rng: &mut ChaCha8Rng) {
        let nv = self.model().ffi().nv as usize;
        self.data.qvel_mut()[..nv].fill(0.0);
        let c = spec.workspace_center;
        let mut placed: Vec<([f64; 3], f64, f64)> = Vec::new();
        let roots = self.object_roots.clone();
        let exact = spec.variation != Variation::None;
        for (k, root) in roots.iter().enumerate() {
            let q = root.qpos;
            // footprints keep objects apart where the disc allows; otherwise they are dropped
            // on top of what lies there (a cluttered pile)
            let foot = root.radius.min(0.12);
            let mut best = None;
            for attempt in 0..80 {
                let a = rng.random_range(0.0..std::f64::consts::TAU);
                let grow = if attempt < 40 { 0.0 } else { 0.08 };
                let r = (spec.placement_radius_m + grow) * rng.random::<f64>().sqrt();
                let xy = [c[0] + r * a.cos(), c[1] + r * a.sin()];
                let ok = placed.iter().all(|(p, pr, _)| {
                    ((p[0] - xy[0]).powi(2) + (p[1] - xy[1]).powi(2)).sqrt() > 0.8 * (pr + foot)
                });
                if ok {
                    best = Some(xy);
                    break;
                }
            }
            let (xy, floor) = match best {
                Some(xy) => (xy, 0.0),
                None => {
                    let a = rng.random_range(0.0..std::f64::consts::TAU);
                    let r = spec.placement_radius_m * rng.random::<f64>().sqrt();
                    let xy = [c[0] + r * a.cos(), c[1] + r * a.sin()];
                    let top = placed
                        .iter()
                        .filter(|(p, pr, _)| {
                            ((p[0] - xy[0]).powi(2) + (p[1] - xy[1]).powi(2)).sqrt() < pr + foot
                        })
                        .map(|(p, _, above)| p[2] + above)
                        .fold(0.0, f64::max);
                    (xy, top)
                }
            };
            let upright = self.objects[k].class != "clutter" && rng.random::<f64>() < 0.75;
            let yaw = UnitQuaternion::from_euler_angles(
                0.0,
                0.0,
                rng.random_range(-std::f64::consts::PI..std::f64::consts::PI),
            );
            let rot = if upright {
                let tilt = UnitQuaternion::from_euler_angles(
                    rng.random_range(-0.25..0.25),
                    rng.random_range(-0.25..0.25),
                    0.0,
                );
                yaw * tilt
            } else {
                let qv = Quaternion::new(
                    rng.random_range(-1.0..1.0f64),
                    rng.random_range(-1.0..1.0),
                    rng.random_range(-1.0..1.0),
                    rng.random_range(-1.0..1.0),
                );
                UnitQuaternion::from_quaternion(if qv.norm() < 1e-3 {
                    Quaternion::identity()
                } else {
                    qv
                })
            };
            let (below, above) = root.reach(&rot, exact);
            let z = floor + below + 0.005;
            let qp = self.data.qpos_mut();
            qp[q..q + 3].copy_from_slice(&[xy[0], xy[1], z]);
            qp[q + 3..q + 7].copy_from_slice(&[rot.w, rot.i, rot.j, rot.k]);
            placed.push(([xy[0], xy[1], z], foot, above));
        }
        for &q in &self.ball_qpos.clone() {
            // mostly lateral bends (about the link's z), some lift and twist
            let axis = Vector3::new(
                rng.random_range(-0.3..0.3),
                rng.random_range(-0.4..0.4),
                rng.random_range(-1.0..1.0),
            );
            let ang = rng.random_range(0.1..0.55);
            let r = if axis.norm() > 1e-3 {
                UnitQuaternion::from_scaled_axis(axis.normalize() * ang)
            } else {
                UnitQuaternion::identity()
            };
            self.data.qpos_mut()[q..q + 4].copy_from_slice(&[r.w, r.i, r.j, r.k]);
        }
        self.data.forward();
    }

    pub(crate) fn hold_robot(&mut self) {
        let q = Q_REST;
        for k in 0..7 {
            self.data.qpos_mut()[self.arm_qpos[k]] = q[k];
            self.data.qvel_mut()[self.arm_dof[k]] = 0.0;
        }
        for k in 0..2 {
            self.data.qpos_mut()[self.finger_qpos[k]] = FINGER_SCAN_OPENING;
        }
    }

    /// Simulates (robot held at rest) until the objects are at rest, at most `max_seconds`.
    pub fn settle(&mut self, max_seconds: f64) {
        let dt = self.model().opt().timestep;
        let max_steps = (max_seconds / dt).ceil() as usize;
        let min_steps = (0.6 / dt) as usize;
        let dofs: Vec<usize> = self.object_dofs();
        let mut calm = 0;
        for step in 0..max_steps {
            self.hold_robot();
            self.data.step();
            if step % 25 == 24 {
                let v = dofs.iter().map(|&d| self.data.qvel()[d].abs()).fold(0.0, f64::max);
                calm = if v < 0.01 { calm + 1 } else { 0 };
                if calm >= 4 && step >= min_steps {
                    break;
                }
            }
        }
        self.hold_robot();
        let nv = self.model().ffi().nv as usize;
        self.data.qvel_mut()[..nv].fill(0.0);
        self.data.forward();
    }

    fn object_dofs(&self) -> Vec<usize> {
        let model = self.model();
        let mut v = Vec::new();
        for d in 0..model.ffi().nv as usize {
            let b = model.dof_bodyid()[d] as usize;
            if self.body_object[b] > 0 {
                v.push(d);
            }
        }
        v
    }

    pub fn objects_on_table(&self, spec: &ScanSpec) -> bool {
        let c = spec.workspace_center;
        let lim = (spec.placement_radius_m + 0.35).max(0.45);
        self.object_roots.iter().all(|r| {
            let p = &self.data.qpos()[r.qpos..r.qpos + 3];
            let on_table = p[0] > TABLE_X.0 + 0.05
                && p[0] < TABLE_X.1 - 0.05
                && p[1].abs() < TABLE_HALF_Y - 0.05;
            on_table
                && p[2] > -0.02
                && p[2] < 0.6
                && ((p[0] - c[0]).powi(2) + (p[1] - c[1]).powi(2)).sqrt() < lim
        })
    }

    /// Puts object `k` (0-based, object order) at `pose` (its root link), at rest, and
    /// recomputes kinematics: for tests and for placing without a drop.
    pub fn set_object_pose(&mut self, k: usize, pose: &Isometry3<f64>) {
        let q = self.object_roots[k].qpos;
        let (t, r) = (pose.translation.vector, pose.rotation);
        let nv = self.model().ffi().nv as usize;
        self.data.qvel_mut()[..nv].fill(0.0);
        let qp = self.data.qpos_mut();
        qp[q..q + 3].copy_from_slice(&[t.x, t.y, t.z]);
        qp[q + 3..q + 7].copy_from_slice(&[r.w, r.i, r.j, r.k]);
        self.data.forward();
    }

    /// The keypoint of object `k` (0-based) in the world now, with its outward normal and link
    /// id; None when the object has no such keypoint (another class's).
    pub fn keypoint_in_world(
        &self,
        k: usize,
        keypoint: don_vocab::Keypoint,
    ) -> Option<(Vector3<f64>, Vector3<f64>, u16)> {
        let kp = self.keypoints.get(k)?.iter().find(|p| p.name == keypoint.name())?;
        let oid = (k + 1) as u16;
        let full = format!("{}/{}", self.objects[k].name, kp.link);
        let l = self.links.iter().find(|l| l.object == oid && l.name == full)?;
        let pose = iso_from(&self.data.xpos()[l.body], &self.data.xmat()[l.body]);
        let p = pose * nalgebra::Point3::from(Vector3::from(kp.position));
        Some((p.coords, pose.rotation * Vector3::from(kp.normal), l.link))
    }

    /// World pose of every object link.
    pub fn link_poses(&self) -> Vec<Isometry3<f64>> {
        self.links
            .iter()
            .map(|l| iso_from(&self.data.xpos()[l.body], &self.data.xmat()[l.body]))
            .collect()
    }

    /// Centre of the objects (mean of link positions) — the default gaze point.
    pub fn objects_center(&self) -> Option<[f64; 3]> {
        if self.links.is_empty() {
            return None;
        }
        let mut s = [0.0; 3];
        for l in &self.links {
            let p = self.data.xpos()[l.body];
            for d in 0..3 {
                s[d] += p[d];
            }
        }
        Some(s.map(|x| x / self.links.len() as f64))
    }

    /// Ray cast against the rendered geometry (groups 0–2) from the camera at `pose` through
    /// pixel (u, v): depth along the optical axis, None when nothing is hit. Robot geoms are
    /// part of the scene; the gripper body that holds the camera is excluded.
    pub fn ray_depth(
        &mut self,
        pose: &Isometry3<f64>,
        k: &crate::spec::Intrinsics,
        u: f64,
        v: f64,
    ) -> Option<f64> {
        let dc = Vector3::new((u - k.cx) / k.fx, (v - k.cy) / k.fy, 1.0);
        let dw = pose.rotation * dc;
        let p = pose.translation.vector;
        let groups = [1u8, 1, 1, 0, 0, 0];
        let (g, dist) = self.data.ray(
            &[p.x, p.y, p.z],
            &[dw.x, dw.y, dw.z],
            Some(&groups),
            true,
            Some(self.flange_body),
            None,
        );
        let _: Option<usize> = g;
        // mj_ray returns the distance in units of |vec|; with vec = R·(x, y, 1) that is z
        if dist >= 0.0 { Some(dist as mjtNum) } else { None }
    }

    /// Stable per-scene hash for derived seeds.
    pub fn seed_mix(seed: u64, tag: &str) -> u64 {
        seed ^ hash_str(tag).rotate_left(17)
    }
}
