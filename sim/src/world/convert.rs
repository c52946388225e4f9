//! Conversions between the host's f64 nalgebra math (hw, kinematics) and rapier's f32 glam math.

use nalgebra::{Isometry3, Quaternion, Translation3, UnitQuaternion};
use rapier3d::math::{Pose, Rotation, Vector};

/// nalgebra isometry (f64) → rapier pose (f32).
pub fn to_pose(iso: &Isometry3<f64>) -> Pose {
    let t = iso.translation.vector;
    let q = iso.rotation.into_inner();
    Pose::from_parts(
        Vector::new(t.x as f32, t.y as f32, t.z as f32),
        Rotation::from_xyzw(q.i as f32, q.j as f32, q.k as f32, q.w as f32).normalize(),
    )
}

/// rapier pose (f32) → nalgebra isometry (f64).
pub fn to_isometry(p: &Pose) -> Isometry3<f64> {
    let t = p.translation;
    let r = p.rotation;
    Isometry3::from_parts(
        Translation3::new(t.x as f64, t.y as f64, t.z as f64),
        UnitQuaternion::from_quaternion(Quaternion::new(
            r.w as f64, r.x as f64, r.y as f64, r.z as f64,
        )),
    )
}

/// A rapier vector from f64 components.
pub fn vec3(x: f64, y: f64, z: f64) -> Vector {
    Vector::new(x as f32, y as f32, z as f32)
}

/// The rotation taking +x onto `axis` (for joint frames, whose free axis is local x).
pub fn x_to_axis(axis: &nalgebra::Unit<nalgebra::Vector3<f64>>) -> UnitQuaternion<f64> {
    UnitQuaternion::rotation_between(&nalgebra::Vector3::x(), axis).unwrap_or_else(|| {
        // axis = −x: any half-turn about an axis orthogonal to x.
        UnitQuaternion::from_axis_angle(&nalgebra::Vector3::z_axis(), std::f64::consts::PI)
    })
}
