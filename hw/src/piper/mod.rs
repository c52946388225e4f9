//! The AgileX Piper arm's CAN protocol, kept apart from any socket or clock.
//!
//! The Piper driver, the arm emulator and the candump log tools all need the same byte layouts;
//! [`codec`] is that one pure translation (typed commands and feedback in SI units ↔ 8-byte frames),
//! pinned by tests to the vendor SDK's bytes (docs/piper.md §2.3).
//!
//! [`emulated_piper`] wires the driver to the emulator in real time (the emulator on its own
//! thread); [`lockstep_piper`] wires both to one simulated clock, for deterministic tests.

pub mod bus;
pub mod codec;
pub mod driver;
pub mod emulator;
pub mod lockstep;

use crate::clock::SimClock;
use crate::kinematics::ArmKinematics;
use crate::robot::RobotError;
use crate::safety::SafetyLimits;
use bus::{CanBus, InProcessBus};
use driver::{PiperConfig, PiperRobot};
use emulator::{EmulatorConfig, EmulatorHandle};
use lockstep::LockstepHandle;
use std::sync::Arc;

/// A driver wired to an in-process emulator (`--piper-emulator`): the bus between them is an
/// [`InProcessBus`] pair, wrapped by `wrap` on the driver's side (e.g. to log it).
pub fn emulated_piper(
    emulator: EmulatorConfig,
    kinematics: ArmKinematics,
    limits: SafetyLimits,
    config: PiperConfig,
    wrap: impl FnOnce(InProcessBus) -> Result<Box<dyn CanBus>, bus::BusError>,
) -> Result<(PiperRobot, EmulatorHandle), RobotError> {
    let (host, arm) = InProcessBus::pair("piper-emulator");
    let handle = EmulatorHandle::spawn(arm, emulator);
    let bus = wrap(host).map_err(|e| RobotError::Fault {
        backend: "piper".into(),
        detail: e.to_string(),
    })?;
    Ok((PiperRobot::new(bus, kinematics, limits, config)?, handle))
}

/// A driver and an emulated arm on one simulated clock, with no thread: the driver's loop and the
/// emulator advance only while the driver waits (`advance`, `configure`, ...), in 5 ms ticks and
/// 1 ms steps at the same clock times on every run. For tests of the driver's timing rules.
pub fn lockstep_piper(
    emulator: EmulatorConfig,
    kinematics: ArmKinematics,
    limits: SafetyLimits,
    config: PiperConfig,
    clock: &SimClock,
) -> Result<(PiperRobot, LockstepHandle), RobotError> {
    let clock = Arc::new(clock.clone());
    let (host, handle) = lockstep::lockstep_pair("piper-lockstep", emulator, clock.clone());
    let robot = PiperRobot::with_clock(Box::new(host), kinematics, limits, config, clock)?;
    Ok((robot, handle))
}
