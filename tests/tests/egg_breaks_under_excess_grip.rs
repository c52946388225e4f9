//! Squeezing the egg at the gripper's force limit breaks it while it is held (EggExcessGrip); the
//! nominal grasp carries it to its holder with the peak contact force below the break threshold.

#![allow(clippy::unwrap_used, clippy::expect_used)] // tests may unwrap

use torl_sim::SimRobot;
use torl_sim::episode::{StepRecord, run_expert_episode};
use torl_sim::expert::{ExpertConfig, Perturbation};
use torl_sim::scene::SceneConfig;
use torl_sim::task::{Outcome, Task};
use torl_sim::world::StartPoses;

const EGG: usize = 1;

fn egg_episode(
    perturbation: Perturbation,
) -> (
    SceneConfig,
    torl_sim::episode::EpisodeResult,
    Vec<StepRecord>,
) {
    let scene = SceneConfig::load_default().unwrap();
    let starts = StartPoses::nominal(&scene);
    let mut robot = SimRobot::new(&scene, starts).unwrap();
    let cfg = ExpertConfig {
        perturbation,
        ..Default::default()
    };
    let mut trace = Vec::new();
    let result = run_expert_episode(&mut robot, Task::Egg, &cfg, 0, starts, &mut |r| {
        trace.push(r.clone())
    })
    .unwrap();
    (scene, result, trace)
}

/// The narrowest pad opening while both pads are on the egg, m.
fn min_grip_opening(trace: &[StepRecord]) -> f64 {
    trace
        .iter()
        .filter(|r| r.pads_on[EGG] == [true, true])
        .map(|r| r.gripper_m)
        .fold(f64::MAX, f64::min)
}

#[test]
fn over_squeeze_breaks_the_egg_between_the_pads() {
    let (scene, result, trace) = egg_episode(Perturbation::OverSqueeze);
    println!(
        "over-squeeze: {:?} after {:.2} s, egg peak force {:.2} N (break at {} N, gripper limit {} N), \
         narrowest opening on the egg {:.1} mm (egg {:.1} mm)",
        result.outcome,
        result.duration_s,
        result.egg_peak_force_n,
        scene.egg.break_force_n,
        scene.gripper.max_force_n,
        min_grip_opening(&trace) * 1e3,
        2e3 * scene.egg.radius_m
    );
    assert_eq!(result.outcome, Outcome::EggExcessGrip);
    let first = trace
        .iter()
        .position(|r| r.egg_broken)
        .expect("the trace never shows the egg broken");
    let rec = &trace[first];
    println!(
        "egg_broken first true at step {} (t = {:.3} s, stage before: {})",
        rec.step,
        rec.t_s,
        trace[first.saturating_sub(1)].stage
    );
    assert!(first > 0, "the egg was broken from the first step");
    assert_eq!(
        rec.pads_on[EGG],
        [true, true],
        "the egg broke while not held by both pads: {rec:?}"
    );
    assert!(!trace[first - 1].egg_broken);
    assert!(
        result.egg_peak_force_n > scene.egg.break_force_n,
        "broken egg but peak force {} N is not above the threshold",
        result.egg_peak_force_n
    );
    assert_eq!(trace.last().unwrap().stage, Outcome::EggExcessGrip.label());
}

#[test]
fn nominal_grasp_moves_the_egg_unbroken() {
    let (scene, result, trace) = egg_episode(Perturbation::None);
    println!(
        "nominal: {:?} after {:.2} s, egg peak force {:.2} N (break at {} N), narrowest opening on the egg {:.1} mm",
        result.outcome,
        result.duration_s,
        result.egg_peak_force_n,
        scene.egg.break_force_n,
        min_grip_opening(&trace) * 1e3
    );
    assert_eq!(result.outcome, Outcome::Success);
    assert!(trace.iter().all(|r| !r.egg_broken));
    assert!(
        result.egg_peak_force_n > 0.0,
        "the egg never felt any contact force"
    );
    assert!(result.egg_peak_force_n < scene.egg.break_force_n);
    assert!(
        trace.iter().any(|r| r.pads_on[EGG] == [true, true]),
        "the egg was never grasped"
    );
}
