//! Piper CAN codec: the SDK's golden bytes and encode/decode round trips (range errors, the
//! total decoder and the candump format: `piper_codec_checks.rs`).

use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use torl_hw::piper::codec::{
    A_PER_MILLIAMP, CodecError, Command, CommandFrame, CtrlMode, DEGC_PER_COUNT, EmergencyStop,
    Feedback, Frame, GRIPPER_SET_ZERO, GripperCode, JOINT_TARGET_LIMIT_MILLIDEG, M_PER_MICROMETRE,
    MitMode, MotorSelect, MoveMode, NM_PER_MILLINM, RAD_PER_MILLIDEG, RAD_PER_MILLIRAD,
    RAD_S_PER_MILLIRAD_S, V_PER_DECIVOLT, decode, decode_command, encode, encode_feedback,
};

mod codec_common;
use codec_common::*;

// ---------------------------------------------------------------------------------------------
// Golden bytes (docs/piper.md §2.3, produced by piper_sdk 0.6.2)
// ---------------------------------------------------------------------------------------------

#[test]
fn joint_targets_encode_to_sdk_golden_bytes() -> TestResult {
    let q_rad = from_millideg([10_000, -10_000, -90_000, 1, -1, 120_000]);
    let frames = encode(&Command::JointTargets { q_rad })?;
    let want = vec![
        frame(0x155, "00 00 27 10 FF FF D8 F0")?,
        frame(0x156, "FF FE A0 70 00 00 00 01")?,
        frame(0x157, "FF FF FF FF 00 01 D4 C0")?,
    ];
    assert_eq!(frames, want);
    Ok(())
}

#[test]
fn mode_ctrl_encodes_to_sdk_golden_bytes() -> TestResult {
    let cmd = Command::ModeCtrl {
        ctrl_mode: CtrlMode::CanCommand,
        move_mode: MoveMode::Joint,
        speed_percent: 30,
        mit: MitMode::PositionVelocity,
    };
    assert_eq!(
        encode(&cmd)?,
        vec![frame(0x151, "01 01 1E 00 00 00 00 00")?]
    );
    Ok(())
}

#[test]
fn enable_and_disable_all_encode_to_sdk_golden_bytes() -> TestResult {
    let enable = Command::MotorEnable {
        motor: MotorSelect::All,
        enable: true,
    };
    let disable = Command::MotorEnable {
        motor: MotorSelect::All,
        enable: false,
    };
    assert_eq!(
        encode(&enable)?,
        vec![frame(0x471, "07 02 00 00 00 00 00 00")?]
    );
    assert_eq!(
        encode(&disable)?,
        vec![frame(0x471, "07 01 00 00 00 00 00 00")?]
    );
    Ok(())
}

#[test]
fn emergency_stop_encodes_to_sdk_golden_bytes() -> TestResult {
    let cmd = Command::MotionCtrl1 {
        emergency: EmergencyStop::QuickStop,
    };
    assert_eq!(
        encode(&cmd)?,
        vec![frame(0x150, "01 00 00 00 00 00 00 00")?]
    );
    Ok(())
}

#[test]
fn gripper_ctrl_encodes_to_sdk_golden_bytes() -> TestResult {
    let cmd = Command::Gripper {
        stroke_m: 0.05,
        effort_nm: 1.0,
        code: GripperCode::Enable,
        set_zero: false,
    };
    assert_eq!(
        encode(&cmd)?,
        vec![frame(0x159, "00 00 C3 50 03 E8 01 00")?]
    );
    Ok(())
}

#[test]
fn firmware_query_encodes_and_reads_back() -> TestResult {
    let frames = encode(&Command::FirmwareQuery)?;
    assert_eq!(frames, vec![frame(0x4AF, "01 00 00 00 00 00 00 00")?]);
    assert_eq!(
        decode_command(&frames[0]),
        Some(CommandFrame::FirmwareQuery)
    );
    // A reply piece on the same ID is not a query.
    let reply = frame(0x4AF, "53 2D 56 31 2E 36 2D 33")?;
    assert_eq!(decode_command(&reply), None);
    assert_eq!(decode(&reply), Feedback::FirmwarePart { bytes: reply.data });
    Ok(())
}

#[test]
fn joint_feedback_decodes_sdk_golden_frame() -> TestResult {
    let fb = decode(&frame(0x2A5, "00 00 27 10 FF FF D8 F0")?);
    let Feedback::JointPair { pair, q_rad } = fb else {
        panic!("0x2A5 decoded as {fb:?}");
    };
    assert_eq!(pair, 0);
    assert_eq!(
        q_rad.map(|q| counts(q, RAD_PER_MILLIDEG)),
        [10_000, -10_000]
    );
    Ok(())
}

#[test]
fn high_speed_feedback_decodes_sdk_golden_frame_with_signed_current() -> TestResult {
    let fb = decode(&frame(0x251, "FF 9C 80 00 00 00 03 E8")?);
    let Feedback::HighSpeed {
        joint,
        speed_rad_s,
        current_a,
        position_rad,
    } = fb
    else {
        panic!("0x251 decoded as {fb:?}");
    };
    assert_eq!(joint, 1);
    assert_within_quantum("speed", speed_rad_s, -0.100, RAD_S_PER_MILLIRAD_S);
    assert_within_quantum("current", current_a, -32.768, A_PER_MILLIAMP);
    assert_within_quantum("position", position_rad, 1.000, RAD_PER_MILLIRAD);
    Ok(())
}

#[test]
fn arm_status_decodes_sdk_golden_frame_with_error_bits() -> TestResult {
    let fb = decode(&frame(0x2A1, "01 00 01 00 00 00 01 02")?);
    let mut limit_errors = [false; 6];
    limit_errors[0] = true;
    let mut comm_errors = [false; 6];
    comm_errors[1] = true;
    let want = Feedback::ArmStatus {
        ctrl_mode: 1,
        arm_status: 0,
        mode_feed: 1,
        teach_status: 0,
        motion_status: 0,
        trajectory_num: 0,
        limit_errors,
        comm_errors,
    };
    assert_eq!(fb, want);
    Ok(())
}

#[test]
fn leader_arm_command_frames_decode_as_commands() -> TestResult {
    let joints = decode_command(&frame(0x156, "FF FE A0 70 00 00 00 01")?);
    let Some(CommandFrame::JointPair { pair, q_rad }) = joints else {
        panic!("0x156 decoded as {joints:?}");
    };
    assert_eq!(pair, 1);
    assert_eq!(q_rad.map(|q| counts(q, RAD_PER_MILLIDEG)), [-90_000, 1]);

    let mode = decode_command(&frame(0x151, "01 01 1E 00 00 00 00 00")?);
    let want = CommandFrame::Mode {
        ctrl_mode: 1,
        move_mode: 1,
        speed_percent: 30,
        mit_mode: 0,
        dwell_s: 0,
        install_pose: 0,
    };
    assert_eq!(mode, Some(want));
    assert_eq!(
        decode_command(&frame(0x2A5, "00 00 00 00 00 00 00 00")?),
        None
    );
    Ok(())
}

#[test]
fn raw_codes_convert_to_enums_or_name_the_field() {
    assert_eq!(CtrlMode::try_from(0x01), Ok(CtrlMode::CanCommand));
    assert_eq!(MitMode::try_from(0xAD), Ok(MitMode::Mit));
    assert_eq!(MotorSelect::try_from(7), Ok(MotorSelect::All));
    assert_eq!(MotorSelect::try_from(3), Ok(MotorSelect::Joint(3)));
    assert_eq!(
        CtrlMode::try_from(0x07),
        Err(CodecError::UnknownCode {
            field: "ctrl_mode",
            code: 0x07
        })
    );
    assert!(matches!(
        MotorSelect::try_from(0),
        Err(CodecError::UnknownCode { field: "motor", .. })
    ));
}

// ---------------------------------------------------------------------------------------------
// Round trips: commands
// ---------------------------------------------------------------------------------------------

fn joint_limit_rad() -> f64 {
    f64::from(JOINT_TARGET_LIMIT_MILLIDEG) * RAD_PER_MILLIDEG
}

#[test]
fn joint_targets_round_trip_within_a_millidegree() -> TestResult {
    let mut rng = ChaCha8Rng::seed_from_u64(0x0155);
    let limit = joint_limit_rad();
    for _ in 0..ROUND_TRIPS {
        let q_in: [f64; 6] = std::array::from_fn(|_| rng.random_range(-limit..=limit));
        let frames = encode(&Command::JointTargets { q_rad: q_in })?;
        assert_eq!(
            frames.iter().map(|f| f.id).collect::<Vec<_>>(),
            [0x155, 0x156, 0x157]
        );
        for (expected_pair, f) in (0u8..).zip(&frames) {
            let Some(CommandFrame::JointPair { pair, q_rad }) = decode_command(f) else {
                panic!("{f:?} is not a joint pair");
            };
            assert_eq!(pair, expected_pair);
            for (k, q) in q_rad.into_iter().enumerate() {
                let i = 2 * usize::from(pair) + k;
                assert_within_quantum("q", q, q_in[i], RAD_PER_MILLIDEG);
            }
        }
    }
    Ok(())
}

#[test]
fn mode_ctrl_round_trips() -> TestResult {
    let mut rng = ChaCha8Rng::seed_from_u64(0x0151);
    let ctrl = [CtrlMode::Standby, CtrlMode::CanCommand];
    let moves = [
        MoveMode::Pose,
        MoveMode::Joint,
        MoveMode::Linear,
        MoveMode::Circular,
        MoveMode::Mit,
        MoveMode::Cpv,
    ];
    let mits = [MitMode::PositionVelocity, MitMode::Mit];
    for _ in 0..ROUND_TRIPS {
        let (c, m, s, x) = (
            pick(&mut rng, &ctrl),
            pick(&mut rng, &moves),
            rng.random_range(0..=100),
            pick(&mut rng, &mits),
        );
        let cmd = Command::ModeCtrl {
            ctrl_mode: c,
            move_mode: m,
            speed_percent: s,
            mit: x,
        };
        let frames = encode(&cmd)?;
        let want = CommandFrame::Mode {
            ctrl_mode: c.code(),
            move_mode: m.code(),
            speed_percent: s,
            mit_mode: x.code(),
            dwell_s: 0,
            install_pose: 0,
        };
        assert_eq!(
            frames.iter().map(decode_command).collect::<Vec<_>>(),
            [Some(want)]
        );
        let Some(CommandFrame::Mode {
            ctrl_mode,
            move_mode,
            mit_mode,
            ..
        }) = decode_command(&frames[0])
        else {
            panic!("not a mode frame");
        };
        assert_eq!(
            (
                CtrlMode::try_from(ctrl_mode)?,
                MoveMode::try_from(move_mode)?,
                MitMode::try_from(mit_mode)?
            ),
            (c, m, x)
        );
    }
    Ok(())
}

#[test]
fn gripper_command_round_trips_within_a_micrometre_and_millinewton_metre() -> TestResult {
    let mut rng = ChaCha8Rng::seed_from_u64(0x0159);
    let codes = [
        GripperCode::Disable,
        GripperCode::Enable,
        GripperCode::DisableClear,
        GripperCode::EnableClear,
    ];
    for _ in 0..ROUND_TRIPS {
        let (stroke_in, effort_in) = (rng.random_range(0.0..=0.07), rng.random_range(0.0..=5.0));
        let (code_in, zero_in) = (pick(&mut rng, &codes), rng.random_bool(0.5));
        let cmd = Command::Gripper {
            stroke_m: stroke_in,
            effort_nm: effort_in,
            code: code_in,
            set_zero: zero_in,
        };
        let frames = encode(&cmd)?;
        assert_eq!(frames.len(), 1);
        let Some(CommandFrame::Gripper {
            stroke_m,
            effort_nm,
            code,
            set_zero,
        }) = decode_command(&frames[0])
        else {
            panic!("not a gripper frame");
        };
        assert_within_quantum("stroke", stroke_m, stroke_in, M_PER_MICROMETRE);
        assert_within_quantum("effort", effort_nm, effort_in, NM_PER_MILLINM);
        assert_eq!(GripperCode::try_from(code)?, code_in);
        assert_eq!(set_zero, if zero_in { GRIPPER_SET_ZERO } else { 0 });
    }
    Ok(())
}

#[test]
fn motor_enable_and_motion_ctrl_round_trip() -> TestResult {
    let mut rng = ChaCha8Rng::seed_from_u64(0x0471);
    let stops = [
        EmergencyStop::NoOp,
        EmergencyStop::QuickStop,
        EmergencyStop::Resume,
    ];
    for _ in 0..ROUND_TRIPS {
        let motor_in = match rng.random_range(0..=6u8) {
            0 => MotorSelect::All,
            j => MotorSelect::Joint(j),
        };
        let enable_in = rng.random_bool(0.5);
        let frames = encode(&Command::MotorEnable {
            motor: motor_in,
            enable: enable_in,
        })?;
        let Some(CommandFrame::MotorEnable { motor, flag }) = decode_command(&frames[0]) else {
            panic!("not a motor-enable frame");
        };
        assert_eq!(MotorSelect::try_from(motor)?, motor_in);
        assert_eq!(flag, if enable_in { 0x02 } else { 0x01 });

        let stop_in = pick(&mut rng, &stops);
        let frames = encode(&Command::MotionCtrl1 { emergency: stop_in })?;
        let want = CommandFrame::MotionCtrl1 {
            emergency: stop_in.code(),
            trajectory_ctrl: 0,
            teach_ctrl: 0,
            trajectory_index: 0,
        };
        assert_eq!(decode_command(&frames[0]), Some(want));
        assert_eq!(EmergencyStop::try_from(stop_in.code())?, stop_in);
    }
    Ok(())
}

// ---------------------------------------------------------------------------------------------
// Round trips: feedback
// ---------------------------------------------------------------------------------------------

/// A value whose counts fit `lo..=hi`.
fn in_wire_range(rng: &mut ChaCha8Rng, lo: i64, hi: i64, scale: f64) -> f64 {
    rng.random_range(lo as f64 * scale..=hi as f64 * scale)
}

fn random_i32_value(rng: &mut ChaCha8Rng, scale: f64) -> f64 {
    in_wire_range(rng, i32::MIN.into(), i32::MAX.into(), scale)
}

fn random_i16_value(rng: &mut ChaCha8Rng, scale: f64) -> f64 {
    in_wire_range(rng, i16::MIN.into(), i16::MAX.into(), scale)
}

fn random_u16_value(rng: &mut ChaCha8Rng, scale: f64) -> f64 {
    in_wire_range(rng, 0, u16::MAX.into(), scale)
}

const FEEDBACK_KINDS: u8 = 9;

fn random_feedback(rng: &mut ChaCha8Rng, kind: u8) -> Feedback {
    let status: u8 = rng.random();
    let enabled = status & 0x40 != 0;
    match kind {
        0 => Feedback::ArmStatus {
            ctrl_mode: rng.random(),
            arm_status: rng.random(),
            mode_feed: rng.random(),
            teach_status: rng.random(),
            motion_status: rng.random(),
            trajectory_num: rng.random(),
            limit_errors: std::array::from_fn(|_| rng.random_bool(0.5)),
            comm_errors: std::array::from_fn(|_| rng.random_bool(0.5)),
        },
        1 => Feedback::EndPose12 {
            x_m: random_i32_value(rng, M_PER_MICROMETRE),
            y_m: random_i32_value(rng, M_PER_MICROMETRE),
        },
        2 => Feedback::EndPose34 {
            z_m: random_i32_value(rng, M_PER_MICROMETRE),
            rx_rad: random_i32_value(rng, RAD_PER_MILLIDEG),
        },
        3 => Feedback::EndPose56 {
            ry_rad: random_i32_value(rng, RAD_PER_MILLIDEG),
            rz_rad: random_i32_value(rng, RAD_PER_MILLIDEG),
        },
        4 => Feedback::JointPair {
            pair: rng.random_range(0..=2),
            q_rad: std::array::from_fn(|_| random_i32_value(rng, RAD_PER_MILLIDEG)),
        },
        5 => Feedback::Gripper {
            stroke_m: random_i32_value(rng, M_PER_MICROMETRE),
            effort_nm: random_i16_value(rng, NM_PER_MILLINM),
            status,
            enabled,
        },
        6 => Feedback::HighSpeed {
            joint: rng.random_range(1..=6),
            speed_rad_s: random_i16_value(rng, RAD_S_PER_MILLIRAD_S),
            current_a: random_i16_value(rng, A_PER_MILLIAMP),
            position_rad: random_i32_value(rng, RAD_PER_MILLIRAD),
        },
        7 => Feedback::LowSpeed {
            joint: rng.random_range(1..=6),
            bus_voltage_v: random_u16_value(rng, V_PER_DECIVOLT),
            driver_temp_c: random_i16_value(rng, DEGC_PER_COUNT),
            motor_temp_c: in_wire_range(rng, i8::MIN.into(), i8::MAX.into(), DEGC_PER_COUNT),
            status,
            enabled,
            bus_current_a: random_u16_value(rng, A_PER_MILLIAMP),
        },
        _ => Feedback::FirmwarePart {
            bytes: rng.random(),
        },
    }
}

/// A feedback value split into exact parts (variant, codes) and quantised parts (value, quantum).
fn parts(fb: &Feedback) -> (&'static str, Vec<u64>, Vec<(f64, f64)>) {
    let bits = |flags: &[bool; 6]| flags.iter().map(|&f| u64::from(f)).collect::<Vec<_>>();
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
            let mut codes: Vec<u64> = [
                ctrl_mode,
                arm_status,
                mode_feed,
                teach_status,
                motion_status,
                trajectory_num,
            ]
            .map(u64::from)
            .to_vec();
            codes.extend(bits(&limit_errors));
            codes.extend(bits(&comm_errors));
            ("ArmStatus", codes, vec![])
        }
        Feedback::EndPose12 { x_m, y_m } => (
            "EndPose12",
            vec![],
            vec![(x_m, M_PER_MICROMETRE), (y_m, M_PER_MICROMETRE)],
        ),
        Feedback::EndPose34 { z_m, rx_rad } => (
            "EndPose34",
            vec![],
            vec![(z_m, M_PER_MICROMETRE), (rx_rad, RAD_PER_MILLIDEG)],
        ),
        Feedback::EndPose56 { ry_rad, rz_rad } => (
            "EndPose56",
            vec![],
            vec![(ry_rad, RAD_PER_MILLIDEG), (rz_rad, RAD_PER_MILLIDEG)],
        ),
        Feedback::JointPair {
            pair,
            q_rad: [a, b],
        } => (
            "JointPair",
            vec![pair.into()],
            vec![(a, RAD_PER_MILLIDEG), (b, RAD_PER_MILLIDEG)],
        ),
        Feedback::Gripper {
            stroke_m,
            effort_nm,
            status,
            enabled,
        } => (
            "Gripper",
            vec![status.into(), enabled.into()],
            vec![(stroke_m, M_PER_MICROMETRE), (effort_nm, NM_PER_MILLINM)],
        ),
        Feedback::HighSpeed {
            joint,
            speed_rad_s,
            current_a,
            position_rad,
        } => (
            "HighSpeed",
            vec![joint.into()],
            vec![
                (speed_rad_s, RAD_S_PER_MILLIRAD_S),
                (current_a, A_PER_MILLIAMP),
                (position_rad, RAD_PER_MILLIRAD),
            ],
        ),
        Feedback::LowSpeed {
            joint,
            bus_voltage_v,
            driver_temp_c,
            motor_temp_c,
            status,
            enabled,
            bus_current_a,
        } => (
            "LowSpeed",
            vec![joint.into(), status.into(), enabled.into()],
            vec![
                (bus_voltage_v, V_PER_DECIVOLT),
                (driver_temp_c, DEGC_PER_COUNT),
                (motor_temp_c, DEGC_PER_COUNT),
                (bus_current_a, A_PER_MILLIAMP),
            ],
        ),
        Feedback::FirmwarePart { bytes } => ("FirmwarePart", bytes.map(u64::from).to_vec(), vec![]),
        Feedback::Unknown { id } => ("Unknown", vec![id.into()], vec![]),
    }
}

#[test]
fn every_feedback_type_round_trips_within_its_quantum() -> TestResult {
    let mut rng = ChaCha8Rng::seed_from_u64(0x02A0);
    for kind in 0..FEEDBACK_KINDS {
        for _ in 0..ROUND_TRIPS {
            let fb_in = random_feedback(&mut rng, kind);
            let fb_out = decode(&encode_feedback(&fb_in)?);
            let ((name_in, codes_in, values_in), (name_out, codes_out, values_out)) =
                (parts(&fb_in), parts(&fb_out));
            assert_eq!(
                (name_out, &codes_out),
                (name_in, &codes_in),
                "{fb_in:?} → {fb_out:?}"
            );
            for ((got, _), (want, quantum)) in values_out.into_iter().zip(values_in) {
                assert_within_quantum(name_in, got, want, quantum);
            }
        }
    }
    Ok(())
}

#[test]
fn feedback_enabled_flag_overrides_status_bit_six_when_encoding() -> TestResult {
    let fb = Feedback::Gripper {
        stroke_m: 0.01,
        effort_nm: 0.5,
        status: 0x81,
        enabled: true,
    };
    let f = encode_feedback(&fb)?;
    assert_eq!(f.data[6], 0xC1);
    let fb = Feedback::LowSpeed {
        joint: 3,
        bus_voltage_v: 24.0,
        driver_temp_c: 30.0,
        motor_temp_c: 28.0,
        status: 0x40,
        enabled: false,
        bus_current_a: 0.0,
    };
    let f = encode_feedback(&fb)?;
    assert_eq!((f.id, f.data[5]), (0x263, 0x00));
    Ok(())
}

#[test]
fn lossless_feedback_frames_re_encode_to_the_same_bytes() -> TestResult {
    let mut rng = ChaCha8Rng::seed_from_u64(0x2A2);
    let ids: Vec<u16> = (0x2A2..=0x2A7)
        .chain(0x251..=0x256)
        .chain(0x261..=0x266)
        .chain([0x4AF])
        .collect();
    for _ in 0..ROUND_TRIPS {
        let f = Frame {
            id: pick(&mut rng, &ids),
            data: rng.random(),
        };
        assert_eq!(encode_feedback(&decode(&f))?, f);
    }
    Ok(())
}
