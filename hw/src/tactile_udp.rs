//! Tactile input for the rig over UDP (work in progress).

use crate::types::TactileFrame;

/// A source of fingertip tactile samples.
pub trait TactileSource: Send {
    /// The newest sample if it is fresh.
    fn latest(&mut self, now_s: f64) -> Option<TactileFrame>;
}
