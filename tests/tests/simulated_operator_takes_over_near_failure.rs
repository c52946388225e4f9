//! The simulated operator of online collection: when the policy lets go of the latch before it
//! locks, the operator takes over after its reaction delay, from where the arm is, and redoes the
//! lock; its steps are labelled `human`. Without the operator the same episode rebounds.

#![allow(clippy::unwrap_used, clippy::expect_used)] // tests may unwrap

use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use torl_hw::types::ControlSource;
use torl_sim::SimRobot;
use torl_sim::episode::{
    Assist, EpisodeResult, PlanFrom, StepLog, StepRecord, run_planned_episode,
};
use torl_sim::expert::{ExpertConfig, Perturbation};
use torl_sim::operator::{OperatorConfig, SimOperator, Trigger};
use torl_sim::scene::SceneConfig;
use torl_sim::task::{Outcome, Task};
use torl_sim::world::StartPoses;

fn shallow_latch(operator: Option<&mut SimOperator>) -> (EpisodeResult, Vec<StepRecord>) {
    let scene = SceneConfig::load_default().unwrap();
    let starts = StartPoses::nominal(&scene);
    let mut robot = SimRobot::new(&scene, starts).unwrap();
    let policy = ExpertConfig {
        perturbation: Perturbation::ShallowPress(0.7),
        ..ExpertConfig::default()
    };
    let mut steps = StepLog::default();
    let r = run_planned_episode(
        &mut robot,
        Task::Latch,
        &policy,
        0,
        starts,
        PlanFrom::TrueState,
        match operator {
            Some(op) => Assist::Operator(op),
            None => Assist::Nobody,
        },
        &mut steps,
    )
    .unwrap();
    (r, steps.0)
}

#[test]
fn operator_rescues_a_latch_released_before_the_lock() {
    let (alone, steps) = shallow_latch(None);
    assert_eq!(alone.outcome, Outcome::LatchRebound);
    assert!(steps.iter().all(|s| s.source == ControlSource::Policy));

    let config = OperatorConfig::default();
    let delay = config.reaction_delay_s;
    let mut op = SimOperator::new(
        config,
        ExpertConfig::default(),
        ChaCha8Rng::seed_from_u64(1),
    );
    let (rescued, steps) = shallow_latch(Some(&mut op));
    let first = op.interventions().first().copied().expect("no take-over");
    assert_eq!(first.trigger, Trigger::LatchSlip);
    assert!(
        (first.started_s - first.triggered_s - delay).abs() < 0.051,
        "{first:?}"
    );
    let human: Vec<&StepRecord> = steps
        .iter()
        .filter(|s| s.source == ControlSource::Human)
        .collect();
    assert!(!human.is_empty());
    assert!(human.iter().all(|s| s.t_s > first.started_s - 1e-9));
    // No jump at the take-over: the first human step moves no more than one step's limit.
    let i = steps
        .iter()
        .position(|s| s.source == ControlSource::Human)
        .unwrap();
    let jump = (steps[i].ee_pose.position() - steps[i - 1].ee_pose.position()).norm();
    assert!(jump < 0.02, "jumped {jump} m");
    assert_eq!(
        rescued.outcome,
        Outcome::Success,
        "{:?}",
        op.interventions()
    );
}
