//! `torl bench piper`: the Piper driver's timing on the emulator path. It reports the jitter of the
//! 200 Hz command loop while a policy streams 20 Hz actions, and how fast each host-side safety
//! reaction reaches the arm: the time from a fault until the emulator receives the quick stop.

use anyhow::{Context, Result, bail};
use serde::Serialize;
use std::sync::atomic::Ordering;
use std::time::{Duration, Instant};
use torl_hw::description::{RobotDescription, piper_urdf_path};
use torl_hw::kinematics::ArmKinematics;
use torl_hw::mock::READY_POSE_RAD;
use torl_hw::piper::bus::CanBus;
use torl_hw::piper::driver::{LoopTiming, PiperConfig, PiperRobot};
use torl_hw::piper::emulated_piper;
use torl_hw::piper::emulator::{EmulatorConfig, EmulatorHandle, Faults};
use torl_hw::robot::Robot;
use torl_hw::safety::SafetyLimits;
use torl_hw::types::Action;

/// Amplitude of the vertical TCP sine streamed while the loop is timed, m.
const STREAM_AMPLITUDE_M: f64 = 0.02;
/// Frequency of that sine, Hz.
const STREAM_FREQUENCY_HZ: f64 = 0.5;
/// Gripper opening held while streaming, m.
const STREAM_GRIPPER_M: f64 = 0.05;
/// How long the arm streams holds before a fault is injected, s.
const SETTLE_S: f64 = 0.2;
/// Longest wait for a quick stop after an injected fault, s.
const REACTION_TIMEOUT_S: f64 = 2.0;

/// One safety reaction, measured.
#[derive(Debug, Clone, Serialize)]
pub struct Reaction {
    /// The fault injected.
    pub fault: String,
    /// The configured limit the reaction is specified against, s (0 when immediate).
    pub limit_s: f64,
    /// Time from the fault until the emulator received the quick stop, s.
    pub reaction_s: f64,
}

/// What `torl bench piper` measures.
#[derive(Debug, Clone, Serialize)]
pub struct PiperBench {
    /// Seconds of streaming the loop timing covers.
    pub stream_s: f64,
    /// The loop's timing while streaming.
    pub loop_timing: LoopTiming,
    /// Feedback frames received per second while streaming.
    pub feedback_frames_per_s: f64,
    /// The safety reactions.
    pub reactions: Vec<Reaction>,
}

fn rig() -> Result<(PiperRobot, EmulatorHandle)> {
    let kin = ArmKinematics::piper(&RobotDescription::from_urdf_file(&piper_urdf_path())?)?;
    let emu = EmulatorConfig {
        q_initial_rad: READY_POSE_RAD,
        gripper_initial_m: STREAM_GRIPPER_M,
        ..EmulatorConfig::default()
    };
    let (mut robot, handle) = emulated_piper(
        emu,
        kin,
        SafetyLimits::default(),
        PiperConfig::default(),
        |b| Ok(Box::new(b) as Box<dyn CanBus>),
    )?;
    robot.configure()?;
    robot.activate()?;
    Ok((robot, handle))
}

/// Streams `action(t)` at the control rate for `seconds`; returns when the last write was made.
fn stream(robot: &mut PiperRobot, seconds: f64, action: impl Fn(f64) -> Action) -> Result<Instant> {
    let period = robot.spec().control_period_s;
    let mut last = Instant::now();
    for i in 0..(seconds / period).round() as usize {
        robot.write(&action(i as f64 * period))?;
        last = Instant::now();
        robot.advance(period)?;
    }
    Ok(last)
}

fn hold(_t: f64) -> Action {
    Action::hold(STREAM_GRIPPER_M)
}

fn wait_quick_stop(handle: &EmulatorHandle, since: Instant, fault: &str) -> Result<f64> {
    let deadline = Instant::now() + Duration::from_secs_f64(REACTION_TIMEOUT_S);
    while Instant::now() < deadline {
        if let Some(at) = handle.first_quick_stop() {
            return Ok(at.saturating_duration_since(since).as_secs_f64());
        }
        std::thread::sleep(Duration::from_micros(200));
    }
    bail!("{fault}: no quick stop reached the arm within {REACTION_TIMEOUT_S} s")
}

/// Measures one fault: `inject` returns the instant the fault began.
fn reaction(
    fault: &str,
    limit_s: f64,
    inject: impl FnOnce(&mut PiperRobot, &EmulatorHandle) -> Result<Instant>,
) -> Result<Reaction> {
    let (mut robot, handle) = rig().with_context(|| format!("{fault}: bring-up"))?;
    stream(&mut robot, SETTLE_S, hold)?;
    let since = inject(&mut robot, &handle)?;
    let reaction_s = wait_quick_stop(&handle, since, fault)?;
    Ok(Reaction {
        fault: fault.to_owned(),
        limit_s,
        reaction_s,
    })
}

/// Runs the loop-timing phase for `stream_s` seconds, then each fault scenario.
pub fn bench_piper(stream_s: f64) -> Result<PiperBench> {
    if !(stream_s.is_finite() && stream_s > 0.0) {
        bail!("--seconds {stream_s} must be a positive number");
    }
    let (mut robot, _handle) = rig()?;
    robot.reset_loop_timing();
    let frames0 = robot.stats().frames_received;
    let w = 2.0 * std::f64::consts::PI * STREAM_FREQUENCY_HZ;
    let period = robot.spec().control_period_s;
    let started = Instant::now();
    stream(&mut robot, stream_s, |t| {
        let mut a = Action::hold(STREAM_GRIPPER_M);
        // The derivative of A·sin(ωt), sampled per control period.
        a.delta_position_m[2] = STREAM_AMPLITUDE_M * w * (w * t).cos() * period;
        a
    })?;
    let elapsed_s = started.elapsed().as_secs_f64();
    let loop_timing = robot.loop_timing();
    let feedback_frames_per_s = (robot.stats().frames_received - frames0) as f64 / elapsed_s;
    robot.deactivate()?;
    let config = PiperConfig::default();
    let reactions = vec![
        reaction("command watchdog", config.watchdog_stop_s, |r, _| {
            // The last write is the fault: nothing follows it.
            stream(r, period, hold)
        })?,
        reaction("stale feedback", config.feedback_timeout_s, |_, h| {
            h.set_faults(Faults {
                silent: true,
                ..Faults::default()
            });
            Ok(Instant::now())
        })?,
        reaction("arm error state (collision)", 0.0, |_, h| {
            h.set_faults(Faults {
                arm_status: Some(0x07),
                ..Faults::default()
            });
            Ok(Instant::now())
        })?,
        reaction("Ctrl-C / stop flag", 0.0, |r, _| {
            r.stop_flag().store(true, Ordering::SeqCst);
            Ok(Instant::now())
        })?,
    ];
    Ok(PiperBench {
        stream_s,
        loop_timing,
        feedback_frames_per_s,
        reactions,
    })
}

/// The text `torl bench piper` prints.
pub fn bench_text(b: &PiperBench) -> String {
    let t = &b.loop_timing;
    let mut s = format!(
        "200 Hz loop over {:.1} s of streaming ({} ticks): lateness p50 {:.3} ms, p99 {:.3} ms, max {:.3} ms; \
         period jitter p50 {:.3} ms, p99 {:.3} ms; {} overruns; {:.0} feedback frames/s\n",
        b.stream_s,
        t.ticks,
        t.lateness_p50_s * 1e3,
        t.lateness_p99_s * 1e3,
        t.lateness_max_s * 1e3,
        t.period_jitter_p50_s * 1e3,
        t.period_jitter_p99_s * 1e3,
        t.overruns,
        b.feedback_frames_per_s
    );
    for r in &b.reactions {
        s.push_str(&format!(
            "  {:<28} quick stop after {:7.1} ms (limit {:.0} ms)\n",
            r.fault,
            r.reaction_s * 1e3,
            r.limit_s * 1e3
        ));
    }
    s
}
