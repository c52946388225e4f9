//! The two forms of a chunk's actions ([`ChunkTargets`](super::config::ChunkTargets)) and the
//! conversions between them (docs/design.md §6.1.1).
//!
//! The robot takes increments of the commander's TCP target: `p ← p + Δp`, `R ← exp(Δr)·R`,
//! base frame. A state-relative chunk holds, for every step `k`, the commanded target after it
//! relative to the TCP pose *measured* at the query: `p_k − p_meas`, `log(R_k · R_meas⁻¹)`, and
//! the gripper command as it is. Turning such a chunk into increments anchors it: the first
//! increment moves the commander's target from where it is to the first target, placed on the
//! measured pose, so neither servo lag nor the model's own error carries over from one query to
//! the next. A commander held off its target by contact keeps that offset only if the chunk asks
//! for it, which the demonstrations teach.

use nalgebra::{Translation3, UnitQuaternion, Vector3};
use torl_hw::types::{ACTION_DIM, Pose};

/// One step of a chunk `[x, y, z, rx, ry, rz, gripper]`.
pub type Step = [f64; ACTION_DIM];

fn parts(p: &Pose) -> (Vector3<f64>, UnitQuaternion<f64>) {
    let iso = p.to_isometry();
    (iso.translation.vector, iso.rotation)
}

/// The state-relative form of `increments` executed from the commander's target `commanded`,
/// relative to the `measured` TCP pose (both base frame).
pub fn relative_from_increments(
    increments: &[Step],
    measured: &Pose,
    commanded: &Pose,
) -> Vec<Step> {
    let (pm, rm) = parts(measured);
    let (mut p, mut r) = parts(commanded);
    increments
        .iter()
        .map(|a| {
            p += Vector3::new(a[0], a[1], a[2]);
            r = UnitQuaternion::from_scaled_axis(Vector3::new(a[3], a[4], a[5])) * r;
            let dp = p - pm;
            let dr = (r * rm.inverse()).scaled_axis();
            [dp.x, dp.y, dp.z, dr.x, dr.y, dr.z, a[6]]
        })
        .collect()
}

/// The increments that take the commander from `commanded` through the state-relative `targets`
/// placed on the `measured` TCP pose (both base frame).
pub fn increments_from_relative(targets: &[Step], measured: &Pose, commanded: &Pose) -> Vec<Step> {
    let (pm, rm) = parts(measured);
    let (mut p, mut r) = parts(commanded);
    targets
        .iter()
        .map(|t| {
            let goal_p = pm + Vector3::new(t[0], t[1], t[2]);
            let goal_r = UnitQuaternion::from_scaled_axis(Vector3::new(t[3], t[4], t[5])) * rm;
            let dp = goal_p - p;
            let dr = (goal_r * r.inverse()).scaled_axis();
            (p, r) = (goal_p, goal_r);
            [dp.x, dp.y, dp.z, dr.x, dr.y, dr.z, t[6]]
        })
        .collect()
}

/// Where the commander's target ends after `increments` from `commanded`: position (m) and
/// rotation, base frame.
pub fn endpoint(increments: &[Step], commanded: &Pose) -> (Vector3<f64>, UnitQuaternion<f64>) {
    let (mut p, mut r) = parts(commanded);
    for a in increments {
        p += Vector3::new(a[0], a[1], a[2]);
        r = UnitQuaternion::from_scaled_axis(Vector3::new(a[3], a[4], a[5])) * r;
    }
    (p, r)
}

/// A pose from a position and a rotation.
pub fn pose(p: Vector3<f64>, r: UnitQuaternion<f64>) -> Pose {
    Pose::from_isometry(&nalgebra::Isometry3::from_parts(Translation3::from(p), r))
}

#[cfg(test)]
mod tests {
    use super::*;

    fn at(p: [f64; 3], yaw: f64) -> Pose {
        pose(
            Vector3::from(p),
            UnitQuaternion::from_euler_angles(std::f64::consts::PI, 0.0, yaw),
        )
    }

    fn steps() -> Vec<Step> {
        (0..12)
            .map(|k| {
                let k = k as f64;
                [
                    0.004,
                    -0.002 * k,
                    0.001,
                    0.0,
                    0.0,
                    0.01 * (k - 5.0),
                    0.03 + 0.001 * k,
                ]
            })
            .collect()
    }

    #[test]
    fn increments_survive_the_round_trip_through_the_relative_form() {
        let (measured, commanded) = (
            at([0.30, -0.10, 0.20], 0.4),
            at([0.302, -0.099, 0.196], 0.43),
        );
        let a = steps();
        let back = increments_from_relative(
            &relative_from_increments(&a, &measured, &commanded),
            &measured,
            &commanded,
        );
        for (x, y) in a.iter().zip(&back) {
            for (u, v) in x.iter().zip(y) {
                assert!((u - v).abs() < 1e-12, "{x:?} vs {y:?}");
            }
        }
    }

    #[test]
    fn a_relative_chunk_lands_on_the_measured_pose_wherever_the_commander_was() {
        let measured = at([0.30, -0.10, 0.20], 0.4);
        let hold: Vec<Step> = vec![[0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.02]; 3];
        // "Stay where you are measured": the commander 6 mm off is brought back.
        let commanded = at([0.306, -0.10, 0.20], 0.4);
        let inc = increments_from_relative(&hold, &measured, &commanded);
        assert!((inc[0][0] + 0.006).abs() < 1e-12, "{:?}", inc[0]);
        assert!(
            inc[1..]
                .iter()
                .all(|a| a[..6].iter().all(|v| v.abs() < 1e-12))
        );
        let (p, _) = endpoint(&inc, &commanded);
        assert!((p - Vector3::new(0.30, -0.10, 0.20)).norm() < 1e-12);
    }
}
