//! One episode of the scripted expert in the latch-box world: reset to the episode's start poses, drive
//! the arm through the `Robot` trait chunk by chunk (the one loop of `torl_hw::runner`, composed of
//! the simulator's parts in [`crate::parts`]), label every control step with its ground-truth stage,
//! and end with exactly one outcome. Also the step record and result every simulated episode writes.

use crate::coverage::CoverageNoise;
use crate::expert::{Expert, ExpertConfig};
use crate::operator::SimOperator;
pub use crate::parts::PlanFrom;
use crate::parts::{ExpertSource, Operator, Recorded, TaskEnd, episode_result, start_episode};
use crate::robot::{SimError, SimRobot};
use crate::task::{Outcome, Task};
use crate::world::{ObjectState, StartPoses, World, WorldState};
use serde::{Deserialize, Serialize};
use torl_hw::robot::{Robot, RobotError};
use torl_hw::runner::{ChunkNote, Human, Nobody, Parts, Perturb, RunError, run_episode};
use torl_hw::types::{Action, ControlSource, LimitEvent, Observation, Pose};

/// Errors running an episode.
#[derive(Debug, thiserror::Error)]
pub enum EpisodeError {
    /// The world could not be rebuilt.
    #[error(transparent)]
    Sim(#[from] SimError),
    /// The robot refused a call.
    #[error(transparent)]
    Robot(#[from] RobotError),
    /// The episode loop stopped.
    #[error(transparent)]
    Run(#[from] RunError),
}

/// What one control step looked like (one trace line).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct StepRecord {
    /// Episode index.
    pub episode: u64,
    /// Control step within the episode.
    pub step: u64,
    /// Simulated time at the end of the step, s.
    pub t_s: f64,
    /// Ground-truth stage (e.g. `cup/insert`), or the outcome label on the last step.
    pub stage: String,
    /// Measured joint positions, rad.
    pub q_rad: [f64; 6],
    /// Measured pad opening, m.
    pub gripper_m: f64,
    /// TCP pose from FK of the measured joints, robot base frame.
    pub ee_pose: Pose,
    /// The TCP target the commander held after the step, robot base frame (absent in traces
    /// written before it was recorded: read as the identity).
    #[serde(default = "identity_pose")]
    pub ee_target: Pose,
    /// The action sent `[dx, dy, dz, rx, ry, rz, gripper]`.
    pub action: [f64; 7],
    /// The action the planner (or the operator) chose, before any coverage perturbation: what a
    /// demonstration dataset learns. Equal to `action` unless [`Assist::Coverage`] perturbed it.
    #[serde(default)]
    pub label: [f64; 7],
    /// Who chose the action (the scripted expert drives as the policy).
    pub source: ControlSource,
    /// Limits that changed the action.
    pub limits: Vec<LimitEvent>,
    /// The cup (world frame).
    pub cup: ObjectState,
    /// The egg (world frame).
    pub egg: ObjectState,
    /// Egg broken flag.
    pub egg_broken: bool,
    /// Latch hinge angle, rad.
    pub latch_angle_rad: f64,
    /// Latch locked flag.
    pub latch_locked: bool,
    /// Pads touching the cup / egg / latch `[left, right]`.
    pub pads_on: [[bool; 2]; 3],
    /// Latest sensed fingertip wrench `[L fx fy fz τx τy τz, R …]` (pad frames, N and N·m), if sampled yet.
    pub wrench: Option<[f64; 12]>,
    /// Time of that tactile sample, s.
    pub tactile_stamp_s: Option<f64>,
    /// Latest sensed taxel forces, left pad then right pad (2 × 48 × 3, N); left empty unless asked for.
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub taxels_n: Vec<[f64; 3]>,
}

fn identity_pose() -> Pose {
    Pose::IDENTITY
}

impl StepRecord {
    /// The record of control step `step` of `episode`: the observation after it, the action sent and
    /// who chose it, the limits that changed it, and the true physical state `s`.
    #[allow(clippy::too_many_arguments)]
    pub fn new(
        episode: u64,
        step: u64,
        stage: String,
        obs: Observation,
        action: &Action,
        source: ControlSource,
        limits: Vec<LimitEvent>,
        s: &WorldState,
    ) -> Self {
        StepRecord {
            episode,
            step,
            t_s: s.t_s,
            stage,
            q_rad: obs.q_rad,
            gripper_m: obs.gripper_m,
            ee_pose: obs.ee_pose,
            ee_target: obs.ee_target,
            action: action.to_array(),
            label: action.to_array(),
            source,
            limits,
            cup: s.cup,
            egg: s.egg,
            egg_broken: s.egg_broken,
            latch_angle_rad: s.latch_angle_rad,
            latch_locked: s.latch_locked,
            pads_on: [s.pads_on_cup, s.pads_on_egg, s.pads_on_latch],
            wrench: obs.tactile.as_ref().map(|t| t.wrench),
            tactile_stamp_s: obs.tactile.as_ref().map(|t| t.stamp_s),
            taxels_n: obs.tactile.map(|t| t.taxels_n).unwrap_or_default(),
        }
    }
}

/// How an episode ended.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct EpisodeResult {
    /// Episode index.
    pub episode: u64,
    /// The outcome label.
    pub outcome: Outcome,
    /// Simulated duration, s.
    pub duration_s: f64,
    /// Control steps.
    pub steps: u64,
    /// Object start poses.
    pub starts: StartPoses,
    /// Largest windowed contact force on the egg, N.
    pub egg_peak_force_n: f64,
}

/// Sees an episode step by step together with the world: recorders and visualisers.
pub trait EpisodeObserver {
    /// Called once after the reset, before the first step.
    fn begin(&mut self, episode: u64, world: &World);
    /// Called at a chunk boundary with what the loop shows of it (route, critic values), at
    /// control step `step` and time `t_s`.
    fn chunk(&mut self, _episode: u64, _note: &ChunkNote, _step: u64, _t_s: f64) {}
    /// Called after every control step.
    fn step(&mut self, record: &StepRecord, world: &World);
    /// Called once with the result.
    fn end(&mut self, result: &EpisodeResult);
}

/// Adapts a per-step closure to an observer.
struct StepFn<'a>(&'a mut dyn FnMut(&StepRecord));

impl EpisodeObserver for StepFn<'_> {
    fn begin(&mut self, _episode: u64, _world: &World) {}
    fn step(&mut self, record: &StepRecord, _world: &World) {
        (self.0)(record);
    }
    fn end(&mut self, _result: &EpisodeResult) {}
}

/// Keeps every control step's record, in order (for tests and offline analysis).
#[derive(Debug, Default)]
pub struct StepLog(pub Vec<StepRecord>);

impl EpisodeObserver for StepLog {
    fn begin(&mut self, _episode: u64, _world: &World) {}
    fn step(&mut self, record: &StepRecord, _world: &World) {
        self.0.push(record.clone());
    }
    fn end(&mut self, _result: &EpisodeResult) {}
}

/// Runs one expert episode of `task` from `starts`; `on_step` sees every control step.
pub fn run_expert_episode(
    robot: &mut SimRobot,
    task: Task,
    expert: &ExpertConfig,
    episode: u64,
    starts: StartPoses,
    on_step: &mut dyn FnMut(&StepRecord),
) -> Result<EpisodeResult, EpisodeError> {
    run_observed_episode(robot, task, expert, episode, starts, &mut StepFn(on_step))
}

/// Runs one expert episode of `task` from `starts`; `observer` sees the world at every control step.
pub fn run_observed_episode(
    robot: &mut SimRobot,
    task: Task,
    expert: &ExpertConfig,
    episode: u64,
    starts: StartPoses,
    observer: &mut dyn EpisodeObserver,
) -> Result<EpisodeResult, EpisodeError> {
    run_planned_episode(
        robot,
        task,
        expert,
        episode,
        starts,
        PlanFrom::TrueState,
        Assist::Nobody,
        observer,
    )
}

/// Who acts in an episode besides the planner.
#[derive(Debug)]
pub enum Assist<'a> {
    /// Nobody: the planner alone.
    Nobody,
    /// The simulated operator may take over (online collection only).
    Operator(&'a mut SimOperator),
    /// Coverage perturbations of the planner's actions, which it then corrects (demonstrations).
    Coverage(&'a mut CoverageNoise),
}

/// Runs one expert episode of `task` from `starts`, planned from `plan_from`, with `assist`
/// acting alongside: the one episode loop (`torl_hw::runner`) with the expert as its chunk
/// source and the task monitor as its end. Stage labels and the outcome always come from the true
/// physical state, and every step is labelled policy or human.
#[allow(clippy::too_many_arguments)]
pub fn run_planned_episode(
    robot: &mut SimRobot,
    task: Task,
    expert: &ExpertConfig,
    episode: u64,
    starts: StartPoses,
    plan_from: PlanFrom<'_>,
    assist: Assist<'_>,
    observer: &mut dyn EpisodeObserver,
) -> Result<EpisodeResult, EpisodeError> {
    start_episode(robot, starts)?;
    let scene = robot.world().scene().clone();
    let base = robot.world().handles().arm.base_pose;
    let tcp = Pose::from_isometry(&robot.world().tcp_pose());
    // The reference plans with the belief's (nominal) scene; the world runs the actual one.
    let plan_scene = match &plan_from {
        PlanFrom::TrueState => scene.clone(),
        PlanFrom::Belief(b) => b.scene().clone(),
    };
    let plan = Expert::new(
        expert.clone(),
        &plan_scene,
        task,
        &tcp,
        robot.world().gripper_opening_m(),
    );
    let mut source = ExpertSource::new(plan, base, plan_from, robot.world().state());
    let mut end = TaskEnd::new(task, &scene);
    let (mut nobody, mut operator, mut perturb): (
        _,
        Option<Operator<'_>>,
        Option<&mut dyn Perturb>,
    ) = (Nobody, None, None);
    match assist {
        Assist::Nobody => {}
        Assist::Operator(op) => operator = Some(Operator::new(op, &scene)),
        Assist::Coverage(noise) => perturb = Some(noise),
    }
    let human: &mut dyn Human<SimRobot> = match operator.as_mut() {
        Some(op) => op,
        None => &mut nobody,
    };
    let run = run_episode(
        robot,
        Parts {
            source: &mut source,
            human,
            perturb,
            end: &mut end,
            observer: &mut Recorded { episode, observer },
        },
    )?;
    robot.deactivate()?;
    let result = episode_result(robot, episode, run.outcome, run.steps, starts);
    observer.end(&result);
    Ok(result)
}
