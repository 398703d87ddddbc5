//! The simulator's ground truth (`gt/`, docs/scene-format.md): noiseless
//! depth, per-pixel object and link ids, link poses, true camera poses, and
//! from them the exact correspondence of a pixel in any other frame of the
//! same or another scene. For evaluate and tests only: these readers take the
//! `gt/` folder, which the stage context hands only to kinds that declare
//! they read ground truth.

use crate::correspond::Match;
use crate::pools::{Pair, match_file, read_matches};
use crate::scene::read_json;
use anyhow::Result;
use don_geometry::Keypoint;
use don_geometry::camera::{Intrinsics, Pose, pose_from_rows};
use don_geometry::image::{DepthImage, MaskImage, read_depth_png, read_mask_png};
use don_vocab::Comparison;
use serde::Deserialize;
use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

/// gt depth PNGs are in 0.1 mm.
pub const GT_DEPTH_SCALE: f64 = 0.0001;

#[derive(Debug, Clone, Deserialize)]
struct LinkEntry {
    link: u16,
    object: u16,
    name: String,
    world_from_link: [[f64; 4]; 4],
}

#[derive(Debug, Clone)]
pub struct Link {
    pub object: u16,
    /// Stable across scenes of the same object ("caterpillar/seg_3").
    pub name: String,
    pub world_from_link: Pose,
}

/// A scene's ground truth.
#[derive(Debug, Clone)]
pub struct SceneTruth {
    pub dir: PathBuf,
    pub camera: Intrinsics,
    pub poses: Vec<Pose>,
    pub links: BTreeMap<u16, Link>,
    depth_scale: f64,
}

/// One frame's ground truth.
#[derive(Debug, Clone)]
pub struct FrameTruth {
    pub depth: DepthImage,
    pub object: MaskImage,
    pub link: MaskImage,
    pub camera_to_world: Pose,
}

impl SceneTruth {
    /// `gt_dir` is the scene's `gt/` folder; `camera` its intrinsics (camera.json).
    pub fn open(gt_dir: &Path, camera: Intrinsics) -> Result<SceneTruth> {
        let entries: Vec<LinkEntry> = read_json(&gt_dir.join("links.json"))?;
        let mut links = BTreeMap::new();
        for e in entries {
            let pose = pose_from_rows(&e.world_from_link)
                .map_err(|x| anyhow::anyhow!("links.json: link {}: {x}", e.link))?;
            links.insert(e.link, Link { object: e.object, name: e.name, world_from_link: pose });
        }
        let meta: serde_json::Value =
            read_json(&gt_dir.join("meta.json")).unwrap_or(serde_json::Value::Null);
        let depth_scale =
            meta.get("depth_scale").and_then(|v| v.as_f64()).unwrap_or(GT_DEPTH_SCALE);
        let poses = crate::scene::read_poses(&gt_dir.join("poses.json"))?;
        Ok(SceneTruth { dir: gt_dir.to_path_buf(), camera, poses, links, depth_scale })
    }

    pub fn frame(&self, i: usize) -> Result<FrameTruth> {
        let p = |name: &str| self.dir.join(format!("{i:06}_{name}.png"));
        let e = |path: PathBuf| {
            move |x: don_geometry::GeometryError| anyhow::anyhow!("{}: {x}", path.display())
        };
        Ok(FrameTruth {
            depth: read_depth_png(p("depth"), self.depth_scale).map_err(e(p("depth")))?,
            object: read_mask_png(p("object")).map_err(e(p("object")))?,
            link: read_mask_png(p("link")).map_err(e(p("link")))?,
            camera_to_world: *self
                .poses
                .get(i)
                .ok_or_else(|| anyhow::anyhow!("gt/poses.json has no frame {i}"))?,
        })
    }

    /// The link of another scene with the same name.
    pub fn link_named(&self, name: &str) -> Option<(u16, &Link)> {
        self.links.iter().find(|(_, l)| l.name == name).map(|(id, l)| (*id, l))
    }
}

/// A keypoint of `object` in one scene: its link's id, and its world point and outward normal
/// through the link's pose there.
pub struct KeypointInScene {
    pub link_id: u16,
    pub point: nalgebra::Point3<f64>,
    pub normal: nalgebra::Vector3<f64>,
}

impl SceneTruth {
    /// Where `keypoint` of `object` is in this scene (None: the scene has no such link).
    pub fn keypoint(&self, object: &str, keypoint: &Keypoint) -> Option<KeypointInScene> {
        let (link_id, link) = self.link_named(&format!("{object}/{}", keypoint.link))?;
        Some(KeypointInScene {
            link_id,
            point: link.world_from_link * nalgebra::Point3::from(keypoint.position),
            normal: link.world_from_link.rotation * nalgebra::Vector3::from(keypoint.normal),
        })
    }

    /// The pixel of frame `i` that shows the keypoint, with how squarely its surface faces the
    /// camera (cosine; below 0 past its normal), or None where it leaves the image or is
    /// hidden. The pixel is the nearest, within 2 px of the projection, that shows the
    /// keypoint's link at its depth (±6 mm): a keypoint on a silhouette projects half a pixel
    /// off it. The depth decides, not the normal: a point on a rounded end (the caterpillar's
    /// tail, whose normal points along the body) is in view from above where its normal
    /// faces slightly away, and a point that faces away on a solid part is behind its front.
    pub fn keypoint_pixel(
        &self,
        frame: &FrameTruth,
        i: usize,
        k: &KeypointInScene,
    ) -> Option<(f64, u32, u32)> {
        let pose = self.poses.get(i)?;
        let pc = pose.inverse() * k.point;
        let uv = self.camera.project(&pc)?;
        let facing = k.normal.dot(&(pose.translation.vector - k.point.coords).normalize());
        let (w, h) = (self.camera.width as i64, self.camera.height as i64);
        let mut pick: Option<(f64, u32, u32)> = None;
        for dv in -2i64..=2 {
            for du in -2i64..=2 {
                let (u, v) = (uv.x.round() as i64 + du, uv.y.round() as i64 + dv);
                if u < 0 || v < 0 || u >= w || v >= h {
                    continue;
                }
                let (u, v) = (u as u32, v as u32);
                let on = frame.link.get(u, v) == k.link_id
                    && (frame.depth.get(u, v) as f64 - pc.z).abs() < 0.006;
                let d = (u as f64 - uv.x).powi(2) + (v as f64 - uv.y).powi(2);
                if on && pick.is_none_or(|q| d < q.0) {
                    pick = Some((d, u, v));
                }
            }
        }
        pick.map(|(_, u, v)| (facing, u, v))
    }

    /// The frame that shows the keypoint's surface largest and the pixel there
    /// ([`SceneTruth::keypoint_pixel`]): where a user would click it. A small patch facing the
    /// camera at cosine c from distance d covers c/d² of the image (up to the focal length):
    /// the most squarely facing frame alone can be one where the object is small and far.
    pub fn best_keypoint_view(&self, k: &KeypointInScene) -> Result<Option<(usize, u32, u32)>> {
        let mut best: Option<(f64, usize, u32, u32)> = None;
        for (i, pose) in self.poses.iter().enumerate() {
            // Only frames that would beat the best so far are read.
            let to_camera = pose.translation.vector - k.point.coords;
            let facing = k.normal.dot(&to_camera.normalize());
            let size = facing / to_camera.norm_squared();
            if facing <= 0.0 || best.is_some_and(|b| b.0 >= size) {
                continue;
            }
            if let Some((_, u, v)) = self.keypoint_pixel(&self.frame(i)?, i, k) {
                best = Some((size, i, u, v));
            }
        }
        Ok(best.map(|(_, i, u, v)| (i, u, v)))
    }
}

/// Where pixel `a` of frame `fa` (scene `sa`) is seen in frame `fb` (scene
/// `sb`, possibly the same scene): `None` if A has no depth there, the point
/// leaves B's view, or it is hidden there (B's depth at that pixel differs
/// from the point's by more than `tolerance_m`). Which link B sees there does
/// not matter: the point moved with its own link, and where B sees a
/// neighbouring link at the point's depth (the links of a jointed object
/// meet), the point is on the visible surface.
pub fn exact_match(
    sa: &SceneTruth,
    fa: &FrameTruth,
    a: u32,
    sb: &SceneTruth,
    fb: &FrameTruth,
    tolerance_m: f64,
) -> Option<u32> {
    let w = sa.camera.width;
    let z = fa.depth.data[a as usize] as f64;
    if z <= 0.0 {
        return None;
    }
    let world_a = fa.camera_to_world * sa.camera.backproject((a % w) as f64, (a / w) as f64, z);
    let same_scene = std::ptr::eq(sa, sb) || sa.dir == sb.dir;
    let link_a = fa.link.data[a as usize];
    // Link 0 is the static world (table, floor): it corresponds to itself
    // within a scene and to nothing across scenes.
    let world_b = if link_a == 0 {
        if !same_scene {
            return None;
        }
        world_a
    } else {
        let la = sa.links.get(&link_a)?;
        let lb = if same_scene { la } else { sb.link_named(&la.name)?.1 };
        lb.world_from_link * (la.world_from_link.inverse() * world_a)
    };
    let in_b = fb.camera_to_world.inverse() * world_b;
    let (ub, vb) = sb.camera.pixel_of(&in_b)?;
    let bi = vb * sb.camera.width + ub;
    let seen = fb.depth.data[bi as usize] as f64;
    ((seen - in_b.z).abs() <= tolerance_m).then_some(bi)
}

/// The visibility tolerance of [`MatchTruth`]: a match's true point counts
/// as seen in B when the noiseless depth at its pixel is within 5 mm. Looser
/// than sampling's 3 mm on purpose: sampling tests reprojected depth against
/// the reconstruction's depth at the sub-pixel reprojection, this tests the
/// true point against the depth at the nearest pixel centre, which on a
/// surface seen at a slant differs by a few millimetres from the point's own.
pub const MATCH_TRUTH_TOLERANCE_M: f64 = 0.005;

/// A pool's matches against the exact correspondences (the sample stage's
/// quality report), counted over pairs.
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct MatchTruth {
    pub checked: usize,
    /// Within 2 px of the exact correspondence in B.
    pub within_2px: usize,
    /// Hidden in B or off the surface in A, as the truth says.
    pub hidden: usize,
    /// Synthetic pairs: the base's surviving matches that lie under the
    /// overlay's true silhouette (occluded: they should have been dropped).
    pub under_overlay: usize,
}

impl MatchTruth {
    /// Adds pair `pair` with its `matches`; each layer (the base, then any
    /// overlay) is checked against its own scene's truth, `truth(scene)`.
    pub fn add_pair(
        &mut self,
        pair: &Pair,
        matches: &[Match],
        truth: &mut impl FnMut(u64) -> Result<SceneTruth>,
    ) -> Result<()> {
        // (scene, frame A, frame B, matches) per layer: the base, then any overlay.
        let mut layers = vec![(pair.scene_a, pair.frame_a, pair.frame_b, matches)];
        if let Some(o) = &pair.overlay {
            layers = vec![
                (pair.scene_a, pair.frame_a, pair.frame_b, &matches[..o.base_matches]),
                (o.scene, o.frame_a, o.frame_b, &matches[o.base_matches..]),
            ];
        }
        for (layer, (scene, frame_a, frame_b, ms)) in layers.iter().copied().enumerate() {
            let truth = truth(scene)?;
            let (fa, fb) = (truth.frame(frame_a)?, truth.frame(frame_b)?);
            if layer == 1 {
                self.under_overlay += layers[0]
                    .3
                    .iter()
                    .filter(|m| {
                        fa.object.data[m.a as usize] > 0 || fb.object.data[m.b as usize] > 0
                    })
                    .count();
            }
            let w = truth.camera.width;
            for m in ms {
                self.checked += 1;
                match exact_match(&truth, &fa, m.a, &truth, &fb, MATCH_TRUTH_TOLERANCE_M) {
                    Some(t) => {
                        let d = ((t % w) as f64 - (m.b % w) as f64)
                            .hypot((t / w) as f64 - (m.b / w) as f64);
                        self.within_2px += usize::from(d <= 2.0);
                    }
                    None => self.hidden += 1,
                }
            }
        }
        Ok(())
    }

    /// The first `max_pairs` pairs of `comparison`'s pool (the `sample`
    /// artifact at `pools`), each layer against the truth of its scene in
    /// the scans at `scans` (their `scenes/NNNNNN/gt/`).
    pub fn of_pool(
        scans: &Path,
        pools: &Path,
        comparison: Comparison,
        pairs: &[Pair],
        max_pairs: usize,
    ) -> Result<MatchTruth> {
        let mut truths: BTreeMap<u64, SceneTruth> = BTreeMap::new();
        let mut open = |scene: u64| -> Result<SceneTruth> {
            if let Some(t) = truths.get(&scene) {
                return Ok(t.clone());
            }
            let dir = scans.join(crate::scene::names::scene_dir(scene));
            let t =
                SceneTruth::open(&dir.join("gt"), crate::scene::Scene::open(dir.clone())?.camera)?;
            truths.insert(scene, t.clone());
            Ok(t)
        };
        let mut t = MatchTruth::default();
        for (i, pair) in pairs.iter().enumerate().take(max_pairs) {
            t.add_pair(pair, &read_matches(&pools.join(match_file(comparison, i)))?, &mut open)?;
        }
        Ok(t)
    }

    /// A count as a share of the matches checked (0 when none were).
    pub fn share(&self, count: usize) -> f64 {
        count as f64 / self.checked.max(1) as f64
    }
}
