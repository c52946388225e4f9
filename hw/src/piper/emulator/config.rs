//! The emulated arm's settings, the faults a test injects, and the snapshots it reads back.

use super::*;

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
