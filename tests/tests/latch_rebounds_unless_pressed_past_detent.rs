//! A latch flipped only part of the way to the detent edge springs back open once released
//! (LatchRebound); pressed past the edge (nominal expert) it stays locked at or beyond the edge.

#![allow(clippy::unwrap_used, clippy::expect_used)] // tests may unwrap

use torl_sim::SimRobot;
use torl_sim::episode::{EpisodeResult, StepRecord, run_expert_episode};
use torl_sim::expert::{ExpertConfig, Perturbation};
use torl_sim::scene::SceneConfig;
use torl_sim::task::{Outcome, Task};
use torl_sim::world::StartPoses;

const LATCH: usize = 2;

fn latch_episode(perturbation: Perturbation) -> (SceneConfig, EpisodeResult, Vec<StepRecord>) {
    let scene = SceneConfig::load_default().unwrap();
    let starts = StartPoses::nominal(&scene);
    let mut robot = SimRobot::new(&scene, starts).unwrap();
    let cfg = ExpertConfig {
        perturbation,
        ..Default::default()
    };
    let mut trace = Vec::new();
    let result = run_expert_episode(&mut robot, Task::Latch, &cfg, 0, starts, &mut |r| {
        trace.push(r.clone())
    })
    .unwrap();
    (scene, result, trace)
}

/// Records after the last step on which a pad touched the latch.
fn after_release(trace: &[StepRecord]) -> &[StepRecord] {
    let last_touch = trace
        .iter()
        .rposition(|r| r.pads_on[LATCH].iter().any(|t| *t))
        .expect("the latch was never touched");
    &trace[last_touch + 1..]
}

#[test]
fn shallow_press_rebounds_to_open() {
    let (scene, result, trace) = latch_episode(Perturbation::ShallowPress(0.7));
    let max = trace
        .iter()
        .map(|r| r.latch_angle_rad)
        .fold(f64::MIN, f64::max);
    let last = trace.last().unwrap();
    println!(
        "shallow press: {:?} after {:.2} s, max angle {:.3} rad (lock edge {}), final angle {:.4} rad",
        result.outcome, result.duration_s, max, scene.latch.lock_angle_rad, last.latch_angle_rad
    );
    assert_eq!(result.outcome, Outcome::LatchRebound);
    assert!(
        trace.iter().any(|r| r.pads_on[LATCH] == [true, true]),
        "the handle was never gripped"
    );
    assert!(
        max < scene.latch.lock_angle_rad,
        "a shallow press reached the lock edge ({max} rad)"
    );
    assert!(
        max >= scene.criteria.rebound_fraction * scene.latch.lock_angle_rad,
        "the press never reached the rebound range ({max} rad)"
    );
    assert!(
        trace.iter().all(|r| !r.latch_locked),
        "the keeper caught a shallow press"
    );
    assert!(
        last.latch_angle_rad.abs() < 0.1,
        "latch did not spring back open: {} rad",
        last.latch_angle_rad
    );
    assert!(!after_release(&trace).is_empty());
}

#[test]
fn nominal_press_locks_past_the_detent() {
    let (scene, result, trace) = latch_episode(Perturbation::None);
    let released = after_release(&trace);
    let last = trace.last().unwrap();
    println!(
        "nominal: {:?} after {:.2} s, {} steps after release, final angle {:.4} rad (lock edge {})",
        result.outcome,
        result.duration_s,
        released.len(),
        last.latch_angle_rad,
        scene.latch.lock_angle_rad
    );
    assert_eq!(result.outcome, Outcome::Success);
    assert!(
        !released.is_empty(),
        "the episode ended before the gripper let go of the latch"
    );
    for r in released {
        assert!(
            r.latch_locked,
            "latch not locked after release at t = {}",
            r.t_s
        );
        assert!(
            r.latch_angle_rad >= scene.latch.lock_angle_rad,
            "latch back below the detent edge after release: {} rad at t = {}",
            r.latch_angle_rad,
            r.t_s
        );
    }
}
