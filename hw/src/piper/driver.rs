//! The Piper driver: [`PiperRobot`] implements [`Robot`] over any [`CanBus`], with the host-side
//! safety the arm does not provide itself.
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

use super::bus::CanBus;
use super::codec::{
    self, Command, CtrlMode, EmergencyStop, Feedback, Frame, GripperCode, MitMode, MotorSelect,
    MoveMode,
};
use crate::commander::CartesianCommander;
use crate::kinematics::{ArmKinematics, IkConfig};
use crate::robot::{Lifecycle, Robot, RobotError, RobotSpec, check_period, require};
use crate::safety::SafetyLimits;
use crate::tactile_udp::TactileSource;
use crate::types::{ARM_DOF, Action, Applied, Observation, Pose};
use serde::{Deserialize, Serialize};
use std::collections::VecDeque;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{Arc, Mutex, MutexGuard};
use std::thread::JoinHandle;
use std::time::{Duration, Instant};

/// Joint limits of the Piper as the SDK and firmware document them (docs/piper.md §3.1), rad. J2's
/// upper limit is the vendor's 3.14, not π.
#[allow(clippy::approx_constant)]
pub const PIPER_JOINT_LIMITS_RAD: [(f64, f64); ARM_DOF] = [
    (-2.6179, 2.6179),
    (0.0, 3.14),
    (-2.967, 0.0),
    (-1.745, 1.745),
    (-1.22, 1.22),
    (-2.09439, 2.09439),
];

/// 0x2A1 B1 code for "normal".
const STATUS_NORMAL: u8 = 0x00;
/// 0x2A1 B1 code for "emergency stop" (quick stop).
const STATUS_ESTOP: u8 = 0x01;
/// 0x2A1 B0 code for CAN command mode.
const CTRL_MODE_CAN: u8 = 0x01;
/// 0x2A1 B0 code for teach mode, in which the arm ignores motion commands.
const CTRL_MODE_TEACH: u8 = 0x02;

/// Whether frames reach the bus.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, Default)]
#[serde(rename_all = "snake_case")]
pub enum SendMode {
    /// Commands are sent to the arm.
    #[default]
    Live,
    /// Nothing is sent (not even the firmware query); the loop counts what it would send, and a
    /// logging bus records it under `<iface>-dry-run`. The one exception is the quick stop on a
    /// fault, because stopping is always safe.
    DryRun,
}

/// Settings of the Piper driver; every field has a documented default.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct PiperConfig {
    /// Rate of the command loop, Hz. Default 200 (the vendor demos' and ROS node's rate).
    pub control_rate_hz: f64,
    /// Control period the policy drives the arm at (one `write` per period), s. Default 0.05.
    pub control_period_s: f64,
    /// MOVE J speed percent sent in 0x151, 0–100. Default 100: the host paces the motion itself.
    pub speed_percent: u8,
    /// Gripper effort sent with every gripper target, N·m. Default 1.0 (the vendor demos' value).
    pub gripper_effort_nm: f64,
    /// Host-side cap on the gripper effort, N·m. Default 2.0.
    pub gripper_effort_cap_nm: f64,
    /// Joint feedback older than this is stale, s. Default 0.05 (10 feedback periods).
    pub feedback_timeout_s: f64,
    /// How long `configure` waits for the first complete feedback, s. Default 1.0.
    pub connect_timeout_s: f64,
    /// How long `configure` collects the firmware reply, s. Default 0.3.
    pub firmware_timeout_s: f64,
    /// How long `activate` waits for all six enable bits, s. Default 2.0.
    pub enable_timeout_s: f64,
    /// Period at which `activate` resends the enable command, s. Default 0.1.
    pub enable_retry_s: f64,
    /// No new goal for this long → hold the last target, s. Default 0.1 (two control periods).
    pub watchdog_hold_s: f64,
    /// No new goal for this long → quick stop, s. Default 0.5.
    pub watchdog_stop_s: f64,
    /// Fastest joint motion the loop streams, rad/s; sets the per-tick step limit. Default 3.0.
    pub max_joint_speed_rad_s: f64,
    /// Joint limits targets are clamped to, rad. Default [`PIPER_JOINT_LIMITS_RAD`].
    pub joint_limits_rad: [(f64, f64); ARM_DOF],
    /// Rest pose `deactivate` parks the arm on before the quick stop, rad. Default all zeros (the
    /// folded pose the arm rests on, where losing power drops nothing).
    pub park_pose_rad: [f64; ARM_DOF],
    /// Joint speed of park and other joint-space moves, rad/s. Default 1.0.
    pub move_speed_rad_s: f64,
    /// How close the measured joints must come to a joint-space goal, rad. Default 0.02.
    pub move_tolerance_rad: f64,
    /// Longest joint-space move before it is given up, s. Default 15.
    pub move_timeout_s: f64,
    /// Whether commands reach the bus. Default live.
    pub send_mode: SendMode,
}

impl Default for PiperConfig {
    fn default() -> Self {
        PiperConfig {
            control_rate_hz: 200.0,
            control_period_s: 0.05,
            speed_percent: 100,
            gripper_effort_nm: 1.0,
            gripper_effort_cap_nm: 2.0,
            feedback_timeout_s: 0.05,
            connect_timeout_s: 1.0,
            firmware_timeout_s: 0.3,
            enable_timeout_s: 2.0,
            enable_retry_s: 0.1,
            watchdog_hold_s: 0.1,
            watchdog_stop_s: 0.5,
            max_joint_speed_rad_s: 3.0,
            joint_limits_rad: PIPER_JOINT_LIMITS_RAD,
            park_pose_rad: [0.0; ARM_DOF],
            move_speed_rad_s: 1.0,
            move_tolerance_rad: 0.02,
            move_timeout_s: 15.0,
            send_mode: SendMode::Live,
        }
    }
}

impl PiperConfig {
    /// Checks that every field is usable, naming the first bad one.
    pub fn validate(&self) -> Result<(), String> {
        let positive = [
            ("control_rate_hz", self.control_rate_hz),
            ("control_period_s", self.control_period_s),
            ("feedback_timeout_s", self.feedback_timeout_s),
            ("connect_timeout_s", self.connect_timeout_s),
            ("firmware_timeout_s", self.firmware_timeout_s),
            ("enable_timeout_s", self.enable_timeout_s),
            ("enable_retry_s", self.enable_retry_s),
            ("watchdog_hold_s", self.watchdog_hold_s),
            ("watchdog_stop_s", self.watchdog_stop_s),
            ("max_joint_speed_rad_s", self.max_joint_speed_rad_s),
            ("move_speed_rad_s", self.move_speed_rad_s),
            ("move_tolerance_rad", self.move_tolerance_rad),
            ("move_timeout_s", self.move_timeout_s),
        ];
        if let Some((name, v)) = positive.iter().find(|(_, v)| !(v.is_finite() && *v > 0.0)) {
            return Err(format!("{name} = {v} must be positive and finite"));
        }
        if self.watchdog_stop_s <= self.watchdog_hold_s {
            return Err(format!(
                "watchdog_stop_s = {} must exceed watchdog_hold_s = {}",
                self.watchdog_stop_s, self.watchdog_hold_s
            ));
        }
        if self.speed_percent > codec::SPEED_PERCENT_MAX {
            return Err(format!(
                "speed_percent = {} exceeds 100",
                self.speed_percent
            ));
        }
        let effort_max = f64::from(codec::GRIPPER_EFFORT_MAX_MILLINM) * codec::NM_PER_MILLINM;
        for (name, v) in [
            ("gripper_effort_nm", self.gripper_effort_nm),
            ("gripper_effort_cap_nm", self.gripper_effort_cap_nm),
        ] {
            if !(0.0..=effort_max).contains(&v) {
                return Err(format!("{name} = {v} is outside 0..={effort_max} N·m"));
            }
        }
        for (i, (lo, hi)) in self.joint_limits_rad.iter().enumerate() {
            if !(lo.is_finite() && hi.is_finite() && lo < hi) {
                return Err(format!(
                    "joint_limits_rad[{i}] = ({lo}, {hi}) is not a range"
                ));
            }
            let p = self.park_pose_rad[i];
            if !(*lo..=*hi).contains(&p) {
                return Err(format!(
                    "park_pose_rad[{i}] = {p} is outside the joint limits"
                ));
            }
        }
        Ok(())
    }

    fn tick(&self) -> Duration {
        Duration::from_secs_f64(1.0 / self.control_rate_hz)
    }

    fn max_step_per_tick_rad(&self) -> f64 {
        self.max_joint_speed_rad_s / self.control_rate_hz
    }
}

/// Why the driver stopped the arm or refused to go on.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum PiperFault {
    /// The stop flag was raised (Ctrl-C or shutdown).
    #[error("interrupted: quick stop on request")]
    Interrupted,
    /// Joint feedback stopped arriving.
    #[error("stale feedback: no joint feedback for {age_s:.3} s (limit {limit_s:.3} s)")]
    StaleFeedback {
        /// Age of the newest joint feedback, s.
        age_s: f64,
        /// The limit, s.
        limit_s: f64,
    },
    /// The arm reported an error state.
    #[error("arm error state: {0}")]
    ArmError(String),
    /// The policy stopped sending goals.
    #[error("command watchdog: no new command for {age_s:.3} s (limit {limit_s:.3} s)")]
    Watchdog {
        /// Time since the last goal, s.
        age_s: f64,
        /// The limit, s.
        limit_s: f64,
    },
    /// The bus failed.
    #[error("CAN bus: {0}")]
    Bus(String),
}

/// The latest feedback, as the loop decoded it.
#[derive(Debug, Clone, Default)]
struct ArmFeedback {
    q_rad: [f64; ARM_DOF],
    qd_rad_s: [f64; ARM_DOF],
    pair_stamps: [Option<Instant>; 3],
    gripper_m: f64,
    ctrl_mode: u8,
    arm_status: u8,
    mode_feed: u8,
    limit_errors: [bool; ARM_DOF],
    comm_errors: [bool; ARM_DOF],
    status_stamp: Option<Instant>,
    enabled: [bool; ARM_DOF],
    firmware_bytes: Vec<u8>,
    frames: u64,
}

impl ArmFeedback {
    /// Folds one received frame into the state.
    fn apply(&mut self, frame: &Frame, now: Instant) {
        self.frames += 1;
        match codec::decode(frame) {
            Feedback::JointPair { pair, q_rad } => {
                let i = usize::from(pair);
                if i < 3 {
                    self.q_rad[2 * i..2 * i + 2].copy_from_slice(&q_rad);
                    self.pair_stamps[i] = Some(now);
                }
            }
            Feedback::HighSpeed {
                joint, speed_rad_s, ..
            } => {
                if let Some(qd) = self.qd_rad_s.get_mut(usize::from(joint).wrapping_sub(1)) {
                    *qd = speed_rad_s;
                }
            }
            Feedback::LowSpeed { joint, enabled, .. } => {
                let i = usize::from(joint).wrapping_sub(1);
                if i < ARM_DOF {
                    self.enabled[i] = enabled;
                }
            }
            Feedback::Gripper { stroke_m, .. } => {
                self.gripper_m = stroke_m;
            }
            Feedback::ArmStatus {
                ctrl_mode,
                arm_status,
                mode_feed,
                limit_errors,
                comm_errors,
                ..
            } => {
                self.ctrl_mode = ctrl_mode;
                self.arm_status = arm_status;
                self.mode_feed = mode_feed;
                self.limit_errors = limit_errors;
                self.comm_errors = comm_errors;
                self.status_stamp = Some(now);
            }
            Feedback::FirmwarePart { bytes } => {
                // The host's own query (01 00 …) is not part of the reply.
                if bytes != [codec::FIRMWARE_QUERY, 0, 0, 0, 0, 0, 0, 0] {
                    self.firmware_bytes.extend_from_slice(&bytes);
                }
            }
            Feedback::EndPose12 { .. }
            | Feedback::EndPose34 { .. }
            | Feedback::EndPose56 { .. }
            | Feedback::Unknown { .. } => {}
        }
    }

    /// Time of the oldest of the three joint pairs, i.e. when the joint vector was last complete.
    fn joint_stamp(&self) -> Option<Instant> {
        let [a, b, c] = self.pair_stamps;
        Some(a?.min(b?).min(c?))
    }

    /// Age of the joint vector at `now`, s; infinite before the first complete one.
    fn joint_age_s(&self, now: Instant) -> f64 {
        self.joint_stamp().map_or(f64::INFINITY, |t| {
            now.saturating_duration_since(t).as_secs_f64()
        })
    }

    fn all_enabled(&self) -> bool {
        self.enabled.iter().all(|e| *e)
    }
}

/// The health check of one tick: the fault to stop on, if any. Pure, for tests.
fn health_fault(fb: &ArmFeedback, now: Instant, feedback_timeout_s: f64) -> Option<PiperFault> {
    let age_s = fb.joint_age_s(now);
    if age_s > feedback_timeout_s {
        return Some(PiperFault::StaleFeedback {
            age_s,
            limit_s: feedback_timeout_s,
        });
    }
    if fb.arm_status != STATUS_NORMAL {
        return Some(PiperFault::ArmError(arm_status_name(fb.arm_status)));
    }
    let comms: Vec<usize> = (0..ARM_DOF)
        .filter(|i| fb.comm_errors[*i])
        .map(|i| i + 1)
        .collect();
    if !comms.is_empty() {
        return Some(PiperFault::ArmError(format!(
            "communication error on joint(s) {comms:?}"
        )));
    }
    None
}

/// The 0x2A1 B1 status code's meaning (docs/piper.md §2.2).
pub fn arm_status_name(code: u8) -> String {
    let name = match code {
        0x00 => "normal",
        0x01 => "emergency stop",
        0x02 => "no IK solution",
        0x03 => "singularity",
        0x04 => "target beyond limit",
        0x05 => "joint communication error",
        0x06 => "brake not released",
        0x07 => "collision",
        0x08 => "overspeed in drag-teach",
        0x09 => "joint state error",
        0x0A => "other error",
        0x0B => "teach record",
        0x0C => "teach replay",
        0x0D => "teach pause",
        0x0E => "main-board NTC overtemperature",
        0x0F => "brake-resistor NTC overtemperature",
        _ => "unknown status",
    };
    format!("{name} (0x{code:02X})")
}

/// The command watchdog's verdict for a goal of age `age_s`. Pure, for tests.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum WatchdogState {
    /// A recent goal: follow it.
    Fresh,
    /// No new goal for a while: hold the last target.
    Hold,
    /// No new goal for too long: quick stop.
    Stop,
}

/// Classifies the age of the newest goal.
pub fn watchdog_state(age_s: f64, hold_s: f64, stop_s: f64) -> WatchdogState {
    if age_s >= stop_s {
        WatchdogState::Stop
    } else if age_s >= hold_s {
        WatchdogState::Hold
    } else {
        WatchdogState::Fresh
    }
}

/// The target of one tick: linear interpolation from `from` to `to` at fraction `s` ∈ [0, 1],
/// clamped to at most `max_step` from `previous` and into `limits`. Pure, for tests.
pub fn tick_target(
    from: &[f64; ARM_DOF],
    to: &[f64; ARM_DOF],
    s: f64,
    previous: &[f64; ARM_DOF],
    max_step: f64,
    limits: &[(f64, f64); ARM_DOF],
) -> [f64; ARM_DOF] {
    let s = s.clamp(0.0, 1.0);
    std::array::from_fn(|i| {
        let want = from[i] + (to[i] - from[i]) * s;
        let stepped = want.clamp(previous[i] - max_step, previous[i] + max_step);
        stepped.clamp(limits[i].0, limits[i].1)
    })
}

/// Reads the firmware version out of the concatenated 0x4AF reply bytes: the first `S-V…` run of
/// printable characters. Pure, for tests.
pub fn parse_firmware(bytes: &[u8]) -> Result<String, String> {
    let text: String = bytes
        .iter()
        .map(|b| {
            if b.is_ascii_graphic() {
                char::from(*b)
            } else {
                ' '
            }
        })
        .collect();
    let Some(start) = text.find("S-V") else {
        return Err(format!(
            "firmware reply {bytes:02X?} holds no `S-V` version string"
        ));
    };
    let version: String = text[start..].chars().take_while(|c| *c != ' ').collect();
    let numbers = &version[3..];
    let ok = numbers
        .split(['.', '-'])
        .all(|p| !p.is_empty() && p.bytes().all(|b| b.is_ascii_digit()))
        && numbers.matches('.').count() == 1
        && numbers.matches('-').count() == 1;
    if ok {
        Ok(version)
    } else {
        Err(format!(
            "firmware version {version:?} is not of the form S-V<major>.<minor>-<patch>"
        ))
    }
}

/// What the loop is doing.
#[derive(Debug, Clone, PartialEq)]
enum LoopMode {
    /// Reading feedback only; nothing is streamed (lifecycle Inactive).
    Listen,
    /// Streaming joint targets towards the goal.
    Stream,
    /// Quick-stopped because of a fault; nothing more is sent.
    Stopped(PiperFault),
}

/// The newest goal handed to the loop.
#[derive(Debug, Clone)]
struct Goal {
    from_rad: [f64; ARM_DOF],
    to_rad: [f64; ARM_DOF],
    gripper_m: f64,
    effort_nm: f64,
    /// When the interpolation from `from_rad` started.
    set_at: Instant,
    /// When the watchdog was last fed (a new goal, or a running joint move).
    fed_at: Instant,
    blend_s: f64,
}

/// Timing of the command loop.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct LoopTiming {
    /// Ticks measured.
    pub ticks: usize,
    /// Nominal tick period, s.
    pub period_s: f64,
    /// Median lateness of a tick after its deadline, s.
    pub lateness_p50_s: f64,
    /// 99th-percentile lateness, s.
    pub lateness_p99_s: f64,
    /// Largest lateness, s.
    pub lateness_max_s: f64,
    /// Median |measured period − nominal period|, s.
    pub period_jitter_p50_s: f64,
    /// 99th-percentile |measured period − nominal period|, s.
    pub period_jitter_p99_s: f64,
    /// Ticks that started more than one period late (the loop then re-phases).
    pub overruns: u64,
}

/// How many tick times the loop keeps for [`LoopTiming`].
const TIMING_WINDOW: usize = 1 << 16;

/// State shared between the API and the loop thread.
struct Shared {
    fb: ArmFeedback,
    mode: LoopMode,
    goal: Option<Goal>,
    sent_rad: Option<[f64; ARM_DOF]>,
    outbox: VecDeque<Command>,
    frames_sent: u64,
    frames_suppressed: u64,
    holds: u64,
    quick_stop_at: Option<Instant>,
    tick_starts: VecDeque<Instant>,
    lateness_s: VecDeque<f64>,
    overruns: u64,
}

fn lock(shared: &Mutex<Shared>) -> MutexGuard<'_, Shared> {
    // A panic in the other thread leaves the data as consistent as it was; keep going so the arm
    // can still be stopped.
    shared.lock().unwrap_or_else(|p| p.into_inner())
}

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
    /// When the driver sent its quick stop, if it did.
    pub quick_stop_at: Option<Instant>,
    /// The fault that stopped the loop, if any.
    pub fault: Option<PiperFault>,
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
}

/// The AgileX Piper behind the [`Robot`] trait.
pub struct PiperRobot {
    spec: RobotSpec,
    config: PiperConfig,
    commander: CartesianCommander,
    state: Lifecycle,
    bus: Option<Box<dyn CanBus>>,
    shared: Arc<Mutex<Shared>>,
    stop: Arc<AtomicBool>,
    quit: Arc<AtomicBool>,
    thread: Option<JoinHandle<()>>,
    epoch: Instant,
    next_deadline: Option<Instant>,
    firmware: Option<String>,
    tactile: Option<Box<dyn TactileSource>>,
}

impl PiperRobot {
    /// A driver for the arm on `bus`; nothing is sent until `configure`.
    pub fn new(
        bus: Box<dyn CanBus>,
        kinematics: ArmKinematics,
        limits: SafetyLimits,
        config: PiperConfig,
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
            shared: Arc::new(Mutex::new(Shared {
                fb: ArmFeedback::default(),
                mode: LoopMode::Listen,
                goal: None,
                sent_rad: None,
                outbox: VecDeque::new(),
                frames_sent: 0,
                frames_suppressed: 0,
                holds: 0,
                quick_stop_at: None,
                tick_starts: VecDeque::new(),
                lateness_s: VecDeque::new(),
                overruns: 0,
            })),
            stop: Arc::new(AtomicBool::new(false)),
            quit: Arc::new(AtomicBool::new(false)),
            thread: None,
            epoch: Instant::now(),
            next_deadline: None,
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
            frames_received: s.fb.frames,
            frames_sent: s.frames_sent,
            frames_suppressed: s.frames_suppressed,
            watchdog_holds: s.holds,
            quick_stop_at: s.quick_stop_at,
            fault: match &s.mode {
                LoopMode::Stopped(f) => Some(f.clone()),
                LoopMode::Listen | LoopMode::Stream => None,
            },
        }
    }

    /// Timing of the command loop over the last ticks (up to 65 536).
    pub fn loop_timing(&self) -> LoopTiming {
        let s = lock(&self.shared);
        let period_s = self.config.tick().as_secs_f64();
        let mut late: Vec<f64> = s.lateness_s.iter().copied().collect();
        let starts: Vec<Instant> = s.tick_starts.iter().copied().collect();
        let mut jitter: Vec<f64> = starts
            .windows(2)
            .map(|w| (w[1].duration_since(w[0]).as_secs_f64() - period_s).abs())
            .collect();
        LoopTiming {
            ticks: late.len(),
            period_s,
            lateness_p50_s: percentile(&mut late, 0.5),
            lateness_p99_s: percentile(&mut late, 0.99),
            lateness_max_s: percentile(&mut late, 1.0),
            period_jitter_p50_s: percentile(&mut jitter, 0.5),
            period_jitter_p99_s: percentile(&mut jitter, 0.99),
            overruns: s.overruns,
        }
    }

    /// Forgets the loop timing collected so far (to measure one phase).
    pub fn reset_loop_timing(&self) {
        let mut s = lock(&self.shared);
        s.tick_starts.clear();
        s.lateness_s.clear();
        s.overruns = 0;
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
        let bits = |b: &[bool; ARM_DOF]| (0..ARM_DOF).filter(|i| b[*i]).map(|i| i + 1).collect();
        Ok(ArmReport {
            firmware: self.firmware.clone().unwrap_or_default(),
            ctrl_mode: s.fb.ctrl_mode,
            arm_status: arm_status_name(s.fb.arm_status),
            limit_errors: bits(&s.fb.limit_errors),
            comm_errors: bits(&s.fb.comm_errors),
            enabled: s.fb.enabled,
            q_rad: s.fb.q_rad,
            gripper_m: s.fb.gripper_m,
            frames: s.fb.frames,
        })
    }

    /// Moves in joint space to `q_goal_rad` at the configured move speed and waits until the
    /// measured joints are there (needs Active). Used to park, and to bring the arm to a start pose.
    pub fn move_to_joints(&mut self, q_goal_rad: &[f64; ARM_DOF]) -> Result<(), RobotError> {
        require("move_to_joints", Lifecycle::Active, self.state)?;
        let limits = self.config.joint_limits_rad;
        if let Some(i) =
            (0..ARM_DOF).find(|i| !(limits[*i].0..=limits[*i].1).contains(&q_goal_rad[*i]))
        {
            return Err(RobotError::InvalidAction(format!(
                "joint goal q_rad[{i}] = {} is outside the joint limits {:?}",
                q_goal_rad[i], limits[i]
            )));
        }
        let start = Instant::now();
        let gripper_m = lock(&self.shared)
            .goal
            .as_ref()
            .map_or(0.0, |g| g.gripper_m);
        let from = self.fresh_q()?;
        let dist = (0..ARM_DOF)
            .map(|i| (q_goal_rad[i] - from[i]).abs())
            .fold(0.0, f64::max);
        let blend_s = (dist / self.config.move_speed_rad_s).max(self.config.control_period_s);
        self.set_goal(from, *q_goal_rad, gripper_m, blend_s);
        if self.config.send_mode == SendMode::DryRun {
            // Nothing moves in a dry run: the move is only counted, and the commander plans from
            // where the arm would be.
            std::thread::sleep(Duration::from_secs_f64(self.config.control_period_s));
            self.commander.reset(q_goal_rad);
            return Ok(());
        }
        let refresh = Duration::from_secs_f64(self.config.control_period_s);
        loop {
            std::thread::sleep(refresh);
            self.check_running()?;
            let q = self.fresh_q()?;
            let off = (0..ARM_DOF)
                .map(|i| (q[i] - q_goal_rad[i]).abs())
                .fold(0.0, f64::max);
            if off <= self.config.move_tolerance_rad {
                break;
            }
            if start.elapsed().as_secs_f64() > self.config.move_timeout_s {
                return Err(fault(format!(
                    "joint move did not arrive within {} s (still {off:.3} rad off)",
                    self.config.move_timeout_s
                )));
            }
            // Keep the watchdog fed while the move runs.
            if let Some(g) = lock(&self.shared).goal.as_mut() {
                g.fed_at = Instant::now();
            }
        }
        let q = self.fresh_q()?;
        self.commander.reset(&q);
        Ok(())
    }

    fn set_goal(&self, from: [f64; ARM_DOF], to: [f64; ARM_DOF], gripper_m: f64, blend_s: f64) {
        let effort = self
            .config
            .gripper_effort_nm
            .min(self.config.gripper_effort_cap_nm);
        let mut s = lock(&self.shared);
        s.goal = Some(Goal {
            from_rad: from,
            to_rad: to,
            gripper_m,
            effort_nm: effort,
            set_at: Instant::now(),
            fed_at: Instant::now(),
            blend_s,
        });
    }

    /// The latest feedback and the age of its joint vector, or an error when that is stale.
    fn fresh_feedback(&self) -> Result<(ArmFeedback, f64), RobotError> {
        let fb = lock(&self.shared).fb.clone();
        let age_s = fb.joint_age_s(Instant::now());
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
        match &lock(&self.shared).mode {
            LoopMode::Stopped(f) => Err(fault(format!("arm quick-stopped: {f}"))),
            LoopMode::Listen | LoopMode::Stream => Ok(()),
        }
    }

    fn queue(&self, cmd: Command) {
        lock(&self.shared).outbox.push_back(cmd);
    }

    fn wait_for<T>(
        &self,
        timeout_s: f64,
        mut probe: impl FnMut(&Shared) -> Option<T>,
    ) -> Option<T> {
        let deadline = Instant::now() + Duration::from_secs_f64(timeout_s);
        loop {
            if let Some(v) = probe(&lock(&self.shared)) {
                return Some(v);
            }
            if Instant::now() >= deadline {
                return None;
            }
            std::thread::sleep(Duration::from_millis(2));
        }
    }

    fn spawn_loop(&mut self, bus: Box<dyn CanBus>) {
        let ctx = LoopCtx {
            bus,
            shared: Arc::clone(&self.shared),
            stop: Arc::clone(&self.stop),
            quit: Arc::clone(&self.quit),
            config: self.config.clone(),
        };
        self.thread = Some(std::thread::spawn(move || ctx.run()));
    }

    fn shutdown_loop(&mut self) {
        self.quit.store(true, Ordering::SeqCst);
        if let Some(t) = self.thread.take() {
            // A panicked loop thread has nothing left to stop.
            let _ = t.join();
        }
    }

    fn enable_motors(&self) -> Result<(), RobotError> {
        let start = Instant::now();
        let mut sends = 0u32;
        loop {
            let enabled = lock(&self.shared).fb.clone();
            // The vendor's demos send enable at least twice; keep resending until the bits read back.
            if enabled.all_enabled() && sends >= 2 {
                return Ok(());
            }
            if start.elapsed().as_secs_f64() > self.config.enable_timeout_s {
                return Err(fault(format!(
                    "motors did not enable within {} s (enable bits J1..J6: {:?})",
                    self.config.enable_timeout_s, enabled.enabled
                )));
            }
            self.queue(Command::MotorEnable {
                motor: MotorSelect::All,
                enable: true,
            });
            sends += 1;
            std::thread::sleep(Duration::from_secs_f64(self.config.enable_retry_s));
        }
    }
}

fn fault(detail: String) -> RobotError {
    RobotError::Fault {
        backend: "piper".into(),
        detail,
    }
}

fn percentile(v: &mut [f64], p: f64) -> f64 {
    if v.is_empty() {
        return 0.0;
    }
    v.sort_by(f64::total_cmp);
    let i = ((v.len() - 1) as f64 * p).round() as usize;
    v[i.min(v.len() - 1)]
}

/// Everything the loop thread owns.
struct LoopCtx {
    bus: Box<dyn CanBus>,
    shared: Arc<Mutex<Shared>>,
    stop: Arc<AtomicBool>,
    quit: Arc<AtomicBool>,
    config: PiperConfig,
}

impl LoopCtx {
    fn run(mut self) {
        let tick = self.config.tick();
        let mut deadline = Instant::now() + tick;
        while !self.quit.load(Ordering::SeqCst) {
            if let Err(e) = self.receive_until(deadline) {
                self.stop_arm(PiperFault::Bus(e.to_string()));
                return;
            }
            let now = Instant::now();
            let late = now.saturating_duration_since(deadline);
            {
                let mut s = lock(&self.shared);
                if s.tick_starts.len() >= TIMING_WINDOW {
                    s.tick_starts.pop_front();
                    s.lateness_s.pop_front();
                }
                s.tick_starts.push_back(now);
                s.lateness_s.push_back(late.as_secs_f64());
                if late > tick {
                    s.overruns += 1;
                }
            }
            deadline = if late > tick {
                now + tick
            } else {
                deadline + tick
            };
            if let Err(e) = self.tick(now) {
                self.stop_arm(PiperFault::Bus(e.to_string()));
                return;
            }
        }
    }

    /// Receives frames until the deadline, folding them into the feedback.
    fn receive_until(&mut self, deadline: Instant) -> Result<(), super::bus::BusError> {
        loop {
            let left = deadline.saturating_duration_since(Instant::now());
            match self.bus.recv(left)? {
                Some(f) => lock(&self.shared).fb.apply(&f, Instant::now()),
                None => return Ok(()),
            }
            if Instant::now() >= deadline {
                return Ok(());
            }
        }
    }

    fn send(&mut self, cmd: &Command) -> Result<(), super::bus::BusError> {
        let frames = match codec::encode(cmd) {
            Ok(f) => f,
            // Targets are clamped before encoding, so this means a bug; refuse to send it.
            Err(e) => return Err(super::bus::BusError::Closed(format!("encode: {e}"))),
        };
        for f in &frames {
            match self.config.send_mode {
                SendMode::Live => {
                    self.bus.send(f)?;
                    lock(&self.shared).frames_sent += 1;
                }
                SendMode::DryRun => {
                    self.bus.note_unsent(f)?;
                    lock(&self.shared).frames_suppressed += 1;
                }
            }
        }
        Ok(())
    }

    /// One tick: one-shot commands, safety checks, then the streamed targets.
    fn tick(&mut self, now: Instant) -> Result<(), super::bus::BusError> {
        let outbox: Vec<Command> = lock(&self.shared).outbox.drain(..).collect();
        for cmd in &outbox {
            self.send(cmd)?;
        }
        let (mode, fb, goal, sent) = {
            let s = lock(&self.shared);
            (s.mode.clone(), s.fb.clone(), s.goal.clone(), s.sent_rad)
        };
        if self.stop.load(Ordering::SeqCst) && !matches!(mode, LoopMode::Stopped(_)) {
            self.stop_arm(PiperFault::Interrupted);
            return Ok(());
        }
        if mode != LoopMode::Stream {
            return Ok(());
        }
        if let Some(f) = health_fault(&fb, now, self.config.feedback_timeout_s) {
            self.stop_arm(f);
            return Ok(());
        }
        let Some(goal) = goal else {
            return Ok(());
        };
        let age_s = now.saturating_duration_since(goal.fed_at).as_secs_f64();
        let blended_s = now.saturating_duration_since(goal.set_at).as_secs_f64();
        match watchdog_state(
            age_s,
            self.config.watchdog_hold_s,
            self.config.watchdog_stop_s,
        ) {
            WatchdogState::Stop => {
                self.stop_arm(PiperFault::Watchdog {
                    age_s,
                    limit_s: self.config.watchdog_stop_s,
                });
                return Ok(());
            }
            WatchdogState::Hold => lock(&self.shared).holds += 1,
            WatchdogState::Fresh => {}
        }
        let previous = sent.unwrap_or(fb.q_rad);
        let target = tick_target(
            &goal.from_rad,
            &goal.to_rad,
            blended_s / goal.blend_s.max(1e-9),
            &previous,
            self.config.max_step_per_tick_rad(),
            &self.config.joint_limits_rad,
        );
        lock(&self.shared).sent_rad = Some(target);
        let gripper_max = f64::from(codec::GRIPPER_STROKE_MAX_MICROMETRE) * codec::M_PER_MICROMETRE;
        let stream = [
            Command::ModeCtrl {
                ctrl_mode: CtrlMode::CanCommand,
                move_mode: MoveMode::Joint,
                speed_percent: self.config.speed_percent,
                mit: MitMode::PositionVelocity,
            },
            Command::JointTargets { q_rad: target },
            Command::Gripper {
                stroke_m: goal.gripper_m.clamp(0.0, gripper_max),
                effort_nm: goal.effort_nm.min(self.config.gripper_effort_cap_nm),
                code: GripperCode::Enable,
                set_zero: false,
            },
        ];
        for cmd in &stream {
            self.send(cmd)?;
        }
        Ok(())
    }

    /// Sends the quick stop and parks the loop in `Stopped`.
    fn stop_arm(&mut self, why: PiperFault) {
        // Even in a dry run a quick stop is sent: stopping is always safe.
        let frames = codec::encode(&Command::MotionCtrl1 {
            emergency: EmergencyStop::QuickStop,
        })
        .unwrap_or_default();
        for f in &frames {
            // The bus may be what failed; there is nothing else to try.
            let _ = self.bus.send(f);
        }
        let mut s = lock(&self.shared);
        s.frames_sent += frames.len() as u64;
        s.quick_stop_at.get_or_insert_with(Instant::now);
        s.mode = LoopMode::Stopped(why);
        s.goal = None;
    }
}

impl Robot for PiperRobot {
    fn spec(&self) -> &RobotSpec {
        &self.spec
    }

    fn lifecycle(&self) -> Lifecycle {
        self.state
    }

    /// Opens the loop, waits for complete feedback and reads the firmware; nothing moves.
    fn configure(&mut self) -> Result<(), RobotError> {
        require("configure", Lifecycle::Unconfigured, self.state)?;
        let Some(bus) = self.bus.take() else {
            return Err(fault("the bus was already used".into()));
        };
        let name = bus.name().to_owned();
        self.spawn_loop(bus);
        let complete = self.wait_for(self.config.connect_timeout_s, |s| {
            (s.fb.joint_stamp().is_some() && s.fb.status_stamp.is_some()).then_some(())
        });
        if complete.is_none() {
            let frames = lock(&self.shared).fb.frames;
            self.shutdown_loop();
            return Err(fault(format!(
                "no complete feedback from the arm on `{name}` within {} s ({frames} frames): check \
                 power, that the arm is a follower (0x470 role 0xFC) and its feedback IDs are 0x2Ax",
                self.config.connect_timeout_s
            )));
        }
        // A dry run sends nothing at all, not even the firmware query.
        if self.config.send_mode == SendMode::Live {
            self.queue(Command::FirmwareQuery);
            std::thread::sleep(Duration::from_secs_f64(self.config.firmware_timeout_s));
            let reply = lock(&self.shared).fb.firmware_bytes.clone();
            match parse_firmware(&reply) {
                Ok(v) => self.firmware = Some(v),
                Err(e) => {
                    self.shutdown_loop();
                    return Err(fault(format!("unrecognised firmware reply: {e}")));
                }
            }
        }
        let mode = lock(&self.shared).fb.ctrl_mode;
        if mode == CTRL_MODE_TEACH {
            self.shutdown_loop();
            return Err(fault(
                "the arm is in teach mode (0x2A1 B0 = 2) and ignores motion commands".into(),
            ));
        }
        self.epoch = Instant::now();
        self.state = Lifecycle::Inactive;
        Ok(())
    }

    /// Resumes a parked, quick-stopped arm, enables the motors until all six enable bits read
    /// back, selects CAN command mode + MOVE J and starts streaming a hold of the current pose.
    fn activate(&mut self) -> Result<(), RobotError> {
        require("activate", Lifecycle::Inactive, self.state)?;
        self.stop.store(false, Ordering::SeqCst);
        let q = self.fresh_q()?;
        let (status, was_stopped) = {
            let s = lock(&self.shared);
            (s.fb.arm_status, matches!(s.mode, LoopMode::Stopped(_)))
        };
        let parked = (0..ARM_DOF)
            .all(|i| (q[i] - self.config.park_pose_rad[i]).abs() <= self.config.move_tolerance_rad);
        if status == STATUS_ESTOP || was_stopped {
            if !parked {
                return Err(fault(format!(
                    "the arm is quick-stopped away from its park pose (q = {q:.3?} rad); resuming \
                     would cut motor power and drop it. Support the arm and lower it to the park \
                     pose first"
                )));
            }
            self.queue(Command::MotionCtrl1 {
                emergency: EmergencyStop::Resume,
            });
            std::thread::sleep(Duration::from_secs_f64(self.config.enable_retry_s));
        } else if status != STATUS_NORMAL {
            return Err(fault(format!(
                "the arm reports {}; clear it before activating",
                arm_status_name(status)
            )));
        }
        {
            let mut s = lock(&self.shared);
            s.mode = LoopMode::Listen;
            s.quick_stop_at = None;
            s.goal = None;
            s.sent_rad = None;
        }
        if self.config.send_mode == SendMode::Live {
            self.enable_motors()?;
        }
        let gripper = lock(&self.shared).fb.gripper_m;
        self.set_goal(q, q, gripper, self.config.control_period_s);
        lock(&self.shared).mode = LoopMode::Stream;
        if self.config.send_mode == SendMode::Live {
            let in_mode = self.wait_for(self.config.enable_timeout_s, |s| {
                (s.fb.ctrl_mode == CTRL_MODE_CAN && s.fb.mode_feed == MoveMode::Joint.code())
                    .then_some(())
            });
            if in_mode.is_none() {
                lock(&self.shared).mode = LoopMode::Listen;
                return Err(fault(
                    "the arm did not enter CAN command mode with MOVE J".into(),
                ));
            }
        }
        self.commander.reset(&q);
        self.next_deadline = None;
        self.state = Lifecycle::Active;
        Ok(())
    }

    fn read(&mut self) -> Result<Observation, RobotError> {
        crate::robot::require_configured(self.state)?;
        let (fb, age_s) = self.fresh_feedback()?;
        let t_s = self.now_s();
        let joint_stamp_s = (t_s - age_s).max(0.0);
        let tactile = self.tactile.as_mut().and_then(|t| t.latest(t_s));
        Ok(Observation {
            t_s,
            joint_stamp_s,
            q_rad: fb.q_rad,
            qd_rad_s: fb.qd_rad_s,
            gripper_m: fb.gripper_m,
            ee_pose: Pose::from_isometry(&self.commander.kinematics().fk(&fb.q_rad)),
            tactile,
        })
    }

    /// Solves IK for the action and hands the loop the new goal; refuses on stale feedback or after
    /// a quick stop.
    fn write(&mut self, action: &Action) -> Result<Applied, RobotError> {
        require("write", Lifecycle::Active, self.state)?;
        self.check_running()?;
        self.fresh_q()?;
        let before = *self.commander.q_target();
        let mut applied = self.commander.apply(action)?;
        let limits = self.config.joint_limits_rad;
        let (clamped, events) = crate::safety::clamp_joints(
            applied.q_target_rad,
            &before,
            &limits,
            &SafetyLimits {
                joint_margin_rad: 0.0,
                max_joint_step_rad: self.config.max_joint_speed_rad_s
                    * self.config.control_period_s,
                ..self.commander.limits().clone()
            },
        );
        for e in events {
            if !applied.limits.contains(&e) {
                applied.limits.push(e);
            }
        }
        applied.q_target_rad = clamped;
        let from = lock(&self.shared).sent_rad.unwrap_or(before);
        self.set_goal(
            from,
            clamped,
            applied.gripper_target_m,
            self.config.control_period_s,
        );
        Ok(applied)
    }

    /// Sleeps until the next control deadline (a fixed schedule of `period_s` steps).
    fn advance(&mut self, period_s: f64) -> Result<(), RobotError> {
        check_period(period_s)?;
        crate::robot::require_configured(self.state)?;
        let period = Duration::from_secs_f64(period_s);
        let now = Instant::now();
        let deadline = match self.next_deadline {
            Some(d) if d + period > now => d,
            _ => now + period,
        };
        std::thread::sleep(deadline.saturating_duration_since(now));
        self.next_deadline = Some(deadline + period);
        self.check_running()
    }

    /// Parks the arm on its rest pose, then quick-stops it; never disables it.
    fn deactivate(&mut self) -> Result<(), RobotError> {
        require("deactivate", Lifecycle::Active, self.state)?;
        let parked = match self.check_running() {
            Ok(()) => {
                let park = self.config.park_pose_rad;
                self.move_to_joints(&park)
            }
            Err(e) => Err(e),
        };
        {
            let mut s = lock(&self.shared);
            if !matches!(s.mode, LoopMode::Stopped(_)) {
                s.mode = LoopMode::Listen;
            }
            s.goal = None;
        }
        self.queue(Command::MotionCtrl1 {
            emergency: EmergencyStop::QuickStop,
        });
        // Give the loop one tick to send it.
        std::thread::sleep(self.config.tick() * 2);
        self.state = Lifecycle::Inactive;
        parked
    }

    fn now_s(&self) -> f64 {
        self.epoch.elapsed().as_secs_f64()
    }
}

impl Drop for PiperRobot {
    fn drop(&mut self) {
        if self.thread.is_some() {
            if self.state == Lifecycle::Active {
                // Leaving without a deactivate: stop the arm where it is.
                self.stop.store(true, Ordering::SeqCst);
                std::thread::sleep(self.config.tick() * 3);
            }
            self.shutdown_loop();
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn fb_with(now: Instant) -> ArmFeedback {
        ArmFeedback {
            pair_stamps: [Some(now); 3],
            status_stamp: Some(now),
            ..ArmFeedback::default()
        }
    }

    #[test]
    fn health_flags_stale_feedback_error_state_and_comms() {
        let t0 = Instant::now();
        let fb = fb_with(t0);
        assert_eq!(health_fault(&fb, t0, 0.05), None);
        let later = t0 + Duration::from_millis(80);
        assert!(matches!(
            health_fault(&fb, later, 0.05),
            Some(PiperFault::StaleFeedback { .. })
        ));
        let mut err = fb_with(t0);
        err.arm_status = 0x07;
        let f = health_fault(&err, t0, 0.05).unwrap();
        assert!(f.to_string().contains("collision"), "{f}");
        let mut comms = fb_with(t0);
        comms.comm_errors[2] = true;
        assert!(
            health_fault(&comms, t0, 0.05)
                .unwrap()
                .to_string()
                .contains("[3]")
        );
        assert!(matches!(
            health_fault(&ArmFeedback::default(), t0, 0.05),
            Some(PiperFault::StaleFeedback { .. })
        ));
    }

    #[test]
    fn watchdog_holds_then_stops() {
        assert_eq!(watchdog_state(0.01, 0.1, 0.5), WatchdogState::Fresh);
        assert_eq!(watchdog_state(0.1, 0.1, 0.5), WatchdogState::Hold);
        assert_eq!(watchdog_state(0.49, 0.1, 0.5), WatchdogState::Hold);
        assert_eq!(watchdog_state(0.5, 0.1, 0.5), WatchdogState::Stop);
    }

    #[test]
    fn tick_target_interpolates_and_limits_each_tick() {
        let lim = PIPER_JOINT_LIMITS_RAD;
        let from = [0.0, 1.0, -1.0, 0.0, 0.0, 0.0];
        let mut to = from;
        to[0] = 0.1;
        let half = tick_target(&from, &to, 0.5, &from, 1.0, &lim);
        assert!((half[0] - 0.05).abs() < 1e-12);
        let limited = tick_target(&from, &to, 1.0, &from, 0.015, &lim);
        assert!((limited[0] - 0.015).abs() < 1e-12);
        to[1] = 5.0;
        let clamped = tick_target(&from, &to, 1.0, &to, 10.0, &lim);
        assert_eq!(clamped[1], PIPER_JOINT_LIMITS_RAD[1].1);
        assert_eq!(tick_target(&from, &to, -3.0, &from, 1.0, &lim), from);
    }

    #[test]
    fn firmware_reply_is_parsed_or_refused() {
        let mut bytes = b"xxS-V1.6-3".to_vec();
        bytes.extend_from_slice(&[0; 6]);
        assert_eq!(parse_firmware(&bytes).unwrap(), "S-V1.6-3");
        assert!(
            parse_firmware(b"\0\0\0\0")
                .unwrap_err()
                .contains("no `S-V`")
        );
        assert!(
            parse_firmware(b"S-V1.x")
                .unwrap_err()
                .contains("not of the form")
        );
    }

    #[test]
    fn feedback_frames_fold_into_the_state() {
        let now = Instant::now();
        let mut fb = ArmFeedback::default();
        for pair in 0..3u8 {
            let f = codec::encode_feedback(&Feedback::JointPair {
                pair,
                q_rad: [0.1 * f64::from(pair), -0.2],
            })
            .unwrap();
            fb.apply(&f, now);
        }
        assert!(fb.joint_stamp().is_some());
        assert!((fb.q_rad[2] - 0.1).abs() < 1e-5 && (fb.q_rad[5] + 0.2).abs() < 1e-5);
        let q = codec::encode(&Command::FirmwareQuery).unwrap();
        fb.apply(&q[0], now);
        assert!(
            fb.firmware_bytes.is_empty(),
            "the host's query is not a reply"
        );
    }

    #[test]
    fn config_validation_names_the_field() {
        let mut c = PiperConfig::default();
        assert!(c.validate().is_ok());
        c.watchdog_stop_s = 0.05;
        assert!(c.validate().unwrap_err().contains("watchdog_stop_s"));
        let mut c = PiperConfig::default();
        c.park_pose_rad[2] = 1.0;
        assert!(c.validate().unwrap_err().contains("park_pose_rad[2]"));
        let c = PiperConfig {
            gripper_effort_cap_nm: 9.0,
            ..PiperConfig::default()
        };
        assert!(c.validate().unwrap_err().contains("gripper_effort_cap_nm"));
    }
}
