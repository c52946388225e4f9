//! An emulated AgileX Piper arm on the far side of a [`CanBus`], for testing the Piper driver
//! without the rig.
//!
//! The driver must be tested against the arm's protocol behaviour (enable handshake, modes, joint
//! streaming, limit errors, quick stop and reset, feedback rates, silence and frame loss) long before
//! and long after anyone stands next to a real arm. This module reproduces that behaviour from
//! docs/piper.md §2 and §4 as far as the sources document it:
//!
//! - [`PiperEmulator`] is a pure, clock-free state machine: the caller passes time in, so every test
//!   is deterministic. [`PiperEmulator::handle`] reads one host frame (through
//!   [`codec::decode_command`]), [`PiperEmulator::step`] moves the joints and gripper,
//!   [`PiperEmulator::feedback`] emits the frames that are due (through [`codec::encode_feedback`]),
//!   after the injected [`Faults`].
//! - [`EmulatorHandle::spawn`] runs one in real time on its own thread against any [`CanBus`]
//!   (usually one end of [`super::bus::InProcessBus::pair`]).
//!
//! It is an ideal servo, not a physics model: a disabled joint, a reset or a quick stop freezes the
//! joint where it is, whereas the real arm loses power (disable, reset: a raised arm falls) or enters
//! constant damping (quick stop: a raised arm sinks slowly). The emulator's state counters
//! ([`EmulatorState`]) let tests check that the host sent the right safety commands.
//!
//! Times are seconds on one base: `handle` and `feedback` take absolute times, and `step`'s clock
//! is the sum of its `dt`s from 0, so pass times counted from the emulator's creation.

use super::bus::{BusError, CanBus};
use super::codec::{
    self, CommandFrame, DRIVER_ENABLED_BIT, FRAME_LEN, Feedback, Frame, GRIPPER_SET_ZERO,
    JOINT_COUNT, MOTOR_FLAG_DISABLE, MOTOR_FLAG_ENABLE, MOTOR_INDEX_ALL, RAD_PER_MILLIDEG,
    SPEED_PERCENT_MAX,
};
use crate::kinematics::dh_flange_pose;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use serde::{Deserialize, Serialize};
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{Arc, Mutex, MutexGuard, PoisonError};
use std::thread::JoinHandle;
use std::time::{Duration, Instant};

// ---------------------------------------------------------------------------------------------
// Protocol codes the emulator uses (docs/piper.md §2)
// ---------------------------------------------------------------------------------------------

/// 0x2A1 B1: normal.
pub const STATUS_NORMAL: u8 = 0x00;
/// 0x2A1 B1: emergency stop (after a quick stop).
pub const STATUS_ESTOP: u8 = 0x01;
/// 0x2A1 B1: a joint target was beyond the joint's limit.
pub const STATUS_TARGET_BEYOND_LIMIT: u8 = 0x04;
/// 0x2A1 B1: collision (a typical [`Faults::arm_status`]).
pub const STATUS_COLLISION: u8 = 0x07;

/// 0x2A1 B0 / 0x151 B0: standby.
const CTRL_STANDBY: u8 = 0x00;
/// 0x2A1 B0 / 0x151 B0: CAN command mode.
const CTRL_CAN_COMMAND: u8 = 0x01;
/// 0x151 B1 / 0x2A1 B2: MOVE J.
const MOVE_JOINT: u8 = 0x01;
/// 0x150 B0: quick stop.
const EMERGENCY_QUICK_STOP: u8 = 0x01;
/// 0x150 B0: resume (= reset).
const EMERGENCY_RESUME: u8 = 0x02;
/// 0x471 B0 that AGX uses for "all motors" (the emulator treats it like [`MOTOR_INDEX_ALL`]).
const MOTOR_INDEX_ALL_AGX: u8 = 0xFF;
/// 0x159 B6 codes that leave the gripper driver enabled (enable, enable + clear error).
const GRIPPER_ENABLE_CODES: [u8; 2] = [0x01, 0x03];
/// 0x159 B6 codes that disable the gripper driver (disable, disable + clear error).
const GRIPPER_DISABLE_CODES: [u8; 2] = [0x00, 0x02];

/// A joint counts as at its target (0x2A1 B4 = 0) within this distance, rad.
const TARGET_REACHED_TOL_RAD: f64 = 1e-4;
/// Joint targets may exceed a limit by this much before they are refused: one wire count
/// (0.001°), so that a host sending exactly the limit is not refused for rounding.
const LIMIT_TOL_RAD: f64 = RAD_PER_MILLIDEG;
/// Low-speed feedback constants: bus voltage V, driver and motor temperature °C.
const BUS_VOLTAGE_V: f64 = 24.0;
const DRIVER_TEMP_C: f64 = 30.0;
const MOTOR_TEMP_C: f64 = 30.0;
/// Slack when comparing a feedback time with its due time, s (1 ms ticks must not miss a slot
/// through floating-point rounding).
const SCHEDULE_EPS_S: f64 = 1e-9;

// ---------------------------------------------------------------------------------------------
// Configuration and faults
// ---------------------------------------------------------------------------------------------

/// Settings of the emulated arm.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct EmulatorConfig {
    /// Initial joint positions, rad. Default all zeros (the Piper's folded rest pose).
    pub q_initial_rad: [f64; JOINT_COUNT],
    /// Initial gripper opening, m. Default 0.0 (closed).
    pub gripper_initial_m: f64,
    /// Largest joint speed at 100 % speed (0x151 B2), rad/s; each joint moves at most
    /// `joint_speed_rad_s × speed_percent / 100`. Default 3.0.
    pub joint_speed_rad_s: f64,
    /// Gripper speed, m/s. Default 0.05.
    pub gripper_speed_m_s: f64,
    /// Period of the fast feedback frames (0x2A1–0x2A8, 0x251–0x256), s. Default 0.005 (200 Hz).
    pub fast_feedback_period_s: f64,
    /// Period of the slow feedback frames (0x261–0x266), s. Default 0.025 (40 Hz).
    /// docs/piper.md §4.1 gives only ~3040 frames/s in total and no per-ID periods; 14 frames
    /// at 200 Hz plus 6 at 40 Hz = 3040 is the guess used here.
    pub slow_feedback_period_s: f64,
    /// Time from an enable command (0x471) until the joint's enable bit reads back and the joint
    /// can move, s. Default 0.02.
    pub enable_delay_s: f64,
    /// Firmware version string sent in reply to the 0x4AF query. Default `"S-V1.6-3"`.
    pub firmware: String,
    /// Seed of the frame-drop RNG ([`Faults::drop_probability`]). Default 0.
    pub seed: u64,
    /// Joint limits `(lower, upper)`, rad; a target outside them is refused with status 0x04.
    /// Default docs/piper.md §3.1: J1 ±2.6179, J2 0…3.14, J3 −2.967…0, J4 ±1.745,
    /// J5 ±1.22, J6 ±2.09439.
    pub joint_limits_rad: [(f64, f64); JOINT_COUNT],
    /// Largest gripper opening, m; stroke targets are clamped to `0..=gripper_max_m`. Default 0.07.
    pub gripper_max_m: f64,
}

impl Default for EmulatorConfig {
    #[expect(
        clippy::approx_constant,
        reason = "joint2's upper limit is the vendor's literal 3.14, not π"
    )]
    fn default() -> Self {
        EmulatorConfig {
            q_initial_rad: [0.0; JOINT_COUNT],
            gripper_initial_m: 0.0,
            joint_speed_rad_s: 3.0,
            gripper_speed_m_s: 0.05,
            fast_feedback_period_s: 0.005,
            slow_feedback_period_s: 0.025,
            enable_delay_s: 0.02,
            firmware: "S-V1.6-3".to_owned(),
            seed: 0,
            joint_limits_rad: [
                (-2.6179, 2.6179),
                (0.0, 3.14),
                (-2.967, 0.0),
                (-1.745, 1.745),
                (-1.22, 1.22),
                (-2.09439, 2.09439),
            ],
            gripper_max_m: 0.07,
        }
    }
}

/// Faults injected into the emulator; the default is a healthy arm.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct Faults {
    /// Send nothing at all (no feedback, no firmware reply), as a powered-off or unplugged arm.
    pub silent: bool,
    /// Report this 0x2A1 B1 status code (e.g. [`STATUS_COLLISION`]) instead of the computed one,
    /// and stop the joints and gripper while it is set.
    pub arm_status: Option<u8>,
    /// Joints whose communication-error bit (0x2A1 B7 bits 0–5) is reported.
    pub comm_error_joints: [bool; JOINT_COUNT],
    /// Probability, 0..=1, that each outgoing frame is dropped, independently, drawn from the
    /// RNG seeded with [`EmulatorConfig::seed`] (values outside 0..=1 are clamped).
    pub drop_probability: f64,
    /// Command frames another master puts on the bus: delivered to the host with the next
    /// feedback, once each, and obeyed by the arm, as a real follower would.
    pub foreign_frames: Vec<Frame>,
}

/// Where the emulated arm is and how it moves ([`EmulatorHandle::motion_reader`]).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ArmMotion {
    /// Joint positions, rad.
    pub q_rad: [f64; JOINT_COUNT],
    /// Joint speeds over the last step, rad/s.
    pub qd_rad_s: [f64; JOINT_COUNT],
    /// The jaw's own position (where its servo has driven it, whatever stops it), m.
    pub gripper_m: f64,
}

/// A snapshot of the emulated arm, for tests.
#[derive(Debug, Clone, PartialEq)]
pub struct EmulatorState {
    /// Joint positions, rad.
    pub q_rad: [f64; JOINT_COUNT],
    /// Joint speeds over the last step, rad/s.
    pub qd_rad_s: [f64; JOINT_COUNT],
    /// Joint targets in effect, rad.
    pub q_target_rad: [f64; JOINT_COUNT],
    /// Gripper opening, m.
    pub gripper_m: f64,
    /// Gripper opening target, m.
    pub gripper_target_m: f64,
    /// Gripper effort reported on 0x2A8, N·m (the commanded effort while the gripper is enabled).
    pub gripper_effort_nm: f64,
    /// Whether the gripper driver is enabled.
    pub gripper_enabled: bool,
    /// Per joint: enabled (the enable delay has passed since the enable command).
    pub enabled: [bool; JOINT_COUNT],
    /// 0x2A1 B0 control mode (0 standby, 1 CAN command, …).
    pub ctrl_mode: u8,
    /// Move mode from 0x151 B1 (0 P, 1 J, 2 L, …).
    pub move_mode: u8,
    /// Speed percent from 0x151 B2, 0..=100.
    pub speed_percent: u8,
    /// A quick stop is in effect (until a resume/reset).
    pub estopped: bool,
    /// The 0x2A1 B1 status code reported now.
    pub arm_status: u8,
    /// Per joint: the last target for that joint was beyond its limit (0x2A1 B6).
    pub limit_errors: [bool; JOINT_COUNT],
    /// Quick stops (0x150 B0 = 0x01) received.
    pub quick_stops: u32,
    /// Resumes/resets (0x150 B0 = 0x02) received.
    pub resets: u32,
    /// Disable commands (0x471 flag 0x01) received.
    pub disables: u32,
    /// Joint target frames (0x155–0x157) received.
    pub joint_target_frames: u64,
    /// The `t_s` of the first quick stop received.
    pub first_quick_stop_t_s: Option<f64>,
}

// ---------------------------------------------------------------------------------------------
// The pure state machine
// ---------------------------------------------------------------------------------------------

/// Fixed-period due times anchored at the first call: slot n is due at `start + n × period`.
#[derive(Debug, Clone)]
struct Schedule {
    period_s: f64,
    start_s: Option<f64>,
    next_slot: u64,
}

impl Schedule {
    fn new(period_s: f64) -> Self {
        Schedule {
            period_s,
            start_s: None,
            next_slot: 0,
        }
    }

    /// Whether frames are due at `t_s`; if so the schedule moves to the first slot after `t_s`
    /// (a late caller gets one set of frames, not a burst). A period that is not positive and
    /// finite makes every call due.
    fn due(&mut self, t_s: f64) -> bool {
        if !(self.period_s.is_finite() && self.period_s > 0.0) {
            return true;
        }
        let start = *self.start_s.get_or_insert(t_s);
        let due_s = start + self.next_slot as f64 * self.period_s;
        if t_s + SCHEDULE_EPS_S < due_s {
            return false;
        }
        let slots_passed = ((t_s - start) / self.period_s + 1e-6).floor().max(0.0);
        self.next_slot = slots_passed as u64 + 1;
        true
    }
}

/// The emulated Piper: a clock-free state machine driven by host frames and explicit time.
///
/// Behaviour (docs/piper.md §2, §4): it starts in standby (ctrl mode 0), status normal,
/// all motors disabled, each joint holding its initial position as target.
///
/// - 0x471 enable (motor 7 or 0xFF = all six joints, 1..=6 one joint) sets the enable bit after
///   [`EmulatorConfig::enable_delay_s`]; disable clears it at once, cancels a pending enable and
///   makes the joint's target its current position. (The real arm cuts power: a raised arm falls.)
/// - 0x151 sets ctrl mode, move mode and speed percent (clamped to 100).
/// - 0x155–0x157 set their pair's targets in any state; a target outside the joint limits is not
///   applied and sets that joint's limit bit and status 0x04 until an in-limit target arrives.
/// - Joints move toward their targets at `joint_speed_rad_s × speed_percent / 100` only when all
///   six are enabled, ctrl mode is 1 (CAN), move mode is 1 (MOVE J), no quick stop is in effect and
///   no [`Faults::arm_status`] is set.
/// - 0x159 sets the gripper target (clamped to `0..=gripper_max_m`) and effort; B6 0x01/0x03
///   enables, 0x00/0x02 disables the gripper driver; B7 0xAE makes the current opening zero. The
///   gripper moves at [`EmulatorConfig::gripper_speed_m_s`] while enabled (and not stopped by a
///   quick stop or fault) and reports the commanded effort while enabled, 0 otherwise.
/// - 0x150 B0 0x01 quick stop: status 0x01, joints and gripper hold where they are. (The real arm
///   enters constant damping: a raised arm sinks slowly.) B0 0x02 resume = reset: status normal,
///   quick stop and limit errors cleared, all joint motors and the gripper disabled (power cut),
///   ctrl mode standby, targets = current positions.
/// - 0x4AF query: the firmware string in 8-byte zero-padded 0x4AF frames.
#[derive(Debug, Clone)]
pub struct PiperEmulator {
    config: EmulatorConfig,
    faults: Faults,
    rng: ChaCha8Rng,
    q: [f64; JOINT_COUNT],
    qd: [f64; JOINT_COUNT],
    q_target: [f64; JOINT_COUNT],
    gripper_m: f64,
    /// Opening at which something between the jaws stops them (set from outside, e.g. by a world
    /// following the arm); the jaw's own position keeps moving, the reported opening does not
    /// close below it.
    gripper_stop_m: Option<f64>,
    gripper_target_m: f64,
    gripper_effort_cmd_nm: f64,
    gripper_enabled: bool,
    enabled: [bool; JOINT_COUNT],
    /// When a pending enable takes effect, s.
    enable_at_s: [Option<f64>; JOINT_COUNT],
    ctrl_mode: u8,
    move_mode: u8,
    speed_percent: u8,
    estopped: bool,
    limit_errors: [bool; JOINT_COUNT],
    quick_stops: u32,
    resets: u32,
    disables: u32,
    joint_target_frames: u64,
    first_quick_stop_t_s: Option<f64>,
    /// Sum of `step`'s dt, s.
    step_clock_s: f64,
    fast: Schedule,
    slow: Schedule,
}

impl PiperEmulator {
    /// A healthy arm in standby, motors disabled, at `config.q_initial_rad`.
    pub fn new(config: EmulatorConfig) -> Self {
        let gripper = config.gripper_initial_m;
        PiperEmulator {
            rng: ChaCha8Rng::seed_from_u64(config.seed),
            faults: Faults::default(),
            q: config.q_initial_rad,
            qd: [0.0; JOINT_COUNT],
            q_target: config.q_initial_rad,
            gripper_m: gripper,
            gripper_stop_m: None,
            gripper_target_m: gripper,
            gripper_effort_cmd_nm: 0.0,
            gripper_enabled: false,
            enabled: [false; JOINT_COUNT],
            enable_at_s: [None; JOINT_COUNT],
            ctrl_mode: CTRL_STANDBY,
            move_mode: 0,
            speed_percent: 0,
            estopped: false,
            limit_errors: [false; JOINT_COUNT],
            quick_stops: 0,
            resets: 0,
            disables: 0,
            joint_target_frames: 0,
            first_quick_stop_t_s: None,
            step_clock_s: 0.0,
            fast: Schedule::new(config.fast_feedback_period_s),
            slow: Schedule::new(config.slow_feedback_period_s),
            config,
        }
    }

    /// Replaces the injected faults.
    pub fn set_faults(&mut self, faults: Faults) {
        self.faults = faults;
    }

    /// Something between the jaws at opening `stop_m` (m; `None`: nothing): the reported opening
    /// (0x2A8 and [`PiperEmulator::state`]) does not close below it, as a real gripper's jaws stop
    /// on an object while its servo keeps pushing toward the target.
    pub fn set_gripper_stop(&mut self, stop_m: Option<f64>) {
        self.gripper_stop_m = stop_m;
    }

    /// The opening the gripper reports: the jaw's position, or where an object stops it.
    fn reported_gripper_m(&self) -> f64 {
        match self.gripper_stop_m {
            Some(stop) if stop.is_finite() => self.gripper_m.max(stop),
            _ => self.gripper_m,
        }
    }

    /// The injected faults in effect.
    pub fn faults(&self) -> &Faults {
        &self.faults
    }

    /// Processes one host frame received at `t_s`; returns the immediate replies (only the
    /// firmware reply to a 0x4AF query), after fault filtering. Frames that are not host commands
    /// are ignored.
    pub fn handle(&mut self, frame: &Frame, t_s: f64) -> Vec<Frame> {
        self.promote_enables(t_s);
        let Some(cmd) = codec::decode_command(frame) else {
            return Vec::new();
        };
        match cmd {
            CommandFrame::MotionCtrl1 { emergency, .. } => self.motion_ctrl(emergency, t_s),
            CommandFrame::Mode {
                ctrl_mode,
                move_mode,
                speed_percent,
                ..
            } => {
                self.ctrl_mode = ctrl_mode;
                self.move_mode = move_mode;
                self.speed_percent = speed_percent.min(SPEED_PERCENT_MAX);
            }
            CommandFrame::JointPair { pair, q_rad } => self.joint_pair(pair, q_rad),
            CommandFrame::Gripper {
                stroke_m,
                effort_nm,
                code,
                set_zero,
            } => self.gripper_cmd(stroke_m, effort_nm, code, set_zero),
            CommandFrame::MotorEnable { motor, flag } => self.motor_enable(motor, flag, t_s),
            CommandFrame::FirmwareQuery => {
                let frames = self.firmware_frames();
                return self.filter(frames);
            }
        }
        Vec::new()
    }

    /// Advances the joints and gripper by `dt_s` seconds (a `dt_s` that is not positive and
    /// finite only zeroes the reported speeds). A pending enable that falls due within the step
    /// counts from the step's start.
    pub fn step(&mut self, dt_s: f64) {
        if !(dt_s.is_finite() && dt_s > 0.0) {
            self.qd = [0.0; JOINT_COUNT];
            return;
        }
        self.step_clock_s += dt_s;
        self.promote_enables(self.step_clock_s);
        let halted = self.estopped || self.faults.arm_status.is_some();
        let tracking = !halted
            && self.enabled.iter().all(|&e| e)
            && self.ctrl_mode == CTRL_CAN_COMMAND
            && self.move_mode == MOVE_JOINT;
        if tracking {
            let max_step = (self.config.joint_speed_rad_s * f64::from(self.speed_percent) / 100.0
                * dt_s)
                .max(0.0);
            for ((q, qd), &target) in self.q.iter_mut().zip(&mut self.qd).zip(&self.q_target) {
                let delta = (target - *q).clamp(-max_step, max_step);
                *q += delta;
                *qd = delta / dt_s;
            }
        } else {
            self.qd = [0.0; JOINT_COUNT];
        }
        if self.gripper_enabled && !halted {
            let max_step = (self.config.gripper_speed_m_s * dt_s).max(0.0);
            self.gripper_m += (self.gripper_target_m - self.gripper_m).clamp(-max_step, max_step);
        }
    }

    /// The feedback frames due at `t_s`, after fault filtering: every
    /// [`EmulatorConfig::fast_feedback_period_s`] 0x2A1, 0x2A2..=0x2A8 and 0x251..=0x256, then
    /// every [`EmulatorConfig::slow_feedback_period_s`] 0x261..=0x266. Call it every tick; the
    /// first call emits both groups.
    pub fn feedback(&mut self, t_s: f64) -> Vec<Frame> {
        self.promote_enables(t_s);
        let fast_due = self.fast.due(t_s);
        let slow_due = self.slow.due(t_s);
        let mut out = Vec::new();
        if fast_due {
            out.extend(self.fast_frames());
        }
        if slow_due {
            out.extend(self.slow_frames());
        }
        let mut out = self.filter(out);
        let foreign = std::mem::take(&mut self.faults.foreign_frames);
        for f in &foreign {
            // The follower obeys whoever sends; its replies are not modelled here.
            let _ = self.handle(f, t_s);
        }
        out.extend(foreign);
        out
    }

    /// A snapshot of the arm.
    pub fn state(&self) -> EmulatorState {
        EmulatorState {
            q_rad: self.q,
            qd_rad_s: self.qd,
            q_target_rad: self.q_target,
            gripper_m: self.reported_gripper_m(),
            gripper_target_m: self.gripper_target_m,
            gripper_effort_nm: self.gripper_effort_nm(),
            gripper_enabled: self.gripper_enabled,
            enabled: self.enabled,
            ctrl_mode: self.ctrl_mode,
            move_mode: self.move_mode,
            speed_percent: self.speed_percent,
            estopped: self.estopped,
            arm_status: self.arm_status(),
            limit_errors: self.limit_errors,
            quick_stops: self.quick_stops,
            resets: self.resets,
            disables: self.disables,
            joint_target_frames: self.joint_target_frames,
            first_quick_stop_t_s: self.first_quick_stop_t_s,
        }
    }

    // --- commands -------------------------------------------------------------------------

    fn motion_ctrl(&mut self, emergency: u8, t_s: f64) {
        match emergency {
            EMERGENCY_QUICK_STOP => {
                self.quick_stops = self.quick_stops.saturating_add(1);
                self.first_quick_stop_t_s.get_or_insert(t_s);
                self.estopped = true;
                self.qd = [0.0; JOINT_COUNT];
            }
            EMERGENCY_RESUME => {
                self.resets = self.resets.saturating_add(1);
                self.estopped = false;
                self.limit_errors = [false; JOINT_COUNT];
                self.enabled = [false; JOINT_COUNT];
                self.enable_at_s = [None; JOINT_COUNT];
                self.gripper_enabled = false;
                self.ctrl_mode = CTRL_STANDBY;
                self.q_target = self.q;
                self.qd = [0.0; JOINT_COUNT];
            }
            _ => {}
        }
    }

    fn joint_pair(&mut self, pair: u8, q_rad: [f64; 2]) {
        self.joint_target_frames = self.joint_target_frames.saturating_add(1);
        let first = usize::from(pair) * 2;
        for (offset, q) in q_rad.into_iter().enumerate() {
            let joint = first + offset;
            let (Some(target), Some(&(lo, hi)), Some(limit_error)) = (
                self.q_target.get_mut(joint),
                self.config.joint_limits_rad.get(joint),
                self.limit_errors.get_mut(joint),
            ) else {
                continue;
            };
            if q >= lo - LIMIT_TOL_RAD && q <= hi + LIMIT_TOL_RAD {
                *target = q;
                *limit_error = false;
            } else {
                *limit_error = true;
            }
        }
    }

    fn gripper_cmd(&mut self, stroke_m: f64, effort_nm: f64, code: u8, set_zero: u8) {
        if set_zero == GRIPPER_SET_ZERO {
            self.gripper_m = 0.0;
        }
        self.gripper_target_m = stroke_m.clamp(0.0, self.config.gripper_max_m.max(0.0));
        self.gripper_effort_cmd_nm = effort_nm;
        if GRIPPER_ENABLE_CODES.contains(&code) {
            self.gripper_enabled = true;
        } else if GRIPPER_DISABLE_CODES.contains(&code) {
            self.gripper_enabled = false;
        }
    }

    fn motor_enable(&mut self, motor: u8, flag: u8, t_s: f64) {
        let joints: Vec<usize> = match motor {
            MOTOR_INDEX_ALL | MOTOR_INDEX_ALL_AGX => (0..JOINT_COUNT).collect(),
            1..=6 => vec![usize::from(motor) - 1],
            _ => return,
        };
        match flag {
            MOTOR_FLAG_ENABLE => {
                let at = t_s + self.config.enable_delay_s.max(0.0);
                for j in joints {
                    if let (Some(false), Some(pending)) =
                        (self.enabled.get(j).copied(), self.enable_at_s.get_mut(j))
                    {
                        pending.get_or_insert(at);
                    }
                }
                self.promote_enables(t_s);
            }
            MOTOR_FLAG_DISABLE => {
                self.disables = self.disables.saturating_add(1);
                for j in joints {
                    if let (Some(enabled), Some(pending), Some(target), Some(&q), Some(qd)) = (
                        self.enabled.get_mut(j),
                        self.enable_at_s.get_mut(j),
                        self.q_target.get_mut(j),
                        self.q.get(j),
                        self.qd.get_mut(j),
                    ) {
                        *enabled = false;
                        *pending = None;
                        *target = q;
                        *qd = 0.0;
                    }
                }
            }
            _ => {}
        }
    }

    /// Turns pending enables that are due at `t_s` into enabled joints.
    fn promote_enables(&mut self, t_s: f64) {
        for (enabled, pending) in self.enabled.iter_mut().zip(&mut self.enable_at_s) {
            if pending.is_some_and(|at| t_s + SCHEDULE_EPS_S >= at) {
                *enabled = true;
                *pending = None;
            }
        }
    }

    // --- feedback -------------------------------------------------------------------------

    fn arm_status(&self) -> u8 {
        if let Some(code) = self.faults.arm_status {
            code
        } else if self.estopped {
            STATUS_ESTOP
        } else if self.limit_errors.iter().any(|&e| e) {
            STATUS_TARGET_BEYOND_LIMIT
        } else {
            STATUS_NORMAL
        }
    }

    fn gripper_effort_nm(&self) -> f64 {
        if self.gripper_enabled {
            self.gripper_effort_cmd_nm
        } else {
            0.0
        }
    }

    fn fast_frames(&self) -> Vec<Frame> {
        let reached = self
            .q
            .iter()
            .zip(&self.q_target)
            .all(|(q, t)| (q - t).abs() <= TARGET_REACHED_TOL_RAD);
        let pose = dh_flange_pose(&self.q);
        let p = pose.translation.vector;
        let (rx, ry, rz) = pose.rotation.euler_angles();
        let [q1, q2, q3, q4, q5, q6] = self.q;
        let mut fb = vec![
            Feedback::ArmStatus {
                ctrl_mode: self.ctrl_mode,
                arm_status: self.arm_status(),
                mode_feed: self.move_mode,
                teach_status: 0,
                motion_status: u8::from(!reached),
                trajectory_num: 0,
                limit_errors: self.limit_errors,
                comm_errors: self.faults.comm_error_joints,
            },
            Feedback::EndPose12 { x_m: p.x, y_m: p.y },
            Feedback::EndPose34 {
                z_m: p.z,
                rx_rad: rx,
            },
            Feedback::EndPose56 {
                ry_rad: ry,
                rz_rad: rz,
            },
            Feedback::JointPair {
                pair: 0,
                q_rad: [q1, q2],
            },
            Feedback::JointPair {
                pair: 1,
                q_rad: [q3, q4],
            },
            Feedback::JointPair {
                pair: 2,
                q_rad: [q5, q6],
            },
            Feedback::Gripper {
                stroke_m: self.reported_gripper_m(),
                effort_nm: self.gripper_effort_nm(),
                status: 0,
                enabled: self.gripper_enabled,
            },
        ];
        // The i16 speed field holds ±32.767 rad/s; clamp rather than lose the frame.
        let max_speed = f64::from(i16::MAX) * codec::RAD_S_PER_MILLIRAD_S;
        fb.extend(
            (1..=JOINT_COUNT as u8)
                .zip(self.q.iter().zip(&self.qd))
                .map(|(joint, (&q, &qd))| Feedback::HighSpeed {
                    joint,
                    speed_rad_s: qd.clamp(-max_speed, max_speed),
                    current_a: 0.0,
                    position_rad: q,
                }),
        );
        encode_all(&fb)
    }

    fn slow_frames(&self) -> Vec<Frame> {
        let fb: Vec<Feedback> = (1..=JOINT_COUNT as u8)
            .zip(self.enabled)
            .map(|(joint, enabled)| Feedback::LowSpeed {
                joint,
                bus_voltage_v: BUS_VOLTAGE_V,
                driver_temp_c: DRIVER_TEMP_C,
                motor_temp_c: MOTOR_TEMP_C,
                status: if enabled { DRIVER_ENABLED_BIT } else { 0 },
                enabled,
                bus_current_a: 0.0,
            })
            .collect();
        encode_all(&fb)
    }

    fn firmware_frames(&self) -> Vec<Frame> {
        let fb: Vec<Feedback> = self
            .config
            .firmware
            .as_bytes()
            .chunks(FRAME_LEN)
            .map(|chunk| {
                let mut bytes = [0; FRAME_LEN];
                for (dst, src) in bytes.iter_mut().zip(chunk) {
                    *dst = *src;
                }
                Feedback::FirmwarePart { bytes }
            })
            .collect();
        encode_all(&fb)
    }

    /// Applies [`Faults::silent`] and [`Faults::drop_probability`] to outgoing frames.
    fn filter(&mut self, frames: Vec<Frame>) -> Vec<Frame> {
        if self.faults.silent {
            return Vec::new();
        }
        let p = if self.faults.drop_probability.is_nan() {
            0.0
        } else {
            self.faults.drop_probability.clamp(0.0, 1.0)
        };
        if p <= 0.0 {
            return frames;
        }
        let rng = &mut self.rng;
        frames
            .into_iter()
            .filter(|_| rng.random::<f64>() >= p)
            .collect()
    }
}

/// Encodes feedback; a value that does not fit its wire field (only possible with absurd
/// configured positions) loses its frame rather than the whole tick.
fn encode_all(fb: &[Feedback]) -> Vec<Frame> {
    fb.iter()
        .filter_map(|f| codec::encode_feedback(f).ok())
        .collect()
}

// ---------------------------------------------------------------------------------------------
// Real-time runner
// ---------------------------------------------------------------------------------------------

/// Period of the runner's loop: receive, step, send feedback.
const TICK: Duration = Duration::from_millis(1);

/// What the runner thread and the handle share.
struct Shared {
    emulator: PiperEmulator,
    first_quick_stop: Option<Instant>,
}

/// A [`PiperEmulator`] running in real time on its own thread against a [`CanBus`].
///
/// Every ~1 ms the thread hands each received frame to [`PiperEmulator::handle`] as it arrives
/// (sending any reply), then calls [`PiperEmulator::step`] with the real elapsed time and sends
/// [`PiperEmulator::feedback`]; times are seconds since [`EmulatorHandle::spawn`]. The thread ends
/// quietly when the bus closes, on [`EmulatorHandle::stop`], or when the handle is dropped.
pub struct EmulatorHandle {
    shared: Arc<Mutex<Shared>>,
    stop: Arc<AtomicBool>,
    thread: Option<JoinHandle<()>>,
}

impl std::fmt::Debug for EmulatorHandle {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("EmulatorHandle")
            .field("running", &self.thread.is_some())
            .finish_non_exhaustive()
    }
}

/// Locks the shared state; a panic elsewhere while holding it does not poison the caller.
fn lock(shared: &Mutex<Shared>) -> MutexGuard<'_, Shared> {
    shared.lock().unwrap_or_else(PoisonError::into_inner)
}

impl EmulatorHandle {
    /// Starts the emulator thread on `bus`.
    pub fn spawn(bus: impl CanBus + 'static, config: EmulatorConfig) -> EmulatorHandle {
        let shared = Arc::new(Mutex::new(Shared {
            emulator: PiperEmulator::new(config),
            first_quick_stop: None,
        }));
        let stop = Arc::new(AtomicBool::new(false));
        let thread = {
            let (shared, stop) = (Arc::clone(&shared), Arc::clone(&stop));
            std::thread::spawn(move || {
                // The loop only ends on stop or a closed bus; other bus errors are not fatal.
                let _ = run(bus, &shared, &stop);
            })
        };
        EmulatorHandle {
            shared,
            stop,
            thread: Some(thread),
        }
    }

    /// Replaces the injected faults.
    pub fn set_faults(&self, faults: Faults) {
        lock(&self.shared).emulator.set_faults(faults);
    }

    /// A snapshot of the emulated arm.
    pub fn state(&self) -> EmulatorState {
        lock(&self.shared).emulator.state()
    }

    /// The gripper opening as a shareable reader (what emulated pads need), m.
    pub fn gripper_reader(&self) -> impl Fn() -> f64 + Send + 'static {
        let shared = Arc::clone(&self.shared);
        move || lock(&shared).emulator.state().gripper_m
    }

    /// The joints and gripper as a shareable reader: what a world following the arm needs
    /// (`--emulator-world`), read every millisecond without copying the rest of the state.
    pub fn motion_reader(&self) -> impl Fn() -> ArmMotion + Send + Sync + 'static {
        let shared = Arc::clone(&self.shared);
        move || {
            let s = lock(&shared);
            ArmMotion {
                q_rad: s.emulator.q,
                qd_rad_s: s.emulator.qd,
                gripper_m: s.emulator.gripper_m,
            }
        }
    }

    /// A shareable setter of [`PiperEmulator::set_gripper_stop`] (for a world following the arm).
    pub fn gripper_stop_setter(&self) -> impl Fn(Option<f64>) + Send + Sync + 'static {
        let shared = Arc::clone(&self.shared);
        move |stop| lock(&shared).emulator.set_gripper_stop(stop)
    }

    /// The wall-clock instant the first quick stop (0x150 B0 = 0x01) was received, for measuring
    /// the host's reaction time.
    pub fn first_quick_stop(&self) -> Option<Instant> {
        lock(&self.shared).first_quick_stop
    }

    /// Stops the thread and waits for it.
    pub fn stop(mut self) {
        self.shutdown();
    }

    fn shutdown(&mut self) {
        self.stop.store(true, Ordering::Relaxed);
        if let Some(thread) = self.thread.take() {
            // A panicked emulator thread has nothing more to report.
            let _ = thread.join();
        }
    }
}

impl Drop for EmulatorHandle {
    fn drop(&mut self) {
        self.shutdown();
    }
}

/// Sends frames; only a closed bus is an error (other send errors lose the frame, as on a
/// real bus).
fn send_all(bus: &mut impl CanBus, frames: &[Frame]) -> Result<(), BusError> {
    for frame in frames {
        if let Err(e @ BusError::Closed(_)) = bus.send(frame) {
            return Err(e);
        }
    }
    Ok(())
}

/// The runner loop; returns on stop (`Ok`) or when the bus closes (`Err`).
fn run(mut bus: impl CanBus, shared: &Mutex<Shared>, stop: &AtomicBool) -> Result<(), BusError> {
    let start = Instant::now();
    let mut last_t_s = 0.0;
    let mut deadline = start + TICK;
    while !stop.load(Ordering::Relaxed) {
        // Receive until the tick's deadline, handling each frame as it arrives.
        loop {
            let now = Instant::now();
            if now >= deadline {
                break;
            }
            match bus.recv(deadline - now) {
                Ok(Some(frame)) => {
                    let arrived = Instant::now();
                    let t_s = arrived.duration_since(start).as_secs_f64();
                    let replies = {
                        let mut s = lock(shared);
                        let replies = s.emulator.handle(&frame, t_s);
                        if s.first_quick_stop.is_none() && s.emulator.quick_stops > 0 {
                            s.first_quick_stop = Some(arrived);
                        }
                        replies
                    };
                    send_all(&mut bus, &replies)?;
                }
                Ok(None) => break,
                Err(e @ BusError::Closed(_)) => return Err(e),
                Err(_) => {
                    std::thread::sleep(deadline.saturating_duration_since(Instant::now()));
                    break;
                }
            }
        }
        let t_s = start.elapsed().as_secs_f64();
        let frames = {
            let mut s = lock(shared);
            s.emulator.step(t_s - last_t_s);
            s.emulator.feedback(t_s)
        };
        last_t_s = t_s;
        send_all(&mut bus, &frames)?;
        deadline += TICK;
        let now = Instant::now();
        if deadline < now {
            deadline = now + TICK;
        }
    }
    Ok(())
}

// ---------------------------------------------------------------------------------------------
// Tests
// ---------------------------------------------------------------------------------------------

#[cfg(test)]
#[allow(clippy::unwrap_used, clippy::expect_used)]
mod tests {
    use super::*;
    use crate::piper::codec::{
        Command, CtrlMode, EmergencyStop, GripperCode, MitMode, MotorSelect, MoveMode, decode,
        encode,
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
}
