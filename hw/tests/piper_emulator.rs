//! The Piper emulator's real-time runner over an in-process bus: a host enables the arm, selects
//! CAN/MOVE J, streams one joint target and sees the joint feedback move; the firmware query is
//! answered; a quick stop is timed; the thread ends when the host's end goes away.

use std::time::{Duration, Instant};
use torl_hw::piper::bus::{CanBus, InProcessBus};
use torl_hw::piper::codec::{
    Command, CtrlMode, EmergencyStop, Feedback, Frame, MitMode, MotorSelect, MoveMode, decode,
    encode,
};
use torl_hw::piper::emulator::{EmulatorConfig, EmulatorHandle, Faults};

type TestResult = Result<(), Box<dyn std::error::Error>>;

fn send(bus: &mut InProcessBus, cmd: Command) -> TestResult {
    for frame in encode(&cmd)? {
        bus.send(&frame)?;
    }
    Ok(())
}

/// Receives until `pick` returns a value or `within` passes.
fn wait_for<T>(
    bus: &mut InProcessBus,
    within: Duration,
    mut pick: impl FnMut(&Frame) -> Option<T>,
) -> Result<Option<T>, Box<dyn std::error::Error>> {
    let deadline = Instant::now() + within;
    while let Some(left) = deadline.checked_duration_since(Instant::now()) {
        if let Some(frame) = bus.recv(left)?
            && let Some(v) = pick(&frame)
        {
            return Ok(Some(v));
        }
    }
    Ok(None)
}

fn j1(frame: &Frame) -> Option<f64> {
    match decode(frame) {
        Feedback::JointPair { pair: 0, q_rad } => Some(q_rad[0]),
        _ => None,
    }
}

#[test]
fn host_enables_streams_a_target_and_sees_the_joint_move() -> TestResult {
    let (mut host, arm) = InProcessBus::pair("emu-test");
    let emu = EmulatorHandle::spawn(arm, EmulatorConfig::default());

    // The arm streams feedback on its own, at rest.
    let q0 = wait_for(&mut host, Duration::from_millis(500), j1)?.ok_or("no joint feedback")?;
    assert!(q0.abs() < 1e-9);

    send(
        &mut host,
        Command::MotorEnable {
            motor: MotorSelect::All,
            enable: true,
        },
    )?;
    send(
        &mut host,
        Command::ModeCtrl {
            ctrl_mode: CtrlMode::CanCommand,
            move_mode: MoveMode::Joint,
            speed_percent: 100,
            mit: MitMode::PositionVelocity,
        },
    )?;
    send(
        &mut host,
        Command::JointTargets {
            q_rad: [0.3, 0.0, 0.0, 0.0, 0.0, 0.0],
        },
    )?;

    // 0.3 rad at 3 rad/s: ~0.1 s after the 20 ms enable delay.
    let moved = wait_for(&mut host, Duration::from_secs(1), |f| {
        j1(f).filter(|&q| q > 0.1)
    })?;
    assert!(moved.is_some(), "joint 1 feedback never moved");
    let reached = wait_for(&mut host, Duration::from_secs(1), |f| {
        j1(f).filter(|&q| (q - 0.3).abs() < 1e-4)
    })?;
    assert!(reached.is_some(), "joint 1 never reached its target");
    let s = emu.state();
    assert_eq!(s.enabled, [true; 6]);
    assert_eq!(s.joint_target_frames, 3);

    // Firmware query → reply pieces on 0x4AF.
    send(&mut host, Command::FirmwareQuery)?;
    let part = wait_for(&mut host, Duration::from_millis(500), |f| match decode(f) {
        Feedback::FirmwarePart { bytes } => Some(bytes),
        _ => None,
    })?
    .ok_or("no firmware reply")?;
    assert_eq!(&part, b"S-V1.6-3");

    // Quick stop: timed on arrival, status 0x01 on 0x2A1.
    let sent = Instant::now();
    send(
        &mut host,
        Command::MotionCtrl1 {
            emergency: EmergencyStop::QuickStop,
        },
    )?;
    let status = wait_for(&mut host, Duration::from_millis(500), |f| {
        (f.id == 0x2A1 && f.data[1] == 0x01).then_some(())
    })?;
    assert!(status.is_some(), "no e-stop status");
    let arrived = emu.first_quick_stop().ok_or("quick stop not recorded")?;
    assert!(arrived >= sent);
    assert!(emu.state().estopped);

    // Silence: after the frames already queued, nothing more arrives.
    emu.set_faults(Faults {
        silent: true,
        ..Faults::default()
    });
    std::thread::sleep(Duration::from_millis(20));
    while host.recv(Duration::ZERO)?.is_some() {}
    assert!(host.recv(Duration::from_millis(50))?.is_none());

    emu.stop();
    Ok(())
}

#[test]
fn runner_ends_quietly_when_the_host_goes_away() {
    let (host, arm) = InProcessBus::pair("emu-close");
    let emu = EmulatorHandle::spawn(arm, EmulatorConfig::default());
    std::thread::sleep(Duration::from_millis(10));
    drop(host);
    let t = Instant::now();
    emu.stop();
    assert!(t.elapsed() < Duration::from_millis(500));
}
