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

/// The comparison types of the paper (§3.2–3.3), as `sample`'s mixture and
/// `train`'s mixture name them (the worker's tests check this list against
/// `don_dataset::pools::COMPARISON_TYPES`, which `don` does not link).
pub const COMPARISON_TYPES: &[&str] = &["single_object_within_scene", "single_object_across_scene", "different_object", "multi_object_within_scene", "synthetic_multi_object"];

/// A mixture names comparison types, each with a finite weight ≥ 0.
pub fn check_mixture(mixture: &std::collections::BTreeMap<String, f64>) -> Result<(), don::kind::ParamError> {
    for (k, w) in mixture {
        if !COMPARISON_TYPES.contains(&k.as_str()) {
            let hint = don::error::closest(k, COMPARISON_TYPES.iter().copied()).map_or(String::new(), |c| format!(" (did you mean `{c}`?)"));
            return Err(don::kind::ParamError::on("mixture", format!("unknown comparison type `{k}`{hint}; the types are: {}", COMPARISON_TYPES.join(", "))));
        }
        if !(*w >= 0.0 && w.is_finite()) {
            return Err(don::kind::ParamError::on("mixture", format!("weight of `{k}` must be ≥ 0")));
        }
    }
    Ok(())
}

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
