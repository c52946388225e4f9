//! Arm → host: a frame as [`Feedback`] ([`decode`], total on any 8 bytes), and its inverse for
//! the emulator ([`encode_feedback`]).

use super::*;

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
