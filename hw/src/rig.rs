//! What the rig needs besides the driver, in one settings struct that does not come from the
//! simulator: the host-side safety limits, the joint pose each episode starts from, and the URDF
//! the kinematics is built from.
//!
//! The rig path (`torl run --backend piper`, `torl adapt --backend piper`, `torl piper check`)
//! used to read these three from the simulator's scene file. A rig can now be brought up from a
//! [`RigConfig`] alone; the simulator's scene still produces one (`SceneConfig::rig_config`), so
//! the built-in scene and [`RigConfig::default`] give the rig the same numbers.

use crate::description::{DescriptionError, RobotDescription, piper_urdf_path};
use crate::kinematics::{ArmKinematics, KinematicsError};
use crate::mock::READY_POSE_RAD;
use crate::safety::SafetyLimits;
use crate::types::ARM_DOF;
use serde::{Deserialize, Serialize};
use std::path::PathBuf;

/// The rig's settings beside the driver's ([`crate::piper::driver::PiperConfig`]).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct RigConfig {
    /// Host-side limits every command passes through (robot base frame). Default
    /// [`SafetyLimits::default`], the values of `scenes/latch_box.toml`'s `[safety]`.
    pub safety: SafetyLimits,
    /// Joint pose the arm moves to before each episode, rad. Default [`READY_POSE_RAD`]
    /// (`[0, 1.71689, -0.7169, 0, 0.65795, 0]`, the built-in scene's `arm.q_initial_rad`).
    pub start_pose_rad: [f64; ARM_DOF],
    /// URDF the kinematics (FK, IK, joint limits) is built from. Default `<built-in>/piper.urdf`,
    /// the copy of `scenes/piper.urdf` in the binary (see [`crate::assets`]).
    pub urdf: PathBuf,
}

impl Default for RigConfig {
    fn default() -> Self {
        RigConfig {
            safety: SafetyLimits::default(),
            start_pose_rad: READY_POSE_RAD,
            urdf: piper_urdf_path(),
        }
    }
}

/// Why a [`RigConfig`] cannot bring up the rig.
#[derive(Debug, thiserror::Error)]
pub enum RigConfigError {
    /// The URDF could not be read or is not a valid description.
    #[error(transparent)]
    Description(#[from] DescriptionError),
    /// The URDF does not describe a 6-joint arm.
    #[error(transparent)]
    Kinematics(#[from] KinematicsError),
    /// The start pose is not inside the arm's joint limits.
    #[error("start_pose_rad[{joint}] = {value} rad is outside the joint's limits [{lo}, {hi}] rad")]
    StartPose {
        /// The joint's index, 0-based.
        joint: usize,
        /// The start pose's value, rad.
        value: f64,
        /// The joint's lower limit, rad.
        lo: f64,
        /// The joint's upper limit, rad.
        hi: f64,
    },
}

impl RigConfig {
    /// The arm's kinematics from [`RigConfig::urdf`], after checking that the start pose lies
    /// inside its joint limits.
    pub fn kinematics(&self) -> Result<ArmKinematics, RigConfigError> {
        let kinematics = ArmKinematics::piper(&RobotDescription::from_urdf_file(&self.urdf)?)?;
        for (joint, ((lo, hi), value)) in kinematics
            .joint_limits()
            .into_iter()
            .zip(self.start_pose_rad)
            .enumerate()
        {
            if !(value.is_finite() && (lo..=hi).contains(&value)) {
                return Err(RigConfigError::StartPose {
                    joint,
                    value,
                    lo,
                    hi,
                });
            }
        }
        Ok(kinematics)
    }
}

#[cfg(test)]
#[allow(clippy::unwrap_used, clippy::expect_used)]
mod tests {
    use super::*;

    #[test]
    fn the_default_rig_builds_from_the_built_in_urdf() {
        let k = RigConfig::default().kinematics().unwrap();
        assert_eq!(k.joint_limits().len(), ARM_DOF);
    }

    #[test]
    fn a_start_pose_outside_the_joint_limits_is_refused_naming_the_joint() {
        let mut c = RigConfig::default();
        c.start_pose_rad[2] = 1.0;
        let err = c.kinematics().unwrap_err().to_string();
        assert!(err.contains("start_pose_rad[2] = 1"), "{err}");
        c.start_pose_rad[2] = f64::NAN;
        assert!(c.kinematics().is_err());
    }

    #[test]
    fn unknown_fields_are_refused() {
        let err = serde_json::from_str::<RigConfig>(r#"{"start_pose": [0, 0, 0, 0, 0, 0]}"#)
            .unwrap_err()
            .to_string();
        assert!(err.contains("start_pose"), "{err}");
        let partial: RigConfig = serde_json::from_str(r#"{"urdf": "my.urdf"}"#).unwrap();
        assert_eq!(
            partial.start_pose_rad, READY_POSE_RAD,
            "missing fields default"
        );
    }
}
