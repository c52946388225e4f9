//! `MockRobot`: an ideal position-controlled arm with no physics, for testing the stack and the
//! `Robot` contract without a simulator or a rig.

use crate::commander::CartesianCommander;
use crate::kinematics::{ArmKinematics, IkConfig};
use crate::robot::{
    Lifecycle, Robot, RobotError, RobotSpec, check_period, require, require_configured,
};
use crate::safety::SafetyLimits;
use crate::types::{ARM_DOF, Action, Applied, Observation, Pose};
use serde::{Deserialize, Serialize};

/// A ready pose of the Piper: TCP pointing straight down 0.25 m in front of and 0.05 m below the base, rad
/// (the default scene's initial pose).
pub const READY_POSE_RAD: [f64; ARM_DOF] = [0.0, 1.71689, -0.71690, 0.0, 0.65795, 0.0];

/// Settings of the mock arm.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct MockConfig {
    /// Joint speed of the ideal servo, rad/s. Default 3.0.
    pub joint_speed_rad_s: f64,
    /// Gripper speed, m/s. Default 0.1.
    pub gripper_speed_m_s: f64,
    /// Initial joint positions, rad. Default a ready pose above the table.
    pub q_initial_rad: [f64; ARM_DOF],
    /// Initial gripper opening, m. Default 0.06.
    pub gripper_initial_m: f64,
    /// Control period, s. Default 0.05 (20 Hz).
    pub control_period_s: f64,
}

impl Default for MockConfig {
    fn default() -> Self {
        MockConfig {
            joint_speed_rad_s: 3.0,
            gripper_speed_m_s: 0.1,
            q_initial_rad: READY_POSE_RAD,
            gripper_initial_m: 0.06,
            control_period_s: 0.05,
        }
    }
}

/// An ideal arm that moves each joint toward its target at a fixed speed.
#[derive(Debug, Clone)]
pub struct MockRobot {
    spec: RobotSpec,
    config: MockConfig,
    commander: CartesianCommander,
    state: Lifecycle,
    q: [f64; ARM_DOF],
    qd: [f64; ARM_DOF],
    gripper_m: f64,
    gripper_target_m: f64,
    t_s: f64,
}

impl MockRobot {
    /// A mock arm with the given kinematics and limits.
    pub fn new(kinematics: ArmKinematics, limits: SafetyLimits, config: MockConfig) -> Self {
        let spec = RobotSpec {
            name: "mock".into(),
            joint_limits_rad: kinematics.joint_limits(),
            gripper_range_m: limits.gripper_range_m,
            control_period_s: config.control_period_s,
        };
        let commander = CartesianCommander::new(
            kinematics,
            limits,
            IkConfig::default(),
            &config.q_initial_rad,
        );
        MockRobot {
            spec,
            q: config.q_initial_rad,
            qd: [0.0; ARM_DOF],
            gripper_m: config.gripper_initial_m,
            gripper_target_m: config.gripper_initial_m,
            config,
            commander,
            state: Lifecycle::Unconfigured,
            t_s: 0.0,
        }
    }
}

fn approach(x: f64, target: f64, max_step: f64) -> f64 {
    x + (target - x).clamp(-max_step, max_step)
}

impl Robot for MockRobot {
    fn spec(&self) -> &RobotSpec {
        &self.spec
    }

    fn lifecycle(&self) -> Lifecycle {
        self.state
    }

    fn configure(&mut self) -> Result<(), RobotError> {
        require("configure", Lifecycle::Unconfigured, self.state)?;
        self.state = Lifecycle::Inactive;
        Ok(())
    }

    fn activate(&mut self) -> Result<(), RobotError> {
        require("activate", Lifecycle::Inactive, self.state)?;
        self.commander.reset(&self.q);
        self.gripper_target_m = self.gripper_m;
        self.state = Lifecycle::Active;
        Ok(())
    }

    fn read(&mut self) -> Result<Observation, RobotError> {
        require_configured(self.state)?;
        Ok(Observation {
            t_s: self.t_s,
            joint_stamp_s: self.t_s,
            q_rad: self.q,
            qd_rad_s: self.qd,
            gripper_m: self.gripper_m,
            ee_pose: Pose::from_isometry(&self.commander.kinematics().fk(&self.q)),
            ee_target: Pose::from_isometry(self.commander.target()),
            tactile: None,
        })
    }

    fn write(&mut self, action: &Action) -> Result<Applied, RobotError> {
        require("write", Lifecycle::Active, self.state)?;
        let applied = self.commander.apply(action)?;
        self.gripper_target_m = applied.gripper_target_m;
        Ok(applied)
    }

    fn advance(&mut self, period_s: f64) -> Result<(), RobotError> {
        check_period(period_s)?;
        require_configured(self.state)?;
        let targets = *self.commander.q_target();
        let max_step = self.config.joint_speed_rad_s * period_s;
        for ((q, qd), target) in self.q.iter_mut().zip(self.qd.iter_mut()).zip(targets) {
            let next = approach(*q, target, max_step);
            *qd = (next - *q) / period_s;
            *q = next;
        }
        self.gripper_m = approach(
            self.gripper_m,
            self.gripper_target_m,
            self.config.gripper_speed_m_s * period_s,
        );
        self.t_s += period_s;
        Ok(())
    }

    fn deactivate(&mut self) -> Result<(), RobotError> {
        require("deactivate", Lifecycle::Active, self.state)?;
        self.state = Lifecycle::Inactive;
        Ok(())
    }

    fn now_s(&self) -> f64 {
        self.t_s
    }
}
