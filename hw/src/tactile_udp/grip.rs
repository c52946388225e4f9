//! The emulator's pads: the wrench a gripper of a given opening puts on an object of known width
//! (a linear spring per pad along its normal), as a packet.

use super::TactilePacket;
use crate::types::WRENCH_DIM;
use serde::{Deserialize, Serialize};

/// Parameters of [`synthetic_grip_wrench`].
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct SyntheticGripConfig {
    /// Width of the object between the jaws: the opening at which the pads touch it, m. Default 0.04.
    pub contact_stroke_m: f64,
    /// Contact stiffness: normal force per metre of squeeze, N/m. Default 400.
    pub stiffness_n_per_m: f64,
}

impl Default for SyntheticGripConfig {
    fn default() -> Self {
        SyntheticGripConfig {
            contact_stroke_m: 0.04,
            stiffness_n_per_m: 400.0,
        }
    }
}

impl SyntheticGripConfig {
    /// [`synthetic_grip_wrench`] with these parameters.
    pub fn wrench(&self, stroke_m: f64) -> [f64; WRENCH_DIM] {
        synthetic_grip_wrench(stroke_m, self.contact_stroke_m, self.stiffness_n_per_m)
    }

    /// A packet (no taxels) for gripper opening `stroke_m`, stamped `stamp_s` on the sender's clock.
    pub fn packet(&self, stamp_s: f64, stroke_m: f64) -> TactilePacket {
        TactilePacket {
            stamp_s,
            seq: None,
            session: 0,
            wrench: self.wrench(stroke_m),
            taxels_n: None,
        }
    }
}

/// Index of the left pad's normal force (`L fz`) in the wrench.
const LEFT_FZ: usize = 2;
/// Index of the right pad's normal force (`R fz`) in the wrench.
const RIGHT_FZ: usize = 8;

/// The wrench of an object of width `contact_stroke_m` squeezed by a gripper opened `stroke_m`
/// (both m): below contact each pad feels `stiffness_n_per_m × (contact − stroke)` N along +z of its
/// own frame and nothing else; at or above contact (or for NaN input) the wrench is zero.
pub fn synthetic_grip_wrench(
    stroke_m: f64,
    contact_stroke_m: f64,
    stiffness_n_per_m: f64,
) -> [f64; WRENCH_DIM] {
    let mut w = [0.0; WRENCH_DIM];
    if stroke_m < contact_stroke_m {
        let f = stiffness_n_per_m * (contact_stroke_m - stroke_m);
        w[LEFT_FZ] = f;
        w[RIGHT_FZ] = f;
    }
    w
}
