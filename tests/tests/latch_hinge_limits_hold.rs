//! The latch hinge never leaves its travel range `[0, travel_rad]` during a nominal flip-and-lock, even
//! with the expert pressing past the detent edge and the keeper pulling the latch home.

#![allow(clippy::unwrap_used, clippy::expect_used)] // tests may unwrap

use torl_sim::SimRobot;
use torl_sim::episode::run_expert_episode;
use torl_sim::expert::ExpertConfig;
use torl_sim::scene::SceneConfig;
use torl_sim::task::{Outcome, Task};
use torl_sim::world::StartPoses;

#[test]
fn latch_angle_stays_within_travel() {
    let scene = SceneConfig::load_default().unwrap();
    let starts = StartPoses::nominal(&scene);
    let mut robot = SimRobot::new(&scene, starts).unwrap();
    let mut angles = Vec::new();
    let result = run_expert_episode(
        &mut robot,
        Task::Latch,
        &ExpertConfig::default(),
        0,
        starts,
        &mut |r| angles.push((r.t_s, r.latch_angle_rad)),
    )
    .unwrap();
    let (t_max, max) = angles
        .iter()
        .copied()
        .fold((0.0, f64::MIN), |a, b| if b.1 > a.1 { b } else { a });
    let (t_min, min) = angles
        .iter()
        .copied()
        .fold((0.0, f64::MAX), |a, b| if b.1 < a.1 { b } else { a });
    println!(
        "{:?}: angle range [{min:.4} (t {t_min:.2}), {max:.4} (t {t_max:.2})] rad, travel {} rad",
        result.outcome, scene.latch.travel_rad
    );
    // The hinge must actually have been driven toward its limit for the check to mean anything.
    assert_eq!(result.outcome, Outcome::Success);
    assert!(
        max >= scene.latch.lock_angle_rad,
        "latch never reached the lock edge ({max} rad)"
    );
    assert!(
        max <= scene.latch.travel_rad + 0.01,
        "latch passed its travel limit: {max} rad at t = {t_max}"
    );
    assert!(
        min >= -0.01,
        "latch opened past its rest stop: {min} rad at t = {t_min}"
    );
}
