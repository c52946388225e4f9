//! One episode of the scripted expert in the latch-box world: reset to the episode's start poses, drive
//! the arm through the `Robot` trait chunk by chunk, label every control step with its ground-truth stage,
//! and end with exactly one outcome.

use crate::belief::NominalBelief;
use crate::coverage::CoverageNoise;
use crate::expert::{Expert, ExpertConfig, PlanCursor};
use crate::operator::SimOperator;
use crate::robot::{CONTROL_PERIOD_S, SimError, SimRobot};
use crate::task::{Outcome, Phase, Progress, Stage, Task, TaskMonitor};
use crate::world::{ObjectState, StartPoses, World, WorldState};
use serde::{Deserialize, Serialize};
use torl_hw::robot::{Lifecycle, Robot, RobotError};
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

/// What the expert plans from.
#[derive(Debug)]
pub enum PlanFrom<'a> {
    /// The true physical state every chunk: the privileged expert.
    TrueState,
    /// A kinematic belief built on the *nominal* scene: movable objects as perceived at the start,
    /// then moving only with the gripper; fixtures, friction and stiffness as the unshifted scene
    /// file says. The expert also plans with that scene. This is the scripted reference, imperfect
    /// under shift.
    Belief(&'a mut NominalBelief),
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
/// acting alongside; stage labels and the outcome always come from the true physical state, and
/// every step is labelled policy or human.
#[allow(clippy::too_many_arguments)]
pub fn run_planned_episode(
    robot: &mut SimRobot,
    task: Task,
    expert: &ExpertConfig,
    episode: u64,
    starts: StartPoses,
    mut plan_from: PlanFrom<'_>,
    mut assist: Assist<'_>,
    observer: &mut dyn EpisodeObserver,
) -> Result<EpisodeResult, EpisodeError> {
    robot.reset(starts)?;
    if robot.lifecycle() == Lifecycle::Unconfigured {
        robot.configure()?;
    }
    robot.activate()?;
    observer.begin(episode, robot.world());
    let scene = robot.world().scene().clone();
    let base = robot.world().handles().arm.base_pose;
    let tcp = Pose::from_isometry(&robot.world().tcp_pose());
    // The reference plans with the belief's (nominal) scene; the world runs the actual one.
    let plan_scene = match &plan_from {
        PlanFrom::TrueState => scene.clone(),
        PlanFrom::Belief(b) => b.scene().clone(),
    };
    let mut planner = PlanCursor::new(Expert::new(
        expert.clone(),
        &plan_scene,
        task,
        &tcp,
        robot.world().gripper_opening_m(),
    ));
    let mut monitor = TaskMonitor::new(task);
    let limit_s = task.time_limit_s(&scene);
    let mut step = 0u64;
    let mut last_gripper = scene.gripper.initial_opening_m;
    if let PlanFrom::Belief(b) = &mut plan_from {
        b.update(&robot.read()?);
    }
    let mut last_stage = Stage {
        subtask: monitor.subtask(),
        phase: Phase::Approach,
    };
    let outcome = loop {
        let human = match &mut assist {
            Assist::Operator(op) => {
                let tcp_now = Pose::from_isometry(&robot.world().tcp_pose());
                op.step(&robot.world().state(), monitor.subtask(), &tcp_now, &scene)
            }
            Assist::Nobody | Assist::Coverage(_) => None,
        };
        let (action, source) = match human {
            // The rest of a chunk planned before the take-over is stale.
            Some(a) => {
                planner.interrupt();
                (a, ControlSource::Human)
            }
            // Once the plan has run out, hold until the outcome settles.
            None => {
                let a = planner
                    .next(|| match &plan_from {
                        PlanFrom::TrueState => robot.world().state(),
                        PlanFrom::Belief(b) => b.state().clone(),
                    })
                    .unwrap_or(Action::hold(last_gripper));
                (a, ControlSource::Policy)
            }
        };
        let label = action;
        let action = match (&mut assist, source) {
            (Assist::Coverage(noise), ControlSource::Policy) => {
                noise.perturb(&label, last_stage.phase)
            }
            _ => label,
        };
        let applied = robot.write(&action)?;
        last_gripper = action.gripper_m;
        robot.advance(CONTROL_PERIOD_S)?;
        step += 1;
        let s = robot.world().state();
        let engaged = matches!(&assist, Assist::Operator(op) if op.engaged());
        let progress = match monitor.update(&s, &scene) {
            Progress::Running(_) if s.t_s >= limit_s => {
                Progress::Done(monitor.final_outcome(&s, &scene))
            }
            // While the operator deals with it, a failure it can still undo is not final.
            Progress::Done(o)
                if engaged && o != Outcome::Success && !o.is_irreversible() && s.t_s < limit_s =>
            {
                Progress::Running(last_stage)
            }
            p => p,
        };
        if let Progress::Running(stage) = progress {
            last_stage = stage;
        }
        let obs = robot.read()?;
        if let PlanFrom::Belief(b) = &mut plan_from {
            b.update(&obs);
        }
        let stage = match progress {
            Progress::Running(stage) => stage.to_string(),
            Progress::Done(o) => o.label(),
        };
        let mut record = StepRecord::new(
            episode,
            step,
            stage,
            obs,
            &action,
            source,
            applied.limits.clone(),
            &s,
        );
        record.label = label.to_array();
        observer.step(&record, robot.world());
        if let Progress::Done(o) = progress {
            break o;
        }
        if action != label {
            // A perturbed step: the rest of the chunk was planned from where the arm no longer is.
            planner.interrupt();
        }
        if source == ControlSource::Human || !applied.unmodified() || action != label {
            // Re-anchor the plan to where the arm was actually sent.
            planner.sync(&Pose::from_isometry(
                &(base * applied.ee_target.to_isometry()),
            ));
        }
    };
    robot.deactivate()?;
    let s = robot.world().state();
    let result = EpisodeResult {
        episode,
        outcome,
        duration_s: s.t_s,
        steps: step,
        starts,
        egg_peak_force_n: s.egg_peak_force_n,
    };
    observer.end(&result);
    Ok(result)
}
