//! The operator profiles (docs/design.md §6.4.1) on failures the expert makes on purpose: a flip
//! that stops short of the keeper and lets go (`ShallowPress`), and a grasp off the handle that
//! lets it slip out of the closed gripper (`GraspOffset`). Each profile rescues in its own way,
//! and every outcome comes from the physics.

#![allow(clippy::unwrap_used, clippy::expect_used)] // tests may unwrap

use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use torl_hw::types::ControlSource;
use torl_sim::SimRobot;
use torl_sim::episode::{
    Assist, EpisodeObserver, EpisodeResult, PlanFrom, StepRecord, run_planned_episode,
};
use torl_sim::expert::{ExpertConfig, Perturbation};
use torl_sim::operator::{OperatorConfig, OperatorProfile, SimOperator, Trigger};
use torl_sim::scene::SceneConfig;
use torl_sim::task::{Outcome, Task};
use torl_sim::world::{StartPoses, World};

#[derive(Default)]
struct Sources(Vec<ControlSource>);

impl EpisodeObserver for Sources {
    fn begin(&mut self, _episode: u64, _world: &World) {}
    fn step(&mut self, record: &StepRecord, _world: &World) {
        self.0.push(record.source);
    }
    fn end(&mut self, _result: &EpisodeResult) {}
}

/// A latch episode of the expert with `mistake`, watched by an operator of `profile` (None: no
/// operator); its result, the operator, and who chose each step.
fn latch(
    mistake: Perturbation,
    profile: Option<OperatorProfile>,
) -> (EpisodeResult, Option<SimOperator>, Vec<ControlSource>) {
    let scene = SceneConfig::load_default().unwrap();
    let starts = StartPoses::nominal(&scene);
    let mut robot = SimRobot::new(&scene, starts).unwrap();
    let policy = ExpertConfig {
        perturbation: mistake,
        ..ExpertConfig::default()
    };
    let mut op = profile.map(|p| {
        SimOperator::new(
            OperatorConfig::for_profile(p),
            ExpertConfig::default(),
            ChaCha8Rng::seed_from_u64(1),
        )
    });
    let mut sources = Sources::default();
    let r = run_planned_episode(
        &mut robot,
        Task::Latch,
        &policy,
        0,
        starts,
        PlanFrom::TrueState,
        match op.as_mut() {
            Some(op) => Assist::Operator(op),
            None => Assist::Nobody,
        },
        &mut sources,
    )
    .unwrap();
    (r, op, sources.0)
}

/// Policy → human → policy switches in `sources`.
fn hand_backs(sources: &[ControlSource]) -> usize {
    sources
        .windows(2)
        .filter(|w| w[0] == ControlSource::Human && w[1] == ControlSource::Policy)
        .count()
}

#[test]
fn a_handle_slipping_out_of_the_closed_gripper_is_rescued() {
    let slip = Perturbation::GraspOffset(0.013);
    let (alone, _, _) = latch(slip, None);
    assert_eq!(alone.outcome, Outcome::LatchSlip);
    let (rescued, op, _) = latch(slip, Some(OperatorProfile::Restart));
    let op = op.unwrap();
    assert_eq!(
        op.interventions().first().map(|i| i.trigger),
        Some(Trigger::LatchSlip),
        "{:?}",
        op.interventions()
    );
    assert_eq!(
        rescued.outcome,
        Outcome::Success,
        "{:?}",
        op.interventions()
    );
}

#[test]
fn nudge_finishes_a_short_flip_and_hands_back_at_the_lock() {
    let short = Perturbation::ShallowPress(0.7);
    let (restart, restart_op, restart_sources) = latch(short, Some(OperatorProfile::Restart));
    let (nudged, op, sources) = latch(short, Some(OperatorProfile::Nudge));
    let op = op.unwrap();
    let first = op.interventions()[0];
    assert_eq!(
        first.trigger,
        Trigger::LatchStall,
        "{:?}",
        op.interventions()
    );
    let held_s = first.ended_s.expect("handed back") - first.started_s;
    let brief = OperatorConfig::for_profile(OperatorProfile::Nudge).brief_takeover_s;
    assert!(
        held_s < brief - 1e-9,
        "handed back at the lock, before the {brief} s limit: {held_s} s"
    );
    assert_eq!(nudged.outcome, Outcome::Success, "{:?}", op.interventions());
    assert_eq!(restart.outcome, Outcome::Success);
    let human = |s: &[ControlSource]| s.iter().filter(|x| **x == ControlSource::Human).count();
    assert!(
        human(&sources) < human(&restart_sources),
        "nudge {} human steps, restart {} ({:?})",
        human(&sources),
        human(&restart_sources),
        restart_op.unwrap().interventions()
    );
    assert_eq!(
        sources.last(),
        Some(&ControlSource::Policy),
        "the policy finishes the episode"
    );
}

#[test]
fn predictive_remakes_a_fading_grip_and_hands_back_more_than_once() {
    // Aimed 12 mm off the handle: the grip fades during the flip, more than once.
    let off = Perturbation::GraspOffset(0.012);
    let (r, op, sources) = latch(off, Some(OperatorProfile::Predictive));
    let op = op.unwrap();
    let triggers: Vec<Trigger> = op.interventions().iter().map(|i| i.trigger).collect();
    assert!(triggers.contains(&Trigger::GripFading), "{triggers:?}");
    assert!(
        hand_backs(&sources) >= 2,
        "several policy→human→policy boundaries: {:?}",
        op.interventions()
    );
    let brief = OperatorConfig::for_profile(OperatorProfile::Predictive).brief_takeover_s;
    assert!(
        op.interventions()
            .iter()
            .filter(|i| i.trigger == Trigger::GripFading)
            .all(|i| i.ended_s.is_some_and(|e| e - i.started_s < brief - 1e-9)),
        "every regrip hands back once the grip is made, before the {brief} s limit: {:?}",
        op.interventions()
    );
    assert_eq!(r.outcome, Outcome::Success, "{:?}", op.interventions());
}

#[test]
fn no_profile_steps_in_on_a_nominal_latch() {
    for p in OperatorProfile::ALL {
        let (r, op, sources) = latch(Perturbation::None, Some(p));
        let op = op.unwrap();
        assert!(
            op.interventions().is_empty(),
            "{p:?}: {:?}",
            op.interventions()
        );
        assert!(sources.iter().all(|s| *s == ControlSource::Policy));
        assert_eq!(r.outcome, Outcome::Success);
    }
}
