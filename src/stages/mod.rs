//! The stage kinds, one file each, and the registry of them.
//!
//! This file and the kind files are compiled twice: into `don` (definitions
//! only: params, version, inputs, docs) and into `don-worker` with
//! `cfg(don_worker)`, which adds each kind's `run`. So kind files name the
//! library as `don::` (never `crate::`), and heavy crates only under
//! `cfg(don_worker)`. See ARCHITECTURE.md.

pub mod collect;
pub mod downsample;
pub mod evaluate;
pub mod fuse;
pub mod mask;
pub mod sample;
pub mod train;

/// Every stage kind of the project.
pub fn registry() -> don::kind::Registry {
    don::kind::Registry::new()
        .with(collect::kind())
        .with(fuse::kind())
        .with(mask::kind())
        .with(downsample::kind())
        .with(sample::kind())
        .with(train::kind())
        .with(evaluate::kind())
}
