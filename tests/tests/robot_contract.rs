//! Every `Robot` backend keeps the same contract: lifecycle gates, invalid actions refused without
//! effect, holding still, tracking a Cartesian step, reporting clamped commands.

#![allow(clippy::unwrap_used, clippy::expect_used)] // tests may unwrap

use torl_hw::contract::{ContractTolerances, robot_contract};
use torl_hw::description::{RobotDescription, piper_urdf_path};
use torl_hw::kinematics::ArmKinematics;
use torl_hw::mock::{MockConfig, MockRobot};
use torl_hw::robot::Robot;
use torl_hw::safety::SafetyLimits;
use torl_hw::types::Action;
use torl_sim::SimRobot;
use torl_sim::scene::SceneConfig;
use torl_sim::world::StartPoses;

#[test]
fn mock_robot_keeps_the_contract_with_default_tolerances() {
    let d = RobotDescription::from_urdf_file(&piper_urdf_path()).unwrap();
    let kin = ArmKinematics::piper(&d).unwrap();
    let mut robot = MockRobot::new(kin, SafetyLimits::default(), MockConfig::default());
    robot_contract(&mut robot, ContractTolerances::default()).unwrap();
}

/// Hold drift over 1 s and the error of a commanded 5 cm rise, measured the way the contract does.
fn measure_sim(scene: &SceneConfig) -> (f64, f64) {
    let mut robot = SimRobot::new(scene, StartPoses::nominal(scene)).unwrap();
    robot.configure().unwrap();
    robot.activate().unwrap();
    let period = robot.spec().control_period_s;
    let start = robot.read().unwrap();
    let hold = Action::hold(start.gripper_m.clamp(0.0, 0.07));
    let run = |robot: &mut SimRobot, a: &Action, n: usize| {
        for _ in 0..n {
            robot.write(a).unwrap();
            robot.advance(period).unwrap();
        }
    };
    run(&mut robot, &hold, 20);
    let held = robot.read().unwrap();
    let drift = (held.ee_pose.position() - start.ee_pose.position()).norm();
    let mut up = hold;
    up.delta_position_m = [0.0, 0.0, 0.005];
    run(&mut robot, &up, 10);
    run(&mut robot, &hold, 20);
    let risen = robot.read().unwrap();
    let dz = risen.ee_pose.position_m[2] - held.ee_pose.position_m[2];
    (drift, (dz - 0.05).abs())
}

#[test]
fn sim_robot_keeps_the_contract() {
    let scene = SceneConfig::load_default().unwrap();
    let (drift, tracking) = measure_sim(&scene);
    println!(
        "sim measured: hold drift {:.1} um, tracking error {:.1} um",
        drift * 1e6,
        tracking * 1e6
    );
    // The stiff joint servos hold and track far inside the contract's default tolerances (2 mm / 4 mm);
    // pin a tighter bound so a regression in the drive shows up before it breaks the contract.
    assert!(
        drift < 0.0005,
        "sim drifted {:.3} mm while holding",
        drift * 1e3
    );
    assert!(
        tracking < 0.001,
        "sim missed a 5 cm rise by {:.3} mm",
        tracking * 1e3
    );
    let mut robot = SimRobot::new(&scene, StartPoses::nominal(&scene)).unwrap();
    robot_contract(&mut robot, ContractTolerances::default()).unwrap();
}
