//! Seeds are data: one seed per run, every random stream derived from it by name and index (no thread
//! RNG anywhere), so the same seed gives the same run.

use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

/// SplitMix64 finaliser: a well-mixed 64-bit hash.
fn mix(mut z: u64) -> u64 {
    z = z.wrapping_add(0x9E37_79B9_7F4A_7C15);
    z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
    z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
    z ^ (z >> 31)
}

/// Named random streams derived from a run seed.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Stream {
    /// Object start poses of an episode.
    Starts,
    /// Sensor noise of an episode.
    Sensor,
    /// Operator behaviour of an episode.
    Operator,
    /// Exploration noise of an online episode.
    Exploration,
    /// Replay sampling of a learner step.
    Replay,
    /// Start poses of evaluation trials (disjoint from the online episodes' starts).
    Evaluation,
    /// Coverage perturbations of a demonstration episode (`torl collect`).
    Coverage,
    /// Flow noise of a learned reference in an episode.
    Reference,
}

/// The sub-seed of `stream` for item `index` (e.g. the episode number) of the run seeded `seed`.
pub fn derive(seed: u64, stream: Stream, index: u64) -> u64 {
    mix(mix(mix(seed) ^ (stream as u64 + 1)) ^ index)
}

/// A deterministic RNG for `stream`, item `index`, of the run seeded `seed`.
pub fn rng(seed: u64, stream: Stream, index: u64) -> ChaCha8Rng {
    ChaCha8Rng::seed_from_u64(derive(seed, stream, index))
}

/// One N(0, 1) sample from `rng` (Box–Muller; no distributions dependency for one function).
pub fn standard_normal(rng: &mut ChaCha8Rng) -> f64 {
    let u1: f64 = rng.random_range(f64::EPSILON..1.0);
    let u2: f64 = rng.random_range(0.0..1.0);
    (-2.0 * u1.ln()).sqrt() * (2.0 * std::f64::consts::PI * u2).cos()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn streams_and_indices_differ_and_repeat() {
        assert_eq!(derive(1, Stream::Starts, 3), derive(1, Stream::Starts, 3));
        assert_ne!(derive(1, Stream::Starts, 3), derive(1, Stream::Starts, 4));
        assert_ne!(derive(1, Stream::Starts, 3), derive(1, Stream::Sensor, 3));
        assert_ne!(derive(1, Stream::Starts, 3), derive(2, Stream::Starts, 3));
    }
}
