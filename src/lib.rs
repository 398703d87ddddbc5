//! `don`: Dense Object Nets as declared, cached pipelines.
//!
//! This crate is the orchestrator and the stage kinds' definitions; it links
//! neither libtorch nor MuJoCo. See ARCHITECTURE.md for the map.

extern crate self as don;

pub mod cache;
pub mod cli;
pub mod comparison;
pub mod diagnostic;
pub mod engine;
pub mod error;
pub mod firewall;
pub mod kind;
pub mod spec;
pub mod stages;
pub mod view;
pub mod worker;

/// The declared vocabulary, for the stage files (which name the library as `don::`).
pub use don_vocab as vocab;
pub use error::{Error, Result};
