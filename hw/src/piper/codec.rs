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

// ---------------------------------------------------------------------------------------------
// Host → arm: encode
// ---------------------------------------------------------------------------------------------

/// Encodes a command into its frames (three for [`Command::JointTargets`], one otherwise).
pub fn encode(cmd: &Command) -> Result<Vec<Frame>, CodecError> {
    match *cmd {
        Command::MotionCtrl1 { emergency } => {
            Ok(vec![padded(ID_MOTION_CTRL_1, &[emergency.code()])])
        }
        Command::ModeCtrl {
            ctrl_mode,
            move_mode,
            speed_percent,
            mit,
        } => mode_ctrl_frame(ctrl_mode, move_mode, speed_percent, mit).map(|f| vec![f]),
        Command::JointTargets { q_rad } => joint_target_frames(&q_rad),
        Command::Gripper {
            stroke_m,
            effort_nm,
            code,
            set_zero,
        } => gripper_ctrl_frame(stroke_m, effort_nm, code, set_zero).map(|f| vec![f]),
        Command::MotorEnable { motor, enable } => {
            motor_enable_frame(motor, enable).map(|f| vec![f])
        }
        Command::FirmwareQuery => Ok(vec![padded(ID_FIRMWARE, &[FIRMWARE_QUERY])]),
    }
}

fn mode_ctrl_frame(
    ctrl_mode: CtrlMode,
    move_mode: MoveMode,
    speed_percent: u8,
    mit: MitMode,
) -> Result<Frame, CodecError> {
    let speed = check_at_most("speed_percent", speed_percent, SPEED_PERCENT_MAX)?;
    let bytes = [ctrl_mode.code(), move_mode.code(), speed, mit.code()];
    Ok(padded(ID_MODE_CTRL, &bytes))
}

fn joint_target_frames(q_rad: &[f64; JOINT_COUNT]) -> Result<Vec<Frame>, CodecError> {
    let [j1, j2, j3, j4, j5, j6] = joint_targets_raw(q_rad)?;
    Ok(vec![
        Frame {
            id: ID_JOINT_CTRL_12,
            data: pack_i32_pair(j1, j2),
        },
        Frame {
            id: ID_JOINT_CTRL_34,
            data: pack_i32_pair(j3, j4),
        },
        Frame {
            id: ID_JOINT_CTRL_56,
            data: pack_i32_pair(j5, j6),
        },
    ])
}

fn joint_targets_raw(q_rad: &[f64; JOINT_COUNT]) -> Result<[i32; JOINT_COUNT], CodecError> {
    let mut raw = [0; JOINT_COUNT];
    for ((r, &q), field) in raw.iter_mut().zip(q_rad).zip(JOINT_FIELDS) {
        let limit = JOINT_TARGET_LIMIT_MILLIDEG;
        *r = to_raw(field, q, RAD_PER_MILLIDEG, -limit, limit)?;
    }
    Ok(raw)
}

fn gripper_ctrl_frame(
    stroke_m: f64,
    effort_nm: f64,
    code: GripperCode,
    set_zero: bool,
) -> Result<Frame, CodecError> {
    let stroke = to_raw(
        "stroke_m",
        stroke_m,
        M_PER_MICROMETRE,
        0,
        GRIPPER_STROKE_MAX_MICROMETRE,
    )?;
    let effort = to_raw(
        "effort_nm",
        effort_nm,
        NM_PER_MILLINM,
        0,
        GRIPPER_EFFORT_MAX_MILLINM,
    )?;
    let zero = if set_zero { GRIPPER_SET_ZERO } else { 0 };
    let [s0, s1, s2, s3] = stroke.to_be_bytes();
    let [e0, e1] = effort.to_be_bytes();
    Ok(Frame {
        id: ID_GRIPPER_CTRL,
        data: [s0, s1, s2, s3, e0, e1, code.code(), zero],
    })
}

fn motor_enable_frame(motor: MotorSelect, enable: bool) -> Result<Frame, CodecError> {
    let flag = if enable {
        MOTOR_FLAG_ENABLE
    } else {
        MOTOR_FLAG_DISABLE
    };
    Ok(padded(ID_MOTOR_ENABLE, &[motor.code()?, flag]))
}

// ---------------------------------------------------------------------------------------------
// Host → arm: decode
// ---------------------------------------------------------------------------------------------

/// Reads a host-command frame; `None` for any ID that is not a command this codec knows, and for a
/// 0x4AF frame that is not exactly the firmware query (those are the arm's reply pieces).
pub fn decode_command(frame: &Frame) -> Option<CommandFrame> {
    let d = &frame.data;
    match frame.id {
        ID_MOTION_CTRL_1 => Some(decode_motion_ctrl_1(d)),
        ID_MODE_CTRL => Some(decode_mode_ctrl(d)),
        ID_JOINT_CTRL_12..=ID_JOINT_CTRL_56 => {
            let pair = index_from(frame.id, ID_JOINT_CTRL_12);
            Some(CommandFrame::JointPair {
                pair,
                q_rad: decode_angle_pair(d),
            })
        }
        ID_GRIPPER_CTRL => Some(decode_gripper_ctrl(d)),
        ID_MOTOR_ENABLE => {
            let [motor, flag, ..] = *d;
            Some(CommandFrame::MotorEnable { motor, flag })
        }
        ID_FIRMWARE => {
            (*d == padded_bytes(&[FIRMWARE_QUERY])).then_some(CommandFrame::FirmwareQuery)
        }
        _ => None,
    }
}

fn decode_motion_ctrl_1(d: &[u8; FRAME_LEN]) -> CommandFrame {
    let [emergency, trajectory_ctrl, teach_ctrl, trajectory_index, ..] = *d;
    CommandFrame::MotionCtrl1 {
        emergency,
        trajectory_ctrl,
        teach_ctrl,
        trajectory_index,
    }
}

fn decode_mode_ctrl(d: &[u8; FRAME_LEN]) -> CommandFrame {
    let [
        ctrl_mode,
        move_mode,
        speed_percent,
        mit_mode,
        dwell_s,
        install_pose,
        ..,
    ] = *d;
    CommandFrame::Mode {
        ctrl_mode,
        move_mode,
        speed_percent,
        mit_mode,
        dwell_s,
        install_pose,
    }
}

fn decode_gripper_ctrl(d: &[u8; FRAME_LEN]) -> CommandFrame {
    let [s0, s1, s2, s3, e0, e1, code, set_zero] = *d;
    CommandFrame::Gripper {
        stroke_m: f64::from(i32::from_be_bytes([s0, s1, s2, s3])) * M_PER_MICROMETRE,
        effort_nm: f64::from(u16::from_be_bytes([e0, e1])) * NM_PER_MILLINM,
        code,
        set_zero,
    }
}

// ---------------------------------------------------------------------------------------------
// Arm → host: decode
// ---------------------------------------------------------------------------------------------

/// Decodes any frame into feedback; total, never panics. Unknown IDs give [`Feedback::Unknown`].
pub fn decode(frame: &Frame) -> Feedback {
    let d = &frame.data;
    match frame.id {
        ID_ARM_STATUS => decode_arm_status(d),
        ID_END_POSE_12 => {
            let (x, y) = unpack_i32_pair(d);
            Feedback::EndPose12 {
                x_m: length_m(x),
                y_m: length_m(y),
            }
        }
        ID_END_POSE_34 => {
            let (z, rx) = unpack_i32_pair(d);
            Feedback::EndPose34 {
                z_m: length_m(z),
                rx_rad: angle_rad(rx),
            }
        }
        ID_END_POSE_56 => {
            let (ry, rz) = unpack_i32_pair(d);
            Feedback::EndPose56 {
                ry_rad: angle_rad(ry),
                rz_rad: angle_rad(rz),
            }
        }
        ID_JOINT_FEEDBACK_12..=ID_JOINT_FEEDBACK_56 => {
            let pair = index_from(frame.id, ID_JOINT_FEEDBACK_12);
            Feedback::JointPair {
                pair,
                q_rad: decode_angle_pair(d),
            }
        }
        ID_GRIPPER_FEEDBACK => decode_gripper_feedback(d),
        ID_HIGH_SPEED_FIRST..=ID_HIGH_SPEED_LAST => {
            decode_high_speed(index_from(frame.id, ID_HIGH_SPEED_BASE), d)
        }
        ID_LOW_SPEED_FIRST..=ID_LOW_SPEED_LAST => {
            decode_low_speed(index_from(frame.id, ID_LOW_SPEED_BASE), d)
        }
        ID_FIRMWARE => Feedback::FirmwarePart { bytes: *d },
        id => Feedback::Unknown { id },
    }
}

fn decode_arm_status(d: &[u8; FRAME_LEN]) -> Feedback {
    let [
        ctrl_mode,
        arm_status,
        mode_feed,
        teach_status,
        motion_status,
        trajectory_num,
        lim,
        comm,
    ] = *d;
    Feedback::ArmStatus {
        ctrl_mode,
        arm_status,
        mode_feed,
        teach_status,
        motion_status,
        trajectory_num,
        limit_errors: flags_from_bits(lim),
        comm_errors: flags_from_bits(comm),
    }
}

fn decode_gripper_feedback(d: &[u8; FRAME_LEN]) -> Feedback {
    let [s0, s1, s2, s3, e0, e1, status, _reserved] = *d;
    Feedback::Gripper {
        stroke_m: length_m(i32::from_be_bytes([s0, s1, s2, s3])),
        effort_nm: f64::from(i16::from_be_bytes([e0, e1])) * NM_PER_MILLINM,
        status,
        enabled: status & DRIVER_ENABLED_BIT != 0,
    }
}

fn decode_high_speed(joint: u8, d: &[u8; FRAME_LEN]) -> Feedback {
    let [v0, v1, c0, c1, p0, p1, p2, p3] = *d;
    Feedback::HighSpeed {
        joint,
        speed_rad_s: f64::from(i16::from_be_bytes([v0, v1])) * RAD_S_PER_MILLIRAD_S,
        current_a: f64::from(i16::from_be_bytes([c0, c1])) * A_PER_MILLIAMP,
        position_rad: f64::from(i32::from_be_bytes([p0, p1, p2, p3])) * RAD_PER_MILLIRAD,
    }
}

fn decode_low_speed(joint: u8, d: &[u8; FRAME_LEN]) -> Feedback {
    let [v0, v1, t0, t1, motor_temp, status, i0, i1] = *d;
    Feedback::LowSpeed {
        joint,
        bus_voltage_v: f64::from(u16::from_be_bytes([v0, v1])) * V_PER_DECIVOLT,
        driver_temp_c: f64::from(i16::from_be_bytes([t0, t1])) * DEGC_PER_COUNT,
        motor_temp_c: f64::from(i8::from_be_bytes([motor_temp])) * DEGC_PER_COUNT,
        status,
        enabled: status & DRIVER_ENABLED_BIT != 0,
        bus_current_a: f64::from(u16::from_be_bytes([i0, i1])) * A_PER_MILLIAMP,
    }
}

// ---------------------------------------------------------------------------------------------
// Arm → host: encode (for the emulator)
// ---------------------------------------------------------------------------------------------

/// Encodes feedback into its frame, the inverse of [`decode`]. Values must fit their wire fields
/// (e.g. a joint angle within the i32 range of 0.001° counts, a motor temperature within −128..=127
/// °C); joint indices must be 1..=6 and pair indices 0..=2. [`Feedback::Unknown`] cannot be encoded.
pub fn encode_feedback(fb: &Feedback) -> Result<Frame, CodecError> {
    match *fb {
        Feedback::ArmStatus {
            ctrl_mode,
            arm_status,
            mode_feed,
            teach_status,
            motion_status,
            trajectory_num,
            limit_errors,
            comm_errors,
        } => {
            let bytes = [
                ctrl_mode,
                arm_status,
                mode_feed,
                teach_status,
                motion_status,
                trajectory_num,
            ];
            Ok(arm_status_frame(bytes, &limit_errors, &comm_errors))
        }
        Feedback::EndPose12 { x_m, y_m } => i32_pair_frame(
            ID_END_POSE_12,
            ("x_m", x_m, M_PER_MICROMETRE),
            ("y_m", y_m, M_PER_MICROMETRE),
        ),
        Feedback::EndPose34 { z_m, rx_rad } => i32_pair_frame(
            ID_END_POSE_34,
            ("z_m", z_m, M_PER_MICROMETRE),
            ("rx_rad", rx_rad, RAD_PER_MILLIDEG),
        ),
        Feedback::EndPose56 { ry_rad, rz_rad } => i32_pair_frame(
            ID_END_POSE_56,
            ("ry_rad", ry_rad, RAD_PER_MILLIDEG),
            ("rz_rad", rz_rad, RAD_PER_MILLIDEG),
        ),
        Feedback::JointPair { pair, q_rad } => joint_feedback_frame(pair, &q_rad),
        Feedback::Gripper {
            stroke_m,
            effort_nm,
            status,
            enabled,
        } => gripper_feedback_frame(stroke_m, effort_nm, with_enabled_bit(status, enabled)),
        Feedback::HighSpeed {
            joint,
            speed_rad_s,
            current_a,
            position_rad,
        } => high_speed_frame(joint, speed_rad_s, current_a, position_rad),
        Feedback::LowSpeed {
            joint,
            bus_voltage_v,
            driver_temp_c,
            motor_temp_c,
            status,
            enabled,
            bus_current_a,
        } => low_speed_frame(
            joint,
            [bus_voltage_v, driver_temp_c, motor_temp_c, bus_current_a],
            with_enabled_bit(status, enabled),
        ),
        Feedback::FirmwarePart { bytes } => Ok(Frame {
            id: ID_FIRMWARE,
            data: bytes,
        }),
        Feedback::Unknown { .. } => Err(CodecError::NotEncodable {
            what: "Feedback::Unknown",
        }),
    }
}

fn arm_status_frame(
    [b0, b1, b2, b3, b4, b5]: [u8; 6],
    limit_errors: &[bool; JOINT_COUNT],
    comm_errors: &[bool; JOINT_COUNT],
) -> Frame {
    let data = [
        b0,
        b1,
        b2,
        b3,
        b4,
        b5,
        bits_from_flags(limit_errors),
        bits_from_flags(comm_errors),
    ];
    Frame {
        id: ID_ARM_STATUS,
        data,
    }
}

fn joint_feedback_frame(pair: u8, q_rad: &[f64; 2]) -> Result<Frame, CodecError> {
    let pair = check_below("pair", pair, JOINT_PAIR_COUNT)?;
    let ([f0, f1], [q0, q1]) = (PAIR_FIELDS, *q_rad);
    i32_pair_frame(
        ID_JOINT_FEEDBACK_12 + u16::from(pair),
        (f0, q0, RAD_PER_MILLIDEG),
        (f1, q1, RAD_PER_MILLIDEG),
    )
}

/// A named value and its wire scale: `(field, value, physical per count)`.
type Quantity = (&'static str, f64, f64);

/// A frame of two i32 fields (pose and joint-pair layouts).
fn i32_pair_frame(id: u16, a: Quantity, b: Quantity) -> Result<Frame, CodecError> {
    let data = pack_i32_pair(full_i32(a.0, a.1, a.2)?, full_i32(b.0, b.1, b.2)?);
    Ok(Frame { id, data })
}

fn gripper_feedback_frame(stroke_m: f64, effort_nm: f64, status: u8) -> Result<Frame, CodecError> {
    let [s0, s1, s2, s3] = full_i32("stroke_m", stroke_m, M_PER_MICROMETRE)?.to_be_bytes();
    let [e0, e1] =
        to_raw("effort_nm", effort_nm, NM_PER_MILLINM, i16::MIN, i16::MAX)?.to_be_bytes();
    Ok(Frame {
        id: ID_GRIPPER_FEEDBACK,
        data: [s0, s1, s2, s3, e0, e1, status, 0],
    })
}

fn high_speed_frame(
    joint: u8,
    speed_rad_s: f64,
    current_a: f64,
    position_rad: f64,
) -> Result<Frame, CodecError> {
    let joint = check_joint("joint", joint)?;
    let [v0, v1] = to_raw(
        "speed_rad_s",
        speed_rad_s,
        RAD_S_PER_MILLIRAD_S,
        i16::MIN,
        i16::MAX,
    )?
    .to_be_bytes();
    let [c0, c1] =
        to_raw("current_a", current_a, A_PER_MILLIAMP, i16::MIN, i16::MAX)?.to_be_bytes();
    let [p0, p1, p2, p3] = full_i32("position_rad", position_rad, RAD_PER_MILLIRAD)?.to_be_bytes();
    let data = [v0, v1, c0, c1, p0, p1, p2, p3];
    Ok(Frame {
        id: ID_HIGH_SPEED_BASE + u16::from(joint),
        data,
    })
}

/// `values` = bus voltage V, driver temperature °C, motor temperature °C, bus current A.
fn low_speed_frame(joint: u8, values: [f64; 4], status: u8) -> Result<Frame, CodecError> {
    let [volts, driver_c, motor_c, amps] = values;
    let joint = check_joint("joint", joint)?;
    let [v0, v1] =
        to_raw("bus_voltage_v", volts, V_PER_DECIVOLT, u16::MIN, u16::MAX)?.to_be_bytes();
    let [t0, t1] = to_raw(
        "driver_temp_c",
        driver_c,
        DEGC_PER_COUNT,
        i16::MIN,
        i16::MAX,
    )?
    .to_be_bytes();
    let [m] = to_raw("motor_temp_c", motor_c, DEGC_PER_COUNT, i8::MIN, i8::MAX)?.to_be_bytes();
    let [i0, i1] = to_raw("bus_current_a", amps, A_PER_MILLIAMP, u16::MIN, u16::MAX)?.to_be_bytes();
    let data = [v0, v1, t0, t1, m, status, i0, i1];
    Ok(Frame {
        id: ID_LOW_SPEED_BASE + u16::from(joint),
        data,
    })
}

// ---------------------------------------------------------------------------------------------
// candump -L
// ---------------------------------------------------------------------------------------------

/// Formats a frame as a `candump -L` line, e.g. `(1700000000.123456) can0 155#00002710FFFFD8F0`.
/// `t_s` is written with microsecond precision; a negative or non-finite time, an ID above 0x7FF or
/// an interface name with whitespace gives a line that [`parse_candump`] rejects.
pub fn to_candump(frame: &Frame, t_s: f64, iface: &str) -> String {
    let mut line = format!("({t_s:.6}) {iface} {:03X}#", frame.id);
    for byte in frame.data {
        // Writing into a String cannot fail.
        let _ = write!(line, "{byte:02X}");
    }
    line
}

/// Reads a `candump -L` line into (time s, interface, frame). Only standard-ID data frames with 8
/// data bytes are Piper frames; anything else (extended ID, remote or CAN FD frame, other DLC,
/// malformed text) is a [`CodecError::Candump`].
pub fn parse_candump(line: &str) -> Result<(f64, String, Frame), CodecError> {
    let fail = |detail: String| CodecError::Candump {
        line: line.to_owned(),
        detail,
    };
    let mut tokens = line.split_whitespace();
    let (Some(time), Some(iface), Some(body), None) =
        (tokens.next(), tokens.next(), tokens.next(), tokens.next())
    else {
        return Err(fail(
            "expected `(seconds.fraction) iface ID#DATA`".to_owned(),
        ));
    };
    let t_s = parse_timestamp(time).map_err(fail)?;
    let frame = parse_frame_body(body).map_err(fail)?;
    Ok((t_s, iface.to_owned(), frame))
}

fn parse_timestamp(token: &str) -> Result<f64, String> {
    let inner = token
        .strip_prefix('(')
        .and_then(|t| t.strip_suffix(')'))
        .ok_or_else(|| format!("timestamp {token:?} is not in parentheses"))?;
    let digits_only = |s: &str| !s.is_empty() && s.bytes().all(|b| b.is_ascii_digit());
    match inner.split_once('.') {
        Some((secs, frac)) if digits_only(secs) && digits_only(frac) => inner
            .parse()
            .map_err(|e| format!("timestamp {inner:?}: {e}")),
        _ => Err(format!("timestamp {inner:?} is not seconds.fraction")),
    }
}

fn parse_frame_body(body: &str) -> Result<Frame, String> {
    let (id_hex, data_hex) = body
        .split_once('#')
        .ok_or_else(|| format!("{body:?} has no `#` between ID and data"))?;
    Ok(Frame {
        id: parse_id(id_hex)?,
        data: parse_data(data_hex)?,
    })
}

/// Hex digits of an 11-bit ID as candump writes it; 8 digits would be a 29-bit extended ID.
const STANDARD_ID_DIGITS: usize = 3;

fn parse_id(hex: &str) -> Result<u16, String> {
    if hex.len() != STANDARD_ID_DIGITS || !hex.bytes().all(|b| b.is_ascii_hexdigit()) {
        return Err(format!(
            "ID {hex:?} is not 3 hex digits (a standard 11-bit ID)"
        ));
    }
    let id = u16::from_str_radix(hex, 16).map_err(|e| format!("ID {hex:?}: {e}"))?;
    if id > MAX_STANDARD_ID {
        return Err(format!("ID {id:#X} is above {MAX_STANDARD_ID:#X}"));
    }
    Ok(id)
}

fn parse_data(hex: &str) -> Result<[u8; FRAME_LEN], String> {
    if hex.starts_with('#') {
        return Err("CAN FD frame (`##`), the Piper uses classic CAN".to_owned());
    }
    if !hex.bytes().all(|b| b.is_ascii_hexdigit()) {
        return Err(format!(
            "data {hex:?} is not hex (remote frames are not Piper frames)"
        ));
    }
    if !hex.len().is_multiple_of(2) {
        return Err(format!("data {hex:?} has an odd number of hex digits"));
    }
    let len = hex.len() / 2;
    if len != FRAME_LEN {
        return Err(format!(
            "{len} data bytes; Piper frames have exactly {FRAME_LEN}"
        ));
    }
    let mut data = [0; FRAME_LEN];
    for (byte, pair) in data.iter_mut().zip(hex.as_bytes().chunks_exact(2)) {
        let digits = std::str::from_utf8(pair).map_err(|e| e.to_string())?;
        *byte = u8::from_str_radix(digits, 16).map_err(|e| format!("data {digits:?}: {e}"))?;
    }
    Ok(data)
}

// ---------------------------------------------------------------------------------------------
// Small helpers: bytes, quantisation, checks
// ---------------------------------------------------------------------------------------------

/// `bytes` followed by zeros up to [`FRAME_LEN`].
fn padded_bytes(bytes: &[u8]) -> [u8; FRAME_LEN] {
    let mut data = [0; FRAME_LEN];
    for (dst, src) in data.iter_mut().zip(bytes) {
        *dst = *src;
    }
    data
}

fn padded(id: u16, bytes: &[u8]) -> Frame {
    Frame {
        id,
        data: padded_bytes(bytes),
    }
}

fn pack_i32_pair(a: i32, b: i32) -> [u8; FRAME_LEN] {
    let ([a0, a1, a2, a3], [b0, b1, b2, b3]) = (a.to_be_bytes(), b.to_be_bytes());
    [a0, a1, a2, a3, b0, b1, b2, b3]
}

fn unpack_i32_pair(d: &[u8; FRAME_LEN]) -> (i32, i32) {
    let [a0, a1, a2, a3, b0, b1, b2, b3] = *d;
    (
        i32::from_be_bytes([a0, a1, a2, a3]),
        i32::from_be_bytes([b0, b1, b2, b3]),
    )
}

fn decode_angle_pair(d: &[u8; FRAME_LEN]) -> [f64; 2] {
    let (a, b) = unpack_i32_pair(d);
    [angle_rad(a), angle_rad(b)]
}

fn angle_rad(millideg: i32) -> f64 {
    f64::from(millideg) * RAD_PER_MILLIDEG
}

fn length_m(micrometre: i32) -> f64 {
    f64::from(micrometre) * M_PER_MICROMETRE
}

/// `id − base` as a small index; callers have matched `id` to a range just above `base`.
fn index_from(id: u16, base: u16) -> u8 {
    u8::try_from(id.saturating_sub(base)).unwrap_or(u8::MAX)
}

fn flags_from_bits(bits: u8) -> [bool; JOINT_COUNT] {
    std::array::from_fn(|i| bits & (1 << i) != 0)
}

fn bits_from_flags(flags: &[bool; JOINT_COUNT]) -> u8 {
    flags
        .iter()
        .enumerate()
        .fold(0, |bits, (i, &set)| bits | (u8::from(set) << i))
}

fn with_enabled_bit(status: u8, enabled: bool) -> u8 {
    if enabled {
        status | DRIVER_ENABLED_BIT
    } else {
        status & !DRIVER_ENABLED_BIT
    }
}

/// Rounds `value / scale` to counts and checks them against `lo..=hi` (counts); the error reports
/// the range in the value's unit.
fn to_raw<T>(field: &'static str, value: f64, scale: f64, lo: T, hi: T) -> Result<T, CodecError>
where
    T: Copy + Into<i64> + TryFrom<i64>,
{
    let (lo, hi) = (lo.into(), hi.into());
    let fail = || CodecError::OutOfRange {
        field,
        value,
        range: (lo as f64 * scale)..=(hi as f64 * scale),
    };
    let counts = (value / scale).round();
    if !(counts.is_finite() && counts >= lo as f64 && counts <= hi as f64) {
        return Err(fail());
    }
    T::try_from(counts as i64).map_err(|_| fail())
}

/// [`to_raw`] over the whole i32 wire range.
fn full_i32(field: &'static str, value: f64, scale: f64) -> Result<i32, CodecError> {
    to_raw(field, value, scale, i32::MIN, i32::MAX)
}

fn check_at_most(field: &'static str, value: u8, max: u8) -> Result<u8, CodecError> {
    if value <= max {
        Ok(value)
    } else {
        Err(CodecError::OutOfRange {
            field,
            value: value.into(),
            range: 0.0..=max.into(),
        })
    }
}

fn check_below(field: &'static str, value: u8, count: u8) -> Result<u8, CodecError> {
    check_at_most(field, value, count.saturating_sub(1))
}

fn check_joint(field: &'static str, joint: u8) -> Result<u8, CodecError> {
    if (FIRST_JOINT..=LAST_JOINT).contains(&joint) {
        Ok(joint)
    } else {
        let range = f64::from(FIRST_JOINT)..=f64::from(LAST_JOINT);
        Err(CodecError::OutOfRange {
            field,
            value: joint.into(),
            range,
        })
    }
}
