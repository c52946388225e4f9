//! The worn-keeper shift fails the scripted reference physically: it presses to the nominal edge
//! plus its overpress, so a keeper sitting past that press is missed, and one short of it locks.
//! Through the same chunk-level loop `torl adapt` runs, in evaluation mode (no operator).

#![allow(clippy::unwrap_used)]

use torl_experiments::adapt::config::{AdaptConfig, Variant};
use torl_experiments::adapt::episode::{
    EpisodeSpec, Mode, Routing, WindowPolicy, reset, run_episode,
};
use torl_experiments::adapt::scripted::scripted;
use torl_hw::robot::Robot;
use torl_sim::SimRobot;
use torl_sim::scene::{SceneConfig, default_scene_path};
use torl_sim::task::Outcome;
use torl_sim::world::StartPoses;

fn outcome_with_keeper_offset(offset_rad: f64) -> (Outcome, u64) {
    let cfg = AdaptConfig::new(Variant::RefOnly, default_scene_path())
        .resolve()
        .unwrap();
    let nominal = SceneConfig::load(&cfg.scene, None).unwrap();
    let shifted = SceneConfig::load(&cfg.scene, Some("worn_keeper")).unwrap();
    let starts = StartPoses {
        latch_lock_offset_rad: offset_rad,
        ..StartPoses::nominal(&shifted)
    };
    let mut robot = SimRobot::new(&shifted, starts).unwrap();
    reset(&mut robot, starts).unwrap();
    let obs = robot.read().unwrap();
    let mut reference = scripted(&cfg, cfg.stage.task(), &nominal, starts, &obs).unwrap();
    let spec = EpisodeSpec {
        routing: Routing::Oracle,
        config: &cfg,
        layout: &cfg.layout,
        task: cfg.stage.task(),
        episode: 0,
        starts,
    };
    let log = run_episode(
        &mut robot,
        &mut reference,
        &spec,
        &WindowPolicy::Reference,
        Mode::Evaluate,
        None,
    )
    .unwrap();
    assert!(log.chunks.is_empty(), "evaluation stores nothing");
    (log.outcome, log.window_chunks)
}

#[test]
fn the_reference_misses_a_keeper_past_its_press_and_locks_one_short_of_it() {
    let (near, window) = outcome_with_keeper_offset(-0.05);
    assert_eq!(near, Outcome::Success);
    assert!(window >= 3, "the flip and lock took {window} chunks");
    let (far, _) = outcome_with_keeper_offset(0.11);
    assert!(
        matches!(
            far,
            Outcome::LatchMissedLockingEdge | Outcome::LatchIncompleteLock | Outcome::LatchRebound
        ),
        "a keeper 0.11 rad past the nominal edge: {far:?}"
    );
}
