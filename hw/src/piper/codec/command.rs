//! Host → arm: a [`Command`] as its frames ([`encode`]), and a host frame read back
//! ([`decode_command`]) as a leader arm sends it and the emulator must understand it.

use super::*;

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
