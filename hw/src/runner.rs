//! The one chunk-level episode loop (docs/design.md §1.1). Every episode torl runs — the scripted
//! expert, the scripted and learned references, online adaptation in sim and on the rig — is this
//! loop over a [`Robot`], composed of small parts:
//!
//! - a [`ChunkSource`]: at each chunk boundary the actions of the next chunk (a planner, a
//!   reference, or a reference with a router and a refiner inside the contact windows); told what
//!   ran after every step and after every chunk;
//! - a [`Human`]: who may take over a step (nobody, the simulated operator, the leader arm);
//! - a [`Perturb`], optionally: coverage noise on the policy's actions (demonstrations);
//! - an [`EpisodeEnd`]: the stage label of every step and when the episode ends (the task monitor
//!   in sim; plan end and time limit on the rig);
//! - an [`Observer`]: traces, recordings, dataset writers.
//!
//! # The rules the loop owns (and nothing else repeats)
//! - Every step is labelled [`ControlSource::Policy`] or [`ControlSource::Human`]; a take-over is a
//!   policy → human switch.
//! - **Hold after hand-back**: once the human has acted inside a chunk, the chunk's remaining
//!   steps hold the arm (labelled policy): they were planned from a pose the human has left. A
//!   source that wants to plan afresh after a human step cuts the chunk instead ([`Flow::Replan`]).
//! - When the source has nothing left to plan, the end decides: hold one step and ask again (sim:
//!   until the outcome settles) or end (rig: the plan is complete).
//! - The robot is Active throughout; the caller owns the lifecycle around the episode.

use crate::intervention::{HumanControl, HumanInput};
use crate::robot::{Robot, RobotError};
use crate::stage::Stage;
use crate::types::{Action, Applied, ControlSource, Observation};
use nalgebra::Isometry3;

/// A part's failure, carried through the loop unchanged.
pub type PartError = Box<dyn std::error::Error + Send + Sync>;

/// Why an episode could not run to its end.
#[derive(Debug, thiserror::Error)]
pub enum RunError {
    /// The robot refused a call.
    #[error(transparent)]
    Robot(#[from] RobotError),
    /// A part (source, observer) failed.
    #[error(transparent)]
    Part(PartError),
}

/// The chunk a source plans at a boundary.
#[derive(Debug, Clone, PartialEq)]
pub struct Chunk {
    /// The steps to run, in order (at least one).
    pub actions: Vec<Action>,
    /// What observers are shown of this boundary (route, critic values), if anything.
    pub note: Option<ChunkNote>,
}

/// What an observer is shown of a chunk boundary.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ChunkNote {
    /// The chunk was routed to a contact window's refiner.
    pub routed: bool,
    /// The window whose refiner it was routed to.
    pub window: Option<crate::stage::ContactWindow>,
    /// `Q_task` of the planned chunk, if a critic valued it.
    pub q_task: Option<f32>,
    /// `Q_ic` of the planned chunk, if an IC critic valued it.
    pub q_ic: Option<f32>,
}

/// Whether the rest of a chunk still holds after a step.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Flow {
    /// Run the chunk on.
    Continue,
    /// The rest was planned from a state the arm has left: end the chunk, plan afresh.
    Replan,
}

/// One executed control step, as the parts see it.
#[derive(Debug)]
pub struct StepInfo<'a, O> {
    /// Control step within the episode, from 1.
    pub step: u64,
    /// The observation after the step.
    pub obs: &'a Observation,
    /// The action sent.
    pub action: Action,
    /// The action chosen before any [`Perturb`]: what a demonstration learns.
    pub label: Action,
    /// Who chose it.
    pub source: ControlSource,
    /// The step ran the chunk's planned action (not a human's, not a hold).
    pub ran_planned: bool,
    /// What the robot applied (limits, the TCP target).
    pub applied: &'a Applied,
    /// The step's stage, or the episode's end.
    pub progress: Progress<O>,
}

/// One step of a finished chunk.
#[derive(Debug, Clone, PartialEq)]
pub struct StepDone {
    /// The action sent.
    pub action: Action,
    /// Who chose it.
    pub source: ControlSource,
    /// The step ran the chunk's planned action.
    pub ran_planned: bool,
    /// No limit changed the action.
    pub unmodified: bool,
    /// The TCP target the robot was sent, base frame.
    pub ee_target: Isometry3<f64>,
}

/// A finished chunk: what ran of it.
#[derive(Debug)]
pub struct ChunkRun<'a> {
    /// The executed steps, in order (fewer than planned when cut).
    pub steps: &'a [StepDone],
    /// The steps the chunk had.
    pub planned: usize,
    /// The episode ended inside it.
    pub episode_ended: bool,
}

/// The stage of a step, or the episode's end with its outcome.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Progress<O> {
    /// Running; the stage if the backend can observe one.
    Running(Option<Stage>),
    /// Ended with this outcome.
    Done(O),
}

/// Plans the chunks of an episode that ends with an `O`; see the module docs.
pub trait ChunkSource<R: ?Sized, O> {
    /// What the source believes about the scene, shown to observers (`()` where nothing).
    type View: ?Sized;

    /// The source's current view.
    fn view(&self) -> &Self::View;

    /// Called once with the first observation, before the first boundary.
    fn begin(&mut self, _robot: &R, _obs: &Observation) -> Result<(), PartError> {
        Ok(())
    }

    /// The chunk starting at `obs` in `stage`, or `None` once there is nothing left to plan.
    fn plan(
        &mut self,
        robot: &R,
        obs: &Observation,
        stage: Option<Stage>,
    ) -> Result<Option<Chunk>, PartError>;

    /// Called after every executed step, before observers see it.
    fn after_step(&mut self, _robot: &R, _step: &StepInfo<'_, O>) -> Result<Flow, PartError> {
        Ok(Flow::Continue)
    }

    /// Called when a chunk has ended (run out, cut, or ended with the episode).
    fn chunk_done(&mut self, _robot: &R, _run: &ChunkRun<'_>) -> Result<(), PartError> {
        Ok(())
    }

    /// Called once when the episode has ended with `outcome`; `last` is the observation after its
    /// last step.
    fn finish(&mut self, _robot: &R, _last: &Observation, _outcome: &O) -> Result<(), PartError> {
        Ok(())
    }
}

/// Who may take over a step.
pub trait Human<R: ?Sized> {
    /// Who controls the next step; `commanded` is the last TCP target sent (base frame).
    fn poll(&mut self, robot: &R, commanded: &Isometry3<f64>, stage: Option<Stage>)
    -> HumanControl;

    /// Sees the state after a step, before the episode's end is judged on it (so a human who
    /// reacts to it can hold off a failure they may still undo); `stage` is the stage before that
    /// step. Default: nothing.
    fn watch(&mut self, _robot: &R, _stage: Option<Stage>) {}

    /// The human is dealing with a failure they may still undo (the end waits for them).
    fn engaged(&self) -> bool {
        false
    }
}

/// Nobody takes over: the policy acts at every step.
#[derive(Debug, Clone, Copy, Default)]
pub struct Nobody;

impl<R: ?Sized> Human<R> for Nobody {
    fn poll(&mut self, _: &R, _: &Isometry3<f64>, _: Option<Stage>) -> HumanControl {
        HumanControl::Policy
    }
}

/// A human take-over input (the leader arm, a keyboard switch, a scripted human), if there is one,
/// as a [`Human`].
pub struct Takeover<'a>(pub Option<&'a mut dyn HumanInput>);

impl<R: ?Sized> Human<R> for Takeover<'_> {
    fn poll(&mut self, _: &R, commanded: &Isometry3<f64>, _: Option<Stage>) -> HumanControl {
        match self.0.as_deref_mut() {
            Some(h) => h.poll(commanded),
            None => HumanControl::Policy,
        }
    }
}

/// Disturbs the policy's actions (coverage noise for demonstrations); the label stays.
pub trait Perturb {
    /// The action to send instead of the policy's `label` in `stage`.
    fn perturb(&mut self, label: &Action, stage: Option<Stage>) -> Action;
}

/// Labels every step and decides when the episode ends.
pub trait EpisodeEnd<R: ?Sized> {
    /// How an episode ends.
    type Outcome: Copy;

    /// The stage the episode is in now (`None` where the backend cannot observe stages).
    fn stage(&self) -> Option<Stage>;

    /// After a step: its stage, or the end. `human_engaged` is [`Human::engaged`] after the step.
    fn check(
        &mut self,
        robot: &R,
        obs: &Observation,
        human_engaged: bool,
    ) -> Progress<Self::Outcome>;

    /// The source has nothing left to plan: `None` holds the arm for a step and asks again,
    /// `Some` ends the episode before the next step.
    fn plan_exhausted(&mut self) -> Option<Self::Outcome>;
}

/// Sees the episode step by step.
pub trait Observer<R: ?Sized, V: ?Sized, O> {
    /// Called once before the first step.
    fn begin(&mut self, _robot: &R) {}
    /// Called at every chunk boundary that has a note.
    fn chunk(&mut self, _robot: &R, _note: &ChunkNote, _step: u64, _obs: &Observation) {}
    /// Called after every step, once the source has seen it.
    fn step(&mut self, robot: &R, view: &V, step: &StepInfo<'_, O>);
}

/// Observes nothing.
#[derive(Debug, Clone, Copy, Default)]
pub struct Unobserved;

impl<R: ?Sized, V: ?Sized, O> Observer<R, V, O> for Unobserved {
    fn step(&mut self, _: &R, _: &V, _: &StepInfo<'_, O>) {}
}

/// The parts of one episode.
pub struct Parts<'a, R, S, E>
where
    R: ?Sized,
    E: EpisodeEnd<R> + ?Sized,
    S: ChunkSource<R, E::Outcome> + ?Sized,
{
    /// Plans the chunks.
    pub source: &'a mut S,
    /// May take over.
    pub human: &'a mut dyn Human<R>,
    /// Disturbs the policy's actions, if set.
    pub perturb: Option<&'a mut dyn Perturb>,
    /// Labels steps and ends the episode.
    pub end: &'a mut E,
    /// Sees every step.
    pub observer: &'a mut dyn Observer<R, S::View, E::Outcome>,
}

/// What one episode did.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct EpisodeRun<O> {
    /// How it ended.
    pub outcome: O,
    /// Control steps.
    pub steps: u64,
    /// Steps the human controlled.
    pub human_steps: u64,
    /// Take-overs (policy → human switches).
    pub interventions: u64,
    /// Steps on which a limit changed the action.
    pub limited_steps: u64,
    /// Chunk boundaries.
    pub chunks: u64,
    /// Duration on the robot clock, s.
    pub duration_s: f64,
}

/// Runs one episode on an Active `robot`; see the module docs.
pub fn run_episode<R, S, E>(
    robot: &mut R,
    parts: Parts<'_, R, S, E>,
) -> Result<EpisodeRun<E::Outcome>, RunError>
where
    R: Robot + ?Sized,
    E: EpisodeEnd<R> + ?Sized,
    S: ChunkSource<R, E::Outcome> + ?Sized,
{
    let Parts {
        source,
        human,
        mut perturb,
        end,
        observer,
    } = parts;
    let period_s = robot.spec().control_period_s;
    let t0 = robot.now_s();
    let mut obs = robot.read()?;
    source.begin(robot, &obs).map_err(RunError::Part)?;
    observer.begin(robot);
    let mut commanded = obs.ee_pose.to_isometry();
    let mut last_gripper = obs.gripper_m;
    let (mut steps, mut human_steps, mut interventions, mut limited_steps, mut chunks) =
        (0u64, 0u64, 0u64, 0u64, 0u64);
    let mut was_human = false;
    let outcome = 'episode: loop {
        let (actions, holding) = match source.plan(robot, &obs, end.stage()) {
            Ok(Some(c)) => {
                if let Some(n) = &c.note {
                    observer.chunk(robot, n, steps, &obs);
                }
                (c.actions, false)
            }
            Ok(None) => match end.plan_exhausted() {
                Some(o) => break 'episode o,
                None => (vec![Action::hold(last_gripper)], true),
            },
            Err(e) => return Err(RunError::Part(e)),
        };
        chunks += 1;
        let mut done_steps = Vec::with_capacity(actions.len());
        let mut human_in_chunk = false;
        let mut ended = None;
        for planned in &actions {
            let (label, by, ran_planned) = match human.poll(robot, &commanded, end.stage()) {
                HumanControl::Human(a) => (a, ControlSource::Human, false),
                HumanControl::HumanHold => {
                    (Action::hold(last_gripper), ControlSource::Human, false)
                }
                HumanControl::Policy if human_in_chunk => {
                    (Action::hold(last_gripper), ControlSource::Policy, false)
                }
                HumanControl::Policy => (*planned, ControlSource::Policy, !holding),
            };
            let is_human = by == ControlSource::Human;
            human_in_chunk |= is_human;
            interventions += u64::from(is_human && !was_human);
            was_human = is_human;
            let action = match (perturb.as_deref_mut(), by) {
                (Some(p), ControlSource::Policy) => p.perturb(&label, end.stage()),
                _ => label,
            };
            let applied = robot.write(&action)?;
            commanded = applied.ee_target.to_isometry();
            last_gripper = action.gripper_m;
            robot.advance(period_s)?;
            steps += 1;
            human_steps += u64::from(is_human);
            limited_steps += u64::from(!applied.unmodified());
            obs = robot.read()?;
            human.watch(robot, end.stage());
            let progress = end.check(robot, &obs, human.engaged());
            let info = StepInfo {
                step: steps,
                obs: &obs,
                action,
                label,
                source: by,
                ran_planned,
                applied: &applied,
                progress,
            };
            let flow = source.after_step(robot, &info).map_err(RunError::Part)?;
            observer.step(robot, source.view(), &info);
            done_steps.push(StepDone {
                action,
                source: by,
                ran_planned,
                unmodified: applied.unmodified(),
                ee_target: commanded,
            });
            if let Progress::Done(o) = progress {
                ended = Some(o);
                break;
            }
            if flow == Flow::Replan {
                break;
            }
        }
        let run = ChunkRun {
            steps: &done_steps,
            planned: actions.len(),
            episode_ended: ended.is_some(),
        };
        source.chunk_done(robot, &run).map_err(RunError::Part)?;
        if let Some(o) = ended {
            break 'episode o;
        }
    };
    source
        .finish(robot, &obs, &outcome)
        .map_err(RunError::Part)?;
    Ok(EpisodeRun {
        outcome,
        steps,
        human_steps,
        interventions,
        limited_steps,
        chunks,
        duration_s: robot.now_s() - t0,
    })
}

/// How an episode ended on a backend that cannot judge the task (the rig): success is the
/// operator's verdict, given afterwards.
#[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum RigEnd {
    /// The plan ran to its end.
    PlanComplete,
    /// The time limit was reached first.
    TimeLimit,
}

/// Whether what the arm did has settled, asked while the arm holds after the plan's end.
pub type Settled<'a> = &'a mut dyn FnMut() -> bool;

/// The rig's episode end: the time limit on the robot clock, or the plan's end. Steps carry no
/// stage (the rig cannot observe one). With [`PlanOrTimeLimit::until_settled`] the plan's end
/// holds the arm, step by step, until an observer of the objects says they have settled (a
/// rehearsal's world, whose task monitor then decides), as the simulator's episode end does.
pub struct PlanOrTimeLimit<'a> {
    t0_s: f64,
    limit_s: f64,
    settle: Option<(Settled<'a>, u32)>,
}

impl<'a> PlanOrTimeLimit<'a> {
    /// An episode starting at robot time `t0_s` that may last `limit_s`, s.
    pub fn new(t0_s: f64, limit_s: f64) -> Self {
        PlanOrTimeLimit {
            t0_s,
            limit_s,
            settle: None,
        }
    }

    /// After the plan's end, holds the arm until `settled` says so, for at most `max_steps`
    /// control steps (and never past the time limit).
    pub fn until_settled(mut self, settled: Settled<'a>, max_steps: u32) -> Self {
        self.settle = Some((settled, max_steps));
        self
    }
}

impl<R: ?Sized> EpisodeEnd<R> for PlanOrTimeLimit<'_> {
    type Outcome = RigEnd;

    fn stage(&self) -> Option<Stage> {
        None
    }

    fn check(&mut self, _robot: &R, obs: &Observation, _human_engaged: bool) -> Progress<RigEnd> {
        if obs.t_s - self.t0_s >= self.limit_s {
            Progress::Done(RigEnd::TimeLimit)
        } else {
            Progress::Running(None)
        }
    }

    fn plan_exhausted(&mut self) -> Option<RigEnd> {
        if let Some((settled, left)) = self.settle.as_mut()
            && *left > 0
            && !settled()
        {
            *left -= 1;
            return None;
        }
        Some(RigEnd::PlanComplete)
    }
}
