//! Opt-in interoperability with the vendor's Python SDK (PyPI `piper_sdk` 0.6.2): for random in-range
//! commands the frames our codec encodes are byte-identical to the SDK's, and random feedback frames decode
//! to the same raw values in both. Needs the SDK (`bash .ci/setup-piper-sdk` installs it into ~/.cache).

#![allow(clippy::unwrap_used, clippy::expect_used)] // tests may unwrap

use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use serde_json::{Value, json};
use std::io::Write;
use std::process::{Command as Process, Stdio};
use torl_hw::piper::codec::*;

const CASES: usize = 300;

fn python() -> String {
    std::env::var("PIPER_SDK_PYTHON").unwrap_or_else(|_| {
        let home = std::env::var("HOME").unwrap_or_default();
        format!("{home}/.cache/torl-piper-sdk-venv/bin/python")
    })
}

fn hex(frame: &Frame) -> Value {
    json!([
        frame.id,
        frame
            .data
            .iter()
            .map(|b| format!("{b:02x}"))
            .collect::<String>()
    ])
}

/// A random command, as (our command, the SDK's arguments).
fn random_command(rng: &mut ChaCha8Rng) -> (Command, Value) {
    match rng.random_range(0..5) {
        0 => {
            let raw: Vec<i32> = (0..6)
                .map(|_| {
                    rng.random_range(-JOINT_TARGET_LIMIT_MILLIDEG..=JOINT_TARGET_LIMIT_MILLIDEG)
                })
                .collect();
            let mut q_rad = [0.0; JOINT_COUNT];
            for (q, r) in q_rad.iter_mut().zip(&raw) {
                *q = *r as f64 * RAD_PER_MILLIDEG;
            }
            (
                Command::JointTargets { q_rad },
                json!({"kind": "joint", "raw": raw}),
            )
        }
        1 => {
            let (stroke, effort, code) = (
                rng.random_range(0..=GRIPPER_STROKE_MAX_MICROMETRE),
                rng.random_range(0..=GRIPPER_EFFORT_MAX_MILLINM),
                rng.random_range(0..=3u8),
            );
            let set_zero = rng.random_bool(0.2);
            let cmd = Command::Gripper {
                stroke_m: stroke as f64 * M_PER_MICROMETRE,
                effort_nm: effort as f64 * NM_PER_MILLINM,
                code: GripperCode::try_from(code).unwrap(),
                set_zero,
            };
            let zero = if set_zero { GRIPPER_SET_ZERO } else { 0 };
            (
                cmd,
                json!({"kind": "gripper", "stroke": stroke, "effort": effort, "code": code, "zero": zero}),
            )
        }
        2 => {
            let (ctrl, mv, speed) = (
                rng.random_range(0..=1u8),
                rng.random_range(0..=5u8),
                rng.random_range(0..=SPEED_PERCENT_MAX),
            );
            let mit = if rng.random_bool(0.5) { 0x00u8 } else { 0xAD };
            let cmd = Command::ModeCtrl {
                ctrl_mode: CtrlMode::try_from(ctrl).unwrap(),
                move_mode: MoveMode::try_from(mv).unwrap(),
                speed_percent: speed,
                mit: MitMode::try_from(mit).unwrap(),
            };
            (
                cmd,
                json!({"kind": "mode", "ctrl": ctrl, "move": mv, "speed": speed, "mit": mit}),
            )
        }
        3 => {
            let (motor, enable) = (rng.random_range(1..=MOTOR_INDEX_ALL), rng.random_bool(0.5));
            let flag = if enable {
                MOTOR_FLAG_ENABLE
            } else {
                MOTOR_FLAG_DISABLE
            };
            let cmd = Command::MotorEnable {
                motor: MotorSelect::try_from(motor).unwrap(),
                enable,
            };
            (cmd, json!({"kind": "enable", "motor": motor, "flag": flag}))
        }
        _ => {
            let code = rng.random_range(1..=2u8);
            (
                Command::MotionCtrl1 {
                    emergency: EmergencyStop::try_from(code).unwrap(),
                },
                json!({"kind": "estop", "code": code}),
            )
        }
    }
}

/// A random feedback frame whose codes the SDK knows (it maps unknown status codes to 0xFF).
fn random_feedback(rng: &mut ChaCha8Rng) -> Frame {
    let ids = [
        0x2A1u16, 0x2A5, 0x2A6, 0x2A7, 0x2A8, 0x251, 0x253, 0x256, 0x261, 0x264, 0x266,
    ];
    let id = ids[rng.random_range(0..ids.len())];
    let mut data = [0u8; 8];
    rng.fill(&mut data);
    if id == ID_ARM_STATUS {
        let limits = [7u8, 0x0F, 5, 7, 1];
        for (b, max) in data.iter_mut().zip(limits) {
            *b %= max + 1;
        }
    }
    Frame { id, data }
}

fn round(x: f64, scale: f64) -> i64 {
    (x / scale).round() as i64
}

/// Our decoding, as the raw values the SDK reports.
fn our_raw(frame: &Frame) -> Value {
    match decode(frame) {
        Feedback::JointPair { q_rad, .. } => json!([
            round(q_rad[0], RAD_PER_MILLIDEG),
            round(q_rad[1], RAD_PER_MILLIDEG)
        ]),
        Feedback::Gripper {
            stroke_m,
            effort_nm,
            status,
            ..
        } => {
            json!([
                round(stroke_m, M_PER_MICROMETRE),
                round(effort_nm, NM_PER_MILLINM),
                status
            ])
        }
        Feedback::HighSpeed {
            speed_rad_s,
            current_a,
            position_rad,
            ..
        } => json!([
            round(speed_rad_s, RAD_S_PER_MILLIRAD_S),
            round(current_a, A_PER_MILLIAMP),
            round(position_rad, RAD_PER_MILLIRAD)
        ]),
        Feedback::LowSpeed {
            bus_voltage_v,
            driver_temp_c,
            motor_temp_c,
            status,
            bus_current_a,
            ..
        } => json!([
            round(bus_voltage_v, V_PER_DECIVOLT),
            round(driver_temp_c, DEGC_PER_COUNT),
            round(motor_temp_c, DEGC_PER_COUNT),
            status,
            round(bus_current_a, A_PER_MILLIAMP)
        ]),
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
            let bits = |b: [bool; 6]| {
                b.iter()
                    .enumerate()
                    .fold(0u16, |acc, (i, on)| acc | (u16::from(*on) << i))
            };
            json!([
                ctrl_mode,
                arm_status,
                mode_feed,
                teach_status,
                motion_status,
                trajectory_num,
                (bits(limit_errors) << 8) | bits(comm_errors)
            ])
        }
        other => panic!("unexpected {other:?}"),
    }
}

#[test]
#[ignore = "needs the vendor SDK: PIPER_SDK_PYTHON=$(bash .ci/setup-piper-sdk) cargo test -p torl-hw --test piper_sdk_interop -- --ignored"]
fn codec_agrees_with_the_vendor_sdk() {
    let mut rng = ChaCha8Rng::seed_from_u64(0x5d6);
    let (commands, sdk_args): (Vec<Command>, Vec<Value>) =
        (0..CASES).map(|_| random_command(&mut rng)).unzip();
    let feedback: Vec<Frame> = (0..CASES).map(|_| random_feedback(&mut rng)).collect();
    let input = json!({
        "encode": sdk_args,
        "decode": feedback.iter().map(|f| json!({"id": f.id, "data": hex(f)[1]})).collect::<Vec<_>>(),
    });
    let script = concat!(env!("CARGO_MANIFEST_DIR"), "/tests/piper_sdk_interop.py");
    let mut child = Process::new(python())
        .arg(script)
        .stdin(Stdio::piped())
        .stdout(Stdio::piped())
        .spawn()
        .unwrap_or_else(|e| {
            panic!(
                "cannot run {} ({e}); run `bash .ci/setup-piper-sdk`",
                python()
            )
        });
    child
        .stdin
        .take()
        .unwrap()
        .write_all(input.to_string().as_bytes())
        .unwrap();
    let out = child.wait_with_output().unwrap();
    assert!(out.status.success(), "the SDK script failed");
    let sdk: Value = serde_json::from_slice(&out.stdout).unwrap();
    for (i, cmd) in commands.iter().enumerate() {
        let ours: Vec<Value> = encode(cmd).unwrap().iter().map(hex).collect();
        assert_eq!(Value::Array(ours), sdk["encode"][i], "command {cmd:?}");
    }
    // The SDK keeps B6–B7 of 0x2A1 whole; we keep bits 0–5 of each.
    let mask = |v: &Value| match v.as_array() {
        Some(a) if a.len() == 7 => {
            let mut a = a.clone();
            a[6] = json!(a[6].as_u64().unwrap() & 0x3F3F);
            Value::Array(a)
        }
        _ => v.clone(),
    };
    for (i, frame) in feedback.iter().enumerate() {
        assert_eq!(
            our_raw(frame),
            mask(&sdk["decode"][i]),
            "frame {:03X} {:02X?}",
            frame.id,
            frame.data
        );
    }
    println!("{CASES} commands byte-identical, {CASES} feedback frames decode alike");
}
