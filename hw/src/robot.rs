//! The one hardware interface (ros2_control's idea): `SimRobot`, the Piper driver and `MockRobot` all
//! implement [`Robot`], so the policy/RL stack drives any of them through the same calls.

use crate::kinematics::KinematicsError;
use crate::types::{ARM_DOF, Action, Applied, Observation};
use serde::{Deserialize, Serialize};
use thiserror::Error;

/// Lifecycle of a backend: configure → activate → (read → write → advance)* → deactivate.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Lifecycle {
    /// Constructed; nothing opened yet.
    Unconfigured,
    /// Configured (connections open, state readable); commands are refused.
    Inactive,
    /// Accepting commands.
    Active,
}

/// Static facts about a backend.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct RobotSpec {
    /// Backend name, e.g. `sim` or `piper`.
    pub name: String,
    /// Joint position limits `(lower, upper)`, rad.
    pub joint_limits_rad: [(f64, f64); ARM_DOF],
    /// Gripper opening range `(closed, open)`, m.
    pub gripper_range_m: (f64, f64),
    /// Control period the backend is meant to be driven at, s.
    pub control_period_s: f64,
}

/// Errors every backend can return.
#[derive(Debug, Error)]
pub enum RobotError {
    /// A call was made in the wrong lifecycle state.
    #[error("robot is {actual:?}, but `{call}` needs {needed:?}")]
    WrongState {
        /// The call that was refused.
        call: &'static str,
        /// The state the call needs.
        needed: Lifecycle,
        /// The state the robot is in.
        actual: Lifecycle,
    },
    /// The action had a NaN/inf or out-of-range component; nothing was applied.
    #[error("invalid action: {0}")]
    InvalidAction(String),
    /// A period passed to `advance` was not positive and finite.
    #[error("invalid period {0} s: must be positive and finite")]
    InvalidPeriod(f64),
    /// State feedback is older than allowed; the robot refuses to move on it.
    #[error("stale feedback: newest state is {age_s:.3} s old (limit {limit_s:.3} s)")]
    StaleFeedback {
        /// Age of the newest state sample, s.
        age_s: f64,
        /// Allowed age, s.
        limit_s: f64,
    },
    /// Kinematics failed (non-finite input).
    #[error(transparent)]
    Kinematics(#[from] KinematicsError),
    /// A backend-specific fault (bus error, simulator fault, emergency stop).
    #[error("{backend} fault: {detail}")]
    Fault {
        /// Backend name.
        backend: String,
        /// What went wrong.
        detail: String,
    },
}

/// The hardware interface shared by the simulator, the real arm and the mock.
pub trait Robot {
    /// Static facts about this backend.
    fn spec(&self) -> &RobotSpec;
    /// Current lifecycle state.
    fn lifecycle(&self) -> Lifecycle;
    /// Opens connections / builds the world; state becomes readable. Unconfigured → Inactive.
    fn configure(&mut self) -> Result<(), RobotError>;
    /// Starts accepting commands, holding the current pose. Inactive → Active.
    fn activate(&mut self) -> Result<(), RobotError>;
    /// The latest state at the robot's current time. Needs Inactive or Active.
    fn read(&mut self) -> Result<Observation, RobotError>;
    /// Applies one control-step action through the shared safety limits and reports what was applied.
    /// Needs Active; an invalid action is an error and changes nothing.
    fn write(&mut self, action: &Action) -> Result<Applied, RobotError>;
    /// Lets `period_s` of time pass: the sim steps physics, the rig sleeps to the deadline.
    fn advance(&mut self, period_s: f64) -> Result<(), RobotError>;
    /// Stops accepting commands (holds position). Active → Inactive.
    fn deactivate(&mut self) -> Result<(), RobotError>;
    /// The robot clock, s.
    fn now_s(&self) -> f64;
}

/// Checks a lifecycle precondition.
pub fn require(call: &'static str, needed: Lifecycle, actual: Lifecycle) -> Result<(), RobotError> {
    if needed == actual {
        Ok(())
    } else {
        Err(RobotError::WrongState {
            call,
            needed,
            actual,
        })
    }
}

/// Checks that `read` is allowed (configured: Inactive or Active).
pub fn require_configured(actual: Lifecycle) -> Result<(), RobotError> {
    match actual {
        Lifecycle::Unconfigured => Err(RobotError::WrongState {
            call: "read",
            needed: Lifecycle::Inactive,
            actual,
        }),
        Lifecycle::Inactive | Lifecycle::Active => Ok(()),
    }
}

/// Checks an `advance` period.
pub fn check_period(period_s: f64) -> Result<(), RobotError> {
    if period_s.is_finite() && period_s > 0.0 {
        Ok(())
    } else {
        Err(RobotError::InvalidPeriod(period_s))
    }
}
