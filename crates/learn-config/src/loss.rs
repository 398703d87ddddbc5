//! The pixelwise contrastive loss's options (`don_learn::loss` computes it;
//! its module doc says what each option does to the equations).

use serde::{Deserialize, Serialize};

pub use don_vocab::NonMatchCombine;

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct LossConfig {
    /// `M_masked` (authors: 0.5).
    pub margin_masked: f64,
    /// `M_background` (authors: 0.5).
    pub margin_background: f64,
    /// Margin of the cross-object loss (authors: `M_background`, 0.5).
    pub margin_cross_object: f64,
    /// Eq. 5 instead of eq. 2 for within-scene and across-scene pairs.
    pub hard_negative_scaling: bool,
    /// Eq. 5 for the cross-object loss (the paper: on).
    pub hard_negative_scaling_cross_object: bool,
    pub non_match_combine: NonMatchCombine,
    /// Within a scene, `L = w_m · L_matches + w_n · L_non-matches`: `w_m`
    /// (authors' `match_loss_weight`, 1). Left out of a saved config at 1,
    /// so configs of runs that never set it read as before.
    #[serde(default = "one", skip_serializing_if = "is_one")]
    pub match_weight: f64,
    /// `w_n` (authors' `non_match_loss_weight`, 1).
    #[serde(default = "one", skip_serializing_if = "is_one")]
    pub non_match_weight: f64,
    /// Non-match hinge terms weighted by their pixel distance from the true
    /// match in B (authors' `use_l2_pixel_loss_on_*_non_matches`); `None`: off.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub pixel_weighting: Option<PixelWeighting>,
}

impl LossConfig {
    /// The authors' defaults (standard-SO).
    pub const DEFAULT: LossConfig = LossConfig {
        margin_masked: 0.5,
        margin_background: 0.5,
        margin_cross_object: 0.5,
        hard_negative_scaling: true,
        hard_negative_scaling_cross_object: true,
        non_match_combine: NonMatchCombine::Pooled,
        match_weight: 1.0,
        non_match_weight: 1.0,
        pixel_weighting: None,
    };
}

impl Default for LossConfig {
    fn default() -> Self {
        LossConfig::DEFAULT
    }
}

/// The authors' l2-pixel weighting of non-matches: the hinge term of a
/// non-match at B pixel `u` drawn for the match `(u_a, u_b)` is multiplied
/// by `min(‖u − u_b‖₂, M_pixel) / M_pixel` (pixels), so non-matches near
/// the true match push less. Hard negatives are counted before weighting.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct PixelWeighting {
    /// Weight the masked (on-object) non-matches (their star_bot config: on).
    pub masked: bool,
    /// Weight the background non-matches.
    pub background: bool,
    /// `M_pixel`, pixels (authors: [`PixelWeighting::AUTHORS_MAX_DISTANCE_PX`]).
    pub max_distance_px: f64,
}

impl PixelWeighting {
    /// The authors' `M_pixel`.
    pub const AUTHORS_MAX_DISTANCE_PX: f64 = 50.0;
}

fn one() -> f64 {
    1.0
}

fn is_one(x: &f64) -> bool {
    *x == 1.0
}
