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
    Observer, Parts, PlanOrTimeLimit, RunError, Settled, StepInfo, Takeover, run_episode,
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
        (self.on_step)(&rig_step_record(
            self.episode,
            self.t0_s,
            UNLABELLED_STAGE.into(),
            step,
            Some(s),
        ));
    }
}

/// The [`StepRecord`] of one step on a backend that cannot see the objects: what the robot
/// observed and was sent (the sent action is also the label), times (the step's and its tactile
/// sample's) from `t0_s` on the robot clock, `stage`, and the objects as `objects` believes them (`None`: zero poses, nothing
/// touched).
pub fn rig_step_record<O>(
    episode: u64,
    t0_s: f64,
    stage: String,
    step: &StepInfo<'_, O>,
    objects: Option<&WorldState>,
) -> StepRecord {
    let obs = step.obs;
    let nothing = crate::world::ObjectState {
        position_m: [0.0; 3],
        quaternion_xyzw: Pose::IDENTITY.quaternion_xyzw,
        speed_m_s: 0.0,
        tilt_rad: 0.0,
    };
    StepRecord {
        episode,
        step: step.step,
        t_s: obs.t_s - t0_s,
        stage,
        q_rad: obs.q_rad,
        gripper_m: obs.gripper_m,
        ee_pose: obs.ee_pose,
        ee_target: obs.ee_target,
        action: step.action.to_array(),
        label: step.action.to_array(),
        source: step.source,
        limits: step.applied.limits.clone(),
        cup: objects.map_or(nothing, |s| s.cup),
        egg: objects.map_or(nothing, |s| s.egg),
        egg_broken: false,
        latch_angle_rad: objects.map_or(0.0, |s| s.latch_angle_rad),
        latch_locked: objects.is_some_and(|s| s.latch_locked),
        pads_on: objects.map_or([[false; 2]; 3], |s| {
            [s.pads_on_cup, s.pads_on_egg, s.pads_on_latch]
        }),
        wrench: obs.tactile.as_ref().map(|t| t.wrench),
        tactile_stamp_s: obs.tactile.as_ref().map(|t| t.stamp_s - t0_s),
        taxels_n: Vec::new(),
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
    run_belief_episode_settled(robot, belief, spec, human, on_step, None)
}

/// [`run_belief_episode`], holding the arm after the plan's end until `settle` says the objects
/// have settled, for at most its number of steps ([`PlanOrTimeLimit::until_settled`]).
pub fn run_belief_episode_settled(
    robot: &mut dyn Robot,
    belief: &mut NominalBelief,
    spec: &RigEpisodeSpec,
    human: Option<&mut dyn HumanInput>,
    on_step: &mut dyn FnMut(&StepRecord),
    settle: Option<(Settled<'_>, u32)>,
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
    if let Some((settled, steps)) = settle {
        end = end.until_settled(settled, steps);
    }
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
