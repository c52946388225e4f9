//! Piper CAN codec: a total decoder, range errors and the candump line format (the golden bytes
//! and round trips: `piper_codec.rs`).

use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use torl_hw::piper::codec::{
    CodecError, Command, CtrlMode, Feedback, Frame, GripperCode, MitMode, MotorSelect, MoveMode,
    decode, decode_command, encode, encode_feedback, parse_candump, to_candump,
};

mod codec_common;
use codec_common::*;

// ---------------------------------------------------------------------------------------------
// Total decoder
// ---------------------------------------------------------------------------------------------

#[test]
fn decoders_accept_any_id_and_any_bytes_without_panicking() {
    let mut rng = ChaCha8Rng::seed_from_u64(0xF022);
    let mut unknown = 0usize;
    for _ in 0..FUZZ_FRAMES {
        let f = Frame {
            id: rng.random_range(0..0x800),
            data: rng.random(),
        };
        if matches!(decode(&f), Feedback::Unknown { .. }) {
            unknown += 1;
        }
        let _ = decode_command(&f);
    }
    // 25 of the 2048 IDs are feedback IDs, so most random frames are unknown (and not errors).
    assert!(unknown > FUZZ_FRAMES * 9 / 10, "{unknown} unknown");
}

#[test]
fn ids_above_eleven_bits_decode_as_unknown() {
    let f = Frame {
        id: 0x800 | 0x2A5,
        data: [0; 8],
    };
    assert_eq!(decode(&f), Feedback::Unknown { id: f.id });
    assert_eq!(decode_command(&f), None);
}

// ---------------------------------------------------------------------------------------------
// Out-of-range inputs
// ---------------------------------------------------------------------------------------------

fn out_of_range_field(result: Result<Vec<Frame>, CodecError>) -> Option<&'static str> {
    match result {
        Err(CodecError::OutOfRange { field, .. }) => Some(field),
        _ => None,
    }
}

fn gripper(stroke_m: f64, effort_nm: f64) -> Command {
    Command::Gripper {
        stroke_m,
        effort_nm,
        code: GripperCode::Enable,
        set_zero: false,
    }
}

#[test]
fn non_finite_joint_target_is_an_error_naming_the_joint() {
    for bad in [f64::NAN, f64::INFINITY, f64::NEG_INFINITY] {
        let mut q_rad = [0.0; 6];
        q_rad[2] = bad;
        assert_eq!(
            out_of_range_field(encode(&Command::JointTargets { q_rad })),
            Some("q_rad[2]")
        );
    }
}

#[test]
fn joint_target_beyond_300_degrees_is_an_error() {
    let mut q_rad = [0.0; 6];
    q_rad[5] = 301.0_f64.to_radians();
    assert_eq!(
        out_of_range_field(encode(&Command::JointTargets { q_rad })),
        Some("q_rad[5]")
    );
    q_rad[5] = -301.0_f64.to_radians();
    assert_eq!(
        out_of_range_field(encode(&Command::JointTargets { q_rad })),
        Some("q_rad[5]")
    );
    q_rad[5] = 299.0_f64.to_radians();
    assert!(encode(&Command::JointTargets { q_rad }).is_ok());
}

#[test]
fn gripper_stroke_above_70_mm_or_negative_is_an_error() {
    assert_eq!(
        out_of_range_field(encode(&gripper(0.08, 1.0))),
        Some("stroke_m")
    );
    assert_eq!(
        out_of_range_field(encode(&gripper(-0.001, 1.0))),
        Some("stroke_m")
    );
    assert_eq!(
        out_of_range_field(encode(&gripper(f64::NAN, 1.0))),
        Some("stroke_m")
    );
    assert!(encode(&gripper(0.07, 5.0)).is_ok());
}

#[test]
fn gripper_effort_above_5_nm_is_an_error_reporting_value_and_range() {
    let err = encode(&gripper(0.03, 6.0));
    let Err(CodecError::OutOfRange {
        field,
        value,
        range,
    }) = err
    else {
        panic!("got {err:?}");
    };
    assert_eq!(field, "effort_nm");
    assert_eq!(value, 6.0);
    assert!(
        (range.start() - 0.0).abs() < 1e-12 && (range.end() - 5.0).abs() < 1e-12,
        "{range:?}"
    );
}

#[test]
fn speed_above_100_percent_is_an_error() {
    let cmd = Command::ModeCtrl {
        ctrl_mode: CtrlMode::CanCommand,
        move_mode: MoveMode::Joint,
        speed_percent: 101,
        mit: MitMode::PositionVelocity,
    };
    assert_eq!(out_of_range_field(encode(&cmd)), Some("speed_percent"));
}

#[test]
fn motor_index_outside_1_to_6_is_an_error() {
    for joint in [0, 7, 255] {
        let cmd = Command::MotorEnable {
            motor: MotorSelect::Joint(joint),
            enable: true,
        };
        assert_eq!(out_of_range_field(encode(&cmd)), Some("motor"));
    }
}

#[test]
fn feedback_that_does_not_fit_its_wire_field_is_an_error() {
    let cases = [
        (
            Feedback::HighSpeed {
                joint: 7,
                speed_rad_s: 0.0,
                current_a: 0.0,
                position_rad: 0.0,
            },
            "joint",
        ),
        (
            Feedback::HighSpeed {
                joint: 1,
                speed_rad_s: 0.0,
                current_a: 40.0,
                position_rad: 0.0,
            },
            "current_a",
        ),
        (
            Feedback::JointPair {
                pair: 3,
                q_rad: [0.0; 2],
            },
            "pair",
        ),
        (
            Feedback::JointPair {
                pair: 0,
                q_rad: [0.0, f64::NAN],
            },
            "q_rad[1]",
        ),
        (
            Feedback::LowSpeed {
                joint: 1,
                bus_voltage_v: -1.0,
                driver_temp_c: 0.0,
                motor_temp_c: 0.0,
                status: 0,
                enabled: false,
                bus_current_a: 0.0,
            },
            "bus_voltage_v",
        ),
        (
            Feedback::LowSpeed {
                joint: 1,
                bus_voltage_v: 24.0,
                driver_temp_c: 0.0,
                motor_temp_c: 130.0,
                status: 0,
                enabled: false,
                bus_current_a: 0.0,
            },
            "motor_temp_c",
        ),
    ];
    for (fb, want) in cases {
        let got = encode_feedback(&fb);
        assert!(
            matches!(got, Err(CodecError::OutOfRange { field, .. }) if field == want),
            "{fb:?} → {got:?}"
        );
    }
    assert!(matches!(
        encode_feedback(&Feedback::Unknown { id: 0x123 }),
        Err(CodecError::NotEncodable { .. })
    ));
}

#[test]
fn out_of_range_error_message_names_field_value_and_range() {
    let err = CodecError::OutOfRange {
        field: "stroke_m",
        value: 0.08,
        range: 0.0..=0.07,
    };
    assert_eq!(err.to_string(), "stroke_m = 0.08 is outside 0..=0.07");
}

// ---------------------------------------------------------------------------------------------
// candump -L
// ---------------------------------------------------------------------------------------------

#[test]
fn candump_line_matches_the_documented_format() -> TestResult {
    let f = frame(0x155, "00 00 27 10 FF FF D8 F0")?;
    let line = "(1700000000.123456) can0 155#00002710FFFFD8F0";
    assert_eq!(to_candump(&f, 1_700_000_000.123456, "can0"), line);
    let (t_s, iface, parsed) = parse_candump(line)?;
    assert!((t_s - 1_700_000_000.123456).abs() < 1e-6);
    assert_eq!((iface.as_str(), parsed), ("can0", f));
    Ok(())
}

#[test]
fn candump_round_trips_random_frames() -> TestResult {
    let mut rng = ChaCha8Rng::seed_from_u64(0xCA4D);
    for _ in 0..ROUND_TRIPS {
        let f = Frame {
            id: rng.random_range(0..0x800),
            data: rng.random(),
        };
        let t_in = rng.random_range(0.0..2.0e9);
        let iface = pick(&mut rng, &["can0", "vcan1", "piper_left"]);
        let (t_s, got_iface, got) = parse_candump(&to_candump(&f, t_in, iface))?;
        assert!((t_s - t_in).abs() <= 1e-6, "{t_s} vs {t_in}");
        assert_eq!((got_iface.as_str(), got), (iface, f));
    }
    Ok(())
}

#[test]
fn candump_accepts_lower_case_hex_and_trailing_newline() -> TestResult {
    let (_, _, f) = parse_candump("(0.000001) can0 2a8#0000c35003e84000\n")?;
    assert_eq!(f, frame(0x2A8, "00 00 C3 50 03 E8 40 00")?);
    Ok(())
}

#[test]
fn malformed_candump_lines_are_candump_errors_carrying_the_line() {
    let lines = [
        "",
        "(1700000000.123456) can0",
        "(1700000000.123456) can0 155#00002710FFFFD8F0 extra",
        "(1700000000.123456) can0 15500002710FFFFD8F0",
        "(1700000000.123456) can0 155#00002710FFFFD8F",
        "(1700000000.123456) can0 155#00002710FFFFD8F0AA",
        "(1700000000.123456) can0 155#0011",
        "(1700000000.123456) can0 155#00002710FFFFD8GG",
        "(1700000000.123456) can0 155#R",
        "(1700000000.123456) can0 155##100002710FFFFD8F0",
        "(1700000000.123456) can0 12345678#00002710FFFFD8F0",
        "(1700000000.123456) can0 800#00002710FFFFD8F0",
        "(1700000000.123456) can0 +55#00002710FFFFD8F0",
        "(17000x0000.123456) can0 155#00002710FFFFD8F0",
        "1700000000.123456 can0 155#00002710FFFFD8F0",
        "(1700000000) can0 155#00002710FFFFD8F0",
        "(-1.000000) can0 155#00002710FFFFD8F0",
        "(NaN) can0 155#00002710FFFFD8F0",
        "(inf) can0 155#00002710FFFFD8F0",
    ];
    for line in lines {
        match parse_candump(line) {
            Err(CodecError::Candump { line: got, detail }) => {
                assert_eq!(got, line);
                assert!(!detail.is_empty());
            }
            other => panic!("{line:?} → {other:?}"),
        }
    }
}
