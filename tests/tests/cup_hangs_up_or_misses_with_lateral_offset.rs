//! Placing the cup sideways of its holder: beyond the radial clearance it catches on the rim (hang-up or
//! partial insertion), far beyond it misses the holder; inside the clearance it still goes in.

#![allow(clippy::unwrap_used, clippy::expect_used)] // tests may unwrap

use torl_sim::SimRobot;
use torl_sim::episode::{EpisodeResult, StepRecord, run_expert_episode};
use torl_sim::expert::{ExpertConfig, Perturbation};
use torl_sim::scene::SceneConfig;
use torl_sim::task::{Outcome, Task};
use torl_sim::world::StartPoses;

fn place_with_offset(offset_m: f64) -> (SceneConfig, EpisodeResult, StepRecord) {
    let scene = SceneConfig::load_default().unwrap();
    let starts = StartPoses::nominal(&scene);
    let mut robot = SimRobot::new(&scene, starts).unwrap();
    let cfg = ExpertConfig {
        perturbation: Perturbation::LateralOffset(offset_m),
        ..Default::default()
    };
    let mut last = None;
    let result = run_expert_episode(&mut robot, Task::Cup, &cfg, 0, starts, &mut |r| {
        last = Some(r.clone())
    })
    .unwrap();
    let last = last.unwrap();
    let c = &scene.cup;
    let d = ((last.cup.position_m[0] - c.holder_xy_m[0]).powi(2)
        + (last.cup.position_m[1] - c.holder_xy_m[1]).powi(2))
    .sqrt();
    println!(
        "offset {:.1} mm (clearance {:.1} mm): {:?} after {:.2} s; cup {:.1} mm from the holder axis, bottom {:.1} mm up, tilt {:.3} rad",
        offset_m * 1e3,
        c.holder_clearance_m * 1e3,
        result.outcome,
        result.duration_s,
        d * 1e3,
        (last.cup.position_m[2] - c.height_m / 2.0) * 1e3,
        last.cup.tilt_rad
    );
    (scene, result, last)
}

#[test]
fn offset_inside_the_clearance_still_inserts() {
    let (scene, result, _) = place_with_offset(0.001);
    assert!(0.001 < scene.cup.holder_clearance_m);
    assert_eq!(result.outcome, Outcome::Success);
}

/// The outcomes of a cup that catches on the holder rim: it stays on the rim, sticks part-way in, slides
/// off beside the holder, or tips into it and jams tilted.
fn caught_on_the_rim(o: Outcome) -> bool {
    matches!(o, Outcome::CupRimHangUp | Outcome::CupPartialInsertion)
}

/// An offset past the clearance at which the cup's footprint still overlaps the holder wall: the cup
/// lands on the rim.
fn assert_catches_on_the_rim(offset: f64) {
    let (scene, result, _) = place_with_offset(offset);
    let c = &scene.cup;
    assert!(
        offset > c.holder_clearance_m
            && offset < c.holder_clearance_m + c.holder_wall_m + 2.0 * c.radius_m
    );
    assert!(
        caught_on_the_rim(result.outcome),
        "{:.1} mm offset ended {:?}, not a rim hang-up / partial insertion / miss / jammed tilt",
        offset * 1e3,
        result.outcome
    );
}

#[test]
fn offset_just_beyond_the_clearance_catches_on_the_rim() {
    assert_catches_on_the_rim(0.006);
}

#[test]
fn offset_of_a_wall_and_more_catches_on_the_rim() {
    assert_catches_on_the_rim(0.03);
}

/// An offset so large that the cup's footprint clears the holder wall entirely: set down on the table.
#[test]
fn offset_far_beyond_the_holder_misses_it() {
    let offset = 0.07;
    let (scene, result, last) = place_with_offset(offset);
    let c = &scene.cup;
    assert!(offset > c.radius_m + c.holder_clearance_m + c.holder_wall_m + c.radius_m);
    assert_eq!(result.outcome, Outcome::CupHolderMiss);
    assert!(
        last.cup.tilt_rad < scene.criteria.large_tilt_rad,
        "the missed cup fell over"
    );
}
