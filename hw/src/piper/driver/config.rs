//! The Piper driver's settings: one serde struct with a documented default for every field, and
//! its validation, apart from the code that runs on them.

use super::super::codec;
use crate::types::ARM_DOF;
use serde::{Deserialize, Serialize};
use std::time::Duration;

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

    /// One period of the command loop.
    pub(crate) fn tick(&self) -> Duration {
        Duration::from_secs_f64(1.0 / self.control_rate_hz)
    }

    /// Largest joint step of one loop tick, rad.
    pub(crate) fn max_step_per_tick_rad(&self) -> f64 {
        self.max_joint_speed_rad_s / self.control_rate_hz
    }
}

#[cfg(test)]
#[allow(clippy::unwrap_used, clippy::expect_used)]
mod tests {
    use super::*;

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
