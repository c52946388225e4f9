//! The simulator's parts of the one episode loop (`torl_hw::runner`): the task monitor as the
//! episode's end, the simulated operator as its human, coverage noise as its perturbation, the
//! scripted expert as a chunk source (planning from the true state or from a nominal belief), and
//! the adapter that turns every step into a [`StepRecord`] for an [`EpisodeObserver`].
//!
//! Stage labels and outcomes always come from the true physical state here.

use crate::belief::NominalBelief;
use crate::coverage::CoverageNoise;
use crate::episode::{EpisodeObserver, StepRecord};
use crate::expert::{Expert, PlanCursor};
use crate::operator::{Seen, SimOperator};
use crate::robot::SimRobot;
use crate::scene::SceneConfig;
use crate::task::{Outcome, Phase, Progress, Stage, Task, TaskMonitor};
use crate::world::WorldState;
use nalgebra::Isometry3;
use torl_hw::intervention::HumanControl;
use torl_hw::robot::Robot;
use torl_hw::runner::{
    self, Chunk, ChunkNote, ChunkSource, EpisodeEnd, Flow, Human, Observer, PartError, Perturb,
    StepInfo,
};
use torl_hw::types::{Action, ControlSource, Observation, Pose};

/// The task monitor as the episode's end: every step's ground-truth stage, the outcome when the
/// task succeeds or fails, the final outcome at the time limit. While the operator deals with a
/// failure it can still undo, that failure is not final.
pub struct TaskEnd {
    monitor: TaskMonitor,
    scene: SceneConfig,
    limit_s: f64,
    last: Stage,
}

impl TaskEnd {
    /// The end of a `task` episode in `scene` (its time limit from the scene).
    pub fn new(task: Task, scene: &SceneConfig) -> Self {
        let monitor = TaskMonitor::new(task);
        TaskEnd {
            last: Stage {
                subtask: monitor.subtask(),
                phase: Phase::Approach,
            },
            limit_s: task.time_limit_s(scene),
            scene: scene.clone(),
            monitor,
        }
    }

    /// The time limit, s.
    pub fn limit_s(&self) -> f64 {
        self.limit_s
    }
}

impl EpisodeEnd<SimRobot> for TaskEnd {
    type Outcome = Outcome;

    fn stage(&self) -> Option<Stage> {
        Some(Stage {
            subtask: self.monitor.subtask(),
            phase: self.last.phase,
        })
    }

    fn check(
        &mut self,
        robot: &SimRobot,
        _obs: &Observation,
        human_engaged: bool,
    ) -> runner::Progress<Outcome> {
        let s = robot.world().state();
        let progress = match self.monitor.update(&s, &self.scene) {
            Progress::Running(_) if s.t_s >= self.limit_s => {
                Progress::Done(self.monitor.final_outcome(&s, &self.scene))
            }
            Progress::Done(o)
                if human_engaged
                    && o != Outcome::Success
                    && !o.is_irreversible()
                    && s.t_s < self.limit_s =>
            {
                Progress::Running(self.last)
            }
            p => p,
        };
        match progress {
            Progress::Running(stage) => {
                self.last = stage;
                runner::Progress::Running(Some(stage))
            }
            Progress::Done(o) => runner::Progress::Done(o),
        }
    }

    /// Once the plan has run out, hold until the outcome settles.
    fn plan_exhausted(&mut self) -> Option<Outcome> {
        None
    }
}

/// The simulated operator as the episode's human (online collection, or a shadow in evaluation).
pub struct Operator<'a> {
    operator: &'a mut SimOperator,
    scene: SceneConfig,
    /// The state the operator watched after the last step; the next poll sees the same one.
    watched: Option<WorldState>,
}

impl<'a> Operator<'a> {
    /// `operator` watching episodes in `scene`.
    pub fn new(operator: &'a mut SimOperator, scene: &SceneConfig) -> Self {
        Operator {
            operator,
            scene: scene.clone(),
            watched: None,
        }
    }
}

impl Operator<'_> {
    /// True when the operator is a shadow that never acts.
    pub fn is_shadow(&self) -> bool {
        self.operator.is_shadow()
    }

    /// When the operator first took over (a shadow: would have), s.
    pub fn first_takeover_s(&self) -> Option<f64> {
        self.operator.interventions().first().map(|i| i.started_s)
    }

    /// What triggered that first take-over.
    pub fn first_trigger(&self) -> Option<crate::operator::Trigger> {
        self.operator.interventions().first().map(|i| i.trigger)
    }

    /// Runs `f` on what the operator sees of `robot` during `stage`.
    fn see<T>(
        &mut self,
        robot: &SimRobot,
        stage: Stage,
        f: impl FnOnce(&mut SimOperator, &Seen<'_>) -> T,
    ) -> T {
        let world = robot.world();
        let tcp = Pose::from_isometry(&world.tcp_pose());
        // Nothing moves between the watch after a step and the poll before the next one.
        let state = match self.watched.take() {
            Some(s) if s.t_s == world.time_s() => s,
            _ => world.state(),
        };
        let sensed = world.sensed_wrench();
        let seen = Seen {
            state: &state,
            subtask: stage.subtask,
            tcp: &tcp,
            scene: &self.scene,
            sensed: sensed.as_ref(),
        };
        let out = f(self.operator, &seen);
        self.watched = Some(state);
        out
    }
}

impl Human<SimRobot> for Operator<'_> {
    fn poll(
        &mut self,
        robot: &SimRobot,
        _commanded: &Isometry3<f64>,
        stage: Option<Stage>,
    ) -> HumanControl {
        let Some(stage) = stage else {
            return HumanControl::Policy;
        };
        match self.see(robot, stage, |op, seen| op.step(seen)) {
            Some(a) => HumanControl::Human(a),
            None => HumanControl::Policy,
        }
    }

    fn watch(&mut self, robot: &SimRobot, stage: Option<Stage>) {
        if let Some(stage) = stage {
            self.see(robot, stage, |op, seen| op.watch(seen));
        }
    }

    fn engaged(&self) -> bool {
        self.operator.engaged()
    }
}

impl Perturb for CoverageNoise {
    fn perturb(&mut self, label: &Action, stage: Option<Stage>) -> Action {
        let phase = stage.map_or(Phase::Approach, |s| s.phase);
        CoverageNoise::perturb(self, label, phase)
    }
}

/// What the expert plans from.
#[derive(Debug)]
pub enum PlanFrom<'a> {
    /// The true physical state every chunk: the privileged expert.
    TrueState,
    /// A kinematic belief built on the *nominal* scene: movable objects as perceived at the start,
    /// then moving only with the gripper; fixtures, friction and stiffness as the unshifted scene
    /// file says. The expert also plans with that scene. This is the scripted reference, imperfect
    /// under shift, and the rig's only view of the objects.
    Belief(&'a mut NominalBelief),
}

/// The scripted expert as a chunk source.
///
/// A boundary plans the next chunk on a copy of the plan; the plan itself advances only by the
/// steps that ran its actions, so a human who holds control meanwhile skips nothing. After a
/// human's or a perturbed step the rest of the chunk is stale and the chunk is cut; after any
/// step a limit changed, a human's or a perturbed one, the plan re-anchors to the TCP target the
/// robot was actually sent.
pub struct ExpertSource<'a> {
    cursor: PlanCursor,
    plan_from: PlanFrom<'a>,
    base: Isometry3<f64>,
    /// The state the current chunk was planned from (what observers see under `TrueState`).
    planned_from: WorldState,
}

impl<'a> ExpertSource<'a> {
    /// `expert`'s plan as a chunk source, planning from `plan_from`; the arm base sits at `base`
    /// (world frame) and `initial` is the state the episode starts in.
    pub fn new(
        expert: Expert,
        base: Isometry3<f64>,
        plan_from: PlanFrom<'a>,
        initial: WorldState,
    ) -> Self {
        ExpertSource {
            cursor: PlanCursor::new(expert),
            plan_from,
            base,
            planned_from: initial,
        }
    }

    fn begin_with(&mut self, obs: &Observation) {
        if let PlanFrom::Belief(b) = &mut self.plan_from {
            b.update(obs);
        }
    }

    fn plan_with(&mut self, truth: impl FnOnce() -> WorldState) -> Option<Chunk> {
        if self.cursor.finished() {
            return None;
        }
        self.planned_from = match &self.plan_from {
            PlanFrom::TrueState => truth(),
            PlanFrom::Belief(b) => b.state().clone(),
        };
        let mut ahead = self.cursor.clone();
        let state = &self.planned_from;
        let actions: Vec<Action> = std::iter::from_fn(|| ahead.next(|| state.clone()))
            .take(self.cursor.chunk_len())
            .collect();
        Some(Chunk {
            actions,
            note: None,
        })
    }

    fn after_step_with<O>(&mut self, step: &StepInfo<'_, O>) -> Flow {
        if step.ran_planned {
            let state = &self.planned_from;
            self.cursor.next(|| state.clone());
        }
        if let PlanFrom::Belief(b) = &mut self.plan_from {
            b.update(step.obs);
        }
        let human = step.source == ControlSource::Human;
        let perturbed = step.action != step.label;
        if human || perturbed {
            self.cursor.interrupt();
        }
        if human || perturbed || !step.applied.unmodified() {
            self.cursor.sync(&Pose::from_isometry(
                &(self.base * step.applied.ee_target.to_isometry()),
            ));
        }
        if human || perturbed {
            Flow::Replan
        } else {
            Flow::Continue
        }
    }

    fn view_state(&self) -> &WorldState {
        match &self.plan_from {
            PlanFrom::TrueState => &self.planned_from,
            PlanFrom::Belief(b) => b.state(),
        }
    }
}

impl<O> ChunkSource<SimRobot, O> for ExpertSource<'_> {
    type View = WorldState;

    fn view(&self) -> &WorldState {
        self.view_state()
    }

    fn begin(&mut self, _robot: &SimRobot, obs: &Observation) -> Result<(), PartError> {
        self.begin_with(obs);
        Ok(())
    }

    fn plan(
        &mut self,
        robot: &SimRobot,
        _obs: &Observation,
        _stage: Option<Stage>,
    ) -> Result<Option<Chunk>, PartError> {
        Ok(self.plan_with(|| robot.world().state()))
    }

    fn after_step(&mut self, _robot: &SimRobot, step: &StepInfo<'_, O>) -> Result<Flow, PartError> {
        Ok(self.after_step_with(step))
    }
}

/// On a backend without a world (the rig), the expert plans on its belief only.
impl<'r, O> ChunkSource<dyn Robot + 'r, O> for ExpertSource<'_> {
    type View = WorldState;

    fn view(&self) -> &WorldState {
        self.view_state()
    }

    fn begin(&mut self, _robot: &(dyn Robot + 'r), obs: &Observation) -> Result<(), PartError> {
        self.begin_with(obs);
        Ok(())
    }

    fn plan(
        &mut self,
        _robot: &(dyn Robot + 'r),
        _obs: &Observation,
        _stage: Option<Stage>,
    ) -> Result<Option<Chunk>, PartError> {
        if matches!(self.plan_from, PlanFrom::TrueState) {
            return Err(
                "the expert cannot plan from the true state on a backend without one".into(),
            );
        }
        let fallback = self.planned_from.clone();
        Ok(self.plan_with(|| fallback))
    }

    fn after_step(
        &mut self,
        _robot: &(dyn Robot + 'r),
        step: &StepInfo<'_, O>,
    ) -> Result<Flow, PartError> {
        Ok(self.after_step_with(step))
    }
}

/// An [`EpisodeObserver`] as the loop's observer: every step becomes a [`StepRecord`] of the true
/// physical state, labelled with its stage or, on the last step, the outcome.
pub struct Recorded<'a> {
    /// Episode index.
    pub episode: u64,
    /// The observer.
    pub observer: &'a mut dyn EpisodeObserver,
}

impl<V: ?Sized> Observer<SimRobot, V, Outcome> for Recorded<'_> {
    fn begin(&mut self, robot: &SimRobot) {
        self.observer.begin(self.episode, robot.world());
    }

    fn chunk(&mut self, _robot: &SimRobot, note: &ChunkNote, step: u64, obs: &Observation) {
        self.observer.chunk(self.episode, note, step, obs.t_s);
    }

    fn step(&mut self, robot: &SimRobot, _view: &V, step: &StepInfo<'_, Outcome>) {
        let label = match step.progress {
            runner::Progress::Running(Some(stage)) => stage.to_string(),
            runner::Progress::Running(None) => crate::rig_episode::UNLABELLED_STAGE.into(),
            runner::Progress::Done(o) => o.label(),
        };
        let mut record = StepRecord::new(
            self.episode,
            step.step,
            label,
            step.obs.clone(),
            &step.action,
            step.source,
            step.applied.limits.clone(),
            &robot.world().state(),
        );
        record.label = step.label.to_array();
        self.observer.step(&record, robot.world());
    }
}

/// The result of an episode of `steps` steps that ended with `outcome` from `starts`, read off the
/// world as it is now (duration, the egg's peak force).
pub fn episode_result(
    robot: &SimRobot,
    episode: u64,
    outcome: Outcome,
    steps: u64,
    starts: crate::world::StartPoses,
) -> crate::episode::EpisodeResult {
    let s = robot.world().state();
    crate::episode::EpisodeResult {
        episode,
        outcome,
        duration_s: s.t_s,
        steps,
        starts,
        egg_peak_force_n: s.egg_peak_force_n,
    }
}

/// Resets `robot` to `starts`, configuring it on first use, and activates it.
pub fn start_episode(
    robot: &mut SimRobot,
    starts: crate::world::StartPoses,
) -> Result<(), crate::episode::EpisodeError> {
    robot.reset(starts)?;
    if robot.lifecycle() == torl_hw::robot::Lifecycle::Unconfigured {
        robot.configure()?;
    }
    robot.activate()?;
    Ok(())
}
