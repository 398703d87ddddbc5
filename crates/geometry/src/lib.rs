//! don-geometry (docs to come)
pub mod camera;
pub mod downsample;
pub mod error;
pub mod image;
pub mod mask;
pub mod mesh;
pub mod plane;
pub mod quality;
pub mod raycast;
mod rng;
pub mod synthetic;
pub mod tsdf;

pub use error::{GeometryError, Result};
