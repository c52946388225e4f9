//! Forward and inverse kinematics of a 6-revolute-joint arm (the AgileX Piper), built from the URDF
//! description.
//!
//! The controller, the scripted expert and the simulator all need the same FK/IK; building it from the
//! [`RobotDescription`] keeps one source of truth for the geometry. [`dh_flange_pose`] implements the
//! vendor SDK's modified-DH table independently, so tests can check the URDF against the SDK.

use std::f64::consts::FRAC_PI_2;

use nalgebra::{Isometry3, Matrix6, Translation3, Unit, UnitQuaternion, Vector3, Vector6};

use crate::description::{DescriptionError, JointDesc, JointKind, RobotDescription};

/// The Piper's arm joints, base to flange.
pub const PIPER_ARM_JOINTS: [&str; 6] =
    ["joint1", "joint2", "joint3", "joint4", "joint5", "joint6"];

/// Why an arm could not be built or IK could not run.
#[derive(Debug, thiserror::Error)]
pub enum KinematicsError {
    /// The description lacks a joint or link, or the links are not connected.
    #[error(transparent)]
    Description(#[from] DescriptionError),
    /// The chain does not have exactly [`ArmKinematics::DOF`] revolute joints.
    #[error(
        "{file}: chain {base} -> {tip} has {found} revolute joints, an arm needs {}",
        ArmKinematics::DOF
    )]
    WrongDof {
        /// The description's source file.
        file: String,
        /// Base link of the chain.
        base: String,
        /// Tip link of the chain.
        tip: String,
        /// Revolute joints found.
        found: usize,
    },
    /// A prismatic joint on the arm chain.
    #[error(
        "{file}: joint `{joint}` on chain {base} -> {tip} is prismatic; arm chains take revolute and fixed joints"
    )]
    PrismaticOnChain {
        /// The description's source file.
        file: String,
        /// The prismatic joint.
        joint: String,
        /// Base link of the chain.
        base: String,
        /// Tip link of the chain.
        tip: String,
    },
    /// An IK input (target or seed) contains NaN or infinity.
    #[error("IK {what} is not finite")]
    NonFinite {
        /// Which input.
        what: &'static str,
    },
    /// An IK configuration value is out of range.
    #[error("IK config {field} = {value} must be finite and > 0")]
    InvalidConfig {
        /// The field name.
        field: &'static str,
        /// Its value.
        value: f64,
    },
}

/// Damped-least-squares IK settings.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct IkConfig {
    /// Damping λ of `Jᵀ(JJᵀ + λ²I)⁻¹e`, in the units of the weighted error (m); used in full while the
    /// weighted error is larger than it, and shrunk to the error below that. Default 0.02.
    pub damping: f64,
    /// Iteration cap. Default 100.
    pub max_iterations: usize,
    /// Converged when the tip position error is at most this, m. Default 1e-4.
    pub position_tolerance_m: f64,
    /// Converged when the tip rotation error is at most this, rad. Default 1e-3.
    pub rotation_tolerance_rad: f64,
    /// Largest change of any joint in one iteration, rad. Default 0.2.
    pub max_step_rad: f64,
    /// Weight of the rotation error against the position error, m per rad. Default 0.1.
    pub rotation_weight_m: f64,
}

impl Default for IkConfig {
    fn default() -> Self {
        Self {
            damping: 0.02,
            max_iterations: 100,
            position_tolerance_m: 1e-4,
            rotation_tolerance_rad: 1e-3,
            max_step_rad: 0.2,
            rotation_weight_m: 0.1,
        }
    }
}

impl IkConfig {
    fn validate(&self) -> Result<(), KinematicsError> {
        let fields = [
            ("damping", self.damping),
            ("position_tolerance_m", self.position_tolerance_m),
            ("rotation_tolerance_rad", self.rotation_tolerance_rad),
            ("max_step_rad", self.max_step_rad),
            ("rotation_weight_m", self.rotation_weight_m),
        ];
        match fields.iter().find(|(_, v)| !(v.is_finite() && *v > 0.0)) {
            Some(&(field, value)) => Err(KinematicsError::InvalidConfig { field, value }),
            None => Ok(()),
        }
    }
}

/// The result of [`ArmKinematics::ik`]: the best joint vector found, converged or not.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct IkSolution {
    /// Joint positions, rad, inside the joint limits.
    pub q: [f64; 6],
    /// Distance from the tip to the target position, m.
    pub position_error_m: f64,
    /// Angle between the tip and target orientations, rad.
    pub rotation_error_rad: f64,
    /// Iterations run (steps taken) until `q` was found.
    pub iterations: usize,
    /// Whether both errors are within the configured tolerances.
    pub converged: bool,
}

/// One revolute joint of the arm.
#[derive(Debug, Clone)]
struct ArmJoint {
    /// Joint frame in the previous joint's child frame (or the base), fixed joints folded in.
    origin: Isometry3<f64>,
    /// Rotation axis in the joint frame.
    axis: Unit<Vector3<f64>>,
    /// Limits, rad.
    lower: f64,
    upper: f64,
}

/// Kinematics of a chain of exactly six revolute joints (plus fixed ones) from a base link to a tip link.
#[derive(Debug, Clone)]
pub struct ArmKinematics {
    joints: [ArmJoint; 6],
    /// Tip frame in the last joint's child frame.
    tip: Isometry3<f64>,
}

impl ArmKinematics {
    /// Number of arm joints.
    pub const DOF: usize = 6;

    /// Builds the chain `base_link` → `tip_link`; it must hold exactly six revolute joints and otherwise
    /// only fixed ones.
    pub fn from_description(
        d: &RobotDescription,
        base_link: &str,
        tip_link: &str,
    ) -> Result<Self, KinematicsError> {
        let mut joints = Vec::with_capacity(Self::DOF);
        let mut pending = Isometry3::identity();
        for joint in d.chain(base_link, tip_link)? {
            match joint.kind {
                JointKind::Fixed => pending *= joint.origin,
                JointKind::Revolute => {
                    joints.push(ArmJoint::new(pending * joint.origin, joint));
                    pending = Isometry3::identity();
                }
                JointKind::Prismatic => {
                    return Err(KinematicsError::PrismaticOnChain {
                        file: d.source.clone(),
                        joint: joint.name.clone(),
                        base: base_link.to_owned(),
                        tip: tip_link.to_owned(),
                    });
                }
            }
        }
        let joints = <[ArmJoint; 6]>::try_from(joints).map_err(|j| KinematicsError::WrongDof {
            file: d.source.clone(),
            base: base_link.to_owned(),
            tip: tip_link.to_owned(),
            found: j.len(),
        })?;
        Ok(Self {
            joints,
            tip: pending,
        })
    }

    /// The Piper arm, `base_link` → `tcp`, after checking that `joint1`..`joint6` exist.
    pub fn piper(d: &RobotDescription) -> Result<Self, KinematicsError> {
        for name in PIPER_ARM_JOINTS {
            d.joint(name)?;
        }
        Self::from_description(d, "base_link", "tcp")
    }

    /// Tip pose in the base frame.
    pub fn fk(&self, q: &[f64; 6]) -> Isometry3<f64> {
        self.fk_frames(q)[5] * self.tip
    }

    /// Pose of each joint's child link frame (link1..link6 on the Piper) in the base frame.
    pub fn fk_frames(&self, q: &[f64; 6]) -> [Isometry3<f64>; 6] {
        let mut pose = Isometry3::identity();
        std::array::from_fn(|i| {
            pose *= self.joints[i].transform(q[i]);
            pose
        })
    }

    /// `(lower, upper)` limits of each joint, rad.
    pub fn joint_limits(&self) -> [(f64, f64); 6] {
        std::array::from_fn(|i| (self.joints[i].lower, self.joints[i].upper))
    }

    /// Geometric Jacobian at the tip, in the base frame: rows 0..3 linear velocity (m/s per rad/s),
    /// rows 3..6 angular velocity.
    pub fn jacobian(&self, q: &[f64; 6]) -> Matrix6<f64> {
        let frames = self.fk_frames(q);
        let tip = (frames[5] * self.tip).translation.vector;
        let mut jacobian = Matrix6::zeros();
        for (i, (frame, joint)) in frames.iter().zip(&self.joints).enumerate() {
            let z = frame.rotation * joint.axis.into_inner();
            let v = z.cross(&(tip - frame.translation.vector));
            jacobian.fixed_view_mut::<3, 1>(0, i).copy_from(&v);
            jacobian.fixed_view_mut::<3, 1>(3, i).copy_from(&z);
        }
        jacobian
    }

    /// Damped-least-squares IK from `seed` (clamped into the limits first).
    ///
    /// Each iteration takes `Δq = Jᵀ(JJᵀ + λ²I)⁻¹e` on the rotation-weighted error, with
    /// `λ = min(cfg.damping, |e|)` so that it converges quickly near singularities; joints at a limit that
    /// the step would push further out are left out of that solve. The step is capped at `max_step_rad`
    /// and `q` clamped into the limits. A step that does not reduce the error is rejected and λ doubled
    /// for the next try; an accepted step halves that extra factor again.
    ///
    /// Not converging is not an error: the best joint vector found comes back with `converged: false`.
    /// Errors only for a non-finite target or seed, or an invalid `cfg`.
    pub fn ik(
        &self,
        target: &Isometry3<f64>,
        seed: &[f64; 6],
        cfg: &IkConfig,
    ) -> Result<IkSolution, KinematicsError> {
        check_finite(target, seed)?;
        cfg.validate()?;
        let mut best = self.evaluate(&self.clamp(*seed), target, cfg, 0);
        let mut damping_scale = 1.0;
        for iteration in 1..=cfg.max_iterations {
            if best.converged {
                break;
            }
            let Some(step) = self.dls_step(&best.q, target, cfg, damping_scale) else {
                break;
            };
            let q = self.clamp(std::array::from_fn(|i| best.q[i] + step[i]));
            let candidate = self.evaluate(&q, target, cfg, iteration);
            if weighted_error(&candidate, cfg) < weighted_error(&best, cfg) {
                best = candidate;
                damping_scale = (damping_scale / 2.0).max(1.0);
            } else {
                damping_scale = (damping_scale * 2.0).min(MAX_DAMPING_SCALE);
            }
        }
        Ok(best)
    }

    fn clamp(&self, q: [f64; 6]) -> [f64; 6] {
        std::array::from_fn(|i| q[i].clamp(self.joints[i].lower, self.joints[i].upper))
    }

    /// Tip error `[position (m); rotation weight × rotation vector (m)]`, base frame.
    fn weighted_error(&self, q: &[f64; 6], target: &Isometry3<f64>, weight: f64) -> Vector6<f64> {
        let pose = self.fk(q);
        let dp = target.translation.vector - pose.translation.vector;
        let dr = (target.rotation * pose.rotation.inverse()).scaled_axis() * weight;
        Vector6::new(dp.x, dp.y, dp.z, dr.x, dr.y, dr.z)
    }

    fn evaluate(
        &self,
        q: &[f64; 6],
        target: &Isometry3<f64>,
        cfg: &IkConfig,
        iterations: usize,
    ) -> IkSolution {
        let e = self.weighted_error(q, target, 1.0);
        let position_error_m = e.fixed_rows::<3>(0).norm();
        let rotation_error_rad = e.fixed_rows::<3>(3).norm();
        IkSolution {
            q: *q,
            position_error_m,
            rotation_error_rad,
            iterations,
            converged: position_error_m <= cfg.position_tolerance_m
                && rotation_error_rad <= cfg.rotation_tolerance_rad,
        }
    }

    /// `Jᵀ(JJᵀ + λ²I)⁻¹e` on the weighted system, scaled so no joint moves more than `max_step_rad`.
    ///
    /// `λ = damping_scale · min(cfg.damping, |e|)`: full damping far from the target, shrinking with the
    /// error so that convergence near singularities stays fast (Levenberg–Marquardt style), and raised by
    /// the caller after a rejected step. Joints at a limit that the step pushes outward are left out.
    /// `None` if the damped system cannot be solved.
    fn dls_step(
        &self,
        q: &[f64; 6],
        target: &Isometry3<f64>,
        cfg: &IkConfig,
        damping_scale: f64,
    ) -> Option<Vector6<f64>> {
        let w = cfg.rotation_weight_m;
        let weights = Matrix6::from_diagonal(&Vector6::new(1.0, 1.0, 1.0, w, w, w));
        let mut jacobian = weights * self.jacobian(q);
        let error = self.weighted_error(q, target, w);
        let damping = damping_scale * cfg.damping.min(error.norm());
        let mut step = damped_solve(&jacobian, &error, damping)?;
        if self.drop_blocked_joints(q, &step, &mut jacobian) {
            step = damped_solve(&jacobian, &error, damping)?;
        }
        Some(step * (cfg.max_step_rad / step.amax()).min(1.0))
    }

    /// Zeroes the Jacobian columns of joints at a limit that `step` pushes further out; true if any.
    fn drop_blocked_joints(
        &self,
        q: &[f64; 6],
        step: &Vector6<f64>,
        jacobian: &mut Matrix6<f64>,
    ) -> bool {
        let mut blocked = false;
        for (i, joint) in self.joints.iter().enumerate() {
            if (q[i] <= joint.lower && step[i] < 0.0) || (q[i] >= joint.upper && step[i] > 0.0) {
                jacobian.column_mut(i).fill(0.0);
                blocked = true;
            }
        }
        blocked
    }
}

impl ArmJoint {
    fn new(origin: Isometry3<f64>, joint: &JointDesc) -> Self {
        Self {
            origin,
            axis: joint.axis,
            lower: joint.lower,
            upper: joint.upper,
        }
    }

    fn transform(&self, q: f64) -> Isometry3<f64> {
        self.origin * UnitQuaternion::from_axis_angle(&self.axis, q)
    }
}

fn check_finite(target: &Isometry3<f64>, seed: &[f64; 6]) -> Result<(), KinematicsError> {
    let pose = target
        .translation
        .vector
        .iter()
        .chain(target.rotation.coords.iter());
    if !pose.into_iter().all(|v| v.is_finite()) {
        return Err(KinematicsError::NonFinite { what: "target" });
    }
    if !seed.iter().all(|v| v.is_finite()) {
        return Err(KinematicsError::NonFinite { what: "seed" });
    }
    Ok(())
}

/// `Jᵀ(JJᵀ + λ²I)⁻¹e`; `None` if the damped matrix is not positive definite (non-finite numbers).
fn damped_solve(
    jacobian: &Matrix6<f64>,
    error: &Vector6<f64>,
    damping: f64,
) -> Option<Vector6<f64>> {
    let damped = jacobian * jacobian.transpose() + Matrix6::identity() * damping.powi(2);
    Some(jacobian.transpose() * damped.cholesky()?.solve(error))
}

/// Largest factor by which [`ArmKinematics::ik`] raises the damping after rejected steps.
const MAX_DAMPING_SCALE: f64 = 1e6;

/// The IK objective: `|Δp|² + (w·|Δθ|)²`, m².
fn weighted_error(s: &IkSolution, cfg: &IkConfig) -> f64 {
    s.position_error_m.powi(2) + (cfg.rotation_weight_m * s.rotation_error_rad).powi(2)
}

/// SDK modified-DH rows `(α_{i−1} rad, a_{i−1} mm, d_i mm, θoff_i deg)`, `dh_is_offset = 1`
/// (`piper_sdk/kinematics/piper_fk.py`, docs/piper.md §3.2).
const PIPER_DH: [(f64, f64, f64, f64); 6] = [
    (0.0, 0.0, 123.0, 0.0),
    (-FRAC_PI_2, 0.0, 0.0, -172.22),
    (0.0, 285.03, 0.0, -102.78),
    (FRAC_PI_2, -21.98, 250.75, 0.0),
    (-FRAC_PI_2, 0.0, 0.0, 0.0),
    (FRAC_PI_2, 0.0, 91.0, 0.0),
];

/// Flange (link6) pose in the base frame from the SDK's modified-DH table (`dh_is_offset = 1`), metres.
///
/// `T_i = RotX(α_{i−1})·TransX(a_{i−1})·RotZ(q_i + θoff_i)·TransZ(d_i)`. An independent model of the same
/// arm, for cross-checking the URDF.
pub fn dh_flange_pose(q: &[f64; 6]) -> Isometry3<f64> {
    PIPER_DH.iter().zip(q).fold(
        Isometry3::identity(),
        |pose, (&(alpha, a_mm, d_mm, offset_deg), &qi)| {
            pose * Isometry3::rotation(Vector3::x() * alpha)
                * Translation3::new(a_mm / 1000.0, 0.0, 0.0)
                * UnitQuaternion::from_axis_angle(&Vector3::z_axis(), qi + offset_deg.to_radians())
                * Translation3::new(0.0, 0.0, d_mm / 1000.0)
        },
    )
}
