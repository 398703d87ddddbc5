//! The rig's measures that the world, what varies between days and the hand share: the
//! table, the finger stroke, the lights.

use nalgebra::Vector3;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use serde::{Deserialize, Serialize};

/// WSG 50 finger stroke per finger (metres; 110 mm in total).
pub const FINGER_STROKE: f64 = 0.055;
/// Table top extent in x (metres) and half extent in y; the top is the plane z = 0.
pub const TABLE_X: (f64, f64) = (-0.15, 1.25);
pub const TABLE_HALF_Y: f64 = 0.9;

/// Lights of one scene.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Light {
    pub pos: [f64; 3],
    pub dir: [f64; 3],
    pub diffuse: [f64; 3],
    pub specular: [f64; 3],
}

#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Lighting {
    pub lights: Vec<Light>,
    pub headlight_ambient: f64,
    pub headlight_diffuse: f64,
}

impl Lighting {
    /// Lights drawn from the scene seed; `variation` 0 gives the fixed default rig lighting.
    pub fn sample(seed: u64, variation: f64, target: [f64; 3]) -> Lighting {
        let mut rng = ChaCha8Rng::seed_from_u64(seed ^ 0x11_6477);
        let var = variation.clamp(0.0, 2.0);
        let n = if var > 0.0 { rng.random_range(2..4) } else { 2 };
        let mut lights = Vec::new();
        for k in 0..n {
            let base_az = k as f64 * std::f64::consts::TAU / n as f64 + 0.6;
            let az = base_az + var * rng.random_range(-0.8..0.8);
            let dist = 1.2 + var * rng.random_range(-0.4..0.6);
            let height = 1.6 + var * rng.random_range(-0.4..0.8);
            let pos = [target[0] + dist * az.cos(), target[1] + dist * az.sin(), height];
            let d = Vector3::new(target[0] - pos[0], target[1] - pos[1], target[2] - pos[2])
                .normalize();
            let intensity = 0.45 + var * rng.random_range(-0.2..0.25);
            // colour temperature: warm ↔ cool tint
            let warm = var * rng.random_range(-1.0..1.0);
            let tint = [1.0 + 0.12 * warm, 1.0 + 0.02 * warm.abs(), 1.0 - 0.15 * warm];
            lights.push(Light {
                pos,
                dir: [d.x, d.y, d.z],
                diffuse: tint.map(|t| (t * intensity).clamp(0.0, 1.0)),
                specular: [0.25 * intensity; 3],
            });
        }
        Lighting {
            lights,
            headlight_ambient: 0.25 + var * rng.random_range(-0.1..0.1),
            headlight_diffuse: 0.15 + var * rng.random_range(-0.08..0.1),
        }
    }
}
