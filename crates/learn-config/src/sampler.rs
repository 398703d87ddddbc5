//! How many pixel pairs `don_learn::PoolSampler` draws for a pair.

/// How many pixel pairs a drawn pair carries.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct PoolSamplerConfig {
    /// Matches kept per pair at most (a seeded partial shuffle of its match file).
    pub max_matches: usize,
    /// Non-matches drawn per match (half on the object, half on the background).
    pub non_matches_per_match: usize,
    /// Pixel pairs of a comparison without matches (across scenes or objects).
    pub blind_non_matches: usize,
}

impl PoolSamplerConfig {
    /// At most 5000 matches a pair, the authors' 150 non-matches per match,
    /// and as many blind pairs as matches.
    pub const DEFAULT: PoolSamplerConfig = PoolSamplerConfig {
        max_matches: 5000,
        non_matches_per_match: 150,
        blind_non_matches: 5000,
    };
}

impl Default for PoolSamplerConfig {
    fn default() -> Self {
        PoolSamplerConfig::DEFAULT
    }
}
