//! `torl-hw`: the one hardware interface of torl and everything that crosses the sim/real boundary.
//!
//! - [`clock`]: time as an injected dependency (the system clock, a simulated one for tests).
//! - [`robot::Robot`]: the lifecycle-gated trait that `torl_sim::SimRobot`, the Piper driver and
//!   [`mock::MockRobot`] implement.
//! - [`types`]: observations, the 7-D action, what was applied, control-source labels.
//! - [`safety`] and [`commander`]: the shared limits layer and the action → joint-target path (IK).
//! - [`description`] and [`kinematics`]: the Piper URDF, FK and damped-least-squares IK.
//! - [`contract`]: the behaviour every backend must show.
//! - [`piper`]: the AgileX Piper's CAN protocol (pure codec; the driver and emulator build on it).
//! - [`assets`]: where the scene files are found at run time, and the copies built in.
//! - [`rig`]: what the rig needs besides the driver (safety limits, start pose, URDF), without
//!   the simulator.
//! - [`seed`]: the named random streams every crate derives from one run seed.
//! - [`runner`]: the one chunk-level episode loop every episode composes (sim and rig).
//! - [`stage`]: the typed stage labels (subtask, phase, contact window) every crate shares.

pub mod assets;
pub mod clock;
pub mod commander;
pub mod contract;
pub mod description;
pub mod intervention;
pub mod kinematics;
pub mod mock;
pub mod piper;
pub mod rig;
pub mod robot;
pub mod runner;
pub mod safety;
pub mod seed;
pub mod stage;
pub mod tactile_cal;
pub mod tactile_udp;
pub mod types;

pub use commander::CartesianCommander;
pub use robot::{Lifecycle, Robot, RobotError, RobotSpec};
pub use safety::SafetyLimits;
pub use types::{Action, Applied, ControlSource, LimitEvent, Observation, Pose, TactileFrame};
