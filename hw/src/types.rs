//! The values that cross the sim/real boundary: observations, actions, what was applied, and who was in
//! control. Every `Robot` speaks exactly these types, so a policy never learns which backend it drives.

use nalgebra::{Isometry3, Quaternion, Translation3, UnitQuaternion, Vector3};
use serde::{Deserialize, Serialize};

/// Number of arm joints (the Piper has six revolute joints).
pub const ARM_DOF: usize = 6;
/// Dimension of one control-step action: Δposition (3), Δrotation (3, axis-angle), gripper opening (1).
pub const ACTION_DIM: usize = 7;
/// Dimension of the fingertip wrench: `[L fx fy fz τx τy τz, R fx fy fz τx τy τz]`.
pub const WRENCH_DIM: usize = 12;
/// Taxel rows on one tactile pad.
pub const TAXEL_ROWS: usize = 6;
/// Taxel columns on one tactile pad.
pub const TAXEL_COLS: usize = 8;
/// Taxels on one pad.
pub const TAXELS_PER_PAD: usize = TAXEL_ROWS * TAXEL_COLS;

/// A rigid pose in the robot base frame: position in metres and a unit quaternion `[x, y, z, w]`.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct Pose {
    /// Position, m.
    pub position_m: [f64; 3],
    /// Orientation as a unit quaternion `[x, y, z, w]`.
    pub quaternion_xyzw: [f64; 4],
}

impl Pose {
    /// The identity pose.
    pub const IDENTITY: Pose = Pose {
        position_m: [0.0; 3],
        quaternion_xyzw: [0.0, 0.0, 0.0, 1.0],
    };

    /// Converts from a nalgebra isometry.
    pub fn from_isometry(iso: &Isometry3<f64>) -> Self {
        let t = iso.translation.vector;
        let q = iso.rotation.into_inner();
        Pose {
            position_m: [t.x, t.y, t.z],
            quaternion_xyzw: [q.i, q.j, q.k, q.w],
        }
    }

    /// Converts to a nalgebra isometry (the quaternion is renormalised).
    pub fn to_isometry(&self) -> Isometry3<f64> {
        let [x, y, z, w] = self.quaternion_xyzw;
        let [px, py, pz] = self.position_m;
        Isometry3::from_parts(
            Translation3::new(px, py, pz),
            UnitQuaternion::from_quaternion(Quaternion::new(w, x, y, z)),
        )
    }

    /// Position as a vector, m.
    pub fn position(&self) -> Vector3<f64> {
        Vector3::from(self.position_m)
    }
}

/// One control-step action (docs/design.md §3.2): end-effector deltas in the base frame plus an absolute gripper
/// opening target. The host turns it into joint targets through IK, for the sim and the rig alike.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct Action {
    /// End-effector position delta, m, base frame.
    pub delta_position_m: [f64; 3],
    /// End-effector rotation delta as an axis-angle vector, rad, base frame (applied on the left).
    pub delta_rotation_rad: [f64; 3],
    /// Gripper opening target (distance between the pads), m, absolute.
    pub gripper_m: f64,
}

impl Action {
    /// An action that holds the current target and sets the gripper opening.
    pub fn hold(gripper_m: f64) -> Self {
        Action {
            delta_position_m: [0.0; 3],
            delta_rotation_rad: [0.0; 3],
            gripper_m,
        }
    }

    /// The 7-D vector `[dx, dy, dz, rx, ry, rz, gripper]`.
    pub fn to_array(&self) -> [f64; ACTION_DIM] {
        let [dx, dy, dz] = self.delta_position_m;
        let [rx, ry, rz] = self.delta_rotation_rad;
        [dx, dy, dz, rx, ry, rz, self.gripper_m]
    }

    /// Builds an action from the 7-D vector `[dx, dy, dz, rx, ry, rz, gripper]`.
    pub fn from_array(a: [f64; ACTION_DIM]) -> Self {
        Action {
            delta_position_m: [a[0], a[1], a[2]],
            delta_rotation_rad: [a[3], a[4], a[5]],
            gripper_m: a[6],
        }
    }

    /// True when every component is finite.
    pub fn is_finite(&self) -> bool {
        self.to_array().iter().all(|v| v.is_finite())
    }
}

/// Who produced an executed step: the learned/reference policy or a human operator.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum ControlSource {
    /// The policy (reference or refiner) chose the action.
    Policy,
    /// A human operator (or the simulated operator) chose the action.
    Human,
}

/// One tactile sample for both pads (filled by backends that have pads).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct TactileFrame {
    /// Sample time, s, on the robot clock (the latest sample at or before the query).
    pub stamp_s: f64,
    /// Fingertip wrench `[L fx fy fz τx τy τz, R ...]` in each pad's frame, N and N·m.
    pub wrench: [f64; WRENCH_DIM],
    /// Per-taxel 3-D force, left pad then right pad, row-major, N: `2 × 48` entries.
    pub taxels_n: Vec<[f64; 3]>,
}

/// What a backend reports at one control step.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Observation {
    /// Query time on the robot clock, s.
    pub t_s: f64,
    /// Time of the joint-state sample, s (latest at or before `t_s`).
    pub joint_stamp_s: f64,
    /// Measured joint positions, rad.
    pub q_rad: [f64; ARM_DOF],
    /// Measured joint velocities, rad/s.
    pub qd_rad_s: [f64; ARM_DOF],
    /// Measured gripper opening (distance between the pads), m.
    pub gripper_m: f64,
    /// End-effector (TCP) pose from forward kinematics of the measured joints, base frame.
    pub ee_pose: Pose,
    /// The TCP target the Cartesian commander holds (where the last action put it, after limits),
    /// base frame. It differs from `ee_pose` by the servo's tracking lag and by how far contact
    /// holds the arm off its target; a chunk relative to the measured pose is anchored on it
    /// (docs/design.md §6.1.1).
    pub ee_target: Pose,
    /// Tactile sample, when the backend has pads (None until a sensor is attached).
    pub tactile: Option<TactileFrame>,
}

/// A limit that changed a command before it reached the hardware.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum LimitEvent {
    /// The Cartesian translation step was longer than allowed and was shortened.
    TranslationStep,
    /// The Cartesian rotation step was larger than allowed and was shortened.
    RotationStep,
    /// The TCP target left the workspace box and was projected back.
    Workspace,
    /// A joint target was outside the joint limits and was clamped.
    JointLimit,
    /// A joint target moved more than the per-step limit and was clamped.
    JointStep,
    /// IK did not converge; the best joint vector found was used.
    IkNotConverged,
}

/// What a backend actually applied for one `write`, after the shared safety limits.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Applied {
    /// Joint position targets sent to the arm, rad.
    pub q_target_rad: [f64; ARM_DOF],
    /// Gripper opening target sent, m.
    pub gripper_target_m: f64,
    /// TCP pose the joint targets realise (FK of `q_target_rad`), base frame.
    pub ee_target: Pose,
    /// Limits that changed the command, in the order they acted.
    pub limits: Vec<LimitEvent>,
}

impl Applied {
    /// True when no limit changed the command.
    pub fn unmodified(&self) -> bool {
        self.limits.is_empty()
    }
}
