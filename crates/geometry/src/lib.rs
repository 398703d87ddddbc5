//! Geometry for `don`, the Dense Object Nets reproduction: camera model and
//! poses, TSDF fusion, ray-cast depth and object masks from the fused
//! reconstruction, marching cubes, pose-diversity downsampling and quality
//! metrics (paper, Appendix B). Pure Rust: typed values and slices in, typed
//! results out; no file formats beyond 16-bit PNG, PLY and the volume's own
//! binary file, nothing about stages, caches or the simulator.
//!
//! # Conventions (those of `docs/scene-format.md`)
//! * Camera frame: OpenCV (x right, y down, z forward). Pixel centres at
//!   integer coordinates, top-left pixel (0, 0). Depth = camera z (not range).
//! * A [`camera::Pose`] (`Isometry3<f64>`) is always `camera_to_world`;
//!   [`camera::pose_from_rows`] reads the row-major 4×4 of `poses.json`.
//! * World: z up, table top at z = 0 (the mask stage still *finds* the table
//!   plane rather than assuming it; `z up` is only its prior).
//! * Depth images ([`image::DepthImage`]) are `f32` metres with 0 = missing;
//!   on disk 16-bit grey PNG in units of `depth_scale`.
//!
//! # Fusion ([`tsdf`])
//! Curless & Levoy weighted averaging of projective, truncated signed
//! distances into voxels at the grid points of a declared workspace box.
//! Memory: bricks of 8³ voxels allocated on demand (only around observed
//! surfaces) behind a dense `u32` brick index — O(1) lookups without hashing,
//! 3 KiB per brick (`i16` distance, `f32` weight), 128 KiB of index per m³ at
//! 4 mm. A 1 m³ workspace stored densely would take 125 MB; the benchmark
//! scene's volume takes about 5 MB. Two deviations from plain Curless & Levoy,
//! both parameters: samples behind the surface are down-weighted linearly
//! to 0 at −truncation (Bylow et al. 2013; on the synthetic scenes p95 error
//! on object pixels 3.6 mm → 2.1 mm), and pixels within 2 px of the far
//! side of an occluding edge are not integrated (the sensor's edges wobble
//! by about a pixel; their free-space samples would erode objects at their
//! silhouettes: on the quickstart's scans, p95 within 2 px of a depth edge
//! 36 mm with no filter, 13.6 mm with a 1-px one, 7.0 mm with 2 px, see
//! `examples/scan_quality.rs`).
//! Integration is parallel over bricks with rayon and deterministic.
//!
//! # Invariants
//! * A voxel's weight is 0 ⇔ its distance is unobserved (`None` from every
//!   accessor); observed distances lie in `[−trunc, +trunc]`.
//! * Voxel `(i, j, k)` is at `origin + voxel_size·(i, j, k)`; brick `b`
//!   holds voxels `8b … 8b + 7`.
//! * The same inputs in the same order give bit-identical volumes (bricks are
//!   allocated in sorted order; each voxel's updates are sequential).
//! * Everything derived for ray casting (brick distance field, surface-brick
//!   list) is rebuilt lazily after each integration.
//!
//! # Rendering ([`raycast`], [`mask`])
//! Depth is rendered by marching rays through the TSDF with trilinear
//! interpolation and sub-voxel zero-crossing refinement; the same marcher
//! renders anything derived from the hit point ([`raycast::render_with`]),
//! which is how object masks are rendered with occlusion: the mask stage
//! fits the table plane to the reconstruction's surface points (RANSAC +
//! least squares), keeps surface voxels above it within its extent, labels
//! their connected components (one id per object, small ones dropped), grows
//! the labels a little and shades each ray hit with the label of its voxel
//! unless the hit is on the table. Component ids are ordered by size and are
//! not the simulator's object ids; [`quality::match_labels`] pairs them up.
//!
//! # Meshes ([`mesh`])
//! Marching cubes with a triangulation table generated at start-up from a
//! face-consistent rule (watertight, outward normals), shared vertices, and
//! PLY read/write (binary little-endian or ASCII).
//!
//! # Test scenes ([`synthetic`])
//! Analytic table-top scenes rendered by exact ray–primitive intersection,
//! robot-like camera orbits and a Carmine-like depth noise model: the
//! independent truth the crate's tests and benchmark measure against.
// `!(x > 0.0)` is used on purpose throughout: it is true for NaN as well.
#![allow(clippy::neg_cmp_op_on_partial_ord)]
// Index loops over several parallel arrays read better than zipped iterators.
#![allow(clippy::needless_range_loop)]

pub mod camera;
pub mod downsample;
pub mod error;
pub mod image;
pub mod keypoint;
pub mod mask;
pub mod mesh;
pub mod plane;
pub mod quality;
pub mod raycast;
pub mod rng;
pub mod survey;
pub mod synthetic;
pub mod tsdf;

pub use error::{GeometryError, Result};
pub use keypoint::Keypoint;
