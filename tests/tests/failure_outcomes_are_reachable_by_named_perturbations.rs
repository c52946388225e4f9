//! Every failure outcome of docs/design.md §4.4 that the world models is reachable by a named expert perturbation or
//! scene shift (the ones pinned in their own files — excess grip, rim hang-up, holder miss, rebound, drop —
//! are not repeated here). Each case is one short episode from the start poses of episode 0 of seed 1, so
//! `torl run --task T --episodes 1 --seed 1 --perturb P --perturb-amount A [--shift S]` reproduces it.

#![allow(clippy::unwrap_used)] // tests may unwrap

use torl_sim::episode::run_expert_episode;
use torl_sim::expert::{ExpertConfig, Perturbation};
use torl_sim::robot::SimRobot;
use torl_sim::scene::{SceneConfig, default_scene_path};
use torl_sim::task::{Outcome, Task};
use torl_sim::world::StartPoses;

fn outcome(task: Task, perturbation: Perturbation, shift: Option<&str>) -> Outcome {
    outcome_with(
        task,
        ExpertConfig {
            perturbation,
            ..Default::default()
        },
        shift,
    )
}

fn outcome_with(task: Task, expert: ExpertConfig, shift: Option<&str>) -> Outcome {
    let scene = SceneConfig::load(&default_scene_path(), shift).unwrap();
    let mut robot = SimRobot::new(&scene, StartPoses::nominal(&scene)).unwrap();
    run_expert_episode(
        &mut robot,
        task,
        &expert,
        0,
        StartPoses::sample(&scene, 1, 0),
        &mut |_| {},
    )
    .unwrap()
    .outcome
}

#[test]
fn cup_failures() {
    assert_eq!(
        outcome(Task::Cup, Perturbation::LateralOffset(0.05), None),
        Outcome::CupLargeTilt
    );
    assert_eq!(
        outcome(Task::Cup, Perturbation::PressDown(0.03), None),
        Outcome::CupUnsafeContact
    );
    assert_eq!(
        outcome(Task::Cup, Perturbation::None, Some("weak_grip")),
        Outcome::CupHolderMiss
    );
}

#[test]
fn latch_failures() {
    assert_eq!(
        outcome(Task::Latch, Perturbation::PressDown(-0.05), None),
        Outcome::LatchMissed
    );
    assert_eq!(
        outcome(Task::Latch, Perturbation::GraspOffset(0.013), None),
        Outcome::LatchSlip
    );
    assert_eq!(
        outcome(Task::Latch, Perturbation::ShallowPress(0.95), None),
        Outcome::LatchMissedLockingEdge
    );
    assert_eq!(
        outcome(Task::Latch, Perturbation::ShallowPress(0.3), None),
        Outcome::LatchIncompleteLock
    );
    assert_eq!(
        outcome(Task::Latch, Perturbation::PressDown(0.05), None),
        Outcome::LatchUnsafeForce
    );
}

#[test]
fn egg_failures() {
    assert_eq!(
        outcome(Task::Egg, Perturbation::None, Some("weak_grip")),
        Outcome::EggSlip
    );
    // Placed beside the seat at the normal height, the held egg hits the seat balls; let go 3 cm up, it
    // lands on them off-centre and rolls away.
    assert_eq!(
        outcome(Task::Egg, Perturbation::LateralOffset(0.02), None),
        Outcome::EggHolderCollision
    );
    let high = ExpertConfig {
        perturbation: Perturbation::LateralOffset(0.02),
        egg_release_height_m: 0.03,
        ..Default::default()
    };
    assert_eq!(outcome_with(Task::Egg, high, None), Outcome::EggRollingOut);
    assert_eq!(
        outcome(Task::Egg, Perturbation::GraspOffset(0.03), None),
        Outcome::EggDamage
    );
    assert_eq!(
        outcome(Task::Egg, Perturbation::PressDown(0.006), None),
        Outcome::EggHolderCollision
    );
}

#[test]
fn a_failed_subtask_ends_the_full_task_with_its_label() {
    assert_eq!(
        outcome(Task::Full, Perturbation::ShallowPress(0.7), None),
        Outcome::LatchRebound
    );
}
