//! Named points on an object's surface, fixed to one of its links.

use serde::{Deserialize, Serialize};

/// A named point on an object's surface, exact in its link's frame (the simulator computes it
/// from the same numbers that shape the mesh), with the outward surface normal there.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Keypoint {
    /// A `don_vocab::Keypoint`'s name ("tail", "heel", …; the vocabulary says which class has which).
    pub name: String,
    /// Link (rigid body) the point is fixed to, e.g. "seg_8".
    pub link: String,
    pub position: [f64; 3],
    pub normal: [f64; 3],
}
