//! The emulator's protocol behaviour, each test on the pure state machine with time passed in.

#![allow(clippy::unwrap_used, clippy::expect_used)]

use super::*;
use crate::piper::codec::{
    Command, CtrlMode, EmergencyStop, GripperCode, MitMode, MotorSelect, MoveMode, decode, encode,
};
use std::collections::HashMap;

fn frames(cmd: Command) -> Vec<Frame> {
    encode(&cmd).unwrap()
}

fn send(emu: &mut PiperEmulator, cmd: Command, t_s: f64) -> Vec<Frame> {
    frames(cmd)
        .iter()
        .flat_map(|f| emu.handle(f, t_s))
        .collect()
}

fn enable_all() -> Command {
    Command::MotorEnable {
        motor: MotorSelect::All,
        enable: true,
    }
}

fn mode(speed_percent: u8) -> Command {
    Command::ModeCtrl {
        ctrl_mode: CtrlMode::CanCommand,
        move_mode: MoveMode::Joint,
        speed_percent,
        mit: MitMode::PositionVelocity,
    }
}

fn targets(q_rad: [f64; 6]) -> Command {
    Command::JointTargets { q_rad }
}

fn estop(emergency: EmergencyStop) -> Command {
    Command::MotionCtrl1 { emergency }
}

/// An emulator enabled (delay passed) in CAN/MOVE J at `speed` %, at step clock 0.05 s.
fn ready(speed: u8) -> PiperEmulator {
    let mut emu = PiperEmulator::new(EmulatorConfig::default());
    send(&mut emu, enable_all(), 0.0);
    send(&mut emu, mode(speed), 0.0);
    emu.step(0.05);
    assert!(emu.state().enabled.iter().all(|&e| e));
    emu
}

/// Joint targets cross the wire in 0.001° counts.
const WIRE_TOL: f64 = 1e-5;

fn assert_close(actual: &[f64], expected: &[f64]) {
    let close = actual
        .iter()
        .zip(expected)
        .all(|(a, e)| (a - e).abs() < WIRE_TOL);
    assert!(close, "{actual:?} != {expected:?}");
}

fn arm_status(frames: &[Frame]) -> Feedback {
    frames
        .iter()
        .find(|f| f.id == codec::ID_ARM_STATUS)
        .map(decode)
        .expect("a 0x2A1 frame")
}

fn low_speed_enabled(frames: &[Frame]) -> Vec<bool> {
    frames
        .iter()
        .filter_map(|f| match decode(f) {
            Feedback::LowSpeed { enabled, .. } => Some(enabled),
            _ => None,
        })
        .collect()
}

#[test]
fn first_tick_order_and_content() {
    let mut emu = PiperEmulator::new(EmulatorConfig::default());
    let out = emu.feedback(0.0);
    let ids: Vec<u16> = out.iter().map(|f| f.id).collect();
    let mut expected: Vec<u16> = (0x2A1..=0x2A8).collect();
    expected.extend(0x251..=0x256);
    expected.extend(0x261..=0x266);
    assert_eq!(ids, expected);
    match arm_status(&out) {
        Feedback::ArmStatus {
            ctrl_mode,
            arm_status,
            motion_status,
            limit_errors,
            comm_errors,
            ..
        } => {
            assert_eq!((ctrl_mode, arm_status, motion_status), (0, 0, 0));
            assert_eq!(limit_errors, [false; 6]);
            assert_eq!(comm_errors, [false; 6]);
        }
        other => panic!("{other:?}"),
    }
    // Zero-pose flange: the SDK DH table, within 0.2 mm of docs/piper.md §3.5's
    // (56.142, 0, 213.193) mm.
    match (decode(&out[1]), decode(&out[2])) {
        (Feedback::EndPose12 { x_m, y_m }, Feedback::EndPose34 { z_m, .. }) => {
            let p = dh_flange_pose(&[0.0; 6]).translation.vector;
            assert_close(&[x_m, y_m, z_m], &[p.x, p.y, p.z]);
            let facts = [0.056142, 0.0, 0.213193];
            let near = [x_m, y_m, z_m]
                .iter()
                .zip(facts)
                .all(|(a, e)| (a - e).abs() < 2e-4);
            assert!(near, "{x_m} {y_m} {z_m}");
        }
        other => panic!("{other:?}"),
    }
    assert_eq!(low_speed_enabled(&out), vec![false; 6]);
    match decode(&out[19]) {
        Feedback::LowSpeed {
            bus_voltage_v,
            driver_temp_c,
            motor_temp_c,
            ..
        } => {
            assert!((bus_voltage_v - 24.0).abs() < 1e-9);
            assert_eq!((driver_temp_c, motor_temp_c), (30.0, 30.0));
        }
        other => panic!("{other:?}"),
    }
}

#[test]
fn end_pose_matches_fk_away_from_zero() {
    let q = [0.3, 1.2, -0.8, 0.4, -0.5, 1.0];
    let mut emu = PiperEmulator::new(EmulatorConfig {
        q_initial_rad: q,
        ..EmulatorConfig::default()
    });
    let out = emu.feedback(0.0);
    let pose = dh_flange_pose(&q);
    let (rx, ry, rz) = pose.rotation.euler_angles();
    let tol = 1e-4; // wire quantisation: 1 µm, 0.001°
    match (decode(&out[2]), decode(&out[3])) {
        (Feedback::EndPose34 { z_m, rx_rad }, Feedback::EndPose56 { ry_rad, rz_rad }) => {
            assert!((z_m - pose.translation.vector.z).abs() < tol);
            assert!((rx_rad - rx).abs() < tol);
            assert!((ry_rad - ry).abs() < tol);
            assert!((rz_rad - rz).abs() < tol);
        }
        other => panic!("{other:?}"),
    }
}

#[test]
fn nothing_moves_before_enable_and_mode() {
    let goal = [0.5, 0.5, -0.5, 0.2, 0.2, 0.2];
    let mut emu = PiperEmulator::new(EmulatorConfig::default());
    send(&mut emu, targets(goal), 0.0);
    emu.step(1.0);
    assert_eq!(emu.state().q_rad, [0.0; 6], "no enable, no mode");
    send(&mut emu, enable_all(), 1.0);
    emu.step(1.0);
    assert!(emu.state().enabled.iter().all(|&e| e));
    assert_eq!(emu.state().q_rad, [0.0; 6], "enabled, still standby");

    let mut emu = PiperEmulator::new(EmulatorConfig::default());
    send(&mut emu, mode(100), 0.0);
    send(&mut emu, targets(goal), 0.0);
    emu.step(1.0);
    assert_eq!(emu.state().q_rad, [0.0; 6], "mode, not enabled");
    // One joint short of all six: still nothing.
    for j in 1..=5 {
        let cmd = Command::MotorEnable {
            motor: MotorSelect::Joint(j),
            enable: true,
        };
        send(&mut emu, cmd, 1.0);
    }
    emu.step(1.0);
    assert_eq!(emu.state().q_rad, [0.0; 6], "five of six enabled");
    let cmd = Command::MotorEnable {
        motor: MotorSelect::Joint(6),
        enable: true,
    };
    send(&mut emu, cmd, 2.0);
    emu.step(1.0);
    assert_close(&emu.state().q_rad, &goal);
}

#[test]
fn enable_bits_read_back_after_the_delay() {
    let mut emu = PiperEmulator::new(EmulatorConfig::default());
    assert_eq!(low_speed_enabled(&emu.feedback(0.0)), vec![false; 6]);
    send(&mut emu, enable_all(), 0.01);
    // Slow frames next due at 0.025 s; the enable takes effect at 0.03 s.
    assert_eq!(low_speed_enabled(&emu.feedback(0.025)), vec![false; 6]);
    assert_eq!(emu.state().enabled, [false; 6]);
    assert_eq!(low_speed_enabled(&emu.feedback(0.05)), vec![true; 6]);
    assert_eq!(emu.state().enabled, [true; 6]);
    // Disable clears at once.
    let off = Command::MotorEnable {
        motor: MotorSelect::Joint(3),
        enable: false,
    };
    send(&mut emu, off, 0.06);
    assert_eq!(
        low_speed_enabled(&emu.feedback(0.075)),
        vec![true, true, false, true, true, true]
    );
    assert_eq!(emu.state().disables, 1);
}

#[test]
fn joints_track_at_the_speed_limit() {
    let mut emu = ready(50);
    let goal = [1.0, 1.0, -1.0, 0.0, 0.0, 0.0];
    send(&mut emu, targets(goal), 0.05);
    assert_eq!(emu.state().q_rad, [0.0; 6], "held before the step");
    emu.step(0.1);
    let s = emu.state();
    // 3.0 rad/s × 50 % × 0.1 s = 0.15 rad.
    for (q, expected) in s.q_rad.iter().zip([0.15, 0.15, -0.15, 0.0, 0.0, 0.0]) {
        assert!((q - expected).abs() < 1e-12, "{:?}", s.q_rad);
    }
    assert!((s.qd_rad_s[0] - 1.5).abs() < 1e-9);
    let out = emu.feedback(0.15);
    match arm_status(&out) {
        Feedback::ArmStatus { motion_status, .. } => assert_eq!(motion_status, 1),
        other => panic!("{other:?}"),
    }
    match out.iter().find(|f| f.id == 0x251).map(decode) {
        Some(Feedback::HighSpeed {
            speed_rad_s,
            position_rad,
            ..
        }) => {
            assert!((speed_rad_s - 1.5).abs() < 1e-3);
            assert!((position_rad - 0.15).abs() < 1e-3);
        }
        other => panic!("{other:?}"),
    }
    for _ in 0..100 {
        emu.step(0.01);
    }
    assert_close(&emu.state().q_rad, &goal);
    assert_eq!(emu.state().q_rad, emu.state().q_target_rad);
    match arm_status(&emu.feedback(1.2)) {
        Feedback::ArmStatus { motion_status, .. } => assert_eq!(motion_status, 0),
        other => panic!("{other:?}"),
    }
    assert_eq!(emu.state().joint_target_frames, 3);
}

#[test]
fn out_of_limit_target_is_refused_and_reported() {
    let mut emu = ready(100);
    // J2's range is 0..3.14: -0.5 is beyond it; J1 is fine.
    send(&mut emu, targets([0.3, -0.5, 0.0, 0.0, 0.0, 0.0]), 0.05);
    emu.step(1.0);
    let s = emu.state();
    assert_close(&s.q_rad, &[0.3, 0.0, 0.0, 0.0, 0.0, 0.0]);
    assert_eq!(s.arm_status, STATUS_TARGET_BEYOND_LIMIT);
    assert_eq!(s.limit_errors, [false, true, false, false, false, false]);
    let out = emu.feedback(1.05);
    assert_eq!(out[0].data[1], 0x04);
    assert_eq!(out[0].data[6], 0b10);
    // An in-limit target for J2 clears it.
    send(&mut emu, targets([0.3, 0.4, 0.0, 0.0, 0.0, 0.0]), 1.1);
    emu.step(1.0);
    let s = emu.state();
    assert_close(&s.q_rad[..2], &[0.3, 0.4]);
    assert_eq!((s.arm_status, s.limit_errors), (0, [false; 6]));
}

#[test]
fn quick_stop_holds_and_resume_disables() {
    let mut emu = ready(100);
    send(&mut emu, targets([1.0, 1.0, -1.0, 0.0, 0.0, 0.0]), 0.05);
    emu.step(0.1);
    let held = emu.state().q_rad;
    send(&mut emu, estop(EmergencyStop::QuickStop), 0.15);
    emu.step(0.5);
    let s = emu.state();
    assert_eq!(s.q_rad, held);
    assert!(s.estopped);
    assert_eq!((s.arm_status, s.quick_stops), (STATUS_ESTOP, 1));
    assert_eq!(s.first_quick_stop_t_s, Some(0.15));
    assert_eq!(emu.feedback(0.7)[0].data[1], 0x01);
    send(&mut emu, estop(EmergencyStop::QuickStop), 0.8);
    assert_eq!(emu.state().first_quick_stop_t_s, Some(0.15));
    assert_eq!(emu.state().quick_stops, 2);

    send(&mut emu, estop(EmergencyStop::Resume), 1.0);
    let s = emu.state();
    assert!(!s.estopped);
    assert_eq!((s.arm_status, s.ctrl_mode, s.resets), (0, 0, 1));
    assert_eq!(s.enabled, [false; 6]);
    let out = emu.feedback(1.0);
    assert_eq!(low_speed_enabled(&out), vec![false; 6]);
    emu.step(0.5);
    assert_eq!(emu.state().q_rad, held, "reset leaves the arm in standby");
    // Re-enable and re-select the mode: the arm holds (targets were reset to the position).
    send(&mut emu, enable_all(), 1.5);
    send(&mut emu, mode(100), 1.5);
    emu.step(0.5);
    assert_eq!(emu.state().q_rad, held);
}

#[test]
fn collision_fault_stops_tracking_and_is_reported() {
    let mut emu = ready(100);
    emu.set_faults(Faults {
        arm_status: Some(STATUS_COLLISION),
        comm_error_joints: [false, false, false, false, false, true],
        ..Faults::default()
    });
    send(&mut emu, targets([1.0, 1.0, -1.0, 0.0, 0.0, 0.0]), 0.05);
    emu.step(0.5);
    assert_eq!(emu.state().q_rad, [0.0; 6]);
    let out = emu.feedback(0.55);
    assert_eq!(out[0].data[1], 0x07);
    assert_eq!(out[0].data[7], 0b10_0000);
    emu.set_faults(Faults::default());
    emu.step(0.1);
    assert!(emu.state().q_rad[0] > 0.0);
}

#[test]
fn gripper_moves_and_reports_effort() {
    let mut emu = PiperEmulator::new(EmulatorConfig::default());
    let cmd = Command::Gripper {
        stroke_m: 0.05,
        effort_nm: 1.0,
        code: GripperCode::Enable,
        set_zero: false,
    };
    send(&mut emu, cmd, 0.0);
    emu.step(0.5);
    let s = emu.state();
    assert!((s.gripper_m - 0.025).abs() < 1e-12);
    assert!(s.gripper_enabled);
    match out_gripper(&mut emu, 0.5) {
        Feedback::Gripper {
            stroke_m,
            effort_nm,
            enabled,
            ..
        } => {
            assert!((stroke_m - 0.025).abs() < 1e-6);
            assert!((effort_nm - 1.0).abs() < 1e-9);
            assert!(enabled);
        }
        other => panic!("{other:?}"),
    }
    emu.step(1.0);
    assert!((emu.state().gripper_m - 0.05).abs() < 1e-12);
    let off = Command::Gripper {
        stroke_m: 0.0,
        effort_nm: 1.0,
        code: GripperCode::Disable,
        set_zero: false,
    };
    send(&mut emu, off, 1.5);
    emu.step(1.0);
    let s = emu.state();
    assert!((s.gripper_m - 0.05).abs() < 1e-12, "disabled gripper holds");
    assert_eq!(s.gripper_effort_nm, 0.0);
}

#[test]
fn an_object_between_the_jaws_stops_the_reported_opening_not_the_servo() {
    let mut emu = PiperEmulator::new(EmulatorConfig {
        gripper_initial_m: 0.06,
        ..EmulatorConfig::default()
    });
    let close = Command::Gripper {
        stroke_m: 0.0,
        effort_nm: 1.0,
        code: GripperCode::Enable,
        set_zero: false,
    };
    send(&mut emu, close, 0.0);
    emu.set_gripper_stop(Some(0.04));
    emu.step(2.0);
    assert!(
        (emu.state().gripper_m - 0.04).abs() < 1e-12,
        "stopped on the object"
    );
    match out_gripper(&mut emu, 2.0) {
        Feedback::Gripper { stroke_m, .. } => assert!((stroke_m - 0.04).abs() < 1e-6),
        other => panic!("{other:?}"),
    }
    // The object gone, the jaw is where its servo drove it meanwhile: closed.
    emu.set_gripper_stop(None);
    assert!(emu.state().gripper_m.abs() < 1e-12);
}

fn out_gripper(emu: &mut PiperEmulator, t_s: f64) -> Feedback {
    emu.feedback(t_s)
        .iter()
        .find(|f| f.id == codec::ID_GRIPPER_FEEDBACK)
        .map(decode)
        .expect("0x2A8")
}

#[test]
fn firmware_reply_reassembles() {
    for firmware in ["S-V1.6-3", "S-V1.8-8 test build"] {
        let mut emu = PiperEmulator::new(EmulatorConfig {
            firmware: firmware.to_owned(),
            ..EmulatorConfig::default()
        });
        let reply = send(&mut emu, Command::FirmwareQuery, 0.0);
        assert_eq!(reply.len(), firmware.len().div_ceil(8));
        let mut bytes = Vec::new();
        for f in &reply {
            match decode(f) {
                Feedback::FirmwarePart { bytes: b } => bytes.extend(b),
                other => panic!("{other:?}"),
            }
        }
        while bytes.last() == Some(&0) {
            bytes.pop();
        }
        assert_eq!(String::from_utf8(bytes).unwrap(), firmware);
    }
}

#[test]
fn silent_sends_nothing() {
    let mut emu = PiperEmulator::new(EmulatorConfig::default());
    emu.set_faults(Faults {
        silent: true,
        ..Faults::default()
    });
    for k in 0..200 {
        assert!(emu.feedback(f64::from(k) * 0.001).is_empty());
    }
    assert!(send(&mut emu, Command::FirmwareQuery, 0.2).is_empty());
    emu.set_faults(Faults::default());
    assert!(!emu.feedback(0.2).is_empty());
}

fn one_second(emu: &mut PiperEmulator) -> Vec<Frame> {
    (0..1000)
        .flat_map(|k| emu.feedback(f64::from(k) * 0.001))
        .collect()
}

#[test]
fn feedback_rates_over_one_second() {
    let mut emu = PiperEmulator::new(EmulatorConfig::default());
    let mut counts: HashMap<u16, usize> = HashMap::new();
    for f in one_second(&mut emu) {
        *counts.entry(f.id).or_default() += 1;
    }
    for id in (0x2A1..=0x2A8).chain(0x251..=0x256) {
        assert_eq!(counts.get(&id), Some(&200), "{id:#X}");
    }
    for id in 0x261..=0x266 {
        assert_eq!(counts.get(&id), Some(&40), "{id:#X}");
    }
    assert_eq!(counts.values().sum::<usize>(), 3040);
}

#[test]
fn a_late_caller_gets_one_set_not_a_burst() {
    let mut emu = PiperEmulator::new(EmulatorConfig::default());
    assert_eq!(emu.feedback(0.0).len(), 20);
    assert_eq!(emu.feedback(0.1).len(), 20);
    assert!(emu.feedback(0.101).is_empty());
    assert_eq!(emu.feedback(0.105).len(), 14);
}

#[test]
fn drops_are_seeded_and_about_half() {
    let faults = Faults {
        drop_probability: 0.5,
        ..Faults::default()
    };
    let run = |seed: u64| {
        let mut emu = PiperEmulator::new(EmulatorConfig {
            seed,
            ..EmulatorConfig::default()
        });
        emu.set_faults(faults.clone());
        one_second(&mut emu)
    };
    let a = run(7);
    assert!((1300..=1740).contains(&a.len()), "{} of 3040 kept", a.len());
    assert_eq!(a, run(7));
    assert_ne!(a, run(8));
}

#[test]
fn config_round_trips_and_rejects_unknown_fields() {
    let config = EmulatorConfig::default();
    let json = serde_json::to_string(&config).unwrap();
    let back: EmulatorConfig = serde_json::from_str(&json).unwrap();
    assert_eq!(back, config);
    let partial: EmulatorConfig = serde_json::from_str(r#"{"seed": 3}"#).unwrap();
    assert_eq!(partial.seed, 3);
    assert_eq!(partial.firmware, "S-V1.6-3");
    assert!(serde_json::from_str::<EmulatorConfig>(r#"{"sed": 3}"#).is_err());
}
