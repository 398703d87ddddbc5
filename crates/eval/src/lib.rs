//! Measuring dense descriptors the way the paper does (§5.1, Figures 3–4),
//! with ground-truth correspondences supplied by the caller (here: the
//! simulator's exact ones), and drawing the results.
//!
//! - [`metrics`]: for a true match (u_a, u_b), the best match û_b = argmin
//!   over B of the descriptor distance to d_a(u_a) (eq. 6), over the whole
//!   image and restricted to mask B; per-match rows with the authors' column
//!   names; summaries (medians, fraction under normalised-pixel-error
//!   thresholds, area above the 3D-error CDF).
//! - [`plot`]: small PNG charts (CDF curves, scatter plots) drawn without a
//!   plotting stack: lines, markers, axes, ticks and a built-in bitmap font.
//!
//! Knows nothing about TOML, the cache, MuJoCo or tch: descriptors come in as
//! plain `f32` arrays.

pub mod font;
pub mod metrics;
pub mod plot;
pub mod suite;
