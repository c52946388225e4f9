//! One episode through any [`Robot`] with the expert planning on the [`NominalBelief`]: the rig's
//! policy path. It runs unchanged on the simulator, so the path can be tested with physics.
//!
//! The loop is the one `episode::run_observed_episode` uses: K-step chunks, one `write` and one
//! `advance` per control step, and the plan re-anchored when limits changed an action. It knows
//! nothing about the world, though. No physical outcome or stage label can come from it. The
//! episode ends when the plan has run out or the time limit is reached. A human may take over at
//! any step through [`HumanInput`]; those steps are labelled [`ControlSource::Human`].

use crate::belief::NominalBelief;
use crate::episode::StepRecord;
use crate::expert::{Expert, ExpertConfig, PlanCursor};
use crate::task::Task;
use nalgebra::Isometry3;
use serde::{Deserialize, Serialize};
use torl_hw::intervention::{HumanControl, HumanInput};
use torl_hw::robot::{Robot, RobotError};
use torl_hw::types::{Action, ControlSource, Pose};

/// Stage label on steps of a backend that cannot observe stages.
pub const UNLABELLED_STAGE: &str = "unlabelled";

/// How a belief episode ended.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum RigEnd {
    /// The expert's plan ran to its end.
    PlanComplete,
    /// The time limit was reached first.
    TimeLimit,
}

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

/// Runs one episode on an Active `robot`; the caller activates and deactivates it.
pub fn run_belief_episode(
    robot: &mut dyn Robot,
    belief: &mut NominalBelief,
    spec: &RigEpisodeSpec,
    mut human: Option<&mut dyn HumanInput>,
    on_step: &mut dyn FnMut(&StepRecord),
) -> Result<RigEpisodeResult, RobotError> {
    let t0 = robot.now_s();
    let obs = robot.read()?;
    let base = *belief.base_pose();
    belief.update(&obs);
    let tcp_world = Pose::from_isometry(&(base * obs.ee_pose.to_isometry()));
    let scene = belief.scene().clone();
    let mut planner = PlanCursor::new(Expert::new(
        spec.expert.clone(),
        &scene,
        spec.task,
        &tcp_world,
        obs.gripper_m,
    ));
    let mut commanded: Isometry3<f64> = obs.ee_pose.to_isometry();
    let mut last_gripper = obs.gripper_m;
    let (mut step, mut human_steps, mut limited_steps) = (0u64, 0u64, 0u64);
    let end = loop {
        let control = match human.as_deref_mut() {
            Some(h) => h.poll(&commanded),
            None => HumanControl::Policy,
        };
        let (action, source) = match control {
            HumanControl::Policy => match planner.next(|| belief.state().clone()) {
                Some(a) => (a, ControlSource::Policy),
                None => break RigEnd::PlanComplete,
            },
            // The rest of a chunk planned before the take-over is stale: drop it, replan after.
            HumanControl::Human(a) => {
                planner.interrupt();
                (a, ControlSource::Human)
            }
            HumanControl::HumanHold => {
                planner.interrupt();
                (Action::hold(last_gripper), ControlSource::Human)
            }
        };
        let applied = robot.write(&action)?;
        robot.advance(spec.control_period_s)?;
        step += 1;
        last_gripper = action.gripper_m;
        commanded = applied.ee_target.to_isometry();
        let obs = robot.read()?;
        let s = belief.update(&obs).clone();
        if !applied.unmodified() {
            limited_steps += 1;
        }
        if source == ControlSource::Human {
            human_steps += 1;
        }
        on_step(&StepRecord {
            episode: spec.episode,
            step,
            t_s: obs.t_s - t0,
            stage: UNLABELLED_STAGE.into(),
            q_rad: obs.q_rad,
            gripper_m: obs.gripper_m,
            ee_pose: obs.ee_pose,
            action: action.to_array(),
            label: action.to_array(),
            source,
            limits: applied.limits.clone(),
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
        if obs.t_s - t0 >= spec.time_limit_s {
            break RigEnd::TimeLimit;
        }
        if source == ControlSource::Human || !applied.unmodified() {
            // Re-anchor the plan to where the arm was actually sent.
            planner.sync(&Pose::from_isometry(&(base * commanded)));
        }
    };
    Ok(RigEpisodeResult {
        episode: spec.episode,
        end,
        duration_s: robot.now_s() - t0,
        steps: step,
        human_steps,
        limited_steps,
    })
}
