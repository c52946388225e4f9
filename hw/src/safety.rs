//! Host-side safety limits as their own layer (ros2_control style): every backend's `write` passes the
//! command through these pure functions, so sim and rig refuse and clamp the same things.

use crate::types::{ARM_DOF, LimitEvent};
use nalgebra::Vector3;
use serde::{Deserialize, Serialize};

/// Limits applied to every command before it reaches a backend.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct SafetyLimits {
    /// Margin kept inside each joint's URDF limits, rad. Default 0.01.
    pub joint_margin_rad: f64,
    /// Largest joint-target change per control step, rad. Default 0.15 (3 rad/s at 20 Hz).
    pub max_joint_step_rad: f64,
    /// Largest TCP translation per control step, m. Default 0.02 (0.4 m/s at 20 Hz).
    pub max_translation_step_m: f64,
    /// Largest TCP rotation per control step, rad. Default 0.2.
    pub max_rotation_step_rad: f64,
    /// Lower corner of the TCP workspace box, m, base frame. Default [0.05, -0.45, -0.19] (the default
    /// scene's table top is 0.2 m below the base).
    pub workspace_min_m: [f64; 3],
    /// Upper corner of the TCP workspace box, m, base frame. Default [0.6, 0.45, 0.3].
    pub workspace_max_m: [f64; 3],
    /// Accepted gripper opening targets `(min, max)`, m; outside is an error. Default (0, 0.07).
    pub gripper_range_m: (f64, f64),
    /// Largest squeeze force a backend may command, N. Default 20.
    pub gripper_force_cap_n: f64,
}

impl Default for SafetyLimits {
    fn default() -> Self {
        SafetyLimits {
            joint_margin_rad: 0.01,
            max_joint_step_rad: 0.15,
            max_translation_step_m: 0.02,
            max_rotation_step_rad: 0.2,
            workspace_min_m: [0.05, -0.45, -0.19],
            workspace_max_m: [0.6, 0.45, 0.3],
            gripper_range_m: (0.0, 0.07),
            gripper_force_cap_n: 20.0,
        }
    }
}

/// Shortens `v` to at most `max_norm`; reports whether it had to.
pub fn clamp_norm(v: Vector3<f64>, max_norm: f64) -> (Vector3<f64>, bool) {
    let n = v.norm();
    if n > max_norm {
        (v * (max_norm / n), true)
    } else {
        (v, false)
    }
}

/// Projects a point into the box `[min, max]`; reports whether it moved.
pub fn clamp_to_box(p: Vector3<f64>, min: [f64; 3], max: [f64; 3]) -> (Vector3<f64>, bool) {
    let c = Vector3::new(
        p.x.clamp(min[0], max[0]),
        p.y.clamp(min[1], max[1]),
        p.z.clamp(min[2], max[2]),
    );
    (c, c != p)
}

/// Clamps joint targets to the (margin-shrunk) limits and to a per-step change from `previous`.
/// Returns the clamped targets and the limit events that fired.
pub fn clamp_joints(
    q: [f64; ARM_DOF],
    previous: &[f64; ARM_DOF],
    joint_limits: &[(f64, f64); ARM_DOF],
    limits: &SafetyLimits,
) -> ([f64; ARM_DOF], Vec<LimitEvent>) {
    let mut out = q;
    let mut events = Vec::new();
    for i in 0..ARM_DOF {
        let (lo, hi) = (
            joint_limits[i].0 + limits.joint_margin_rad,
            joint_limits[i].1 - limits.joint_margin_rad,
        );
        let stepped = out[i].clamp(
            previous[i] - limits.max_joint_step_rad,
            previous[i] + limits.max_joint_step_rad,
        );
        if stepped != out[i] && !events.contains(&LimitEvent::JointStep) {
            events.push(LimitEvent::JointStep);
        }
        let bounded = stepped.clamp(lo, hi);
        if bounded != stepped && !events.contains(&LimitEvent::JointLimit) {
            events.push(LimitEvent::JointLimit);
        }
        out[i] = bounded;
    }
    (out, events)
}

/// Checks a gripper opening target: finite and inside the accepted range.
pub fn check_gripper(gripper_m: f64, limits: &SafetyLimits) -> Result<(), String> {
    let (lo, hi) = limits.gripper_range_m;
    if gripper_m.is_finite() && (lo..=hi).contains(&gripper_m) {
        Ok(())
    } else {
        Err(format!(
            "gripper opening {gripper_m} m is outside [{lo}, {hi}] m"
        ))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn clamp_norm_shortens_only_long_vectors() {
        let (v, hit) = clamp_norm(Vector3::new(0.03, 0.04, 0.0), 0.01);
        assert!(hit);
        assert!((v.norm() - 0.01).abs() < 1e-12);
        let (v, hit) = clamp_norm(Vector3::new(0.001, 0.0, 0.0), 0.01);
        assert!(!hit);
        assert_eq!(v.x, 0.001);
    }

    #[test]
    fn joint_clamp_reports_step_and_limit() {
        let lim = SafetyLimits::default();
        let jl = [(-1.0, 1.0); ARM_DOF];
        let prev = [0.9; ARM_DOF];
        let mut q = [0.9; ARM_DOF];
        q[0] = 2.0; // beyond step and limit
        let (out, ev) = clamp_joints(q, &prev, &jl, &lim);
        assert_eq!(out[0], 1.0 - lim.joint_margin_rad);
        assert!(ev.contains(&LimitEvent::JointStep) && ev.contains(&LimitEvent::JointLimit));
        let (out, ev) = clamp_joints(prev, &prev, &jl, &lim);
        assert_eq!(out, prev);
        assert!(ev.is_empty());
    }

    #[test]
    fn gripper_outside_range_is_refused() {
        let lim = SafetyLimits::default();
        assert!(check_gripper(0.03, &lim).is_ok());
        assert!(check_gripper(-0.001, &lim).is_err());
        assert!(check_gripper(0.08, &lim).is_err());
        assert!(check_gripper(f64::NAN, &lim).is_err());
    }

    #[test]
    fn workspace_projection() {
        let (p, hit) = clamp_to_box(Vector3::new(1.0, 0.0, -0.1), [0.0; 3], [0.5, 0.5, 0.5]);
        assert!(hit);
        assert_eq!(p, Vector3::new(0.5, 0.0, 0.0));
    }
}
