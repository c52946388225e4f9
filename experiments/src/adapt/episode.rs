//! One online-adaptation episode at the chunk level (paper §3.2): at each chunk boundary the
//! reference is queried for `A_ref` and `Ŵ_ref`, the route is decided from the ground-truth stage
//! (`--router oracle`) or by the stage estimator through the route gate (`--router learned`), and
//! inside the contact window the refiner's chunk executes instead of the reference's. The simulated operator may take over any step during collection; evaluation runs
//! without it. Every executed step is labelled policy or human.
//!
//! # The replay's view of an episode
//! Only chunks that start inside the contact window are stored. Steps outside the window run the
//! reference unchanged and are collapsed: a stored chunk's successor is the next stored chunk of the
//! same episode, and the last stored chunk carries the episode's sparse reward (1 on success, at its
//! last step) and its terminal flag. An episode cut by the time limit is truncated, not terminal.
//!
//! # Human hand-back inside a chunk
//! A chunk is always K steps. Once the operator has acted inside a chunk, the chunk's remaining
//! steps after its hand-back hold the arm (labelled policy): the planned steps were planned from a
//! pose the human has since left.

use super::config::AdaptConfig;
use crate::learned_episode::perception;
use crate::train_stage::route_of;
use crate::viz::{ChunkView, RecordingObserver};
use anyhow::{Context, Result};
use rand_chacha::ChaCha8Rng;
use std::collections::VecDeque;
use torl_hw::robot::{Lifecycle, Robot};
use torl_hw::types::{ACTION_DIM, Action, ControlSource, Observation, Pose, WRENCH_DIM};
use torl_policy::stage::{FeatureParts, StageEstimator, StageFeatureConfig, features_from};
use torl_policy::{Executed, ReferencePolicy};
use torl_rl::context::{ActionScale, ContextLayout, ContextParts};
use torl_rl::refiner::{ActorSnapshot, IcMode, Refiner};
use torl_rl::replay::ChunkTransition;
use torl_rl::routing::{GateConfig, RouteGate};
use torl_sim::SimRobot;
use torl_sim::episode::{EpisodeObserver, EpisodeResult, StepRecord};
use torl_sim::operator::SimOperator;
use torl_sim::robot::CONTROL_PERIOD_S;
use torl_sim::seed::standard_normal;
use torl_sim::task::{ContactWindow, Outcome, Phase, Progress, Stage, Task, TaskMonitor};
use torl_sim::world::StartPoses;
use torl_sim::world::{ObjectState, WorldState};

/// What watches an episode besides its log: a recording, and the critics whose values it shows.
pub struct Watch<'a> {
    /// The recording.
    pub recording: &'a mut RecordingObserver,
    /// The refiner whose critics value each routed chunk (None: no values).
    pub critics: Option<&'a Refiner>,
}

/// Who drives inside the contact window.
pub enum WindowPolicy<'a> {
    /// The reference's chunk (warm-up, `ref-only`).
    Reference,
    /// The refiner's actor snapshot.
    Refiner(&'a ActorSnapshot),
}

/// Collection (operator, exploration noise) or evaluation (neither).
pub enum Mode<'a> {
    /// Online collection.
    Collect {
        /// The simulated operator.
        operator: &'a mut SimOperator,
        /// Exploration noise stream of this episode.
        noise: &'a mut ChaCha8Rng,
        /// Standard deviation of the exploration noise on the normalised window chunk (0 = none).
        noise_std: f64,
    },
    /// Autonomous evaluation: no intervention, no noise, no updates.
    Evaluate,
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
    /// The stored chunks (collection only; empty in evaluation).
    pub chunks: Vec<ChunkTransition>,
}

impl EpisodeLog {
    /// Success with no human step: what counts in evaluation and in the adaptation curves.
    pub fn autonomous_success(&self) -> bool {
        self.outcome == Outcome::Success && self.human_steps == 0
    }
}

/// The measured wrench over the recent past: one sample per control step, the history token's
/// samples `J` evenly spaced over its window, oldest first.
pub(super) struct WrenchTrace {
    samples: VecDeque<[f64; WRENCH_DIM]>,
    len: usize,
    stride: usize,
}

impl WrenchTrace {
    /// A trace for `history_len` samples over `window_s`, pushed every `period_s`.
    pub(super) fn new(history_len: usize, window_s: f64, period_s: f64) -> Self {
        let stride = ((window_s / history_len as f64) / period_s)
            .round()
            .max(1.0) as usize;
        WrenchTrace {
            samples: VecDeque::new(),
            len: history_len,
            stride,
        }
    }

    pub(super) fn push(&mut self, w: [f64; WRENCH_DIM]) {
        self.samples.push_back(w);
        while self.samples.len() > self.len * self.stride {
            self.samples.pop_front();
        }
    }

    /// J samples, oldest first; before the trace is full the oldest sample repeats.
    fn history(&self) -> Vec<[f64; WRENCH_DIM]> {
        let n = self.samples.len();
        (0..self.len)
            .rev()
            .map(|k| {
                let back = (k + 1) * self.stride;
                match n.checked_sub(back) {
                    Some(i) => self.samples[i],
                    None => self.samples.front().copied().unwrap_or([0.0; WRENCH_DIM]),
                }
            })
            .collect()
    }
}

pub(super) fn wrench_of(obs: &Observation) -> [f64; WRENCH_DIM] {
    obs.tactile
        .as_ref()
        .map(|t| t.wrench)
        .unwrap_or([0.0; WRENCH_DIM])
}

fn proprio(obs: &Observation) -> Vec<f64> {
    let mut p = obs.q_rad.to_vec();
    p.push(obs.gripper_m);
    p
}

/// A chunk stored until its successor's context is known.
struct Open {
    t: ChunkTransition,
}

/// One chunk boundary's query and context.
pub(super) struct Query {
    pub(super) context: Vec<f32>,
    pub(super) a_ref: Vec<[f64; ACTION_DIM]>,
    pub(super) w_ref: Vec<[f64; WRENCH_DIM]>,
    pub(super) history: Vec<[f64; WRENCH_DIM]>,
    pub(super) wrench: [f64; WRENCH_DIM],
    pub(super) proprio: Vec<f64>,
}

pub(super) fn query_context(
    reference: &mut dyn ReferencePolicy,
    obs: &Observation,
    trace: &WrenchTrace,
    layout: &ContextLayout,
    scale: &ActionScale,
    k: usize,
) -> Result<Query> {
    let history = trace.history();
    let r = reference
        .query(obs, &history)
        .context("querying the reference")?;
    let a_ref: Vec<[f64; ACTION_DIM]> = r.actions.iter().take(k).copied().collect();
    let w_ref: Vec<[f64; WRENCH_DIM]> = r.wrench.iter().take(k).copied().collect();
    let wrench = wrench_of(obs);
    let proprio = proprio(obs);
    let context = layout
        .build(
            &ContextParts {
                z: &r.z,
                proprio: &proprio,
                wrench: &wrench,
                history: &history,
                predicted: &w_ref,
                reference: &a_ref,
            },
            scale,
        )
        .context("building the refinement context")?;
    Ok(Query {
        context,
        a_ref,
        w_ref,
        history,
        wrench,
        proprio,
    })
}

/// The chunk that runs in the window: the actor's (the reference's before warm-up), with
/// exploration noise of `noise`'s std when collecting, clamped to the normalised range; and who
/// produced it.
pub(super) fn window_chunk(
    actor: Option<&ActorSnapshot>,
    q: &Query,
    scale: &ActionScale,
    noise: Option<(&mut ChaCha8Rng, f64)>,
) -> Result<(Vec<[f64; ACTION_DIM]>, Executed)> {
    let mut by = Executed::Reference;
    let mut flat = match actor {
        Some(a) => {
            by = Executed::Other;
            a.act(&q.context).context("running the actor")?
        }
        None => scale.normalise_chunk(&q.a_ref),
    };
    if let Some((rng, std)) = noise
        && std > 0.0
    {
        by = Executed::Other;
        for v in &mut flat {
            *v = (*v + std as f32 * standard_normal(rng) as f32).clamp(-1.0, 1.0);
        }
    }
    let planned = match by {
        Executed::Other => scale.denormalise_chunk(&flat),
        Executed::Reference => q.a_ref.clone(),
    };
    Ok((planned, by))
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
    },
}

/// Per-step wrenches, enough for the stage estimator's history.
pub(super) struct RecentWrenches {
    samples: VecDeque<[f64; WRENCH_DIM]>,
    stride: usize,
    len: usize,
}

impl RecentWrenches {
    pub(super) fn new(cfg: &StageFeatureConfig) -> Self {
        RecentWrenches {
            samples: VecDeque::new(),
            stride: cfg.history_stride_steps,
            len: cfg.history_len,
        }
    }

    pub(super) fn push(&mut self, w: [f64; WRENCH_DIM]) {
        self.samples.push_back(w);
        while self.samples.len() > self.len * self.stride + 1 {
            self.samples.pop_front();
        }
    }

    /// `k · stride` steps back for k = 1..=J, newest first; the oldest kept sample before that.
    fn history(&self) -> Vec<[f64; WRENCH_DIM]> {
        let last = self.samples.len().saturating_sub(1);
        (1..=self.len)
            .map(|k| {
                let i = last.saturating_sub(k * self.stride);
                self.samples.get(i).copied().unwrap_or([0.0; WRENCH_DIM])
            })
            .collect()
    }
}

/// The learned route at a query: the estimator's stage, through the gate.
pub(super) fn learned_route(
    estimator: &StageEstimator,
    gate: &mut RouteGate<ContactWindow>,
    obs: &Observation,
    recent: &RecentWrenches,
    s: &WorldState,
) -> Result<Option<ContactWindow>> {
    let q = obs.q_rad;
    let proprio = [q[0], q[1], q[2], q[3], q[4], q[5], obs.gripper_m];
    let pose = |o: &ObjectState| {
        let (p, r) = (o.position_m, o.quaternion_xyzw);
        [p[0], p[1], p[2], r[0], r[1], r[2], r[3]]
    };
    let f = features_from(&FeatureParts {
        proprio: &proprio,
        wrench: &wrench_of(obs),
        history: &recent.history(),
        cup_pose: &pose(&s.cup),
        egg_pose: &pose(&s.egg),
        latch_angle_rad: s.latch_angle_rad,
    });
    let p = estimator
        .predict(&f)
        .context("running the stage estimator")?;
    let label = estimator
        .classes()
        .get(p.class)
        .map(String::as_str)
        .unwrap_or_default();
    Ok(gate.update(route_of(label), f64::from(p.confidence)))
}

/// Everything an episode needs besides the robot and the reference.
pub struct EpisodeSpec<'a> {
    /// Where routes come from.
    pub routing: Routing<'a>,
    /// The run's configuration.
    pub config: &'a AdaptConfig,
    /// The context layout of this variant.
    pub layout: &'a ContextLayout,
    /// Episode index.
    pub episode: u64,
    /// The episode's starts (and keeper offset).
    pub starts: StartPoses,
}

/// Runs one episode; see the module docs.
pub fn run_episode(
    robot: &mut SimRobot,
    reference: &mut dyn ReferencePolicy,
    spec: &EpisodeSpec<'_>,
    window_policy: &WindowPolicy<'_>,
    mut mode: Mode<'_>,
    mut watch: Option<Watch<'_>>,
) -> Result<EpisodeLog> {
    let cfg = spec.config;
    let task = Task::Latch;
    let window = ContactWindow::Latch;
    let k = cfg.refiner.targets.chunk_len;
    let scale = &cfg.action_scale;
    let layout = spec.layout;
    let scene = robot.world().scene().clone();
    let base = robot.world().handles().arm.base_pose;
    let limit_s = task.time_limit_s(&scene);
    let mut monitor = TaskMonitor::new(task);
    let mut trace = WrenchTrace::new(
        layout.history_len,
        cfg.wrench_history_window_s,
        CONTROL_PERIOD_S,
    );
    let mut obs = robot.read().context("reading the first observation")?;
    trace.push(wrench_of(&obs));
    if let Some(w) = watch.as_mut() {
        w.recording.begin(spec.episode, robot.world());
    }
    let mut stage = Stage {
        subtask: monitor.subtask(),
        phase: Phase::Approach,
    };
    let mut log = EpisodeLog {
        episode: spec.episode,
        outcome: Outcome::Timeout,
        duration_s: 0.0,
        steps: 0,
        human_steps: 0,
        interventions: 0,
        window_chunks: 0,
        route_mismatches: 0,
        queries: 0,
        chunks: Vec::new(),
    };
    let mut gate = match spec.routing {
        Routing::Learned { gate, .. } => RouteGate::new(gate.clone()),
        Routing::Oracle => RouteGate::new(GateConfig::default()),
    };
    let mut recent = match spec.routing {
        Routing::Learned { estimator, .. } => RecentWrenches::new(&estimator.config().features),
        Routing::Oracle => RecentWrenches::new(&StageFeatureConfig::default()),
    };
    recent.push(wrench_of(&obs));
    let mut open: Option<Open> = None;
    let mut last_gripper = obs.gripper_m;
    let mut chunk_index = 0u64;
    let outcome = 'episode: loop {
        // Chunk boundary: query, route, plan K steps.
        reference.perceive(&perception(&robot.world().state(), monitor.subtask()));
        let q = query_context(reference, &obs, &trace, layout, scale, k)?;
        let oracle = stage.contact_window() == Some(window);
        let routed = match spec.routing {
            Routing::Oracle => oracle,
            Routing::Learned { estimator, .. } => {
                let s = robot.world().state();
                learned_route(estimator, &mut gate, &obs, &recent, &s)? == Some(window)
            }
        };
        log.queries += 1;
        log.route_mismatches += u64::from(routed != oracle);
        // The previous stored chunk's successor is this one (collapsed across non-window steps).
        if routed && let Some(o) = open.take() {
            let mut t = o.t;
            t.next_context = q.context.clone();
            log.chunks.push(t);
        }
        let (planned, by) = if routed {
            log.window_chunks += 1;
            let actor = match window_policy {
                WindowPolicy::Refiner(actor) => Some(*actor),
                WindowPolicy::Reference => None,
            };
            let noise = match &mut mode {
                Mode::Collect {
                    noise, noise_std, ..
                } => Some((&mut **noise, *noise_std)),
                Mode::Evaluate => None,
            };
            window_chunk(actor, &q, scale, noise)?
        } else {
            (q.a_ref.clone(), Executed::Reference)
        };
        if let Some(w) = watch.as_mut() {
            let view = chunk_view(
                w.critics,
                &q,
                &planned,
                routed,
                scale,
                spec.episode,
                &log,
                &obs,
            )?;
            w.recording.chunk(&view);
        }
        // Execute the chunk.
        let mut executed = Vec::with_capacity(k);
        let mut sources = Vec::with_capacity(k);
        let rewards = vec![0.0; k];
        let mut human_in_chunk = false;
        let mut reference_steps = 0usize;
        let mut deviated = by == Executed::Other;
        let mut commanded = Pose::from_isometry(&(base * obs.ee_pose.to_isometry()));
        let mut done: Option<Outcome> = None;
        for a_plan in planned.iter().take(k) {
            let human = match &mut mode {
                Mode::Collect { operator, .. } => {
                    let tcp = Pose::from_isometry(&robot.world().tcp_pose());
                    operator.step(&robot.world().state(), monitor.subtask(), &tcp, &scene)
                }
                Mode::Evaluate => None,
            };
            let (action, source) = match human {
                Some(a) => {
                    human_in_chunk = true;
                    (a, ControlSource::Human)
                }
                None if human_in_chunk => (Action::hold(last_gripper), ControlSource::Policy),
                None => {
                    reference_steps += 1;
                    (Action::from_array(*a_plan), ControlSource::Policy)
                }
            };
            let applied = robot.write(&action).context("writing an action")?;
            deviated |= !applied.unmodified() || source == ControlSource::Human;
            commanded = Pose::from_isometry(&(base * applied.ee_target.to_isometry()));
            last_gripper = action.gripper_m;
            robot
                .advance(CONTROL_PERIOD_S)
                .context("stepping the world")?;
            log.steps += 1;
            if source == ControlSource::Human {
                log.human_steps += 1;
            }
            executed.push(action.to_array());
            sources.push(source);
            obs = robot.read().context("reading an observation")?;
            trace.push(wrench_of(&obs));
            recent.push(wrench_of(&obs));
            reference.observe(&obs);
            let s = robot.world().state();
            let limits = applied.limits.clone();
            let engaged = match &mode {
                Mode::Collect { operator, .. } => operator.engaged(),
                Mode::Evaluate => false,
            };
            let progress = match monitor.update(&s, &scene) {
                Progress::Running(_) if s.t_s >= limit_s => {
                    Progress::Done(monitor.final_outcome(&s, &scene))
                }
                Progress::Done(o)
                    if engaged
                        && o != Outcome::Success
                        && !o.is_irreversible()
                        && s.t_s < limit_s =>
                {
                    Progress::Running(stage)
                }
                p => p,
            };
            if let Some(w) = watch.as_mut() {
                let label = match progress {
                    Progress::Running(st) => st.to_string(),
                    Progress::Done(o) => o.label(),
                };
                let record = StepRecord::new(
                    spec.episode,
                    log.steps,
                    label,
                    obs.clone(),
                    &action,
                    source,
                    limits,
                    &s,
                );
                w.recording.step(&record, robot.world());
            }
            match progress {
                Progress::Running(st) => stage = st,
                Progress::Done(o) => {
                    done = Some(o);
                    break;
                }
            }
        }
        let by = if deviated { Executed::Other } else { by };
        reference.executed(reference_steps, by, &commanded);
        if routed {
            // A chunk cut short by the episode's end is padded with holds to K steps.
            while executed.len() < k {
                executed.push(Action::hold(last_gripper).to_array());
                sources.push(ControlSource::Policy);
            }
            if let Some(o) = open.take() {
                log.chunks.push(o.t);
            }
            open = Some(Open {
                t: ChunkTransition {
                    episode: spec.episode,
                    chunk: chunk_index,
                    context: q.context,
                    reference: q.a_ref,
                    executed,
                    proprio: q.proprio,
                    wrench: q.wrench,
                    wrench_history: q.history,
                    predicted_wrench: q.w_ref,
                    rewards,
                    terminated: false,
                    truncated: false,
                    next_context: Vec::new(),
                    sources,
                },
            });
            chunk_index += 1;
        }
        if let Some(o) = done {
            break 'episode o;
        }
    };
    if let Mode::Collect { operator, .. } = &mode {
        log.interventions = operator.interventions().len();
    }
    let s = robot.world().state();
    let truncated = outcome != Outcome::Success && s.t_s >= limit_s;
    if let Some(o) = open.take() {
        let mut t = o.t;
        if let Some(r) = t.rewards.last_mut()
            && outcome == Outcome::Success
        {
            *r = 1.0;
        }
        t.terminated = !truncated;
        t.truncated = truncated;
        // The context where the episode stopped: a truncated chunk bootstraps from it.
        reference.perceive(&perception(&s, monitor.subtask()));
        t.next_context = query_context(reference, &obs, &trace, layout, scale, k)?.context;
        log.chunks.push(t);
    }
    // Evaluation stores nothing.
    if matches!(mode, Mode::Evaluate) {
        log.chunks.clear();
    }
    log.outcome = outcome;
    log.duration_s = s.t_s;
    if let Some(w) = watch.as_mut() {
        w.recording.end(&EpisodeResult {
            episode: spec.episode,
            outcome,
            duration_s: s.t_s,
            steps: log.steps,
            starts: spec.starts,
            egg_peak_force_n: s.egg_peak_force_n,
        });
        if let Some(e) = w.recording.error.take() {
            return Err(e.context("recording the episode"));
        }
    }
    Ok(log)
}

/// The chunk boundary as the recording shows it, with the critics' values of the planned chunk.
#[allow(clippy::too_many_arguments)]
fn chunk_view(
    critics: Option<&Refiner>,
    q: &Query,
    planned: &[[f64; ACTION_DIM]],
    routed: bool,
    scale: &ActionScale,
    episode: u64,
    log: &EpisodeLog,
    obs: &Observation,
) -> Result<ChunkView> {
    let (mut q_task, mut q_ic) = (None, None);
    if let (Some(r), true) = (critics, routed) {
        let a = scale.normalise_chunk(planned);
        q_task = r.q_task(&q.context, &a)?.first().copied();
        if r.config().ic == IcMode::On {
            q_ic = r.q_ic(&q.context, &a)?.first().copied();
        }
    }
    Ok(ChunkView {
        episode,
        step: log.steps,
        t_s: obs.t_s,
        routed,
        q_task,
        q_ic,
    })
}

/// Resets `robot` to `starts` and activates it.
pub fn reset(robot: &mut SimRobot, starts: StartPoses) -> Result<()> {
    robot.reset(starts).context("resetting the world")?;
    if robot.lifecycle() == Lifecycle::Unconfigured {
        robot.configure().context("configuring the simulator")?;
    }
    robot.activate().context("activating the simulator")?;
    Ok(())
}
