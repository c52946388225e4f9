//! The Piper driver: [`PiperRobot`] implements [`Robot`](crate::robot::Robot) over any
//! [`CanBus`], with the host-side safety the arm does not provide itself.
//!
//! The arm documents no command watchdog (docs/piper.md §4), so the host keeps one. A
//! control thread owns the bus and runs at a fixed rate (200 Hz, as the vendor demos and ROS node
//! do). Each tick it reads all feedback that arrived, checks the arm's health, and streams the
//! joint targets. The 20 Hz `write` calls solve IK through the shared [`CartesianCommander`] and
//! hand the thread a new goal. The thread interpolates towards that goal over one control period
//! and limits every tick's joint step.
//!
//! Safety, in the order the thread checks it every tick:
//! - **Interrupt** (Ctrl-C or [`PiperRobot::stop_flag`]): quick stop.
//! - **Stale feedback**: no joint feedback for `feedback_timeout_s` while streaming → quick stop.
//!   `write` refuses to move on stale feedback at any time.
//! - **Arm error state**: a non-normal 0x2A1 status or a joint comms error bit → quick stop.
//! - **Command watchdog**: no new goal for `watchdog_hold_s` → hold the last target; for
//!   `watchdog_stop_s` → quick stop.
//! - **Limits**: every target is clamped to the joint limits of docs/piper.md §3.1 and to a
//!   per-tick joint step; the gripper effort is capped.
//!
//! A quick stop is sticky: writes fail until the next `activate`. `deactivate` parks the arm on its
//! rest pose and only then quick-stops it. The driver never sends a disable, because a disable
//! cuts motor power at once and a raised arm falls. `activate` resumes a quick-stopped arm only
//! when it sits at the park pose, since a resume (reset) also cuts power.

//!
//! Time comes from an injected [`Clock`]: [`PiperRobot::new`] runs on the [`SystemClock`] with the
//! loop on its own thread; [`PiperRobot::with_clock`] on a [`crate::clock::SimClock`] steps the
//! loop inline whenever the driver waits, which with [`crate::piper::lockstep`] makes every test of
//! this safety logic deterministic and as fast as the CPU allows.
//!
//! Layout: `config` (settings), `feedback` (what the arm reports), `tick` (the loop's pure
//! decisions), `control` (the I/O shell that runs them), `lifecycle` (the `Robot` calls).

mod config;
mod control;
mod feedback;
mod lifecycle;
pub mod master;
mod tick;

pub use config::{PIPER_JOINT_LIMITS_RAD, PiperConfig, SendMode};
pub use control::LoopTiming;
pub use feedback::{arm_status_name, parse_firmware};
pub use tick::{PiperFault, WatchdogState, tick_target, watchdog_state};

use super::bus::CanBus;
use super::codec::Command;
use crate::clock::{Clock, SystemClock};
use crate::commander::CartesianCommander;
use crate::kinematics::{ArmKinematics, IkConfig};
use crate::robot::{Lifecycle, RobotError, RobotSpec};
use crate::safety::SafetyLimits;
use crate::tactile_udp::TactileSource;
use crate::types::ARM_DOF;
use control::{Runner, Shared, TimingLog, lock};
use feedback::ArmFeedback;
use serde::Serialize;
use std::sync::atomic::AtomicBool;
use std::sync::{Arc, Mutex};
use std::time::Duration;
use tick::{Goal, LoopMode};

/// How often the driver looks at the feedback while it waits for the arm.
const POLL: Duration = Duration::from_millis(2);

/// Counters of what the driver did, for tests and bring-up.
#[derive(Debug, Clone, PartialEq)]
pub struct DriverStats {
    /// Feedback frames received.
    pub frames_received: u64,
    /// Frames sent to the bus.
    pub frames_sent: u64,
    /// Frames a dry run would have sent.
    pub frames_suppressed: u64,
    /// Ticks on which the watchdog held the last target.
    pub watchdog_holds: u64,
    /// When the driver sent its quick stop, if it did: time on the driver's clock
    /// ([`PiperRobot::clock`]).
    pub quick_stop_at: Option<Duration>,
    /// The fault that stopped the loop, if any.
    pub fault: Option<PiperFault>,
    /// Command frames on the bus that this driver did not send (another master), and echoes.
    pub bus_masters: master::MasterCounters,
    /// The first foreign command frame, if any.
    pub first_foreign_command: Option<master::ForeignCommand>,
}

/// What `torl piper check` prints: the arm's identity and state, read without moving it.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct ArmReport {
    /// Firmware version string.
    pub firmware: String,
    /// 0x2A1 control mode code.
    pub ctrl_mode: u8,
    /// 0x2A1 status, in words.
    pub arm_status: String,
    /// Joints whose angle-limit bit is set, 1-based.
    pub limit_errors: Vec<usize>,
    /// Joints whose communication-error bit is set, 1-based.
    pub comm_errors: Vec<usize>,
    /// Enable bits of J1..J6.
    pub enabled: [bool; ARM_DOF],
    /// Joint angles, rad.
    pub q_rad: [f64; ARM_DOF],
    /// Gripper opening, m.
    pub gripper_m: f64,
    /// Feedback frames received while checking.
    pub frames: u64,
    /// Command frames from another master seen while checking (and echoes of the driver's own).
    pub bus_masters: master::MasterCounters,
}

/// The AgileX Piper behind the [`crate::robot::Robot`] trait.
pub struct PiperRobot {
    spec: RobotSpec,
    config: PiperConfig,
    commander: CartesianCommander,
    state: Lifecycle,
    bus: Option<Box<dyn CanBus>>,
    shared: Arc<Mutex<Shared>>,
    stop: Arc<AtomicBool>,
    runner: Runner,
    clock: Arc<dyn Clock>,
    /// Clock time `now_s` counts from (set by `configure`).
    epoch: Duration,
    next_deadline: Option<Duration>,
    /// The control steps' wake-ups against their deadlines (`advance`).
    control_timing: TimingLog,
    firmware: Option<String>,
    tactile: Option<Box<dyn TactileSource>>,
}

impl PiperRobot {
    /// A driver for the arm on `bus`, on the system clock; nothing is sent until `configure`.
    pub fn new(
        bus: Box<dyn CanBus>,
        kinematics: ArmKinematics,
        limits: SafetyLimits,
        config: PiperConfig,
    ) -> Result<Self, RobotError> {
        Self::with_clock(
            bus,
            kinematics,
            limits,
            config,
            Arc::new(SystemClock::new()),
        )
    }

    /// A driver for the arm on `bus` whose time comes from `clock`. A real-time clock runs the
    /// command loop on its own thread; a simulated one runs it in the caller's thread whenever
    /// the driver waits (`advance`, `configure`, ...), so the far side of `bus` must run on the
    /// same clock (see [`crate::piper::lockstep_piper`]).
    pub fn with_clock(
        bus: Box<dyn CanBus>,
        kinematics: ArmKinematics,
        limits: SafetyLimits,
        config: PiperConfig,
        clock: Arc<dyn Clock>,
    ) -> Result<Self, RobotError> {
        config
            .validate()
            .map_err(|d| fault(format!("config: {d}")))?;
        let spec = RobotSpec {
            name: "piper".into(),
            joint_limits_rad: kinematics.joint_limits(),
            gripper_range_m: limits.gripper_range_m,
            control_period_s: config.control_period_s,
        };
        let commander =
            CartesianCommander::new(kinematics, limits, IkConfig::default(), &[0.0; ARM_DOF]);
        Ok(PiperRobot {
            spec,
            config,
            commander,
            state: Lifecycle::Unconfigured,
            bus: Some(bus),
            shared: Arc::new(Mutex::new(Shared::default())),
            stop: Arc::new(AtomicBool::new(false)),
            runner: Runner::Idle,
            epoch: clock.now(),
            clock,
            next_deadline: None,
            control_timing: TimingLog::default(),
            firmware: None,
            tactile: None,
        })
    }

    /// Attaches the fingertip tactile input (observations then carry `tactile`).
    pub fn with_tactile(mut self, source: Box<dyn TactileSource>) -> Self {
        self.tactile = Some(source);
        self
    }

    /// The flag that quick-stops the arm from any thread (the binary's Ctrl-C handler sets it).
    pub fn stop_flag(&self) -> Arc<AtomicBool> {
        Arc::clone(&self.stop)
    }

    /// The driver's settings.
    pub fn config(&self) -> &PiperConfig {
        &self.config
    }

    /// The clock the driver runs on.
    pub fn clock(&self) -> &Arc<dyn Clock> {
        &self.clock
    }

    /// The firmware version read by `configure`.
    pub fn firmware(&self) -> Option<&str> {
        self.firmware.as_deref()
    }

    /// The commander (its TCP target is what the policy's deltas apply to).
    pub fn commander(&self) -> &CartesianCommander {
        &self.commander
    }

    /// Counters of what the driver did.
    pub fn stats(&self) -> DriverStats {
        let s = lock(&self.shared);
        DriverStats {
            frames_received: s.state.fb.frames,
            frames_sent: s.frames_sent,
            frames_suppressed: s.frames_suppressed,
            watchdog_holds: s.state.holds,
            quick_stop_at: s.state.quick_stop_at,
            fault: match &s.state.mode {
                LoopMode::Stopped(f) => Some(f.clone()),
                LoopMode::Listen | LoopMode::Stream => None,
            },
            bus_masters: s.state.master.counters(),
            first_foreign_command: s.state.master.first(),
        }
    }

    /// Timing of the command loop over the last ticks (up to 65 536).
    pub fn loop_timing(&self) -> LoopTiming {
        lock(&self.shared)
            .timing
            .summary(self.config.tick().as_secs_f64())
    }

    /// Timing of the control loop (`advance`: 20 Hz in an episode) over the last steps (up to
    /// 65 536): how late each step woke after its deadline, and the steps that ran past the next
    /// deadline too (overruns, after which the schedule re-phases).
    pub fn control_timing(&self) -> LoopTiming {
        self.control_timing.summary(self.spec.control_period_s)
    }

    /// Forgets the loop timing collected so far (to measure one phase).
    pub fn reset_loop_timing(&self) {
        lock(&self.shared).timing.clear();
    }

    /// Reads the arm's identity and state without moving it (needs `configure`).
    pub fn report(&self) -> Result<ArmReport, RobotError> {
        if self.state == Lifecycle::Unconfigured {
            return Err(RobotError::WrongState {
                call: "report",
                needed: Lifecycle::Inactive,
                actual: self.state,
            });
        }
        let s = lock(&self.shared);
        let fb = &s.state.fb;
        let bits = |b: &[bool; ARM_DOF]| (0..ARM_DOF).filter(|i| b[*i]).map(|i| i + 1).collect();
        Ok(ArmReport {
            firmware: self.firmware.clone().unwrap_or_default(),
            ctrl_mode: fb.ctrl_mode,
            arm_status: arm_status_name(fb.arm_status),
            limit_errors: bits(&fb.limit_errors),
            comm_errors: bits(&fb.comm_errors),
            enabled: fb.enabled,
            q_rad: fb.q_rad,
            gripper_m: fb.gripper_m,
            frames: fb.frames,
            bus_masters: s.state.master.counters(),
        })
    }

    /// Returns at clock time `t`; on a simulated clock the loop runs its ticks meanwhile.
    fn wait_until(&mut self, t: Duration) {
        self.runner.wait_until(&*self.clock, t);
    }

    /// Returns `d` from now (see [`PiperRobot::wait_until`]).
    fn wait(&mut self, d: Duration) {
        let t = self.clock.now() + d;
        self.wait_until(t);
    }

    /// Waits `s` seconds.
    fn wait_s(&mut self, s: f64) {
        self.wait(Duration::from_secs_f64(s));
    }

    fn set_goal(&self, from: [f64; ARM_DOF], to: [f64; ARM_DOF], gripper_m: f64, blend_s: f64) {
        let effort = self
            .config
            .gripper_effort_nm
            .min(self.config.gripper_effort_cap_nm);
        let now = self.clock.now();
        lock(&self.shared).state.goal = Some(Goal {
            from_rad: from,
            to_rad: to,
            gripper_m,
            effort_nm: effort,
            set_at: now,
            fed_at: now,
            blend_s,
        });
    }

    /// The latest feedback and the age of its joint vector, or an error when that is stale.
    fn fresh_feedback(&self) -> Result<(ArmFeedback, f64), RobotError> {
        let fb = lock(&self.shared).state.fb.clone();
        let age_s = fb.joint_age_s(self.clock.now());
        if age_s > self.config.feedback_timeout_s {
            return Err(RobotError::StaleFeedback {
                age_s,
                limit_s: self.config.feedback_timeout_s,
            });
        }
        Ok((fb, age_s))
    }

    /// The measured joints, or an error when the feedback is stale.
    fn fresh_q(&self) -> Result<[f64; ARM_DOF], RobotError> {
        Ok(self.fresh_feedback()?.0.q_rad)
    }

    fn check_running(&self) -> Result<(), RobotError> {
        match &lock(&self.shared).state.mode {
            LoopMode::Stopped(f) => Err(fault(format!("arm quick-stopped: {f}"))),
            LoopMode::Listen | LoopMode::Stream => Ok(()),
        }
    }

    fn queue(&self, cmd: Command) {
        lock(&self.shared).state.outbox.push_back(cmd);
    }

    /// Polls `probe` on the shared state until it gives a value or `timeout_s` has passed.
    fn wait_for<T>(
        &mut self,
        timeout_s: f64,
        mut probe: impl FnMut(&Shared) -> Option<T>,
    ) -> Option<T> {
        let deadline = self.clock.now() + Duration::from_secs_f64(timeout_s);
        loop {
            if let Some(v) = probe(&lock(&self.shared)) {
                return Some(v);
            }
            if self.clock.now() >= deadline {
                return None;
            }
            self.wait(POLL);
        }
    }

    fn start_loop(&mut self, bus: Box<dyn CanBus>) {
        self.runner = Runner::start(
            bus,
            Arc::clone(&self.shared),
            Arc::clone(&self.stop),
            self.config.clone(),
            Arc::clone(&self.clock),
        );
    }

    fn shutdown_loop(&mut self) {
        self.runner.shutdown();
    }
}

fn fault(detail: String) -> RobotError {
    RobotError::Fault {
        backend: "piper".into(),
        detail,
    }
}
