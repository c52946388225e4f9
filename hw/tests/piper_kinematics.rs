//! Piper kinematics from the URDF: agreement with the SDK's DH model, the Jacobian, and IK.

use nalgebra::{Isometry3, Translation3, UnitQuaternion, Vector3, Vector6};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use torl_hw::description::{RobotDescription, piper_urdf_path};
use torl_hw::kinematics::{ArmKinematics, IkConfig, KinematicsError, dh_flange_pose};

type TestResult = Result<(), Box<dyn std::error::Error>>;

fn piper() -> Result<ArmKinematics, Box<dyn std::error::Error>> {
    let d = RobotDescription::from_urdf_file(&piper_urdf_path())?;
    Ok(ArmKinematics::piper(&d)?)
}

fn random_q(rng: &mut ChaCha8Rng, arm: &ArmKinematics) -> [f64; 6] {
    let limits = arm.joint_limits();
    std::array::from_fn(|i| rng.random_range(limits[i].0..=limits[i].1))
}

/// Angle of `a⁻¹ b`, rad.
fn angle_between(a: &Isometry3<f64>, b: &Isometry3<f64>) -> f64 {
    a.rotation.angle_to(&b.rotation)
}

#[test]
fn urdf_fk_matches_sdk_dh_table() -> TestResult {
    let arm = piper()?;
    let mut rng = ChaCha8Rng::seed_from_u64(0x5eed_0001);
    let (mut max_position_m, mut max_angle_rad) = (0.0_f64, 0.0_f64);
    for _ in 0..200 {
        let q = random_q(&mut rng, &arm);
        let (urdf, dh) = (arm.fk_frames(&q)[5], dh_flange_pose(&q));
        max_position_m =
            max_position_m.max((urdf.translation.vector - dh.translation.vector).norm());
        max_angle_rad = max_angle_rad.max(angle_between(&urdf, &dh));
    }
    println!(
        "URDF link6 vs SDK DH over 200 random q: max position error {:.4} mm, max rotation error {:.4} deg",
        max_position_m * 1e3,
        max_angle_rad.to_degrees()
    );
    assert!(max_position_m < 0.5e-3, "position error {max_position_m} m");
    assert!(
        max_angle_rad < 0.1_f64.to_radians(),
        "rotation error {max_angle_rad} rad"
    );
    Ok(())
}

#[test]
fn zero_pose_flange_is_the_sdk_init_pose() -> TestResult {
    let flange = piper()?.fk_frames(&[0.0; 6])[5];
    let expected = Vector3::new(0.05614, 0.0, 0.2132);
    let error = (flange.translation.vector - expected).norm();
    assert!(
        error < 0.2e-3,
        "zero-pose flange at {}",
        flange.translation.vector
    );
    let pitch = flange.rotation.euler_angles().1;
    assert!(
        (pitch - 85_f64.to_radians()).abs() < 0.2_f64.to_radians(),
        "flange pitch {pitch} rad"
    );
    Ok(())
}

#[test]
fn sdk_dh_zero_pose_is_the_sdk_init_pose() {
    let flange = dh_flange_pose(&[0.0; 6]);
    let expected = Vector3::new(0.056128, 0.0, 0.213266);
    let error = (flange.translation.vector - expected).norm();
    assert!(
        error < 1e-5,
        "DH zero-pose flange at {}",
        flange.translation.vector
    );
    let (roll, pitch, yaw) = flange.rotation.euler_angles();
    let expected_pitch = 85_f64.to_radians();
    assert!(roll.abs() < 1e-9 && yaw.abs() < 1e-9 && (pitch - expected_pitch).abs() < 1e-3);
}

#[test]
fn ik_converges_near_the_wrist_singularity() -> TestResult {
    let arm = piper()?;
    // q5 = 0.11 rad: joints 4 and 6 nearly aligned; a fixed λ = 0.02 used to stall here.
    let q = [1.5205, 0.5844, -1.1337, 0.6383, 0.1146, 1.7648];
    let seed = [1.5610, 0.4228, -1.1173, 0.4881, 0.0127, 1.9622];
    let solution = arm.ik(&arm.fk(&q), &seed, &IkConfig::default())?;
    assert!(solution.converged, "{solution:?}");
    Ok(())
}

#[test]
fn tcp_is_0_1708_m_along_the_flange_z_axis() -> TestResult {
    let arm = piper()?;
    let q = [0.3, 1.2, -1.0, 0.4, -0.5, 0.7];
    let flange = arm.fk_frames(&q)[5];
    let expected = flange * Translation3::new(0.0, 0.0, 0.1708);
    let tcp = arm.fk(&q);
    assert!((tcp.translation.vector - expected.translation.vector).norm() < 1e-9);
    assert!(angle_between(&tcp, &flange) < 1e-9);
    Ok(())
}

/// Tip twist `[v; ω]` from central differences of FK along joint `i`.
fn numeric_column(arm: &ArmKinematics, q: &[f64; 6], i: usize, h: f64) -> Vector6<f64> {
    let shifted = |delta: f64| {
        let mut q = *q;
        q[i] += delta;
        arm.fk(&q)
    };
    let (plus, minus) = (shifted(h), shifted(-h));
    let v = (plus.translation.vector - minus.translation.vector) / (2.0 * h);
    let w = (plus.rotation * minus.rotation.inverse()).scaled_axis() / (2.0 * h);
    Vector6::new(v.x, v.y, v.z, w.x, w.y, w.z)
}

#[test]
fn jacobian_matches_finite_differences() -> TestResult {
    let arm = piper()?;
    let mut rng = ChaCha8Rng::seed_from_u64(0x5eed_0002);
    for _ in 0..50 {
        let q = random_q(&mut rng, &arm);
        let jacobian = arm.jacobian(&q);
        for i in 0..ArmKinematics::DOF {
            let numeric = numeric_column(&arm, &q, i, 1e-6);
            let error = (jacobian.column(i) - numeric).norm();
            assert!(
                error < 1e-6,
                "column {i} at {q:?}: {} vs {numeric}",
                jacobian.column(i)
            );
        }
    }
    Ok(())
}

#[test]
fn ik_round_trip_converges_from_perturbed_seeds() -> TestResult {
    let arm = piper()?;
    let cfg = IkConfig::default();
    let mut rng = ChaCha8Rng::seed_from_u64(0x5eed_0003);
    let mut max_iterations = 0;
    for _ in 0..200 {
        let q = random_q(&mut rng, &arm);
        let target = arm.fk(&q);
        let seed: [f64; 6] = std::array::from_fn(|i| q[i] + rng.random_range(-0.2..=0.2));
        let solution = arm.ik(&target, &seed, &cfg)?;
        assert!(
            solution.converged,
            "no convergence for q {q:?} seed {seed:?}: {solution:?}"
        );
        let reached = arm.fk(&solution.q);
        let position = (reached.translation.vector - target.translation.vector).norm();
        assert!(position <= 1e-4, "position error {position} m for q {q:?}");
        assert!(
            angle_between(&reached, &target) <= 1e-3,
            "rotation error for q {q:?}"
        );
        max_iterations = max_iterations.max(solution.iterations);
    }
    println!("IK round trip: at most {max_iterations} iterations");
    Ok(())
}

#[test]
fn ik_returns_best_effort_inside_limits_for_unreachable_targets() -> TestResult {
    let arm = piper()?;
    let target =
        Isometry3::from_parts(Translation3::new(2.0, 0.0, 0.3), UnitQuaternion::identity());
    let solution = arm.ik(
        &target,
        &[0.0, 1.0, -1.0, 0.0, 0.0, 0.0],
        &IkConfig::default(),
    )?;
    assert!(!solution.converged);
    assert!(solution.position_error_m > 1.0, "{solution:?}");
    for (q, (lower, upper)) in solution.q.iter().zip(arm.joint_limits()) {
        assert!(
            (lower..=upper).contains(q),
            "{q} outside [{lower}, {upper}]"
        );
    }
    Ok(())
}

#[test]
fn ik_rejects_non_finite_input_and_bad_config() -> TestResult {
    let arm = piper()?;
    let good = arm.fk(&[0.0, 1.0, -1.0, 0.0, 0.0, 0.0]);
    let nan_target = Isometry3::from_parts(
        Translation3::new(f64::NAN, 0.0, 0.0),
        UnitQuaternion::identity(),
    );
    let cfg = IkConfig::default();
    assert!(matches!(
        arm.ik(&nan_target, &[0.0; 6], &cfg),
        Err(KinematicsError::NonFinite { what: "target" })
    ));
    let nan_seed = [0.0, f64::INFINITY, 0.0, 0.0, 0.0, 0.0];
    assert!(matches!(
        arm.ik(&good, &nan_seed, &cfg),
        Err(KinematicsError::NonFinite { what: "seed" })
    ));
    let bad = IkConfig {
        damping: 0.0,
        ..cfg
    };
    assert!(matches!(
        arm.ik(&good, &[0.0; 6], &bad),
        Err(KinematicsError::InvalidConfig {
            field: "damping",
            ..
        })
    ));
    Ok(())
}

#[test]
fn arm_chains_must_have_six_revolute_and_no_prismatic_joints() -> TestResult {
    let d = RobotDescription::from_urdf_file(&piper_urdf_path())?;
    match ArmKinematics::from_description(&d, "base_link", "link5") {
        Err(KinematicsError::WrongDof { found, .. }) => assert_eq!(found, 5),
        other => panic!("expected WrongDof, got {other:?}"),
    }
    match ArmKinematics::from_description(&d, "base_link", "link7") {
        Err(e @ KinematicsError::PrismaticOnChain { .. }) => {
            assert!(e.to_string().contains("joint7"), "{e}")
        }
        other => panic!("expected PrismaticOnChain, got {other:?}"),
    }
    Ok(())
}
