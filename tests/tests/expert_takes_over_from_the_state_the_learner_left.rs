//! DAgger collection's take-over (`torl_sim::dagger`): the expert enters its plan where the
//! physical state calls for — carrying an egg already in hand on instead of grasping it again,
//! flipping a latch on from the angle it is at, rescuing an arm a learner has driven astray — and
//! finishes the task; control changes hands on the learner's chunk boundaries only.

#![allow(clippy::unwrap_used)] // tests may unwrap

use torl_hw::runner::{Chunk, ChunkSource, PartError, Parts, run_episode};
use torl_hw::types::{Action, ControlSource, Observation};
use torl_sim::SimRobot;
use torl_sim::dagger::{ExpertTakeover, TakeoverConfig};
use torl_sim::episode::{PlanFrom, StepLog, StepRecord};
use torl_sim::expert::{Expert, ExpertConfig};
use torl_sim::parts::{ExpertSource, Recorded, TaskEnd, start_episode};
use torl_sim::scene::SceneConfig;
use torl_sim::seed::{Stream, rng};
use torl_sim::task::{Outcome, Stage, Task};
use torl_sim::world::StartPoses;

/// Steps of the learner's chunks (the expert's chunk length).
const K: usize = 10;

/// A learner that drifts sideways with the gripper half closed: somewhere no demonstration goes.
struct Drifter;

impl ChunkSource<SimRobot, Outcome> for Drifter {
    type View = ();
    fn view(&self) -> &() {
        &()
    }
    fn plan(
        &mut self,
        _robot: &SimRobot,
        _obs: &Observation,
        _stage: Option<Stage>,
    ) -> Result<Option<Chunk>, PartError> {
        let step = Action {
            delta_position_m: [0.0, 0.004, 0.002],
            delta_rotation_rad: [0.0; 3],
            gripper_m: 0.03,
        };
        Ok(Some(Chunk {
            actions: vec![step; K],
            note: None,
        }))
    }
}

/// Runs `task` with `learner` driving and the expert taking over after `learner_chunks` chunks
/// for good (or for `expert_chunks`, then handing back).
fn run_with_takeover<S: ChunkSource<SimRobot, Outcome>>(
    task: Task,
    learner: &mut S,
    robot: &mut SimRobot,
    takeover: TakeoverConfig,
) -> (Outcome, Vec<StepRecord>) {
    let scene = robot.world().scene().clone();
    let mut expert = ExpertTakeover::new(
        takeover,
        ExpertConfig::default(),
        &scene,
        task,
        K,
        rng(1, Stream::Takeover, 0),
    );
    let mut steps = StepLog::default();
    let run = run_episode(
        robot,
        Parts {
            source: learner,
            human: &mut expert,
            perturb: None,
            end: &mut TaskEnd::new(task, &scene),
            observer: &mut Recorded {
                episode: 0,
                observer: &mut steps,
            },
        },
    )
    .unwrap();
    (run.outcome, steps.0)
}

/// An active world from the starts of `seed`.
fn world(seed: u64) -> SimRobot {
    let scene = SceneConfig::load_default().unwrap();
    let starts = StartPoses::sample(&scene, seed, 0);
    let mut robot = SimRobot::new(&scene, starts).unwrap();
    start_episode(&mut robot, starts).unwrap();
    robot
}

/// The expert itself as the learner, so the take-over meets a state mid-plan.
fn expert_source(robot: &SimRobot, task: Task) -> ExpertSource<'static> {
    let w = robot.world();
    let tcp = torl_hw::types::Pose::from_isometry(&w.tcp_pose());
    let plan = Expert::new(
        ExpertConfig::default(),
        w.scene(),
        task,
        &tcp,
        w.gripper_opening_m(),
    );
    ExpertSource::new(
        plan,
        w.handles().arm.base_pose,
        PlanFrom::TrueState,
        w.state(),
    )
}

fn first_human(steps: &[StepRecord]) -> &StepRecord {
    steps
        .iter()
        .find(|s| s.source == ControlSource::Human)
        .unwrap()
}

fn for_good(learner_chunks: u32) -> TakeoverConfig {
    TakeoverConfig {
        learner_chunks: [learner_chunks, learner_chunks],
        expert_chunks: 10_000,
    }
}

#[test]
fn an_expert_taking_over_with_the_egg_in_hand_carries_it_on() {
    let mut robot = world(2);
    let mut learner = expert_source(&robot, Task::Egg);
    // 11 chunks of the expert's own plan end with the egg lifted, in transport.
    let (outcome, steps) = run_with_takeover(Task::Egg, &mut learner, &mut robot, for_good(11));
    let first = first_human(&steps);
    assert_eq!(
        first.stage, "egg/transport",
        "taken over in {}",
        first.stage
    );
    // Carried on: the jaws stay closed on the egg until the place (no re-grasp).
    let egg = SceneConfig::load_default().unwrap().egg;
    let reopened = steps
        .iter()
        .filter(|s| s.source == ControlSource::Human && s.stage == "egg/transport")
        .any(|s| s.action[6] > 2.0 * egg.radius_m);
    assert!(!reopened, "the expert let go of the egg it held");
    assert_eq!(outcome, Outcome::Success);
}

#[test]
fn an_expert_taking_over_mid_flip_flips_on_from_there() {
    let mut robot = world(3);
    let mut learner = expert_source(&robot, Task::Latch);
    // 7 chunks of the expert's own plan end with the handle held, turned partway.
    let (outcome, steps) = run_with_takeover(Task::Latch, &mut learner, &mut robot, for_good(7));
    let first = first_human(&steps);
    assert_eq!(first.stage, "latch/flip", "taken over in {}", first.stage);
    assert!(first.latch_angle_rad > 0.1, "{}", first.latch_angle_rad);
    assert!(first.pads_on[2].iter().all(|p| *p), "the handle is held");
    // Flipped on: the jaws never open on the handle before the latch locks.
    let opened_early = steps
        .iter()
        .filter(|s| s.source == ControlSource::Human && !s.latch_locked)
        .any(|s| s.action[6] > 0.05);
    assert!(!opened_early, "the expert let go of the handle mid-flip");
    assert_eq!(outcome, Outcome::Success);
}

#[test]
fn an_expert_rescues_a_learner_that_drove_astray() {
    for task in [Task::Cup, Task::Egg] {
        let mut robot = world(4);
        let (outcome, steps) = run_with_takeover(task, &mut Drifter, &mut robot, for_good(3));
        assert!(
            steps[..3 * K]
                .iter()
                .all(|s| s.source == ControlSource::Policy),
            "{task:?}"
        );
        assert_eq!(outcome, Outcome::Success, "{task:?}");
    }
}

#[test]
fn control_changes_hands_on_the_learners_chunk_boundaries() {
    let mut robot = world(5);
    let takeover = TakeoverConfig {
        learner_chunks: [1, 3],
        expert_chunks: 2,
    };
    let (_, steps) = run_with_takeover(Task::Egg, &mut Drifter, &mut robot, takeover);
    let sources: Vec<ControlSource> = steps.iter().map(|s| s.source).collect();
    let mut blocks: Vec<(ControlSource, usize)> = Vec::new();
    for s in &sources {
        match blocks.last_mut() {
            Some((b, n)) if b == s => *n += 1,
            _ => blocks.push((*s, 1)),
        }
    }
    assert!(blocks.len() >= 4, "{blocks:?}");
    // Every block but the last is whole chunks; the expert's are exactly its two.
    for (source, n) in &blocks[..blocks.len() - 1] {
        assert_eq!(n % K, 0, "{blocks:?}");
        match source {
            ControlSource::Human => assert_eq!(*n, 2 * K, "{blocks:?}"),
            ControlSource::Policy => assert!((K..=3 * K).contains(n), "{blocks:?}"),
        }
    }
}
