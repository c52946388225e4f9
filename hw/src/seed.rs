//! Seeds are data: one seed per run, every random stream derived from it by name and index (no thread
//! RNG anywhere), so the same seed gives the same run.
//!
//! It lives in the lowest crate because the simulator (starts, sensor noise, operator), the
//! learner (replay sampling) and the rig's episodes all draw from the same named streams.
//! `torl_sim::seed` re-exports it. A stream's number is part of every seed derived from it: the
//! discriminants are explicit and pinned by a test, so adding or reordering a stream cannot
//! silently change the seeds of existing runs.

use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

/// SplitMix64 finaliser: a well-mixed 64-bit hash.
fn mix(mut z: u64) -> u64 {
    z = z.wrapping_add(0x9E37_79B9_7F4A_7C15);
    z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
    z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
    z ^ (z >> 31)
}

/// Named random streams derived from a run seed. The discriminant is the stream's number in
/// [`derive()`]; never change one (append new streams with new numbers).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
#[repr(u64)]
pub enum Stream {
    /// Object start poses of an episode.
    Starts = 0,
    /// Sensor noise of an episode.
    Sensor = 1,
    /// Operator behaviour of an episode.
    Operator = 2,
    /// Exploration noise of an online episode.
    Exploration = 3,
    /// Replay sampling of a learner step.
    Replay = 4,
    /// Start poses of evaluation trials (disjoint from the online episodes' starts).
    Evaluation = 5,
    /// Coverage perturbations of a demonstration episode (`torl collect`).
    Coverage = 6,
    /// Flow noise of a learned reference in an episode.
    Reference = 7,
    /// Pad packets a rehearsal's emulated lossy link drops (`--emulator-packet-loss`).
    PacketLoss = 8,
    /// When the privileged expert takes over from a learned reference (DAgger collection).
    Takeover = 9,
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

    /// Every derived seed of every run ever made depends on these; they were computed with the
    /// implicit discriminants (declaration order) the enum had before they were made explicit.
    #[test]
    fn derived_seeds_are_pinned_for_every_stream() {
        let pinned: [(Stream, u64, u64); 10] = [
            (
                Stream::Starts,
                0x44e5_b981_00c6_7fb0,
                15_068_375_702_381_615_036,
            ),
            (
                Stream::Sensor,
                0xd5f0_95a9_9714_7825,
                12_322_787_970_845_588_431,
            ),
            (
                Stream::Operator,
                0x3843_e307_8bb8_61c8,
                6_171_229_129_169_359_140,
            ),
            (
                Stream::Exploration,
                0x7931_eb5d_1fed_59b7,
                13_090_181_044_139_511_462,
            ),
            (
                Stream::Replay,
                0x01eb_d290_bd8b_65f5,
                17_028_090_436_427_168_972,
            ),
            (
                Stream::Evaluation,
                0x8e13_655c_158a_c3b5,
                969_120_692_449_809_156,
            ),
            (
                Stream::Coverage,
                0x4e6c_cac8_3849_c89a,
                10_351_200_905_790_792_423,
            ),
            (
                Stream::Reference,
                0xeea5_1011_2912_43eb,
                6_977_424_263_833_836_186,
            ),
            (
                Stream::PacketLoss,
                4_315_592_076_730_608_222,
                1_007_535_059_185_870_046,
            ),
            (
                Stream::Takeover,
                13_384_599_965_048_740_418,
                5_043_424_772_485_543_242,
            ),
        ];
        for (i, (stream, seed0_index0, seed7_index3)) in pinned.into_iter().enumerate() {
            assert_eq!(stream as u64, i as u64, "{stream:?} renumbered");
            assert_eq!(derive(0, stream, 0), seed0_index0, "{stream:?}");
            assert_eq!(derive(7, stream, 3), seed7_index3, "{stream:?}");
        }
    }

    /// The RNG on top of a derived seed (ChaCha8 seeded through `seed_from_u64`), pinned too: a
    /// `rand_chacha` upgrade that changed it would change every run.
    #[test]
    fn the_first_draw_of_a_stream_is_pinned() {
        let mut r = rng(7, Stream::Starts, 3);
        assert_eq!(r.random::<u64>(), 12_489_489_060_952_270_932);
        let x = standard_normal(&mut rng(1, Stream::Sensor, 0));
        assert!(x.is_finite());
    }
}
