//! One online-adaptation episode in sim (paper §3.2): the one episode loop (`torl_hw::runner`)
//! with the adaptation chunk source (`super::window::WindowCore` plus where the sim's routes
//! come from), the task monitor as its end, and the simulated operator as its human during
//! collection (evaluation runs without it). At each chunk boundary the reference is queried, the
//! route is decided from the ground-truth stage (`--router oracle`) or by the stage estimator
//! through the route gate (`--router learned`), and inside the contact window the refiner's chunk
//! executes instead of the reference's. Every executed step is labelled policy or human; once the
//! operator has acted inside a chunk, its remaining steps hold the arm (the loop's rule).

use super::config::AdaptConfig;
use super::route::{EstimatorRouter, OracleRouter, WindowRouter};
use super::window::{WindowCore, WindowDrive};
use crate::learned_episode::perception;
use crate::viz::RecordingObserver;
use anyhow::{Context, Result};
use rand_chacha::ChaCha8Rng;
use torl_hw::robot::Robot;
use torl_hw::runner::{
    self, Chunk, ChunkRun, ChunkSource, Flow, Human, Nobody, Observer, PartError, Parts, StepInfo,
    Unobserved,
};
use torl_hw::types::Observation;
use torl_policy::ReferencePolicy;
use torl_policy::stage::{ObjectSource, StageEstimator};
use torl_rl::context::{ActionScale, ContextLayout};
use torl_rl::refiner::{ActorSnapshot, Refiner};
use torl_rl::replay::ChunkTransition;
use torl_rl::routing::GateConfig;
use torl_sim::SimRobot;
use torl_sim::episode::EpisodeObserver;
use torl_sim::operator::SimOperator;
use torl_sim::parts::{Operator, Recorded, TaskEnd, episode_result, start_episode};
use torl_sim::scene::SceneConfig;
use torl_sim::task::{ContactWindow, Outcome, Stage, Subtask, Task};
use torl_sim::world::{StartPoses, WorldState};

/// What watches an episode besides its log: a recording, and the critics whose values it shows.
pub struct Watch<'a> {
    /// The recording.
    pub recording: &'a mut RecordingObserver,
    /// The refiner whose critics value each routed chunk (None: no values).
    pub critics: Option<&'a Refiner>,
}

/// Who drives inside the contact windows.
pub enum WindowPolicy<'a> {
    /// The adapted window is routed and the reference's chunk runs in it (warm-up, `ref-only`).
    Reference,
    /// The adapted window is routed to the refiner's actor snapshot.
    Refiner(&'a ActorSnapshot),
    /// Every listed window is routed, to its actor (None: the reference's chunk) in that
    /// refiner's own action scale; the others run on the base route. The full task's evaluation
    /// with one refiner per window.
    Windows(&'a [WindowActor<'a>]),
}

/// One window's driver in a [`WindowPolicy::Windows`] evaluation.
#[derive(Clone, Copy)]
pub struct WindowActor<'a> {
    /// The window.
    pub window: ContactWindow,
    /// Its actor (None: the reference's chunk runs).
    pub actor: Option<&'a ActorSnapshot>,
    /// The action scale the actor was trained in (its run's `action_scale`).
    pub scale: &'a ActionScale,
}

/// Where a routed chunk goes: its window, the actor (None: the reference) and, for a
/// [`WindowPolicy::Windows`] entry, that refiner's scale (None: the run's own).
type Drive<'a> = (
    ContactWindow,
    Option<&'a ActorSnapshot>,
    Option<&'a ActionScale>,
);

impl<'a> WindowPolicy<'a> {
    /// The window a chunk on `route` is routed to, with the actor that drives it (None: the
    /// reference); `None` for the base route. `adapted` is the run's own window.
    fn drive(&self, adapted: ContactWindow, route: Option<ContactWindow>) -> Option<Drive<'a>> {
        let route = route?;
        match self {
            WindowPolicy::Reference => (route == adapted).then_some((route, None, None)),
            WindowPolicy::Refiner(a) => (route == adapted).then_some((route, Some(*a), None)),
            WindowPolicy::Windows(list) => list
                .iter()
                .find(|d| d.window == route)
                .map(|d| (d.window, d.actor, Some(d.scale))),
        }
    }
}

/// Collection (operator, exploration noise) or evaluation (neither).
pub enum Mode<'a> {
    /// Online collection.
    Collect {
        /// The simulated operator.
        operator: &'a mut SimOperator,
        /// Exploration noise stream of this episode.
        noise: &'a mut ChaCha8Rng,
        /// Standard deviation of the exploration noise on the normalised window chunk, per action
        /// dimension (0 = none).
        noise_std: [f64; torl_hw::types::ACTION_DIM],
    },
    /// Autonomous evaluation: no intervention, no noise, no updates.
    Evaluate,
    /// Autonomous evaluation with a shadow operator riding along ([`SimOperator::shadow`]): it
    /// marks where it would have taken over and never acts, and the episode keeps its routed
    /// chunks for the held-out diagnostics (`super::overcredit`).
    Probe {
        /// The shadow.
        shadow: &'a mut SimOperator,
    },
}

/// What one episode did.
#[derive(Debug, Clone)]
pub struct EpisodeLog {
    /// Episode index.
    pub episode: u64,
    /// Outcome label from the physical state.
    pub outcome: Outcome,
    /// Simulated duration, s.
    pub duration_s: f64,
    /// Control steps.
    pub steps: u64,
    /// Steps the human controlled.
    pub human_steps: u64,
    /// Take-overs.
    pub interventions: usize,
    /// Chunks routed to the refiner's window.
    pub window_chunks: u64,
    /// Queries where the route run differs from the true stage's (learned router only).
    pub route_mismatches: u64,
    /// Queries.
    pub queries: u64,
    /// Subtasks of the task completed (all of them on success).
    pub subtasks_done: usize,
    /// The stored chunks (collection and probes; empty in evaluation).
    pub chunks: Vec<ChunkTransition>,
    /// The control step (steps into the episode) at which a shadow operator would first have
    /// taken over; it may lie past the episode's end (probes only).
    pub shadow_takeover_step: Option<u64>,
    /// What would have triggered that take-over (probes only).
    pub shadow_trigger: Option<torl_sim::operator::Trigger>,
    /// Every step as a dataset row with its stage name (collection only; empty otherwise): the
    /// run's rollouts (`rollouts/`, [`torl_policy::dataset`]), with the reference's action as the
    /// row's `label` and the control source as recorded.
    pub rows: Vec<(String, Vec<f32>)>,
}

impl EpisodeLog {
    /// Success with no human step: what counts in evaluation and in the adaptation curves.
    pub fn autonomous_success(&self) -> bool {
        self.outcome == Outcome::Success && self.human_steps == 0
    }
}

/// Where an episode's routes come from.
#[derive(Debug, Clone, Copy)]
pub enum Routing<'a> {
    /// The true stage's contact window.
    Oracle,
    /// The stage estimator's prediction at each query, through the route gate.
    Learned {
        /// The estimator.
        estimator: &'a StageEstimator,
        /// The gate.
        gate: &'a GateConfig,
        /// The nominal scene, whose belief an estimator trained on it is fed.
        nominal: &'a SceneConfig,
    },
}

impl<'a> Routing<'a> {
    /// A fresh router for one episode whose objects start as in `start`. An estimator trained
    /// on the belief ([`ObjectSource::Belief`]) gets its own, started there
    /// ([`crate::belief_rows::belief_at`], as its training data was).
    pub fn router(self, start: &WorldState) -> Result<Box<dyn WindowRouter + 'a>> {
        Ok(match self {
            Routing::Oracle => Box::new(OracleRouter),
            Routing::Learned {
                estimator,
                gate,
                nominal,
            } => {
                let router = EstimatorRouter::new(estimator, gate);
                match estimator.config().features.objects {
                    ObjectSource::True => Box::new(router),
                    ObjectSource::Belief => {
                        Box::new(router.with_belief(crate::belief_rows::belief_at(nominal, start)?))
                    }
                }
            }
        })
    }
}

/// Everything an episode needs besides the robot and the reference.
pub struct EpisodeSpec<'a> {
    /// Where routes come from.
    pub routing: Routing<'a>,
    /// The run's configuration.
    pub config: &'a AdaptConfig,
    /// The context layout of this variant.
    pub layout: &'a ContextLayout,
    /// The task the episode runs: the adapted window's (`config.stage.task()`), or the full task.
    pub task: Task,
    /// Episode index.
    pub episode: u64,
    /// The episode's starts (and their physical variation).
    pub starts: StartPoses,
    /// The routed chunk (0-based among the episode's routed chunks) at which the reference's
    /// chunk runs instead of the actor's: a counterfactual re-run of a logged episode (None: the
    /// actor throughout).
    pub reference_at: Option<u64>,
}

/// The sim's adaptation chunk source: the window core, routed by the oracle or the estimator.
struct SimAdapt<'a, 'r> {
    core: WindowCore<'a>,
    reference: &'r mut dyn ReferencePolicy,
    router: Box<dyn WindowRouter + 'a>,
    /// The run's own window.
    adapted: ContactWindow,
    policy: &'a WindowPolicy<'a>,
    noise: Option<(&'r mut ChaCha8Rng, [f64; torl_hw::types::ACTION_DIM])>,
    notes: Option<Option<&'a Refiner>>,
    limit_s: f64,
    subtask: Subtask,
    /// Steps run of the current chunk.
    step_in_chunk: usize,
    /// What observers see of the step just run.
    view: StepReference,
}

/// What the adaptation source shows observers of the step just run.
#[derive(Debug, Clone, Copy, Default)]
pub struct StepReference {
    /// The reference's action for it: the chunk's reference step, `None` where the reference
    /// planned none (a hold after the plan ran out), and the row's label is then the executed
    /// action.
    pub action: Option<[f64; 7]>,
}

/// The loop's observer that turns every step into a rollout row ([`crate::collect::row`]) with
/// the reference's action as its label.
#[derive(Default)]
struct RolloutRows {
    episode: u64,
    rows: Vec<(String, Vec<f32>)>,
}

impl Observer<SimRobot, StepReference, Outcome> for RolloutRows {
    fn step(&mut self, robot: &SimRobot, view: &StepReference, step: &StepInfo<'_, Outcome>) {
        let stage = match step.progress {
            runner::Progress::Running(Some(stage)) => stage.to_string(),
            runner::Progress::Running(None) => torl_sim::rig_episode::UNLABELLED_STAGE.into(),
            runner::Progress::Done(o) => o.label(),
        };
        let mut record = torl_sim::episode::StepRecord::new(
            self.episode,
            step.step,
            stage.clone(),
            step.obs.clone(),
            &step.action,
            step.source,
            step.applied.limits.clone(),
            &robot.world().state(),
        );
        record.label = view.action.unwrap_or_else(|| step.label.to_array());
        self.rows.push((stage, crate::collect::row(&record, 0)));
    }
}

/// Two observers as one.
struct Both<'a, V>(
    &'a mut dyn Observer<SimRobot, V, Outcome>,
    &'a mut dyn Observer<SimRobot, V, Outcome>,
);

impl<V> Observer<SimRobot, V, Outcome> for Both<'_, V> {
    fn begin(&mut self, robot: &SimRobot) {
        self.0.begin(robot);
        self.1.begin(robot);
    }
    fn chunk(&mut self, robot: &SimRobot, note: &runner::ChunkNote, step: u64, obs: &Observation) {
        self.0.chunk(robot, note, step, obs);
        self.1.chunk(robot, note, step, obs);
    }
    fn step(&mut self, robot: &SimRobot, view: &V, step: &StepInfo<'_, Outcome>) {
        self.0.step(robot, view, step);
        self.1.step(robot, view, step);
    }
}

impl ChunkSource<SimRobot, Outcome> for SimAdapt<'_, '_> {
    type View = StepReference;

    fn view(&self) -> &StepReference {
        &self.view
    }

    fn begin(&mut self, _robot: &SimRobot, obs: &Observation) -> Result<(), PartError> {
        self.core.observe(obs);
        self.router.observe(obs);
        Ok(())
    }

    fn plan(
        &mut self,
        robot: &SimRobot,
        obs: &Observation,
        stage: Option<Stage>,
    ) -> Result<Option<Chunk>, PartError> {
        let s = robot.world().state();
        if let Some(st) = stage {
            self.subtask = st.subtask;
        }
        self.reference.perceive(&perception(&s, self.subtask));
        let route = self.router.route(obs, &s, stage)?;
        let drive = self.policy.drive(self.adapted, route);
        let truth = self
            .policy
            .drive(self.adapted, stage.and_then(|st| st.contact_window()));
        let mismatch = drive.map(|(w, ..)| w) != truth.map(|(w, ..)| w);
        let drive_with = WindowDrive {
            actor: drive.and_then(|(_, a, _)| a),
            scale: drive.and_then(|(.., s)| s),
            noise: self.noise.as_mut().map(|(rng, std)| (&mut **rng, *std)),
            notes: self.notes,
        };
        self.step_in_chunk = 0;
        Ok(Some(self.core.plan(
            &mut *self.reference,
            obs,
            drive.map(|(w, ..)| w),
            mismatch,
            drive_with,
        )?))
    }

    fn after_step(
        &mut self,
        _robot: &SimRobot,
        step: &StepInfo<'_, Outcome>,
    ) -> Result<Flow, PartError> {
        self.view.action = self.core.reference_action(self.step_in_chunk);
        self.step_in_chunk += 1;
        self.core.observe(step.obs);
        self.router.observe(step.obs);
        self.reference.observe(step.obs);
        if let runner::Progress::Running(Some(st)) = step.progress {
            self.subtask = st.subtask;
        }
        Ok(Flow::Continue)
    }

    fn chunk_done(&mut self, _robot: &SimRobot, run: &ChunkRun<'_>) -> Result<(), PartError> {
        Ok(self.core.chunk_done(&mut *self.reference, run)?)
    }

    fn finish(
        &mut self,
        robot: &SimRobot,
        last: &Observation,
        outcome: &Outcome,
    ) -> Result<(), PartError> {
        let s = robot.world().state();
        let success = *outcome == Outcome::Success;
        let truncated = !success && s.t_s >= self.limit_s;
        self.reference.perceive(&perception(&s, self.subtask));
        Ok(self
            .core
            .finish(&mut *self.reference, last, Some((success, truncated)))?)
    }
}

/// Runs one episode; see the module docs.
pub fn run_episode<'a>(
    robot: &mut SimRobot,
    reference: &mut dyn ReferencePolicy,
    spec: &EpisodeSpec<'a>,
    window_policy: &'a WindowPolicy<'a>,
    mode: Mode<'_>,
    watch: Option<Watch<'_>>,
) -> Result<EpisodeLog> {
    let cfg = spec.config;
    let task = spec.task;
    let scene = robot.world().scene().clone();
    let mut end = TaskEnd::new(task, &scene);
    let record_rows = matches!(mode, Mode::Collect { .. }) && cfg.record_rollouts;
    let (mut operator, noise, keep) = match mode {
        Mode::Collect {
            operator,
            noise,
            noise_std,
        } => (
            Some(Operator::new(operator, &scene)),
            Some((noise, noise_std)),
            true,
        ),
        Mode::Evaluate => (None, None, false),
        Mode::Probe { shadow } => (Some(Operator::new(shadow, &scene)), None, true),
    };
    let (notes, mut recording) = match watch {
        Some(w) => (Some(w.critics), Some(w.recording)),
        None => (None, None),
    };
    let mut source = SimAdapt {
        core: WindowCore::new(
            spec.layout,
            &cfg.action_scale,
            cfg.refiner.targets.chunk_len,
            spec.episode,
            robot.world().handles().arm.base_pose,
            cfg.history(),
        )
        .with_reference_at(spec.reference_at),
        reference,
        router: spec.routing.router(&robot.world().state())?,
        adapted: cfg.stage.contact_window(),
        policy: window_policy,
        noise,
        notes,
        limit_s: end.limit_s(),
        subtask: task.subtasks()[0],
        step_in_chunk: 0,
        view: StepReference::default(),
    };
    let mut nobody = Nobody;
    let human: &mut dyn Human<SimRobot> = match operator.as_mut() {
        Some(op) => op,
        None => &mut nobody,
    };
    let mut unobserved = Unobserved;
    let mut recorded = recording.as_mut().map(|r| Recorded {
        episode: spec.episode,
        observer: &mut **r,
    });
    let recorded: &mut dyn Observer<SimRobot, StepReference, Outcome> = match recorded.as_mut() {
        Some(r) => r,
        None => &mut unobserved,
    };
    // Rollout rows are kept in collection (not in probes or evaluation) when the run records them.
    let mut rollout = RolloutRows {
        episode: spec.episode,
        rows: Vec::new(),
    };
    let mut both;
    let observer: &mut dyn Observer<SimRobot, StepReference, Outcome> = if record_rows {
        both = Both(recorded, &mut rollout);
        &mut both
    } else {
        recorded
    };
    let run = runner::run_episode(
        robot,
        Parts {
            source: &mut source,
            human,
            perturb: None,
            end: &mut end,
            observer,
        },
    )?;
    let s = robot.world().state();
    let mut chunks = std::mem::take(&mut source.core.chunks);
    // Evaluation stores nothing.
    if !keep {
        chunks.clear();
    }
    let period_s = robot.spec().control_period_s;
    let shadow_takeover_step = operator
        .as_ref()
        .filter(|o| o.is_shadow())
        .and_then(|o| o.first_takeover_s())
        .map(|t| (t / period_s).round() as u64);
    let shadow_trigger = operator
        .as_ref()
        .filter(|o| o.is_shadow())
        .and_then(|o| o.first_trigger());
    let log = EpisodeLog {
        episode: spec.episode,
        outcome: run.outcome,
        duration_s: s.t_s,
        steps: run.steps,
        human_steps: run.human_steps,
        interventions: run.interventions as usize,
        window_chunks: source.core.window_chunks,
        route_mismatches: source.core.route_mismatches,
        queries: source.core.queries,
        subtasks_done: if run.outcome == Outcome::Success {
            task.subtasks().len()
        } else {
            task.subtasks()
                .iter()
                .position(|t| *t == source.subtask)
                .unwrap_or(0)
        },
        chunks,
        shadow_takeover_step,
        shadow_trigger,
        rows: rollout.rows,
    };
    if let Some(r) = recording {
        r.end(&episode_result(
            robot,
            spec.episode,
            run.outcome,
            run.steps,
            spec.starts,
        ));
        if let Some(e) = r.error.take() {
            return Err(e.context("recording the episode"));
        }
    }
    Ok(log)
}

/// Resets `robot` to `starts` and activates it.
pub fn reset(robot: &mut SimRobot, starts: StartPoses) -> Result<()> {
    start_episode(robot, starts).context("resetting the world")
}
