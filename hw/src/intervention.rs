//! Human intervention inputs for the rig (work in progress).

use crate::types::Action;
use nalgebra::Isometry3;

/// Who controls the next step.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum HumanControl {
    /// The policy.
    Policy,
    /// The human, with this action.
    Human(Action),
    /// The human holds the switch but has no fresh command: hold position.
    HumanHold,
}

/// A source of human take-overs.
pub trait HumanInput: Send {
    /// Who controls the next step, given the commanded TCP (base frame).
    fn poll(&mut self, commanded_tcp: &Isometry3<f64>) -> HumanControl;
}
