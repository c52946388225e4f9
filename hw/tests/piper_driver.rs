//! The Piper driver against the frame-level emulator: the `Robot` contract, the host-side safety
//! reactions (each with its reaction time, printed), clamping, dry runs, parking, and the refusals
//! on bad input.
//!
//! Every test but one runs driver and emulator in lockstep on one simulated clock
//! (`torl_hw::piper::lockstep_piper`): deterministic, with the driver's default limits (50 ms of
//! stale feedback), and reaction times asserted to the tick. The one real-time test,
//! [`the_command_loop_ticks_at_200_hz_on_the_system_clock`], measures the loop thread on the
//! system clock.

#![allow(clippy::unwrap_used, clippy::expect_used)] // tests may unwrap

use std::path::PathBuf;
use std::time::Duration;
use torl_hw::clock::{Clock, SimClock};
use torl_hw::contract::{ContractTolerances, robot_contract};
use torl_hw::description::RobotDescription;
use torl_hw::kinematics::ArmKinematics;
use torl_hw::mock::READY_POSE_RAD;
use torl_hw::piper::bus::CanBus;
use torl_hw::piper::driver::{PiperConfig, PiperFault, PiperRobot, SendMode};
use torl_hw::piper::emulator::{EmulatorConfig, Faults};
use torl_hw::piper::lockstep::LockstepHandle;
use torl_hw::piper::{emulated_piper, lockstep_piper};
use torl_hw::robot::{Robot, RobotError};
use torl_hw::safety::SafetyLimits;
use torl_hw::types::{Action, LimitEvent};

/// The driver's loop period at the default 200 Hz.
const TICK: Duration = Duration::from_millis(5);

fn kinematics() -> ArmKinematics {
    let urdf = PathBuf::from(concat!(env!("CARGO_MANIFEST_DIR"), "/../scenes/piper.urdf"));
    ArmKinematics::piper(&RobotDescription::from_urdf_file(&urdf).unwrap()).unwrap()
}

fn at_ready() -> EmulatorConfig {
    EmulatorConfig {
        q_initial_rad: READY_POSE_RAD,
        gripper_initial_m: 0.05,
        ..EmulatorConfig::default()
    }
}

/// A driver and emulator on a fresh simulated clock.
struct SimRig {
    robot: PiperRobot,
    arm: LockstepHandle,
    clock: SimClock,
}

fn rig(emu: EmulatorConfig, config: PiperConfig) -> SimRig {
    let clock = SimClock::new();
    let (robot, arm) =
        lockstep_piper(emu, kinematics(), SafetyLimits::default(), config, &clock).unwrap();
    SimRig { robot, arm, clock }
}

fn active(emu: EmulatorConfig) -> SimRig {
    active_with(emu, PiperConfig::default())
}

fn active_with(emu: EmulatorConfig, config: PiperConfig) -> SimRig {
    let mut r = rig(emu, config);
    r.robot.configure().unwrap();
    r.robot.activate().unwrap();
    r
}

/// Writes holds for `s` seconds at the control rate; returns the clock time of the last write.
fn hold_for(r: &mut SimRig, s: f64) -> Duration {
    let period = r.robot.spec().control_period_s;
    let mut last = r.clock.now();
    for _ in 0..(s / period).round() as usize {
        r.robot.write(&Action::hold(0.05)).unwrap();
        last = r.clock.now();
        r.robot.advance(period).unwrap();
    }
    last
}

/// Lets the driver run without commands until `advance` reports the quick stop (or `within`
/// passes); returns how long after `since` the quick stop reached the arm.
fn quick_stop_after(r: &mut SimRig, since: Duration, within: Duration) -> Duration {
    let period = r.robot.spec().control_period_s;
    let end = r.clock.now() + within;
    while r.arm.first_quick_stop().is_none() && r.clock.now() < end {
        let _ = r.robot.advance(period);
    }
    let at = r
        .arm
        .first_quick_stop()
        .expect("no quick stop reached the arm");
    at.saturating_sub(since)
}

fn ms(d: Duration) -> f64 {
    d.as_secs_f64() * 1e3
}

#[test]
fn driver_on_the_emulator_keeps_the_robot_contract() {
    let mut r = rig(at_ready(), PiperConfig::default());
    // The default tolerances: a simulated clock is exact.
    robot_contract(&mut r.robot, ContractTolerances::default()).unwrap();
    let s = r.arm.state();
    assert_eq!(r.robot.firmware(), Some("S-V1.6-3"));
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
    let mut r = active(at_ready());
    let last_write = hold_for(&mut r, 0.2);
    let q_before = r.arm.state().q_rad;
    let reaction = quick_stop_after(&mut r, last_write, Duration::from_secs(2));
    let limit = Duration::from_secs_f64(r.robot.config().watchdog_stop_s);
    eprintln!(
        "watchdog: quick stop {:.1} ms after the last command (limit {:.0} ms)",
        ms(reaction),
        ms(limit)
    );
    assert!(
        reaction >= limit && reaction <= limit + TICK,
        "the stop comes on the first tick past the limit: {reaction:?}"
    );
    // Held from 0.1 s to 0.5 s after the last command: 80 ticks, give or take the phase.
    let holds = r.robot.stats().watchdog_holds;
    assert!((79..=81).contains(&holds), "{holds} ticks held");
    let moved = r
        .arm
        .state()
        .q_rad
        .iter()
        .zip(q_before)
        .map(|(a, b)| (a - b).abs())
        .fold(0.0, f64::max);
    assert!(moved < 1e-3, "the arm moved {moved} rad while held");
    assert!(matches!(
        r.robot.stats().fault,
        Some(PiperFault::Watchdog { .. })
    ));
    let err = r.robot.write(&Action::hold(0.05)).unwrap_err();
    assert!(err.to_string().contains("quick-stopped"), "{err}");
}

#[test]
fn silent_feedback_quick_stops_and_writes_are_refused() {
    let mut r = active(at_ready());
    let _ = hold_for(&mut r, 0.2);
    let injected = r.clock.now();
    r.arm.set_faults(Faults {
        silent: true,
        ..Faults::default()
    });
    let period = r.robot.spec().control_period_s;
    let mut refused = None;
    for _ in 0..20 {
        match r.robot.write(&Action::hold(0.05)) {
            Ok(_) => {
                let _ = r.robot.advance(period);
            }
            Err(e) => {
                refused = Some(e);
                break;
            }
        }
    }
    let reaction = quick_stop_after(&mut r, injected, Duration::from_secs(1));
    let limit = Duration::from_secs_f64(r.robot.config().feedback_timeout_s);
    eprintln!(
        "stale feedback: quick stop {:.1} ms after the feedback stopped (timeout {:.0} ms)",
        ms(reaction),
        ms(limit)
    );
    // The last joint frames arrived up to one feedback period (5 ms) before the arm fell silent;
    // the stop comes on the first tick after they are `limit` old.
    assert!(
        reaction + TICK >= limit && reaction <= limit + TICK,
        "{reaction:?}"
    );
    assert!(matches!(
        r.robot.stats().fault,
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
    assert!(r.robot.read().is_err(), "read reports stale feedback");
}

#[test]
fn arm_error_state_quick_stops_within_two_ticks() {
    let mut r = active(at_ready());
    let _ = hold_for(&mut r, 0.2);
    let injected = r.clock.now();
    r.arm.set_faults(Faults {
        arm_status: Some(0x07),
        ..Faults::default()
    });
    // Keep commanding, as a policy would.
    let period = r.robot.spec().control_period_s;
    for _ in 0..10 {
        if r.robot.write(&Action::hold(0.05)).is_err() || r.robot.advance(period).is_err() {
            break;
        }
    }
    let reaction = quick_stop_after(&mut r, injected, Duration::from_secs(1));
    eprintln!(
        "arm error state: quick stop {:.1} ms after the arm reported a collision",
        ms(reaction)
    );
    // The next status frame (every 5 ms), then the next tick.
    assert!(reaction <= 2 * TICK, "{reaction:?}");
    let fault = r.robot.stats().fault.unwrap();
    assert!(fault.to_string().contains("collision"), "{fault}");
}

#[test]
fn stop_flag_quick_stops_on_the_next_tick() {
    let mut r = active(at_ready());
    let _ = hold_for(&mut r, 0.2);
    let flag = r.robot.stop_flag();
    let raised = r.clock.now();
    flag.store(true, std::sync::atomic::Ordering::SeqCst);
    let reaction = quick_stop_after(&mut r, raised, Duration::from_secs(1));
    eprintln!(
        "Ctrl-C / stop flag: quick stop {:.1} ms after the flag",
        ms(reaction)
    );
    assert!(reaction <= TICK, "{reaction:?}");
    assert_eq!(r.robot.stats().fault, Some(PiperFault::Interrupted));
    assert!(r.robot.write(&Action::hold(0.05)).is_err());
}

#[test]
fn out_of_limit_targets_are_clamped_and_reported() {
    let mut r = active(at_ready());
    // Far beyond the per-step and workspace limits, and towards J5's joint limit.
    let mut big = Action::hold(0.05);
    big.delta_position_m = [0.0, 0.0, 1.0];
    big.delta_rotation_rad = [0.0, 1.5, 0.0];
    let period = r.robot.spec().control_period_s;
    let mut seen = Vec::new();
    for _ in 0..30 {
        let applied = r.robot.write(&big).unwrap();
        seen.extend(applied.limits.clone());
        for (q, (lo, hi)) in applied
            .q_target_rad
            .iter()
            .zip(r.robot.config().joint_limits_rad)
        {
            assert!(*q >= lo && *q <= hi, "target {q} outside [{lo}, {hi}]");
        }
        r.robot.advance(period).unwrap();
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
        r.arm.state().limit_errors.iter().all(|e| !e),
        "the arm saw an out-of-limit target"
    );
    r.robot.deactivate().unwrap();
}

#[test]
fn dry_run_sends_nothing() {
    let config = PiperConfig {
        send_mode: SendMode::DryRun,
        ..PiperConfig::default()
    };
    let mut r = active_with(at_ready(), config);
    let _ = hold_for(&mut r, 0.3);
    let s = r.arm.state();
    assert_eq!(s.joint_target_frames, 0);
    assert!(s.enabled.iter().all(|e| !e), "a dry run enabled the motors");
    // 60 ticks of mode, three joint-target and gripper frames.
    assert!(r.robot.stats().frames_suppressed >= 300);
}

#[test]
fn unknown_firmware_reply_fails_configure_and_leaves_the_arm_alone() {
    let emu = EmulatorConfig {
        firmware: "XJ-9000".into(),
        ..at_ready()
    };
    let mut r = rig(emu, PiperConfig::default());
    let err = r.robot.configure().unwrap_err();
    assert!(
        err.to_string().contains("unrecognised firmware reply"),
        "{err}"
    );
    let s = r.arm.state();
    assert_eq!((s.joint_target_frames, s.enabled), (0, [false; 6]));
}

#[test]
fn no_feedback_fails_configure_after_the_connect_timeout_with_a_hint() {
    let config = PiperConfig {
        connect_timeout_s: 0.2,
        ..PiperConfig::default()
    };
    let mut r = rig(at_ready(), config);
    r.arm.set_faults(Faults {
        silent: true,
        ..Faults::default()
    });
    let err = r.robot.configure().unwrap_err().to_string();
    assert!(
        err.contains("no complete feedback") && err.contains("follower"),
        "{err}"
    );
    let waited = r.clock.now();
    assert!(
        waited >= Duration::from_millis(200) && waited <= Duration::from_millis(205),
        "gave up after {waited:?}"
    );
}

#[test]
fn a_quick_stopped_raised_arm_is_not_resumed() {
    let mut r = active(at_ready());
    let _ = hold_for(&mut r, 0.1);
    r.robot
        .stop_flag()
        .store(true, std::sync::atomic::Ordering::SeqCst);
    let now = r.clock.now();
    quick_stop_after(&mut r, now, Duration::from_secs(1));
    // The lifecycle still says Active; deactivate cannot park a stopped arm and says so.
    assert!(r.robot.deactivate().is_err());
    let err = r.robot.activate().unwrap_err().to_string();
    assert!(err.contains("away from its park pose"), "{err}");
    assert_eq!(r.arm.state().resets, 0, "a raised arm was reset");
}

#[test]
fn a_parked_arm_is_resumed_and_enabled_again() {
    let mut r = active(EmulatorConfig::default());
    r.robot.deactivate().unwrap();
    assert!(r.arm.state().estopped);
    r.robot.activate().unwrap();
    let s = r.arm.state();
    assert_eq!((s.resets, s.enabled), (1, [true; 6]));
    let _ = hold_for(&mut r, 0.1);
}

#[test]
fn dropped_feedback_frames_do_not_stop_a_healthy_arm() {
    let mut r = active(at_ready());
    r.arm.set_faults(Faults {
        drop_probability: 0.3,
        ..Faults::default()
    });
    let mut up = Action::hold(0.05);
    up.delta_position_m = [0.0, 0.0, 0.002];
    let period = r.robot.spec().control_period_s;
    let z0 = r.robot.read().unwrap().ee_pose.position_m[2];
    for _ in 0..20 {
        r.robot.write(&up).unwrap();
        r.robot.advance(period).unwrap();
    }
    let _ = hold_for(&mut r, 0.3);
    let z1 = r.robot.read().unwrap().ee_pose.position_m[2];
    assert!((z1 - z0 - 0.04).abs() < 0.004, "rose {} m of 0.04", z1 - z0);
    assert_eq!(r.robot.stats().fault, None);
    r.robot.deactivate().unwrap();
}

#[test]
fn the_same_scenario_on_the_sim_clock_repeats_to_the_nanosecond() {
    let run = || {
        let mut r = active(at_ready());
        r.arm.set_faults(Faults {
            drop_probability: 0.3,
            ..Faults::default()
        });
        let last = hold_for(&mut r, 0.3);
        let reaction = quick_stop_after(&mut r, last, Duration::from_secs(2));
        (reaction, r.robot.stats(), r.arm.state())
    };
    let (a, b) = (run(), run());
    assert_eq!(a.0, b.0, "reaction times differ");
    assert_eq!(a.1, b.1, "driver counters differ");
    assert_eq!(a.2, b.2, "arm states differ");
}

#[test]
fn the_command_loop_ticks_at_200_hz_on_the_system_clock() {
    // The one real-time test: the loop thread on the system clock against the emulator thread.
    // Feedback may be late by more than the default 50 ms on a loaded machine (a CI run saw
    // 67 ms), which is not what this test is about.
    let config = PiperConfig {
        feedback_timeout_s: 0.25,
        ..PiperConfig::default()
    };
    let (mut robot, handle) = emulated_piper(
        at_ready(),
        kinematics(),
        SafetyLimits::default(),
        config,
        |b| Ok(Box::new(b) as Box<dyn CanBus>),
    )
    .unwrap();
    robot.configure().unwrap();
    robot.activate().unwrap();
    robot.reset_loop_timing();
    let period = robot.spec().control_period_s;
    let t0 = robot.now_s();
    for _ in 0..20 {
        robot.write(&Action::hold(0.05)).unwrap();
        robot.advance(period).unwrap();
    }
    let elapsed_s = robot.now_s() - t0;
    let t = robot.loop_timing();
    eprintln!(
        "200 Hz loop over {elapsed_s:.3} s: {} ticks, lateness p50 {:.3} ms, p99 {:.3} ms, \
         period jitter p50 {:.3} ms, {} overruns",
        t.ticks,
        t.lateness_p50_s * 1e3,
        t.lateness_p99_s * 1e3,
        t.period_jitter_p50_s * 1e3,
        t.overruns
    );
    assert_eq!(t.period_s, 0.005);
    // Loose bounds: other test binaries may share the cores. `torl bench piper` measures the
    // timing itself.
    assert!(
        (elapsed_s - 1.0).abs() < 0.05,
        "1 s of advance took {elapsed_s} s"
    );
    assert!(
        (150..=205).contains(&t.ticks),
        "{} ticks in {elapsed_s} s",
        t.ticks
    );
    assert!(t.period_jitter_p50_s < 0.0025, "{t:?}");
    assert_eq!(robot.stats().fault, None);
    // Dropped while active (no park, to keep the test short): the driver quick-stops the arm.
    drop(robot);
    assert_eq!(handle.state().quick_stops, 1);
}

/// A command frame from another master: `id` with its first data byte `b0`.
fn foreign(id: u16, b0: u8) -> torl_hw::piper::codec::Frame {
    torl_hw::piper::codec::Frame {
        id,
        data: [b0, 0, 0, 0, 0, 0, 0, 0],
    }
}

/// Injects `frame` as another master's while the driver streams; returns the reaction time and
/// the joint targets the arm held when the frame arrived and when it stopped.
fn foreign_master_stops_streaming(frame: torl_hw::piper::codec::Frame) -> (Duration, String) {
    let mut r = active(at_ready());
    let _ = hold_for(&mut r, 0.2);
    let injected = r.clock.now();
    r.arm.set_faults(Faults {
        foreign_frames: vec![frame],
        ..Faults::default()
    });
    let period = r.robot.spec().control_period_s;
    let mut refused = None;
    for _ in 0..20 {
        let step = r
            .robot
            .write(&Action::hold(0.05))
            .and_then(|_| r.robot.advance(period));
        if let Err(e) = step {
            refused = Some(e);
            break;
        }
    }
    let reaction = quick_stop_after(&mut r, injected, Duration::from_secs(1));
    assert!(
        refused.is_some(),
        "writes went on after another master appeared"
    );
    let stats = r.robot.stats();
    assert_eq!(stats.bus_masters.foreign_command_frames, 1);
    assert_eq!(stats.first_foreign_command.map(|f| f.id), Some(frame.id));
    let fault = stats.fault.unwrap().to_string();
    (reaction, fault)
}

#[test]
fn a_foreign_joint_command_on_the_bus_quick_stops_within_two_ticks() {
    let (reaction, fault) = foreign_master_stops_streaming(foreign(0x155, 0x10));
    eprintln!(
        "foreign 0x155: quick stop {:.1} ms after it reached the bus: {fault}",
        ms(reaction)
    );
    // The frame reaches the driver with the next feedback (≤ 1 ms), the stop goes out on the
    // next tick.
    assert!(reaction <= 2 * TICK, "{reaction:?}");
    assert!(
        fault.contains("0x155") && fault.contains("leader arm"),
        "{fault}"
    );
}

#[test]
fn a_foreign_motor_enable_on_the_bus_quick_stops_within_two_ticks() {
    let (reaction, fault) = foreign_master_stops_streaming(foreign(0x471, 0x07));
    eprintln!(
        "foreign 0x471: quick stop {:.1} ms after it reached the bus: {fault}",
        ms(reaction)
    );
    assert!(reaction <= 2 * TICK, "{reaction:?}");
    assert!(
        fault.contains("0x471") && fault.contains("enable"),
        "{fault}"
    );
}

#[test]
fn another_master_seen_before_activation_refuses_to_start_and_moves_nothing() {
    let mut r = rig(at_ready(), PiperConfig::default());
    r.robot.configure().unwrap();
    r.arm.set_faults(Faults {
        foreign_frames: vec![foreign(0x151, 0x01)],
        ..Faults::default()
    });
    let period = r.robot.spec().control_period_s;
    for _ in 0..4 {
        let _ = r.robot.advance(period);
    }
    let sent_before = r.robot.stats().frames_sent;
    let err = r.robot.activate().unwrap_err().to_string();
    assert!(
        err.contains("refusing to activate") && err.contains("0x151"),
        "{err}"
    );
    assert_eq!(r.robot.stats().frames_sent, sent_before, "nothing was sent");
    assert!(r.arm.first_quick_stop().is_none());
}

#[test]
fn a_control_step_that_runs_past_the_next_deadline_counts_as_an_overrun() {
    // The clock jumps over the slow step with nothing on the bus: feedback may be that old.
    let config = PiperConfig {
        feedback_timeout_s: 0.25,
        ..PiperConfig::default()
    };
    let mut r = active_with(at_ready(), config);
    let period = r.robot.spec().control_period_s;
    hold_for(&mut r, 1.0);
    let on_time = r.robot.control_timing();
    assert_eq!(on_time.ticks, 20);
    assert_eq!(on_time.overruns, 0);
    assert!(on_time.lateness_max_s < 1e-3, "{on_time:?}");
    // A step whose work takes 1.4 periods wakes the next one 0.4 periods late: late, no overrun.
    let slow_step = |r: &mut SimRig, periods: f64| {
        r.robot.write(&Action::hold(0.05)).unwrap();
        r.clock.advance(Duration::from_secs_f64(periods * period));
        r.robot.advance(period).unwrap();
        r.robot.control_timing()
    };
    let late = slow_step(&mut r, 1.4);
    assert_eq!((late.ticks, late.overruns), (21, 0));
    assert!(
        (late.lateness_max_s - 0.4 * period).abs() < 1e-3,
        "{late:?}"
    );
    // One of 2.4 periods runs past the next deadline too: an overrun, and the schedule re-phases
    // a period after it.
    let overrun = slow_step(&mut r, 2.4);
    assert_eq!((overrun.ticks, overrun.overruns), (22, 1));
    assert!(overrun.lateness_max_s >= 1.4 * period, "{overrun:?}");
}

#[test]
fn the_pause_between_two_episodes_is_not_counted_as_control_period_jitter() {
    let mut r = active(at_ready());
    hold_for(&mut r, 0.5);
    // Parking the arm between the episodes takes seconds of the clock.
    let parked_from = r.clock.now();
    r.robot.deactivate().unwrap();
    assert!(r.clock.now() - parked_from > Duration::from_millis(500));
    r.robot.activate().unwrap();
    hold_for(&mut r, 0.5);
    let t = r.robot.control_timing();
    assert_eq!(t.ticks, 20);
    assert!(t.period_jitter_p99_s < 1e-3, "{t:?}");
}
