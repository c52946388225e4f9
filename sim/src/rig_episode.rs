//! One episode through any [`Robot`] with the expert planning on the [`NominalBelief`]: the rig's
//! policy path. It runs unchanged on the simulator, so the path can be tested with physics.
//!
//! It is the one episode loop (`torl_hw::runner`) with the expert as chunk source on the belief,
//! a human through [`HumanInput`] (those steps are labelled [`ControlSource::Human`]) and the rig's
//! end: the plan has run out or the time limit is reached. It knows nothing about the world, so
//! no physical outcome or stage label can come from it.
//!
//! [`ControlSource::Human`]: torl_hw::types::ControlSource::Human

use crate::belief::NominalBelief;
use crate::episode::StepRecord;
use crate::expert::{Expert, ExpertConfig};
use crate::parts::{ExpertSource, PlanFrom};
use crate::task::Task;
use crate::world::WorldState;
use serde::{Deserialize, Serialize};
use torl_hw::intervention::HumanInput;
use torl_hw::robot::Robot;
pub use torl_hw::runner::RigEnd;
use torl_hw::runner::{
    Observer, Parts, PlanOrTimeLimit, RunError, StepInfo, Takeover, run_episode,
};
use torl_hw::types::Pose;

/// Stage label on steps of a backend that cannot observe stages.
pub const UNLABELLED_STAGE: &str = "unlabelled";

/// The result of one belief episode; success is for the operator (or the sim) to judge.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct RigEpisodeResult {
    /// Episode index.
    pub episode: u64,
    /// How it ended.
    pub end: RigEnd,
    /// Duration on the robot clock, s.
    pub duration_s: f64,
    /// Control steps.
    pub steps: u64,
    /// Steps the human controlled.
    pub human_steps: u64,
    /// Steps on which a limit changed the action.
    pub limited_steps: u64,
}

/// The settings of one belief episode.
#[derive(Debug, Clone)]
pub struct RigEpisodeSpec {
    /// The task to plan.
    pub task: Task,
    /// The expert's settings.
    pub expert: ExpertConfig,
    /// Episode index.
    pub episode: u64,
    /// Longest episode, s (the task's time limit unless shorter).
    pub time_limit_s: f64,
    /// Control period, s.
    pub control_period_s: f64,
}

/// Every step as a [`StepRecord`] of what the belief holds (no stage: the rig cannot see one).
struct BeliefTrace<'f> {
    episode: u64,
    t0_s: f64,
    on_step: &'f mut dyn FnMut(&StepRecord),
}

impl<R: ?Sized> Observer<R, WorldState, RigEnd> for BeliefTrace<'_> {
    fn step(&mut self, _robot: &R, s: &WorldState, step: &StepInfo<'_, RigEnd>) {
        let obs = step.obs;
        (self.on_step)(&StepRecord {
            episode: self.episode,
            step: step.step,
            t_s: obs.t_s - self.t0_s,
            stage: UNLABELLED_STAGE.into(),
            q_rad: obs.q_rad,
            gripper_m: obs.gripper_m,
            ee_pose: obs.ee_pose,
            ee_target: obs.ee_target,
            action: step.action.to_array(),
            label: step.action.to_array(),
            source: step.source,
            limits: step.applied.limits.clone(),
            cup: s.cup,
            egg: s.egg,
            egg_broken: false,
            latch_angle_rad: s.latch_angle_rad,
            latch_locked: s.latch_locked,
            pads_on: [s.pads_on_cup, s.pads_on_egg, s.pads_on_latch],
            wrench: obs.tactile.as_ref().map(|t| t.wrench),
            tactile_stamp_s: obs.tactile.as_ref().map(|t| t.stamp_s),
            taxels_n: Vec::new(),
        });
    }
}

/// Runs one episode on an Active `robot`; the caller activates and deactivates it.
pub fn run_belief_episode(
    robot: &mut dyn Robot,
    belief: &mut NominalBelief,
    spec: &RigEpisodeSpec,
    human: Option<&mut dyn HumanInput>,
    on_step: &mut dyn FnMut(&StepRecord),
) -> Result<RigEpisodeResult, RunError> {
    let t0 = robot.now_s();
    let obs = robot.read()?;
    let base = *belief.base_pose();
    belief.update(&obs);
    let tcp_world = Pose::from_isometry(&(base * obs.ee_pose.to_isometry()));
    let plan = Expert::new(
        spec.expert.clone(),
        &belief.scene().clone(),
        spec.task,
        &tcp_world,
        obs.gripper_m,
    );
    let initial = belief.state().clone();
    let mut source = ExpertSource::new(plan, base, PlanFrom::Belief(belief), initial);
    let mut end = PlanOrTimeLimit::new(t0, spec.time_limit_s);
    let mut takeover = Takeover(human);
    let mut observer = BeliefTrace {
        episode: spec.episode,
        t0_s: t0,
        on_step,
    };
    let run = run_episode(
        robot,
        Parts {
            source: &mut source,
            human: &mut takeover,
            perturb: None,
            end: &mut end,
            observer: &mut observer,
        },
    )?;
    Ok(RigEpisodeResult {
        episode: spec.episode,
        end: run.outcome,
        duration_s: run.duration_s,
        steps: run.steps,
        human_steps: run.human_steps,
        limited_steps: run.limited_steps,
    })
}
