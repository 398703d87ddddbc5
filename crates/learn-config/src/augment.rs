//! What `don_learn::augment` does to a training pair (its module doc says how).

use serde::{Deserialize, Serialize};

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct AugmentConfig {
    /// Background domain randomisation switch (standard-SO: on).
    pub domain_randomize: bool,
    /// Probability that one image's background is randomised (authors: 0.5).
    pub domain_randomize_probability: f64,
    /// Random 180° rotation switch.
    pub rotate_180: bool,
    /// Probability that one image is rotated (authors: 0.5).
    pub rotate_probability: f64,
    /// Photometric jitter's largest exposure change, EV, each image
    /// independently (0: off, nothing drawn).
    #[serde(default)]
    pub photometric_jitter_ev: f64,
    /// The largest in-plane rotation, degrees, each image independently
    /// (0: off, nothing drawn; left out of `config.json` at 0 so that
    /// models trained without it keep their bytes).
    #[serde(default, skip_serializing_if = "is_zero")]
    pub rotation_max_deg: f64,
    /// The largest zoom about the image's centre, each image independently
    /// (a factor `zoom_max^u`, `u ~ U(−1, 1)`: as far in as out; 1: off,
    /// nothing drawn; left out of `config.json` at 1 so that models trained
    /// without it keep their bytes).
    #[serde(default = "one", skip_serializing_if = "is_one")]
    pub zoom_max: f64,
}

impl AugmentConfig {
    /// The authors' (standard-SO); the three additions off.
    pub const DEFAULT: AugmentConfig = AugmentConfig {
        domain_randomize: true,
        domain_randomize_probability: 0.5,
        rotate_180: true,
        rotate_probability: 0.5,
        photometric_jitter_ev: 0.0,
        rotation_max_deg: 0.0,
        zoom_max: 1.0,
    };
}

impl Default for AugmentConfig {
    fn default() -> Self {
        AugmentConfig::DEFAULT
    }
}

fn is_zero(x: &f64) -> bool {
    *x == 0.0
}

fn one() -> f64 {
    1.0
}

fn is_one(x: &f64) -> bool {
    *x == 1.0
}
