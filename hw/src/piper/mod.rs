//! The AgileX Piper arm's CAN protocol, kept apart from any socket or clock.
//!
//! The Piper driver, the arm emulator and the candump log tools all need the same byte layouts;
//! [`codec`] is that one pure translation (typed commands and feedback in SI units ↔ 8-byte frames),
//! pinned by tests to the vendor SDK's bytes (docs/piper.md §2.3).

pub mod bus;
pub mod codec;
pub mod driver;
pub mod emulator;

use crate::kinematics::ArmKinematics;
use crate::robot::RobotError;
use crate::safety::SafetyLimits;
use bus::{CanBus, InProcessBus};
use driver::{PiperConfig, PiperRobot};
use emulator::{EmulatorConfig, EmulatorHandle};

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
