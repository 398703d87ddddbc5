//! The seedable generator for pixel sampling: don-geometry's SplitMix64
//! (nanoseconds a draw, the same stream on every machine for a seed).

pub use don_geometry::rng::SplitMix64;
