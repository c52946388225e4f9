//! Each window's shift fails the scripted reference for a physical reason, through the same
//! chunk-level loop `torl adapt` runs (evaluation mode, no operator), and the simulated operator
//! rescues what it sees coming (collection mode). The episode variations are fixed here, not
//! sampled: a keeper edge past or short of the reference's press, a cup holder registered 4 mm off
//! in +x and −y (toward the side the cup hangs in the grasp; the chamfer absorbs the same error in
//! other directions), an egg holder 2 mm off, an egg 2 mm under
//! its nominal radius.

#![allow(clippy::unwrap_used)]

use torl_experiments::adapt::config::{AdaptConfig, Variant, Window};
use torl_experiments::adapt::episode::{
    EpisodeLog, EpisodeSpec, Mode, Routing, WindowPolicy, reset, run_episode,
};
use torl_experiments::adapt::scripted::scripted;
use torl_hw::robot::Robot;
use torl_hw::types::ControlSource;
use torl_sim::SimRobot;
use torl_sim::operator::SimOperator;
use torl_sim::scene::{SceneConfig, default_scene_path};
use torl_sim::seed::{Stream, rng};
use torl_sim::task::Outcome;
use torl_sim::world::StartPoses;

/// One episode of `window`'s task under its shift, with the episode variation `vary` applied to
/// the nominal starts; collecting (operator on) or evaluating.
fn episode(window: Window, vary: impl Fn(&mut StartPoses), collect: bool) -> EpisodeLog {
    let cfg = AdaptConfig::for_window(window, Variant::RefOnly, default_scene_path())
        .resolve()
        .unwrap();
    let nominal = SceneConfig::load(&cfg.scene, None).unwrap();
    let shifted = SceneConfig::load(&cfg.scene, Some(&cfg.shift)).unwrap();
    let mut starts = StartPoses::nominal(&shifted);
    vary(&mut starts);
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
        reference_at: None,
    };
    let mut operator = SimOperator::new(
        cfg.operator.clone(),
        cfg.expert.clone(),
        rng(cfg.seed, Stream::Operator, 0),
    );
    let mut noise = rng(cfg.seed, Stream::Exploration, 0);
    let mode = if collect {
        Mode::Collect {
            operator: &mut operator,
            noise: &mut noise,
            noise_std: [0.0; 7],
        }
    } else {
        Mode::Evaluate
    };
    run_episode(
        &mut robot,
        &mut reference,
        &spec,
        &WindowPolicy::Reference,
        mode,
        None,
    )
    .unwrap()
}

fn holder_4mm_off(s: &mut StartPoses) {
    s.cup_holder_offset_xy_m = [0.004, -0.004];
}

fn nest_2mm_off(s: &mut StartPoses) {
    s.egg_holder_offset_xy_m = [0.002, 0.002];
}

#[test]
fn the_reference_misses_a_keeper_past_its_press_and_locks_one_short_of_it() {
    let near = episode(Window::Latch, |s| s.latch_lock_offset_rad = -0.05, false);
    assert_eq!(near.outcome, Outcome::Success);
    assert!(
        near.window_chunks >= 3,
        "the flip and lock took {} chunks",
        near.window_chunks
    );
    assert!(near.chunks.is_empty(), "evaluation stores nothing");
    let far = episode(Window::Latch, |s| s.latch_lock_offset_rad = 0.11, false);
    assert!(
        matches!(
            far.outcome,
            Outcome::LatchMissedLockingEdge | Outcome::LatchIncompleteLock | Outcome::LatchRebound
        ),
        "a keeper 0.11 rad past the nominal edge: {:?}",
        far.outcome
    );
}

#[test]
fn a_mis_registered_holder_hangs_the_reference_cup_on_its_rim() {
    let log = episode(Window::Cup, holder_4mm_off, false);
    assert_eq!(log.outcome, Outcome::CupRimHangUp);
    assert!(
        log.window_chunks >= 2,
        "{} insert chunks",
        log.window_chunks
    );
}

#[test]
fn the_operator_carries_a_cup_headed_for_the_rim_into_the_holder() {
    let log = episode(Window::Cup, holder_4mm_off, true);
    assert_eq!(log.outcome, Outcome::Success);
    assert!(log.interventions >= 1 && log.human_steps > 0);
    let human_in_window = log
        .chunks
        .iter()
        .any(|c| c.sources.contains(&ControlSource::Human));
    assert!(
        human_in_window,
        "the rescue is labelled in the stored window chunks"
    );
}

#[test]
fn a_mis_registered_egg_holder_makes_the_reference_push_the_egg_into_it() {
    let log = episode(Window::EggPlace, nest_2mm_off, false);
    assert_eq!(log.outcome, Outcome::EggHolderCollision);
}

#[test]
fn the_operator_places_an_egg_headed_off_its_holder() {
    let log = episode(Window::EggPlace, nest_2mm_off, true);
    assert_eq!(log.outcome, Outcome::Success);
    assert!(log.interventions >= 1 && log.human_steps > 0);
}

#[test]
fn a_small_egg_slips_from_the_reference_grip_and_a_nominal_one_holds() {
    let small = episode(Window::EggGrasp, |s| s.egg_radius_offset_m = -0.002, false);
    assert_eq!(small.outcome, Outcome::EggSlip);
    let nominal = episode(Window::EggGrasp, |_| {}, false);
    assert_eq!(nominal.outcome, Outcome::Success);
    assert!(nominal.window_chunks >= 1);
}
