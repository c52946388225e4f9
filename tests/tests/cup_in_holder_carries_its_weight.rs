//! Once the cup is seated in its holder and let go, its contacts carry exactly its weight: the vertical
//! component of the net contact force on the cup equals m·g.
//!
//! The cup is set down (released 0.5 mm above the floor), not dropped: dropped from the expert's
//! default 2 mm it can come to rest on an edge of its 24-sided base, tilted ≈0.3° with one corner
//! deeper than the allowed penetration, and the solver's correction impulse, which does not move
//! the cup, then shows in the readback as ≈30% more than its weight (docs/contact-sim.md §2).

#![allow(clippy::unwrap_used, clippy::expect_used)] // tests may unwrap

use torl_hw::robot::Robot;
use torl_hw::types::Action;
use torl_sim::SimRobot;
use torl_sim::episode::run_expert_episode;
use torl_sim::expert::ExpertConfig;
use torl_sim::robot::CONTROL_PERIOD_S;
use torl_sim::scene::SceneConfig;
use torl_sim::task::{Outcome, Task};
use torl_sim::world::StartPoses;

#[test]
fn seated_cup_contact_force_balances_gravity() {
    let scene = SceneConfig::load_default().unwrap();
    let starts = StartPoses::nominal(&scene);
    let mut robot = SimRobot::new(&scene, starts).unwrap();
    let expert = ExpertConfig {
        cup_release_height_m: 0.0005,
        ..ExpertConfig::default()
    };
    let result =
        run_expert_episode(&mut robot, Task::Cup, &expert, 0, starts, &mut |_| {}).unwrap();
    assert_eq!(result.outcome, Outcome::Success);

    robot.activate().unwrap();
    let cup = robot.world().handles().cup.1;
    let dt = scene.physics.dt_s;
    let steps_per_period = (CONTROL_PERIOD_S / dt).round() as usize;
    let mut fz = Vec::new();
    for _ in 0..(1.0 / CONTROL_PERIOD_S).round() as usize {
        robot.write(&Action::hold(expert.open_m)).unwrap();
        // Sample every physics step: per-step contact forces jitter, their mean is the weight carried.
        for _ in 0..steps_per_period {
            robot.advance(dt).unwrap();
            fz.push(robot.world().net_contact_force_n(cup)[2]);
        }
    }
    let s = robot.world().state();
    assert!(!s.robot_on[0], "the robot still touches the cup");
    assert!(
        s.cup.speed_m_s < scene.criteria.rest_speed_m_s,
        "the cup is moving: {} m/s",
        s.cup.speed_m_s
    );

    let weight = scene.cup.mass_kg * scene.physics.gravity_m_s2;
    let mean = fz.iter().sum::<f64>() / fz.len() as f64;
    let (lo, hi) = fz
        .iter()
        .fold((f64::MAX, f64::MIN), |(lo, hi), f| (lo.min(*f), hi.max(*f)));
    let err = (mean - weight) / weight;
    println!(
        "contact Fz over 1 s: mean {mean:.4} N (min {lo:.4}, max {hi:.4}) vs m*g {weight:.4} N: error {:+.4} %",
        err * 100.0
    );
    assert!(
        err.abs() < 0.05,
        "mean vertical contact force {mean} N is not m*g = {weight} N within 5 %"
    );
}
