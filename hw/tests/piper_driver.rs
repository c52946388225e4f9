//! The Piper driver against the frame-level emulator: the `Robot` contract, the host-side safety
//! reactions (each with its measured reaction time, printed), clamping, dry runs, parking, and the
//! refusals on bad input.

#![allow(clippy::unwrap_used, clippy::expect_used)] // tests may unwrap

use std::time::{Duration, Instant};
use torl_hw::contract::{ContractTolerances, robot_contract};
use torl_hw::description::{RobotDescription, piper_urdf_path};
use torl_hw::kinematics::ArmKinematics;
use torl_hw::mock::READY_POSE_RAD;
use torl_hw::piper::bus::{CanBus, InProcessBus};
use torl_hw::piper::driver::{PiperConfig, PiperFault, PiperRobot, SendMode};
use torl_hw::piper::emulated_piper;
use torl_hw::piper::emulator::{EmulatorConfig, EmulatorHandle, Faults};
use torl_hw::robot::{Robot, RobotError};
use torl_hw::safety::SafetyLimits;
use torl_hw::types::{Action, LimitEvent};

/// Upper bound on a reaction beyond its configured limit, s: loose, because other test binaries
/// may share the two cores.
const SLACK_S: f64 = 0.25;

/// These tests run in real time with 200 Hz threads; one at a time, so they do not starve each other.
static SERIAL: std::sync::Mutex<()> = std::sync::Mutex::new(());

fn serial() -> std::sync::MutexGuard<'static, ()> {
    SERIAL
        .lock()
        .unwrap_or_else(std::sync::PoisonError::into_inner)
}

fn kinematics() -> ArmKinematics {
    ArmKinematics::piper(&RobotDescription::from_urdf_file(&piper_urdf_path()).unwrap()).unwrap()
}

fn at_ready() -> EmulatorConfig {
    EmulatorConfig {
        q_initial_rad: READY_POSE_RAD,
        gripper_initial_m: 0.05,
        ..EmulatorConfig::default()
    }
}

fn rig(emu: EmulatorConfig, config: PiperConfig) -> (PiperRobot, EmulatorHandle) {
    emulated_piper(emu, kinematics(), SafetyLimits::default(), config, |b| {
        Ok(Box::new(b) as Box<dyn CanBus>)
    })
    .unwrap()
}

fn active(emu: EmulatorConfig) -> (PiperRobot, EmulatorHandle) {
    active_with(emu, PiperConfig::default())
}

/// Feedback may go stale for this long before the driver stops, in the tests about something
/// else: on a loaded two-core box the emulator thread can miss the default 50 ms.
const TOLERANT_FEEDBACK_S: f64 = 0.25;

/// An active arm whose stale-feedback stop is [`TOLERANT_FEEDBACK_S`].
fn active_tolerant(emu: EmulatorConfig) -> (PiperRobot, EmulatorHandle) {
    let config = PiperConfig {
        feedback_timeout_s: TOLERANT_FEEDBACK_S,
        ..PiperConfig::default()
    };
    active_with(emu, config)
}

fn active_with(emu: EmulatorConfig, config: PiperConfig) -> (PiperRobot, EmulatorHandle) {
    let (mut robot, handle) = rig(emu, config);
    robot.configure().unwrap();
    robot.activate().unwrap();
    (robot, handle)
}

/// Writes holds for `s` seconds at the control rate; returns when the last write was made.
fn hold_for(robot: &mut PiperRobot, s: f64) -> Instant {
    let period = robot.spec().control_period_s;
    let mut last = Instant::now();
    for _ in 0..(s / period).round() as usize {
        robot.write(&Action::hold(0.05)).unwrap();
        last = Instant::now();
        robot.advance(period).unwrap();
    }
    last
}

fn quick_stop_after(handle: &EmulatorHandle, since: Instant, within: Duration) -> Duration {
    let deadline = Instant::now() + within;
    while handle.first_quick_stop().is_none() && Instant::now() < deadline {
        std::thread::sleep(Duration::from_millis(1));
    }
    let at = handle
        .first_quick_stop()
        .expect("no quick stop reached the arm");
    at.saturating_duration_since(since)
}

#[test]
fn driver_on_the_emulator_keeps_the_robot_contract() {
    let _serial = serial();
    // The contract is not about the stale-feedback stop (its own tests keep the default): a CI
    // run saw the emulator thread answer 67 ms late here.
    let config = PiperConfig {
        feedback_timeout_s: TOLERANT_FEEDBACK_S,
        ..PiperConfig::default()
    };
    let (mut robot, handle) = rig(at_ready(), config);
    let tol = ContractTolerances {
        // The driver sleeps to real-time deadlines: allow one 200 Hz tick over a second.
        clock_s: 0.005,
        ..ContractTolerances::default()
    };
    robot_contract(&mut robot, tol).unwrap();
    let s = handle.state();
    assert_eq!(robot.firmware(), Some("S-V1.6-3"));
    assert_eq!(s.disables, 0, "the driver never disables the arm");
    assert!(s.quick_stops >= 1, "deactivate ends with a quick stop");
    assert!(
        s.q_rad.iter().all(|q| q.abs() < 0.03),
        "deactivate parks on the rest pose before stopping: {:?}",
        s.q_rad
    );
    assert!(
        s.limit_errors.iter().all(|e| !e),
        "no target beyond the arm's limits was sent"
    );
}

#[test]
fn watchdog_holds_then_quick_stops_when_commands_stop() {
    let _serial = serial();
    let (mut robot, handle) = active_tolerant(at_ready());
    let last_write = hold_for(&mut robot, 0.2);
    let q_before = handle.state().q_rad;
    let reaction = quick_stop_after(&handle, last_write, Duration::from_secs(2));
    let limit = robot.config().watchdog_stop_s;
    eprintln!(
        "watchdog: quick stop {:.1} ms after the last command (limit {:.0} ms)",
        reaction.as_secs_f64() * 1e3,
        limit * 1e3
    );
    assert!(
        reaction.as_secs_f64() >= limit - 0.06,
        "stopped before the watchdog limit"
    );
    // Generous upper bounds: these pin that the reaction happens, not how fast (`torl bench piper`
    // measures that without other tests competing for the cores).
    assert!(reaction.as_secs_f64() < limit + SLACK_S);
    assert!(robot.stats().watchdog_holds > 0, "held before stopping");
    let moved = handle
        .state()
        .q_rad
        .iter()
        .zip(q_before)
        .map(|(a, b)| (a - b).abs())
        .fold(0.0, f64::max);
    assert!(moved < 1e-3, "the arm moved {moved} rad while held");
    assert!(matches!(
        robot.stats().fault,
        Some(PiperFault::Watchdog { .. })
    ));
    let err = robot.write(&Action::hold(0.05)).unwrap_err();
    assert!(err.to_string().contains("quick-stopped"), "{err}");
}

#[test]
fn silent_feedback_quick_stops_and_writes_are_refused() {
    let _serial = serial();
    let (mut robot, handle) = active(at_ready());
    let _ = hold_for(&mut robot, 0.2);
    let injected = Instant::now();
    handle.set_faults(Faults {
        silent: true,
        ..Faults::default()
    });
    let period = robot.spec().control_period_s;
    let mut refused = None;
    for _ in 0..20 {
        match robot.write(&Action::hold(0.05)) {
            Ok(_) => {
                let _ = robot.advance(period);
            }
            Err(e) => {
                refused = Some(e);
                break;
            }
        }
    }
    let reaction = quick_stop_after(&handle, injected, Duration::from_secs(1));
    eprintln!(
        "stale feedback: quick stop {:.1} ms after the feedback stopped (timeout {:.0} ms)",
        reaction.as_secs_f64() * 1e3,
        robot.config().feedback_timeout_s * 1e3
    );
    assert!(reaction.as_secs_f64() < robot.config().feedback_timeout_s + SLACK_S);
    assert!(matches!(
        robot.stats().fault,
        Some(PiperFault::StaleFeedback { .. })
    ));
    let refused = refused.expect("writes went on without feedback");
    assert!(
        matches!(
            refused,
            RobotError::StaleFeedback { .. } | RobotError::Fault { .. }
        ),
        "{refused}"
    );
    assert!(robot.read().is_err(), "read reports stale feedback");
}

#[test]
fn arm_error_state_quick_stops() {
    let _serial = serial();
    let (mut robot, handle) = active_tolerant(at_ready());
    let _ = hold_for(&mut robot, 0.2);
    let injected = Instant::now();
    handle.set_faults(Faults {
        arm_status: Some(0x07),
        ..Faults::default()
    });
    // Keep commanding, as a policy would.
    let period = robot.spec().control_period_s;
    for _ in 0..10 {
        if robot.write(&Action::hold(0.05)).is_err() || robot.advance(period).is_err() {
            break;
        }
    }
    let reaction = quick_stop_after(&handle, injected, Duration::from_secs(1));
    eprintln!(
        "arm error state: quick stop {:.1} ms after the arm reported a collision",
        reaction.as_secs_f64() * 1e3
    );
    assert!(reaction.as_secs_f64() < SLACK_S);
    let fault = robot.stats().fault.unwrap();
    assert!(fault.to_string().contains("collision"), "{fault}");
}

#[test]
fn stop_flag_quick_stops_within_a_tick_or_two() {
    let _serial = serial();
    let (mut robot, handle) = active_tolerant(at_ready());
    let _ = hold_for(&mut robot, 0.2);
    let flag = robot.stop_flag();
    let raised = Instant::now();
    flag.store(true, std::sync::atomic::Ordering::SeqCst);
    let reaction = quick_stop_after(&handle, raised, Duration::from_secs(1));
    eprintln!(
        "Ctrl-C / stop flag: quick stop {:.1} ms after the flag",
        reaction.as_secs_f64() * 1e3
    );
    assert!(reaction.as_secs_f64() < SLACK_S);
    assert_eq!(robot.stats().fault, Some(PiperFault::Interrupted));
    assert!(robot.write(&Action::hold(0.05)).is_err());
}

#[test]
fn out_of_limit_targets_are_clamped_and_reported() {
    let _serial = serial();
    let (mut robot, handle) = active_tolerant(at_ready());
    // Far beyond the per-step and workspace limits, and towards J5's joint limit.
    let mut big = Action::hold(0.05);
    big.delta_position_m = [0.0, 0.0, 1.0];
    big.delta_rotation_rad = [0.0, 1.5, 0.0];
    let period = robot.spec().control_period_s;
    let mut seen = Vec::new();
    for _ in 0..30 {
        let applied = robot.write(&big).unwrap();
        seen.extend(applied.limits.clone());
        for (q, (lo, hi)) in applied
            .q_target_rad
            .iter()
            .zip(robot.config().joint_limits_rad)
        {
            assert!(*q >= lo && *q <= hi, "target {q} outside [{lo}, {hi}]");
        }
        robot.advance(period).unwrap();
    }
    for e in [LimitEvent::TranslationStep, LimitEvent::RotationStep] {
        assert!(seen.contains(&e), "{e:?} not reported in {seen:?}");
    }
    assert!(
        seen.iter()
            .any(|e| matches!(e, LimitEvent::Workspace | LimitEvent::JointLimit)),
        "neither the workspace nor a joint limit was reported: {seen:?}"
    );
    assert!(
        handle.state().limit_errors.iter().all(|e| !e),
        "the arm saw an out-of-limit target"
    );
    robot.deactivate().unwrap();
}

#[test]
fn dry_run_sends_nothing() {
    let _serial = serial();
    let config = PiperConfig {
        send_mode: SendMode::DryRun,
        ..PiperConfig::default()
    };
    let (mut robot, handle) = rig(at_ready(), config);
    robot.configure().unwrap();
    robot.activate().unwrap();
    let _ = hold_for(&mut robot, 0.3);
    let s = handle.state();
    assert_eq!(s.joint_target_frames, 0);
    assert!(s.enabled.iter().all(|e| !e), "a dry run enabled the motors");
    assert!(robot.stats().frames_suppressed > 100);
}

#[test]
fn unknown_firmware_reply_fails_configure_and_leaves_the_arm_alone() {
    let _serial = serial();
    let emu = EmulatorConfig {
        firmware: "XJ-9000".into(),
        ..at_ready()
    };
    let (mut robot, handle) = rig(emu, PiperConfig::default());
    let err = robot.configure().unwrap_err();
    assert!(
        err.to_string().contains("unrecognised firmware reply"),
        "{err}"
    );
    let s = handle.state();
    assert_eq!((s.joint_target_frames, s.enabled), (0, [false; 6]));
}

#[test]
fn no_feedback_fails_configure_with_a_hint() {
    let _serial = serial();
    let (host, _arm) = InProcessBus::pair("dead");
    let mut robot = PiperRobot::new(
        Box::new(host),
        kinematics(),
        SafetyLimits::default(),
        PiperConfig {
            connect_timeout_s: 0.2,
            ..PiperConfig::default()
        },
    )
    .unwrap();
    let err = robot.configure().unwrap_err().to_string();
    assert!(
        err.contains("no complete feedback") && err.contains("follower"),
        "{err}"
    );
}

#[test]
fn a_quick_stopped_raised_arm_is_not_resumed() {
    let _serial = serial();
    let (mut robot, handle) = active_tolerant(at_ready());
    let _ = hold_for(&mut robot, 0.1);
    robot
        .stop_flag()
        .store(true, std::sync::atomic::Ordering::SeqCst);
    quick_stop_after(&handle, Instant::now(), Duration::from_secs(1));
    // The lifecycle still says Active; deactivate cannot park a stopped arm and says so.
    assert!(robot.deactivate().is_err());
    let err = robot.activate().unwrap_err().to_string();
    assert!(err.contains("away from its park pose"), "{err}");
    assert_eq!(handle.state().resets, 0, "a raised arm was reset");
}

#[test]
fn a_parked_arm_is_resumed_and_enabled_again() {
    let _serial = serial();
    let (mut robot, handle) = active_tolerant(EmulatorConfig::default());
    robot.deactivate().unwrap();
    assert!(handle.state().estopped);
    robot.activate().unwrap();
    let s = handle.state();
    assert_eq!((s.resets, s.enabled), (1, [true; 6]));
    let _ = hold_for(&mut robot, 0.1);
}

#[test]
fn dropped_feedback_frames_do_not_stop_a_healthy_arm() {
    let _serial = serial();
    let (mut robot, handle) = active(at_ready());
    handle.set_faults(Faults {
        drop_probability: 0.3,
        ..Faults::default()
    });
    let mut up = Action::hold(0.05);
    up.delta_position_m = [0.0, 0.0, 0.002];
    let period = robot.spec().control_period_s;
    let z0 = robot.read().unwrap().ee_pose.position_m[2];
    for _ in 0..20 {
        robot.write(&up).unwrap();
        robot.advance(period).unwrap();
    }
    let _ = hold_for(&mut robot, 0.3);
    let z1 = robot.read().unwrap().ee_pose.position_m[2];
    assert!((z1 - z0 - 0.04).abs() < 0.004, "rose {} m of 0.04", z1 - z0);
    assert_eq!(robot.stats().fault, None);
    robot.deactivate().unwrap();
}
