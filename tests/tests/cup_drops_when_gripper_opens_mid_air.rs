//! Opening the gripper halfway through the transfer drops the object: the cup → CupDrop, the egg →
//! EggDrop (or EggDamage if the fall breaks it first).

#![allow(clippy::unwrap_used, clippy::expect_used)] // tests may unwrap

use torl_sim::SimRobot;
use torl_sim::episode::{EpisodeResult, StepRecord, run_expert_episode};
use torl_sim::expert::{ExpertConfig, Perturbation};
use torl_sim::scene::SceneConfig;
use torl_sim::task::{Outcome, Task};
use torl_sim::world::StartPoses;

fn open_mid_air(task: Task) -> (EpisodeResult, Vec<StepRecord>) {
    let scene = SceneConfig::load_default().unwrap();
    let starts = StartPoses::nominal(&scene);
    let mut robot = SimRobot::new(&scene, starts).unwrap();
    let cfg = ExpertConfig {
        perturbation: Perturbation::OpenMidAir,
        ..Default::default()
    };
    let mut trace = Vec::new();
    let result = run_expert_episode(&mut robot, task, &cfg, 0, starts, &mut |r| {
        trace.push(r.clone())
    })
    .unwrap();
    (result, trace)
}

#[test]
fn cup_released_mid_air_is_a_drop() {
    let (result, trace) = open_mid_air(Task::Cup);
    let last = trace.last().unwrap();
    println!(
        "cup: {:?} after {:.2} s, cup at {:?}",
        result.outcome, result.duration_s, last.cup.position_m
    );
    assert_eq!(result.outcome, Outcome::CupDrop);
    assert!(
        trace.iter().any(|r| r.stage == "cup/transport"),
        "the cup was never carried"
    );
    assert_eq!(
        last.pads_on[0],
        [false, false],
        "a pad still touches the dropped cup"
    );
}

#[test]
fn egg_released_mid_air_is_a_drop() {
    let (result, trace) = open_mid_air(Task::Egg);
    let last = trace.last().unwrap();
    println!(
        "egg: {:?} after {:.2} s, egg at {:?}, broken {}, peak force {:.2} N; gripper commanded {:.1} mm, measured {:.1} mm",
        result.outcome,
        result.duration_s,
        last.egg.position_m,
        last.egg_broken,
        result.egg_peak_force_n,
        last.action[6] * 1e3,
        last.gripper_m * 1e3
    );
    assert!(
        matches!(result.outcome, Outcome::EggDrop | Outcome::EggDamage),
        "egg released mid-air ended {:?}",
        result.outcome
    );
    assert!(
        trace.iter().any(|r| r.stage == "egg/transport"),
        "the egg was never carried"
    );
    assert_eq!(
        last.pads_on[1],
        [false, false],
        "a pad still touches the dropped egg"
    );
}
