//! Excess grip on the egg is visible in the sensed fingertip wrench before the egg breaks: the pads'
//! normal force crosses a warning level below the break threshold at an earlier control step.

#![allow(clippy::unwrap_used, clippy::expect_used)] // tests may unwrap

use torl_sim::SimRobot;
use torl_sim::episode::{StepRecord, run_expert_episode};
use torl_sim::expert::{ExpertConfig, Perturbation};
use torl_sim::scene::SceneConfig;
use torl_sim::task::{Outcome, Task};
use torl_sim::world::StartPoses;

/// Warning level as a fraction of the break threshold.
const WARNING_FRACTION: f64 = 0.75;

#[test]
fn normal_force_crosses_a_warning_level_before_the_break() {
    // The default scene's sensor: noise, drift, gain error and 200 Hz sampling included.
    let scene = SceneConfig::load_default().unwrap();
    let starts = StartPoses::sample(&scene, 1, 0);
    let mut robot = SimRobot::new(&scene, starts).unwrap();
    let expert = ExpertConfig {
        perturbation: Perturbation::OverSqueeze,
        ..Default::default()
    };
    let mut trace: Vec<StepRecord> = Vec::new();
    let r = run_expert_episode(&mut robot, Task::Egg, &expert, 0, starts, &mut |rec| {
        trace.push(rec.clone())
    })
    .unwrap();
    assert_eq!(r.outcome, Outcome::EggExcessGrip);
    let level = WARNING_FRACTION * scene.egg.break_force_n;
    let normal = |rec: &StepRecord| rec.wrench.map_or(0.0, |w| w[2].max(w[8]));
    let warned = trace.iter().position(|rec| normal(rec) > level).unwrap();
    let broken = trace.iter().position(|rec| rec.egg_broken).unwrap();
    println!(
        "normal force {:.2} N > {level:.2} N at t = {:.2} s; egg broke at t = {:.2} s (threshold {} N)",
        normal(&trace[warned]),
        trace[warned].t_s,
        trace[broken].t_s,
        scene.egg.break_force_n
    );
    assert!(
        warned < broken,
        "the wrench showed no warning before the break"
    );
    assert!(trace[..warned].iter().all(|rec| !rec.egg_broken));
}
