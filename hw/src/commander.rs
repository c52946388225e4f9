//! The Cartesian commander: turns the shared 7-D action into joint targets (IK on the host) through the
//! safety layer. Sim and rig both own one, so "what the action means" is defined in exactly one place.

use crate::kinematics::{ArmKinematics, IkConfig};
use crate::robot::RobotError;
use crate::safety::{SafetyLimits, check_gripper, clamp_joints, clamp_norm, clamp_to_box};
use crate::types::{ARM_DOF, Action, Applied, LimitEvent, Pose};
use nalgebra::{Isometry3, Translation3, UnitQuaternion, Vector3};

/// Integrates Cartesian deltas onto a commanded TCP target and solves IK for joint targets.
///
/// The commanded target is re-anchored to the pose the clamped joint targets actually realise after
/// every step, so an unreachable target never winds up.
#[derive(Debug, Clone)]
pub struct CartesianCommander {
    kinematics: ArmKinematics,
    limits: SafetyLimits,
    ik: IkConfig,
    target: Isometry3<f64>,
    q_target: [f64; ARM_DOF],
}

impl CartesianCommander {
    /// A commander holding the pose of `q_measured`.
    pub fn new(
        kinematics: ArmKinematics,
        limits: SafetyLimits,
        ik: IkConfig,
        q_measured: &[f64; ARM_DOF],
    ) -> Self {
        let target = kinematics.fk(q_measured);
        CartesianCommander {
            kinematics,
            limits,
            ik,
            target,
            q_target: *q_measured,
        }
    }

    /// Re-anchors the commanded target to a measured joint state (on activation or after a takeover).
    pub fn reset(&mut self, q_measured: &[f64; ARM_DOF]) {
        self.q_target = *q_measured;
        self.target = self.kinematics.fk(q_measured);
    }

    /// The kinematics in use.
    pub fn kinematics(&self) -> &ArmKinematics {
        &self.kinematics
    }

    /// The safety limits in use.
    pub fn limits(&self) -> &SafetyLimits {
        &self.limits
    }

    /// Current joint targets, rad.
    pub fn q_target(&self) -> &[f64; ARM_DOF] {
        &self.q_target
    }

    /// Current commanded TCP target.
    pub fn target(&self) -> &Isometry3<f64> {
        &self.target
    }

    /// Applies one action: validate, clamp Cartesian step and workspace, IK, clamp joints.
    /// An invalid action (non-finite, gripper out of range) returns an error and changes nothing.
    pub fn apply(&mut self, action: &Action) -> Result<Applied, RobotError> {
        if !action.is_finite() {
            return Err(RobotError::InvalidAction(format!(
                "non-finite component in {:?}",
                action.to_array()
            )));
        }
        check_gripper(action.gripper_m, &self.limits).map_err(RobotError::InvalidAction)?;
        let mut events = Vec::new();
        let (dp, hit) = clamp_norm(
            Vector3::from(action.delta_position_m),
            self.limits.max_translation_step_m,
        );
        if hit {
            events.push(LimitEvent::TranslationStep);
        }
        let (dr, hit) = clamp_norm(
            Vector3::from(action.delta_rotation_rad),
            self.limits.max_rotation_step_rad,
        );
        if hit {
            events.push(LimitEvent::RotationStep);
        }
        let (p, hit) = clamp_to_box(
            self.target.translation.vector + dp,
            self.limits.workspace_min_m,
            self.limits.workspace_max_m,
        );
        if hit {
            events.push(LimitEvent::Workspace);
        }
        let rotation = UnitQuaternion::from_scaled_axis(dr) * self.target.rotation;
        let goal = Isometry3::from_parts(Translation3::from(p), rotation);
        let solution = self.kinematics.ik(&goal, &self.q_target, &self.ik)?;
        if !solution.converged {
            events.push(LimitEvent::IkNotConverged);
        }
        let (q, joint_events) = clamp_joints(
            solution.q,
            &self.q_target,
            &self.kinematics.joint_limits(),
            &self.limits,
        );
        events.extend(joint_events);
        self.q_target = q;
        self.target = if events.is_empty() {
            goal
        } else {
            self.kinematics.fk(&q)
        };
        Ok(Applied {
            q_target_rad: q,
            gripper_target_m: action.gripper_m,
            ee_target: Pose::from_isometry(&self.target),
            limits: events,
        })
    }
}
