//! The virtual tactile pads measure the contact forces the solver applies: a known weight resting on a pad
//! reads m·g, an off-centre weight gives the torque r × F, the force centroid follows the load across the
//! pad, and no contact reads exactly zero. The sensor is ideal (no noise, drift, gain error or saturation).

#![allow(clippy::unwrap_used, clippy::expect_used)] // tests may unwrap

use nalgebra::{Isometry3, Point3, Vector3};
use rapier3d::prelude::*;
use torl_hw::robot::Robot;
use torl_hw::types::Action;
use torl_sim::SimRobot;
use torl_sim::robot::CONTROL_PERIOD_S;
use torl_sim::scene::SceneConfig;
use torl_sim::tactile::model::normal_centroid_m;
use torl_sim::tactile::sensor::SensorConfig;
use torl_sim::world::StartPoses;

const WEIGHT_KG: f64 = 0.05;
const WEIGHT_HALF_M: [f64; 3] = [0.003, 0.003, 0.003];

fn ideal_scene() -> SceneConfig {
    let mut scene = SceneConfig::load_default().unwrap();
    scene.tactile.sensor = SensorConfig::ideal();
    scene
}

/// Joint positions that point the tool straight forward with the closing axis vertical (TCP at 0.35 m in
/// front of and 0.2 m above the base), so one pad faces up. Found with the IK.
const PAD_UP_POSE_RAD: [f64; 6] = [0.0, 1.21, -0.112, 0.0, -1.011, 1.571];

/// A robot holding a pad face-up in the air; returns it and the index of that pad.
fn robot_with_a_pad_facing_up() -> (SimRobot, usize) {
    let mut scene = ideal_scene();
    scene.arm.q_initial_rad = PAD_UP_POSE_RAD;
    let mut robot = SimRobot::new(&scene, StartPoses::nominal(&scene)).unwrap();
    robot.configure().unwrap();
    robot.activate().unwrap();
    settle(&mut robot, 0.5);
    // The pad whose "into the pad" axis points down has its face up.
    let down = |k: usize| (robot.world().pad_frame(k).rotation * Vector3::z()).z;
    let k = if down(0) < down(1) { 0 } else { 1 };
    assert!(down(k) < -0.99, "no pad faces up: {}", down(k));
    (robot, k)
}

fn settle(robot: &mut SimRobot, seconds: f64) {
    let hold = Action::hold(0.06);
    for _ in 0..(seconds / CONTROL_PERIOD_S).round() as usize {
        robot.write(&hold).unwrap();
        robot.advance(CONTROL_PERIOD_S).unwrap();
    }
}

/// Drops a small box onto pad `k` at `offset` (pad x, y) from its centre and lets it settle.
fn rest_weight_on_pad(robot: &mut SimRobot, k: usize, offset_m: [f64; 2]) {
    let frame: Isometry3<f64> = robot.world().pad_frame(k);
    // Above the face is −z in the pad frame.
    let centre = frame * Point3::new(offset_m[0], offset_m[1], -(WEIGHT_HALF_M[2] + 0.0005));
    let a = frame.rotation.scaled_axis();
    let physics = robot.world_mut().physics_mut();
    let body = physics.insert_body(
        RigidBodyBuilder::dynamic()
            .translation(Vector::new(
                centre.x as f32,
                centre.y as f32,
                centre.z as f32,
            ))
            .rotation(Vector::new(a.x as f32, a.y as f32, a.z as f32))
            .can_sleep(false),
    );
    let [hx, hy, hz] = WEIGHT_HALF_M.map(|v| v as f32);
    physics.insert_collider(
        ColliderBuilder::cuboid(hx, hy, hz)
            .mass(WEIGHT_KG as f32)
            .friction(0.8),
        Some(body),
    );
    settle(robot, 1.0);
}

fn reading(robot: &SimRobot, k: usize) -> ([f64; 6], Vec<[f64; 3]>) {
    let r = robot.world().pads().reading(k).unwrap();
    (r.wrench, r.taxels_n.clone())
}

#[test]
fn weight_on_a_pad_reads_its_weight() {
    let (mut robot, k) = robot_with_a_pad_facing_up();
    rest_weight_on_pad(&mut robot, k, [0.0, 0.0]);
    let (wrench, taxels) = reading(&robot, k);
    let weight = WEIGHT_KG * robot.world().scene().physics.gravity_m_s2;
    let normal: f64 = taxels.iter().map(|t| t[2]).sum();
    println!("pad {k}: Σ taxel normal {normal:.4} N vs m·g {weight:.4} N, wrench {wrench:.4?}");
    assert!(
        (normal - weight).abs() < 0.02 * weight,
        "{normal} vs {weight}"
    );
    assert!((wrench[2] - normal).abs() < 1e-9);
    assert!(
        wrench[0].abs() < 0.05 * weight && wrench[1].abs() < 0.05 * weight,
        "no shear on a level pad"
    );
}

#[test]
fn off_centre_weight_gives_the_torque_r_cross_f() {
    let (mut robot, k) = robot_with_a_pad_facing_up();
    let r = [0.004, -0.005];
    rest_weight_on_pad(&mut robot, k, r);
    let (w, _) = reading(&robot, k);
    // τ = r × F with r = (rx, ry, 0) and F ≈ (0, 0, fz): τx = ry·fz, τy = −rx·fz.
    let expected = [r[1] * w[2], -r[0] * w[2]];
    println!(
        "pad {k}: τ = ({:.6}, {:.6}) N·m, r × F = ({:.6}, {:.6})",
        w[3], w[4], expected[0], expected[1]
    );
    for (got, want) in [w[3], w[4]].into_iter().zip(expected) {
        assert!((got - want).abs() < 0.05 * want.abs(), "{got} vs {want}");
    }
}

#[test]
fn force_centroid_follows_the_load_across_the_pad() {
    let mut xs = Vec::new();
    for x in [-0.005, -0.0025, 0.0, 0.0025, 0.005] {
        let (mut robot, k) = robot_with_a_pad_facing_up();
        rest_weight_on_pad(&mut robot, k, [x, 0.002]);
        let (_, taxels) = reading(&robot, k);
        let c = normal_centroid_m(robot.world().pads().geometry(), &taxels).unwrap();
        println!(
            "load at x = {x:+.4} m: centroid ({:+.4}, {:+.4}) m",
            c[0], c[1]
        );
        xs.push(c[0]);
    }
    assert!(
        xs.windows(2).all(|w| w[1] > w[0]),
        "centroid not monotonic: {xs:?}"
    );
}

#[test]
fn no_contact_reads_exactly_zero() {
    let (robot, k) = robot_with_a_pad_facing_up();
    for pad in [k, 1 - k] {
        let (w, taxels) = reading(&robot, pad);
        assert_eq!(w, [0.0; 6]);
        assert!(taxels.iter().all(|t| *t == [0.0; 3]));
    }
}
