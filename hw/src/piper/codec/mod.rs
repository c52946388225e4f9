//! Pure CAN frame codec for the AgileX Piper arm: typed commands and feedback ↔ 8-byte frames.
//!
//! The Piper speaks classic CAN at 1 Mbit/s with 11-bit standard IDs. Every frame has DLC 8,
//! big-endian multi-byte fields, two's-complement signed values and zero-filled unused bytes
//! (docs/piper.md §1–§2). The driver, the arm emulator and offline log tools must agree on
//! these layouts byte for byte, so they live here once, with no I/O, no clock and no state, and the
//! tests pin them to the vendor SDK's bytes (§2.3).
//!
//! - Host → arm: [`Command`] → [`encode`] → frames; [`decode_command`] reads them back (a leader arm
//!   transmits 0x151, 0x155–0x157 and 0x159, and the emulator must understand what the host sent).
//! - Arm → host: [`decode`] → [`Feedback`]; [`encode_feedback`] is its inverse for the emulator.
//! - [`to_candump`] / [`parse_candump`]: the `candump -L` log line format.
//!
//! Units are SI at the boundary (rad, m, N·m, A, V, °C, rad/s); raw wire integers stay inside.
//! Encoding never clamps: a non-finite value, or one that is outside the arm's accepted range or
//! its wire field, is a [`CodecError::OutOfRange`] naming the field. Decoding is total: any 8 bytes
//! on any ID decode without panicking. Only the default ID block is handled (0x15x commands, 0x2Ax
//! feedback); the 0x470 relocation to 0x16x/0x17x and 0x2Bx/0x2Cx is not.

use std::f64::consts::PI;
use std::fmt::Write as _;
use std::ops::RangeInclusive;

// ---------------------------------------------------------------------------------------------
// Bus constants, IDs, scales and limits
// ---------------------------------------------------------------------------------------------

/// Data bytes in every Piper frame (DLC).
pub const FRAME_LEN: usize = 8;
/// Largest 11-bit standard CAN identifier; the Piper uses no extended IDs.
pub const MAX_STANDARD_ID: u16 = 0x7FF;
/// Number of arm joints (the gripper is separate).
pub const JOINT_COUNT: usize = 6;

/// 0x150 motion control 1: quick stop / resume (reset), trajectory and teach commands.
pub const ID_MOTION_CTRL_1: u16 = 0x150;
/// 0x151 mode control: control mode, move mode, speed percent, MIT mode.
pub const ID_MODE_CTRL: u16 = 0x151;
/// 0x155 joint target J1, J2.
pub const ID_JOINT_CTRL_12: u16 = 0x155;
/// 0x156 joint target J3, J4.
pub const ID_JOINT_CTRL_34: u16 = 0x156;
/// 0x157 joint target J5, J6.
pub const ID_JOINT_CTRL_56: u16 = 0x157;
/// 0x159 gripper command.
pub const ID_GRIPPER_CTRL: u16 = 0x159;
/// 0x471 motor enable / disable.
pub const ID_MOTOR_ENABLE: u16 = 0x471;
/// 0x4AF firmware version: the host's query and the arm's reply pieces share this ID.
pub const ID_FIRMWARE: u16 = 0x4AF;

/// 0x2A1 arm status feedback.
pub const ID_ARM_STATUS: u16 = 0x2A1;
/// 0x2A2 flange pose X, Y feedback.
pub const ID_END_POSE_12: u16 = 0x2A2;
/// 0x2A3 flange pose Z, RX feedback.
pub const ID_END_POSE_34: u16 = 0x2A3;
/// 0x2A4 flange pose RY, RZ feedback.
pub const ID_END_POSE_56: u16 = 0x2A4;
/// 0x2A5 joint feedback J1, J2 (0x2A6: J3, J4; 0x2A7: J5, J6).
pub const ID_JOINT_FEEDBACK_12: u16 = 0x2A5;
/// 0x2A7 joint feedback J5, J6, the last joint-pair feedback ID.
pub const ID_JOINT_FEEDBACK_56: u16 = 0x2A7;
/// 0x2A8 gripper feedback.
pub const ID_GRIPPER_FEEDBACK: u16 = 0x2A8;
/// High-speed motor feedback base: joint n (1..=6) reports on `ID_HIGH_SPEED_BASE + n`.
pub const ID_HIGH_SPEED_BASE: u16 = 0x250;
/// Low-speed driver feedback base: joint n (1..=6) reports on `ID_LOW_SPEED_BASE + n`.
pub const ID_LOW_SPEED_BASE: u16 = 0x260;

const ID_HIGH_SPEED_FIRST: u16 = ID_HIGH_SPEED_BASE + 1;
const ID_HIGH_SPEED_LAST: u16 = ID_HIGH_SPEED_BASE + JOINT_COUNT as u16;
const ID_LOW_SPEED_FIRST: u16 = ID_LOW_SPEED_BASE + 1;
const ID_LOW_SPEED_LAST: u16 = ID_LOW_SPEED_BASE + JOINT_COUNT as u16;
/// Joint pairs per joint-target / joint-feedback block (J1J2, J3J4, J5J6).
const JOINT_PAIR_COUNT: u8 = 3;

/// Joint and Euler angles on the wire: 0.001° per count, in rad.
pub const RAD_PER_MILLIDEG: f64 = PI / 180_000.0;
/// Lengths on the wire (pose, gripper stroke): 0.001 mm per count, in m.
pub const M_PER_MICROMETRE: f64 = 1e-6;
/// Gripper effort: 0.001 N·m per count.
pub const NM_PER_MILLINM: f64 = 1e-3;
/// High-speed feedback speed: 0.001 rad/s per count.
pub const RAD_S_PER_MILLIRAD_S: f64 = 1e-3;
/// Motor and bus currents: 0.001 A per count.
pub const A_PER_MILLIAMP: f64 = 1e-3;
/// High-speed feedback position: 0.001 rad per count (AGX scaling; the SDK docstring says "rad").
pub const RAD_PER_MILLIRAD: f64 = 1e-3;
/// Bus voltage: 0.1 V per count.
pub const V_PER_DECIVOLT: f64 = 0.1;
/// Driver and motor temperatures: 1 °C per count.
pub const DEGC_PER_COUNT: f64 = 1.0;

/// Joint targets beyond ±300° are refused (the SDK's own plausibility bound), in 0.001°.
pub const JOINT_TARGET_LIMIT_MILLIDEG: i32 = 300_000;
/// Largest gripper stroke (total opening) the SDK accepts: 70 mm, in 0.001 mm.
pub const GRIPPER_STROKE_MAX_MICROMETRE: i32 = 70_000;
/// Largest gripper effort the SDK accepts: 5 N·m, in 0.001 N·m.
pub const GRIPPER_EFFORT_MAX_MILLINM: u16 = 5_000;
/// Largest move speed, percent.
pub const SPEED_PERCENT_MAX: u8 = 100;

/// 0x471 B0 for "all motors", as the SDK interface, demos and ROS node send it.
pub const MOTOR_INDEX_ALL: u8 = 7;
/// 0x471 B1 flag: enable.
pub const MOTOR_FLAG_ENABLE: u8 = 0x02;
/// 0x471 B1 flag: disable (power is cut at once; raised joints fall).
pub const MOTOR_FLAG_DISABLE: u8 = 0x01;
/// 0x159 B7: the gripper's current position becomes zero.
pub const GRIPPER_SET_ZERO: u8 = 0xAE;
/// 0x4AF B0 of the host's firmware-version query.
pub const FIRMWARE_QUERY: u8 = 0x01;
/// Status byte bit set while a joint or gripper driver is enabled (0x2A8 B6, 0x26x B5).
pub const DRIVER_ENABLED_BIT: u8 = 1 << 6;

const FIRST_JOINT: u8 = 1;
const LAST_JOINT: u8 = JOINT_COUNT as u8;
const JOINT_FIELDS: [&str; JOINT_COUNT] = [
    "q_rad[0]", "q_rad[1]", "q_rad[2]", "q_rad[3]", "q_rad[4]", "q_rad[5]",
];
const PAIR_FIELDS: [&str; 2] = ["q_rad[0]", "q_rad[1]"];

// ---------------------------------------------------------------------------------------------
// Types
// ---------------------------------------------------------------------------------------------

/// One classic CAN frame as the Piper uses it: standard 11-bit ID, DLC 8.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub struct Frame {
    /// Standard identifier, at most [`MAX_STANDARD_ID`].
    pub id: u16,
    /// The 8 data bytes, `data[0]` = B0; unused bytes are zero.
    pub data: [u8; FRAME_LEN],
}

/// Why a value could not be encoded or a log line could not be read.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum CodecError {
    /// A value is not finite, outside the arm's accepted range, or does not fit its wire field.
    #[error("{field} = {value} is outside {}..={}", .range.start(), .range.end())]
    OutOfRange {
        /// The input field, e.g. `"q_rad[2]"` or `"stroke_m"`.
        field: &'static str,
        /// The rejected value, in the field's SI unit.
        value: f64,
        /// The accepted range, in the field's SI unit.
        range: RangeInclusive<f64>,
    },
    /// A raw code byte has no meaning for this field.
    #[error("{field}: unknown code {code:#04x}")]
    UnknownCode {
        /// The field whose code was read, e.g. `"ctrl_mode"`.
        field: &'static str,
        /// The raw byte.
        code: u8,
    },
    /// This feedback variant carries too little to be put on the wire.
    #[error("{what} cannot be encoded")]
    NotEncodable {
        /// The variant.
        what: &'static str,
    },
    /// A `candump -L` line is malformed or is not a Piper frame.
    #[error("malformed candump line {line:?}: {detail}")]
    Candump {
        /// The line as given.
        line: String,
        /// What is wrong with it.
        detail: String,
    },
}

/// Declares a one-byte wire code enum with `code()` and `TryFrom<u8>`.
macro_rules! wire_code {
    (
        $(#[$meta:meta])* $name:ident, field = $field:literal {
            $($(#[$vmeta:meta])* $variant:ident = $code:literal),+ $(,)?
        }
    ) => {
        $(#[$meta])*
        #[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
        pub enum $name {
            $($(#[$vmeta])* $variant),+
        }

        impl $name {
            /// The byte this value has on the wire.
            pub const fn code(self) -> u8 {
                match self {
                    $(Self::$variant => $code),+
                }
            }
        }

        impl TryFrom<u8> for $name {
            type Error = CodecError;

            fn try_from(code: u8) -> Result<Self, CodecError> {
                match code {
                    $($code => Ok(Self::$variant),)+
                    _ => Err(CodecError::UnknownCode { field: $field, code }),
                }
            }
        }
    };
}

wire_code! {
    /// 0x150 B0: emergency-stop command.
    EmergencyStop, field = "emergency" {
        /// 0x00: no change.
        NoOp = 0x00,
        /// 0x01: quick stop (constant damping; a raised arm sinks slowly).
        QuickStop = 0x01,
        /// 0x02: resume, which is the SDK's reset: motors lose power at once and errors clear.
        Resume = 0x02,
    }
}

wire_code! {
    /// 0x151 B0: control mode the host may select (`ModeCtrl` accepts only these two).
    CtrlMode, field = "ctrl_mode" {
        /// 0x00: standby.
        Standby = 0x00,
        /// 0x01: CAN command mode.
        CanCommand = 0x01,
    }
}

wire_code! {
    /// 0x151 B1: move mode (vendor letters P, J, L, C, M, CPV).
    MoveMode, field = "move_mode" {
        /// 0x00 MOVE P: Cartesian pose target.
        Pose = 0x00,
        /// 0x01 MOVE J: joint target.
        Joint = 0x01,
        /// 0x02 MOVE L: linear Cartesian move.
        Linear = 0x02,
        /// 0x03 MOVE C: arc through three points.
        Circular = 0x03,
        /// 0x04 MOVE M: MIT per-joint control (firmware ≥ V1.5-2).
        Mit = 0x04,
        /// 0x05 MOVE CPV (firmware ≥ V1.8-1).
        Cpv = 0x05,
    }
}

wire_code! {
    /// 0x151 B3: joint controller kind.
    MitMode, field = "mit_mode" {
        /// 0x00: position-velocity control.
        PositionVelocity = 0x00,
        /// 0xAD: MIT control.
        Mit = 0xAD,
    }
}

wire_code! {
    /// 0x159 B6: gripper enable / error-clear code.
    GripperCode, field = "gripper_code" {
        /// 0x00: disable.
        Disable = 0x00,
        /// 0x01: enable.
        Enable = 0x01,
        /// 0x02: disable and clear the error.
        DisableClear = 0x02,
        /// 0x03: enable and clear the error.
        EnableClear = 0x03,
    }
}

/// 0x471 B0: which motor an enable/disable addresses.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum MotorSelect {
    /// One joint, 1..=6.
    Joint(u8),
    /// All joints: code 7, as the SDK interface and demos send it (the message docs call 7 the
    /// gripper and 0xFF "all"; docs/piper.md §2.1 leaves this open).
    All,
}

impl MotorSelect {
    /// The byte this selection has on the wire; a joint outside 1..=6 is an error.
    pub fn code(self) -> Result<u8, CodecError> {
        match self {
            Self::Joint(joint) => check_joint("motor", joint),
            Self::All => Ok(MOTOR_INDEX_ALL),
        }
    }
}

impl TryFrom<u8> for MotorSelect {
    type Error = CodecError;

    fn try_from(code: u8) -> Result<Self, CodecError> {
        match code {
            FIRST_JOINT..=LAST_JOINT => Ok(Self::Joint(code)),
            MOTOR_INDEX_ALL => Ok(Self::All),
            _ => Err(CodecError::UnknownCode {
                field: "motor",
                code,
            }),
        }
    }
}

/// A host → arm command; [`encode`] turns it into one or three frames.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Command {
    /// 0x150: emergency stop / resume; the trajectory and teach bytes are sent as 0.
    MotionCtrl1 {
        /// B0.
        emergency: EmergencyStop,
    },
    /// 0x151: mode control; dwell time and installation pose are sent as 0 (unchanged).
    ModeCtrl {
        /// B0.
        ctrl_mode: CtrlMode,
        /// B1.
        move_mode: MoveMode,
        /// B2, 0..=100.
        speed_percent: u8,
        /// B3.
        mit: MitMode,
    },
    /// 0x155, 0x156, 0x157: six joint targets; each must be within ±300°.
    JointTargets {
        /// Targets J1..J6, rad.
        q_rad: [f64; JOINT_COUNT],
    },
    /// 0x159: gripper command.
    Gripper {
        /// Total opening between the jaws, 0..=0.07 m (0 = closed).
        stroke_m: f64,
        /// Effort, 0..=5 N·m.
        effort_nm: f64,
        /// Enable / error-clear code.
        code: GripperCode,
        /// Make the current position the gripper's zero (B7 = 0xAE).
        set_zero: bool,
    },
    /// 0x471: enable or disable motors.
    MotorEnable {
        /// Which motor.
        motor: MotorSelect,
        /// `true` enables (flag 0x02), `false` disables (flag 0x01).
        enable: bool,
    },
    /// 0x4AF `01 00 …`: ask for the firmware version (answered by [`Feedback::FirmwarePart`]s).
    FirmwareQuery,
}

/// A host-command frame read back by [`decode_command`]: one variant per frame, numbers in SI units,
/// codes left as raw bytes (the sender may use codes this crate has no enum value for; convert with
/// e.g. `CtrlMode::try_from(ctrl_mode)`).
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum CommandFrame {
    /// 0x150; B4–B7 (package index, CRC; always 0 from the SDK) are not reported.
    MotionCtrl1 {
        /// B0, see [`EmergencyStop`].
        emergency: u8,
        /// B1, trajectory command (0 off … 8 transfer end).
        trajectory_ctrl: u8,
        /// B2, drag-teach command (0 off … 7 go to start).
        teach_ctrl: u8,
        /// B3, trajectory point index.
        trajectory_index: u8,
    },
    /// 0x151.
    Mode {
        /// B0, see [`CtrlMode`] (a leader arm may send others, e.g. 0x07 offline trajectory).
        ctrl_mode: u8,
        /// B1, see [`MoveMode`].
        move_mode: u8,
        /// B2, percent.
        speed_percent: u8,
        /// B3, see [`MitMode`].
        mit_mode: u8,
        /// B4, offline-trajectory dwell, s (255 = end trajectory).
        dwell_s: u8,
        /// B5, installation pose (0 unchanged, 1 upright, 2 side-left, 3 side-right).
        install_pose: u8,
    },
    /// 0x155 (pair 0: J1, J2), 0x156 (pair 1: J3, J4), 0x157 (pair 2: J5, J6).
    JointPair {
        /// 0, 1 or 2.
        pair: u8,
        /// The pair's two targets, rad.
        q_rad: [f64; 2],
    },
    /// 0x159.
    Gripper {
        /// Total opening target, m.
        stroke_m: f64,
        /// Effort, N·m (unsigned on the wire).
        effort_nm: f64,
        /// B6, see [`GripperCode`].
        code: u8,
        /// B7; [`GRIPPER_SET_ZERO`] sets the zero.
        set_zero: u8,
    },
    /// 0x471.
    MotorEnable {
        /// B0, see [`MotorSelect`].
        motor: u8,
        /// B1, [`MOTOR_FLAG_ENABLE`] or [`MOTOR_FLAG_DISABLE`].
        flag: u8,
    },
    /// 0x4AF with exactly `01 00 00 00 00 00 00 00`.
    FirmwareQuery,
}

/// An arm → host feedback frame, decoded by [`decode`] into SI units.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Feedback {
    /// 0x2A1: arm status. Codes are raw bytes (docs/piper.md §2.2 lists their meanings).
    ArmStatus {
        /// B0: 0 standby, 1 CAN command, 2 teach, …
        ctrl_mode: u8,
        /// B1: 0x00 normal, 0x01 e-stop, … 0x07 collision, …
        arm_status: u8,
        /// B2: move mode in effect (0 P, 1 J, 2 L, 3 C, 4 MIT, 5 CPV).
        mode_feed: u8,
        /// B3: drag-teach state.
        teach_status: u8,
        /// B4: 0 target reached, 1 not yet.
        motion_status: u8,
        /// B5: offline trajectory point number.
        trajectory_num: u8,
        /// B6 bits 0–5: joint J1..J6 angle limit exceeded (bits 6–7 are not reported).
        limit_errors: [bool; JOINT_COUNT],
        /// B7 bits 0–5: joint J1..J6 communication error (bits 6–7 are not reported).
        comm_errors: [bool; JOINT_COUNT],
    },
    /// 0x2A2: flange position X, Y in the base frame.
    EndPose12 {
        /// X, m.
        x_m: f64,
        /// Y, m.
        y_m: f64,
    },
    /// 0x2A3: flange position Z and roll.
    EndPose34 {
        /// Z, m.
        z_m: f64,
        /// RX, rad (R = Rz·Ry·Rx).
        rx_rad: f64,
    },
    /// 0x2A4: flange pitch and yaw.
    EndPose56 {
        /// RY, rad.
        ry_rad: f64,
        /// RZ, rad.
        rz_rad: f64,
    },
    /// 0x2A5 (pair 0: J1, J2), 0x2A6 (pair 1: J3, J4), 0x2A7 (pair 2: J5, J6): joint angles.
    JointPair {
        /// 0, 1 or 2.
        pair: u8,
        /// The pair's two angles, rad.
        q_rad: [f64; 2],
    },
    /// 0x2A8: gripper state.
    Gripper {
        /// Total opening, m.
        stroke_m: f64,
        /// Effort, N·m (signed on the wire here).
        effort_nm: f64,
        /// B6, the whole status byte (bit 0 low voltage … 6 enabled, 7 homed).
        status: u8,
        /// B6 bit 6: driver enabled. [`encode_feedback`] writes this into bit 6 of `status`.
        enabled: bool,
    },
    /// 0x251..=0x256: high-speed motor feedback of one joint.
    HighSpeed {
        /// Joint, 1..=6.
        joint: u8,
        /// Motor speed, rad/s.
        speed_rad_s: f64,
        /// Motor current, A (signed).
        current_a: f64,
        /// Motor position, rad (0.001 rad counts).
        position_rad: f64,
    },
    /// 0x261..=0x266: low-speed driver feedback of one joint.
    LowSpeed {
        /// Joint, 1..=6.
        joint: u8,
        /// Bus voltage, V.
        bus_voltage_v: f64,
        /// Driver temperature, °C.
        driver_temp_c: f64,
        /// Motor temperature, °C.
        motor_temp_c: f64,
        /// B5, the whole status byte (bit 0 low voltage … 4 collision, 6 enabled, 7 stall).
        status: u8,
        /// B5 bit 6: driver enabled. [`encode_feedback`] writes this into bit 6 of `status`.
        enabled: bool,
        /// Bus current, A (0 on joints without a sensor).
        bus_current_a: f64,
    },
    /// 0x4AF: one 8-byte piece of the firmware version string. The host's own query uses the same
    /// ID, so a query seen on the bus decodes as a piece too.
    FirmwarePart {
        /// The raw bytes.
        bytes: [u8; FRAME_LEN],
    },
    /// Any other ID (including IDs above 0x7FF); not an error.
    Unknown {
        /// The frame's ID.
        id: u16,
    },
}

mod candump;
mod command;
mod feedback;
mod wire;

pub use candump::{parse_candump, to_candump};
pub use command::{decode_command, encode};
pub use feedback::{decode, encode_feedback};
use wire::*;
