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

mod config;
mod runner;

pub use config::{ArmMotion, EmulatorConfig, EmulatorState, Faults};
pub use runner::EmulatorHandle;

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

#[cfg(test)]
mod tests;
