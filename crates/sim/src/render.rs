//! Offscreen OpenGL rendering of the wrist camera (EGL, Mesa llvmpipe when there is no GPU).
//!
//! **Speed choice.** The model sets `<quality offsamples="0">` (no multisampling) and every light
//! `castshadow="false"` (plus `mjRND_SHADOW` off): on llvmpipe anti-aliasing and shadow maps
//! cost 5–6× (13–16 fps → 80–93 fps RGB+depth at 640×480, SETUP-NOTES). Without multisampling,
//! depth is sampled exactly at pixel centres, so it agrees with ray casting to ~µm, which the
//! ground truth needs; RGB edges alias a little, which a real Carmine's RGB does too. Skybox,
//! fog, haze and reflections are off as well.
//!
//! **Camera.** [`MjRenderer`] only serves as the owner of the EGL context (it is never used
//! to draw). Drawing uses an own `MjvScene` + `MjrContext` with a *user* camera whose OpenGL
//! frustum is set from the pinhole intrinsics, principal point included:
//! left = −(cx + ½)·n/fx, right = (W − cx − ½)·n/fx, bottom = −(H − cy − ½)·n/fy,
//! top = (cy + ½)·n/fy (pixel centres at integer coordinates). The same scene renders the
//! segmentation pass (`mjRND_SEGMENT | mjRND_IDCOLOR`), whose colour encodes the scene-geom
//! index + 1.
//!
//! A `Renderer` must stay on the thread that created it (the GL context is current there).

use crate::spec::Intrinsics;
use mujoco_rs::mujoco_c::{mjtObj, mjtRndFlag_};
use mujoco_rs::prelude::*;
use mujoco_rs::renderer::MjRenderer;
use mujoco_rs::wrappers::mj_rendering::MjrContext;
use mujoco_rs::wrappers::mj_visualization::MjvScene;
use nalgebra::{Isometry3, Vector3};
use std::sync::Arc;

/// Near and far clip planes (metres).
pub const ZNEAR: f64 = 0.02;
pub const ZFAR: f64 = 12.0;

/// One rendered view: rows top first.
#[derive(Clone, Debug, Default)]
pub struct RenderedFrame {
    pub width: usize,
    pub height: usize,
    /// 8-bit RGB.
    pub rgb: Vec<u8>,
    /// Depth along the optical axis (metres); 0 where nothing was hit.
    pub depth: Vec<f32>,
    /// Model geom id per pixel; −1 for background.
    pub geom: Vec<i32>,
}

pub struct Renderer {
    // field order = drop order: scene and context go while the GL context (`_gl`) still lives
    scene: MjvScene,
    context: MjrContext,
    _gl: MjRenderer,
    cam: MjvCamera,
    opt: MjvOption,
    pert: MjvPerturb,
    width: usize,
    height: usize,
    raw_rgb: Vec<u8>,
    raw_depth: Vec<f32>,
}

impl Renderer {
    pub fn new(model: &MjModel, width: u32, height: u32) -> anyhow::Result<Renderer> {
        let gl = MjRenderer::builder()
            .width(width)
            .height(height)
            .rgb(false)
            .depth(false)
            .build(model)
            .map_err(|e| anyhow::anyhow!("cannot open an offscreen GL context (EGL): {e}"))?;
        // SAFETY: the renderer above made its GL context current on this thread; it outlives
        // `context` (field order) and never leaves this thread (Renderer is !Send via MjRenderer).
        let mut context = unsafe { MjrContext::new(model) };
        context.offscreen();
        let mut scene = MjvScene::new(model, model.ffi().ngeom as usize + 50);
        unsafe {
            let s = scene.ffi_mut();
            for f in [
                mjtRndFlag_::mjRND_SHADOW,
                mjtRndFlag_::mjRND_SKYBOX,
                mjtRndFlag_::mjRND_REFLECTION,
                mjtRndFlag_::mjRND_FOG,
                mjtRndFlag_::mjRND_HAZE,
            ] {
                s.flags[f as usize] = 0;
            }
        }
        let (w, h) = (width as usize, height as usize);
        Ok(Renderer {
            scene,
            context,
            _gl: gl,
            cam: MjvCamera::new_user(),
            opt: MjvOption::default(),
            pert: MjvPerturb::default(),
            width: w,
            height: h,
            raw_rgb: vec![0; w * h * 3],
            raw_depth: vec![0.0; w * h],
        })
    }

    fn set_camera(&mut self, pose: &Isometry3<f64>, k: &Intrinsics) {
        let (n, f) = (ZNEAR, ZFAR);
        let (w, h) = (self.width as f64, self.height as f64);
        let fwd = pose.rotation * Vector3::z();
        let up = -(pose.rotation * Vector3::y());
        let p = pose.translation.vector;
        let left = -(k.cx + 0.5) * n / k.fx;
        let right = (w - k.cx - 0.5) * n / k.fx;
        let bottom = -(h - k.cy - 0.5) * n / k.fy;
        let top = (k.cy + 0.5) * n / k.fy;
        // SAFETY: plain data writes into the scene's camera structs.
        unsafe {
            for c in self.scene.ffi_mut().camera.iter_mut() {
                c.pos = [p.x as f32, p.y as f32, p.z as f32];
                c.forward = [fwd.x as f32, fwd.y as f32, fwd.z as f32];
                c.up = [up.x as f32, up.y as f32, up.z as f32];
                c.frustum_center = ((left + right) / 2.0) as f32;
                c.frustum_width = ((right - left) / 2.0) as f32;
                c.frustum_bottom = bottom as f32;
                c.frustum_top = top as f32;
                c.frustum_near = n as f32;
                c.frustum_far = f as f32;
                c.orthographic = 0;
            }
        }
    }

    fn set_segment(&mut self, on: bool) {
        unsafe {
            let s = self.scene.ffi_mut();
            s.flags[mjtRndFlag_::mjRND_SEGMENT as usize] = on as u8;
            s.flags[mjtRndFlag_::mjRND_IDCOLOR as usize] = on as u8;
        }
    }

    /// Renders RGB + depth (and, with `segment`, the geom id pass) from camera pose `pose`
    /// (camera-to-world, OpenCV axes) into `out`.
    pub fn render(
        &mut self,
        data: &mut MjData<Arc<MjModel>>,
        pose: &Isometry3<f64>,
        k: &Intrinsics,
        segment: bool,
        out: &mut RenderedFrame,
    ) -> anyhow::Result<()> {
        anyhow::ensure!(
            k.width as usize == self.width && k.height as usize == self.height,
            "intrinsics are for {}x{}, renderer is {}x{}",
            k.width,
            k.height,
            self.width,
            self.height
        );
        let (w, h) = (self.width, self.height);
        out.width = w;
        out.height = h;
        out.rgb.resize(w * h * 3, 0);
        out.depth.resize(w * h, 0.0);
        self.set_camera(pose, k);
        self.set_segment(false);
        self.scene.update(data, &self.opt, &self.pert, &mut self.cam);
        self.set_camera(pose, k);
        let vp = MjrRectangle::new(0, 0, w as i32, h as i32);
        self.context.offscreen();
        self.scene.render(&vp, &self.context);
        self.context
            .read_pixels(Some(&mut self.raw_rgb), Some(&mut self.raw_depth), &vp)
            .map_err(|e| anyhow::anyhow!("read pixels: {e:?}"))?;
        let (n, f) = (ZNEAR as f32, ZFAR as f32);
        for y in 0..h {
            let src = (h - 1 - y) * w;
            let dst = y * w;
            out.rgb[dst * 3..(dst + w) * 3].copy_from_slice(&self.raw_rgb[src * 3..(src + w) * 3]);
            for x in 0..w {
                let z = self.raw_depth[src + x];
                out.depth[dst + x] =
                    if z >= 1.0 - 1e-7 { 0.0 } else { n / (1.0 - z * (1.0 - n / f)) };
            }
        }
        if segment {
            out.geom.resize(w * h, -1);
            self.set_segment(true);
            self.scene.render(&vp, &self.context);
            self.set_segment(false);
            self.context
                .read_pixels(Some(&mut self.raw_rgb), None, &vp)
                .map_err(|e| anyhow::anyhow!("read pixels: {e:?}"))?;
            let geoms = self.scene.geoms();
            let lut: Vec<i32> = geoms
                .iter()
                .map(|g| if g.objtype == mjtObj::mjOBJ_GEOM as i32 { g.objid } else { -1 })
                .collect();
            for y in 0..h {
                let src = (h - 1 - y) * w;
                for x in 0..w {
                    let p = &self.raw_rgb[(src + x) * 3..(src + x) * 3 + 3];
                    let id = p[0] as usize | (p[1] as usize) << 8 | (p[2] as usize) << 16;
                    out.geom[y * w + x] = if id == 0 || id > lut.len() { -1 } else { lut[id - 1] };
                }
            }
        }
        Ok(())
    }
}
