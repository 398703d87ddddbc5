//! The `sample` stage's output, which `train` draws from: image pairs per
//! comparison type, and the matches of each pair.
//!
//! ```text
//! pools.json                    Pools (below)
//! matches/TYPE/NNNNNN.bin       the matches of pair NNNNNN of TYPE: little-endian
//!                               u32 pairs (pixel of A, pixel of B), row-major indices
//!                               (synthetic pairs: of the layered images)
//! ```

use crate::correspond::Match;
use anyhow::{Context, Result};
use don_vocab::Comparison;
use serde::{Deserialize, Serialize};
use std::collections::BTreeMap;
use std::path::Path;

#[derive(Debug, Clone, Serialize, Deserialize, PartialEq)]
pub struct Pair {
    pub scene_a: u64,
    pub frame_a: usize,
    pub scene_b: u64,
    pub frame_b: usize,
    /// Number of matches in the pair's match file (0 for types without matches).
    pub matches: usize,
    /// synthetic_multi_object only: the pair whose masked object is pasted
    /// over this one's images (`crate::layering`).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub overlay: Option<Overlay>,
}

/// The overlay of a synthetic multi-object pair: two frames of one
/// single-object scene, pasted over frames A and B at the same pixels.
#[derive(Debug, Clone, Serialize, Deserialize, PartialEq)]
pub struct Overlay {
    pub scene: u64,
    pub frame_a: usize,
    pub frame_b: usize,
    /// The match file holds the base's surviving matches first, this many,
    /// then the overlay's.
    pub base_matches: usize,
}

#[derive(Debug, Clone, Serialize, Deserialize, PartialEq)]
pub struct Pools {
    pub format: u32,
    pub width: u32,
    pub height: u32,
    /// Matches were drawn on mask A (false: over the whole image, the no-masking ablation).
    pub mask_matches: bool,
    /// Weights of the comparison types as declared.
    pub mixture: BTreeMap<Comparison, f64>,
    pub pools: BTreeMap<Comparison, Vec<Pair>>,
}

pub fn match_file(comparison: Comparison, pair: usize) -> String {
    format!("matches/{comparison}/{pair:06}.bin")
}

pub fn write_matches(path: &Path, matches: &[Match]) -> Result<()> {
    let mut bytes = Vec::with_capacity(matches.len() * 8);
    for m in matches {
        bytes.extend_from_slice(&m.a.to_le_bytes());
        bytes.extend_from_slice(&m.b.to_le_bytes());
    }
    std::fs::write(path, bytes).with_context(|| format!("cannot write {}", path.display()))
}

pub fn read_matches(path: &Path) -> Result<Vec<Match>> {
    let bytes = std::fs::read(path).with_context(|| format!("cannot read {}", path.display()))?;
    anyhow::ensure!(bytes.len() % 8 == 0, "{}: truncated match file", path.display());
    Ok(bytes
        .chunks_exact(8)
        .map(|c| Match {
            a: u32::from_le_bytes(c[..4].try_into().expect("4")),
            b: u32::from_le_bytes(c[4..].try_into().expect("4")),
        })
        .collect())
}

pub fn read_pools(dir: &Path) -> Result<Pools> {
    crate::scene::read_json(&dir.join("pools.json"))
}
