//! `torl adapt --backend piper`: online refinement on the rig (paper §3.2 on the real robot). The
//! refiner, replay, schedule, variants and checkpoints are the simulator's `torl adapt`; what the rig
//! changes:
//! - **The learner runs beside the 20 Hz loop** ([`BackgroundLearner`]): each finished episode's
//!   chunks are handed over, the newest actor snapshot is picked up at every chunk boundary, and
//!   the loop never waits for a gradient step. When updates are slower than chunks arrive, the
//!   learner falls behind the schedule (`learner_behind_steps` in the log) instead of stalling the
//!   arm.
//! - **Routes come from the stage estimator** through the route gate, on what the rig can see:
//!   proprioception, the tactile wrench and the scripted reference's belief of the objects
//!   (`--router learned`), or from the stage the reference's belief is in (`--router belief`: the
//!   plan's own progress on the nominal model). There is no ground-truth stage, so `--router
//!   oracle` is refused. An estimator trained on simulated pads meets other wrenches on the rig
//!   (the emulator's pads model the grip alone): train it on the rig's own demonstrations.
//! - **The human is a real one**: take-over with the leader arm (`t` / `h` + Enter), every executed
//!   step labelled `policy` or `human`, with the same hold-after-hand-back rule as in sim.
//! - **Success is the operator's verdict**, typed after each episode (`s` or `f` + Enter, taken in
//!   the order typed): nothing on the rig can judge it.
//! - **The final evaluation** is `eval_trials` autonomous episodes (no take-over, no exploration
//!   noise, no updates), judged the same way.
//!
//! A checkpoint is written after every online episode, with the arm parked: a killed run resumes
//! from its last judged episode (the episode in flight, never judged, is lost). A killed
//! evaluation starts again from its first trial.

use super::checkpoint;
use super::config::{AdaptConfig, Router};
pub use super::route::{BeliefRouter, EstimatorRouter, WindowRouter};
use super::scripted::{self, Scripted};
use super::window::{WindowCore, WindowDrive};
use super::{AdaptState, EpisodeSummary, Start, learned_router, refiner_learner, wilson_interval};
use crate::rig::{Rig, RigSetup, open_rig};
use crate::rundir::RunDir;
use anyhow::{Context, Result, bail};
use rand_chacha::ChaCha8Rng;
use serde::{Deserialize, Serialize};
use std::io::BufRead;
use std::sync::Arc;
use std::sync::atomic::Ordering;
use std::sync::mpsc::{Receiver, channel};
use std::time::Instant;
use torl_hw::intervention::{
    HumanInput, LeaderArm, LeaderTakeover, LeaderTakeoverConfig, TakeoverSwitch, switch_command,
};
use torl_hw::robot::Robot;
use torl_hw::runner::{
    self, Chunk, ChunkRun, ChunkSource, Flow, PartError, Parts, PlanOrTimeLimit, RigEnd, StepInfo,
    Takeover, Unobserved,
};
use torl_hw::stage::Stage;
use torl_hw::types::Observation;
use torl_policy::ReferencePolicy;
use torl_policy::stage::StageEstimator;
use torl_rl::Device;
use torl_rl::background::{BackgroundLearner, Finish, Learn, RefinerLearner};
use torl_rl::refiner::ActorSnapshot;
use torl_rl::replay::{ChunkTransition, Replay};
use torl_rl::routing::GateConfig;
use torl_sim::scene::SceneConfig;
use torl_sim::seed::{Stream, rng};
use torl_sim::task::{ContactWindow, Task};
use torl_sim::world::StartPoses;

// ---------------------------------------------------------------------------------------------
// The operator's verdicts
// ---------------------------------------------------------------------------------------------

/// The operator's call on an episode.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Verdict {
    /// The latch flipped and locked.
    Success,
    /// Anything else.
    Failure,
}

impl Verdict {
    /// The outcome label the run log keeps.
    pub fn label(self) -> &'static str {
        match self {
            Verdict::Success => "success",
            Verdict::Failure => "failure",
        }
    }
}

/// The verdict rule for one typed line: after trimming, `s`, `success` or `y` is a success and
/// `f`, `failure` or `n` a failure (either case); anything else is `None`.
pub fn parse_verdict(line: &str) -> Option<Verdict> {
    let l = line.trim().to_ascii_lowercase();
    match l.as_str() {
        "s" | "success" | "y" => Some(Verdict::Success),
        "f" | "failure" | "n" => Some(Verdict::Failure),
        _ => None,
    }
}

/// Where the verdicts come from.
pub trait Judge {
    /// The verdict on episode `episode` (`what` names it in a prompt).
    fn verdict(&mut self, what: &str) -> Result<Verdict>;
}

/// The operator at the console: one reader of the typed lines feeds both the take-over switch
/// (`t`, `h`, Enter alone) and the verdicts (`s`, `f`).
pub struct OperatorConsole {
    verdicts: Receiver<Verdict>,
}

/// What the console prints for a line that is neither a switch command nor a verdict.
const CONSOLE_HINT: &str = "operator console: `s` or `f` + Enter judges the episode (success / failure); `t` + Enter takes over with the leader arm, `h` + Enter hands back";

impl OperatorConsole {
    /// Starts the reader thread on `input`; switch commands go to `switch` (ignored, with a hint,
    /// when there is no leader arm). The thread ends at EOF.
    pub fn spawn(input: impl BufRead + Send + 'static, switch: Option<TakeoverSwitch>) -> Self {
        let (tx, verdicts) = channel();
        std::thread::spawn(move || {
            for line in input.lines() {
                let Ok(line) = line else { break };
                if let Some(v) = parse_verdict(&line) {
                    if tx.send(v).is_err() {
                        break;
                    }
                    continue;
                }
                match (switch_command(&line), &switch) {
                    (Some(c), Some(s)) => {
                        let human = s.apply(c);
                        eprintln!(
                            "take-over switch: {}",
                            if human { "human" } else { "policy" }
                        );
                    }
                    _ => eprintln!("{CONSOLE_HINT}"),
                }
            }
        });
        OperatorConsole { verdicts }
    }
}

impl Judge for OperatorConsole {
    fn verdict(&mut self, what: &str) -> Result<Verdict> {
        eprintln!("{what}: success? type `s` or `f` + Enter");
        self.verdicts.recv().map_err(|_| {
            anyhow::anyhow!(
                "no verdict for {what}: the console input closed (nothing of it was stored)"
            )
        })
    }
}

// ---------------------------------------------------------------------------------------------
// Routing and the actor on the rig
// ---------------------------------------------------------------------------------------------

/// The router of a rig run: the estimator (with its gate) or the belief.
enum RigRouting {
    Learned(Box<StageEstimator>, GateConfig),
    Belief,
}

impl RigRouting {
    fn of(cfg: &AdaptConfig) -> Result<Self> {
        match (cfg.router, learned_router(cfg)?) {
            (Router::Belief, _) => Ok(RigRouting::Belief),
            (Router::Learned, Some((e, g))) => Ok(RigRouting::Learned(Box::new(e), g)),
            (Router::Learned, None) => {
                bail!("`--router learned` needs the estimator: `--stage-model DIR`")
            }
            (Router::Oracle, _) => bail!(
                "the rig has no ground-truth stage to route on: use `--router learned --stage-model DIR` or `--router belief`"
            ),
        }
    }

    /// A fresh router for one episode.
    fn episode(&self, nominal: &SceneConfig) -> Box<dyn WindowRouter + '_> {
        match self {
            RigRouting::Learned(e, g) => Box::new(EstimatorRouter::new(e, g, ContactWindow::Latch)),
            RigRouting::Belief => Box::new(BeliefRouter::new(nominal, ContactWindow::Latch)),
        }
    }
}

/// The actor that drives the window: the newest snapshot the learner has published, picked up at
/// chunk boundaries without waiting. `None` until warm-up is done (the reference drives).
pub struct ActorSlot<'a> {
    /// The executing snapshot and the learner step it was taken at.
    pub current: Option<(ActorSnapshot, u64)>,
    /// The learner that publishes new ones (None: the snapshot stays).
    pub learner: Option<&'a BackgroundLearner<RefinerLearner>>,
}

impl ActorSlot<'_> {
    fn refresh(&mut self) {
        if let Some(p) = self.learner.and_then(BackgroundLearner::latest) {
            self.current = Some((p.actor, p.learner_step));
        }
    }
}

// ---------------------------------------------------------------------------------------------
// One episode
// ---------------------------------------------------------------------------------------------

/// Online collection (a human may take over, exploration noise) or evaluation (neither).
pub enum RigMode<'a> {
    /// Online collection.
    Collect {
        /// The human's take-over input (None: nobody at the leader arm).
        human: Option<&'a mut dyn HumanInput>,
        /// This episode's exploration noise stream.
        noise: Box<ChaCha8Rng>,
        /// Noise std on the normalised window chunk (0 = none).
        noise_std: f64,
    },
    /// Autonomous: no take-over, no noise.
    Evaluate,
}

/// What one rig episode did, before the operator's verdict.
#[derive(Debug, Clone)]
pub struct RigEpisodeLog {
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
    /// Take-overs (policy → human switches).
    pub interventions: usize,
    /// Queries routed to the refiner.
    pub window_chunks: u64,
    /// Queries.
    pub queries: u64,
    /// Longest chunk boundary (actor pick-up, query, route, actor), s: what the loop spends
    /// between two control steps besides the step itself.
    pub slowest_boundary_s: f64,
    /// The stored chunks; the last one still waits for the verdict ([`seal_episode`]).
    pub chunks: Vec<ChunkTransition>,
}

/// The settings of one rig episode.
pub struct RigEpisodeSpec<'a> {
    /// The run's configuration.
    pub config: &'a AdaptConfig,
    /// Episode index.
    pub episode: u64,
    /// Longest episode, s.
    pub time_limit_s: f64,
}

/// The rig's adaptation chunk source: the window core, routed by a [`WindowRouter`] on what the
/// rig sees, the newest actor snapshot picked up at every boundary. Nothing is left to plan once
/// the scripted reference's plan has run out.
struct RigAdapt<'a, 'r, 's> {
    core: WindowCore<'a>,
    reference: &'r mut Scripted,
    router: &'r mut dyn WindowRouter,
    actor: &'r mut ActorSlot<'s>,
    noise: Option<(&'r mut ChaCha8Rng, f64)>,
    slowest_boundary_s: f64,
}

impl<'x> ChunkSource<dyn Robot + 'x, RigEnd> for RigAdapt<'_, '_, '_> {
    type View = ();

    fn view(&self) -> &() {
        &()
    }

    fn begin(&mut self, _robot: &(dyn Robot + 'x), obs: &Observation) -> Result<(), PartError> {
        self.core.observe(obs);
        self.router.observe(obs);
        Ok(())
    }

    fn plan(
        &mut self,
        _robot: &(dyn Robot + 'x),
        obs: &Observation,
        _stage: Option<Stage>,
    ) -> Result<Option<Chunk>, PartError> {
        if self.core.queries > 0 && self.reference.plan_complete() {
            return Ok(None);
        }
        let boundary = Instant::now();
        self.actor.refresh();
        let routed = self.router.route(obs, self.reference.belief(), None)?;
        let drive = WindowDrive {
            actor: self.actor.current.as_ref().map(|(a, _)| a),
            noise: self.noise.as_mut().map(|(rng, std)| (&mut **rng, *std)),
            notes: None,
        };
        let chunk = self
            .core
            .plan(&mut *self.reference, obs, routed, routed, drive)?;
        self.slowest_boundary_s = self
            .slowest_boundary_s
            .max(boundary.elapsed().as_secs_f64());
        Ok(Some(chunk))
    }

    fn after_step(
        &mut self,
        _robot: &(dyn Robot + 'x),
        step: &StepInfo<'_, RigEnd>,
    ) -> Result<Flow, PartError> {
        self.core.observe(step.obs);
        self.router.observe(step.obs);
        self.reference.observe(step.obs);
        Ok(Flow::Continue)
    }

    fn chunk_done(
        &mut self,
        _robot: &(dyn Robot + 'x),
        run: &ChunkRun<'_>,
    ) -> Result<(), PartError> {
        Ok(self.core.chunk_done(&mut *self.reference, run)?)
    }

    fn finish(
        &mut self,
        _robot: &(dyn Robot + 'x),
        last: &Observation,
        _end: &RigEnd,
    ) -> Result<(), PartError> {
        Ok(self.core.finish(&mut *self.reference, last, None)?)
    }
}

/// Runs one episode on an Active `robot`: the one episode loop with the rig's adaptation source,
/// the human at the leader arm when collecting, and the rig's end (the reference's plan has run
/// out, or the time limit).
pub fn run_rig_episode(
    robot: &mut dyn Robot,
    reference: &mut Scripted,
    router: &mut dyn WindowRouter,
    actor: &mut ActorSlot<'_>,
    spec: &RigEpisodeSpec<'_>,
    mode: RigMode<'_>,
) -> Result<RigEpisodeLog> {
    let cfg = spec.config;
    let base = *reference.base_pose();
    let (human, mut noise) = match mode {
        RigMode::Collect {
            human,
            noise,
            noise_std,
        } => (human, Some((noise, noise_std))),
        RigMode::Evaluate => (None, None),
    };
    let mut source = RigAdapt {
        core: WindowCore::new(
            &cfg.layout,
            &cfg.action_scale,
            cfg.refiner.targets.chunk_len,
            spec.episode,
            base,
            cfg.history(),
        ),
        reference,
        router,
        actor,
        noise: noise.as_mut().map(|(rng, std)| (&mut **rng, *std)),
        slowest_boundary_s: 0.0,
    };
    let mut end = PlanOrTimeLimit::new(robot.now_s(), spec.time_limit_s);
    let mut takeover = Takeover(human);
    let run = runner::run_episode(
        robot,
        Parts {
            source: &mut source,
            human: &mut takeover,
            perturb: None,
            end: &mut end,
            observer: &mut Unobserved,
        },
    )?;
    Ok(RigEpisodeLog {
        episode: spec.episode,
        end: run.outcome,
        duration_s: run.duration_s,
        steps: run.steps,
        human_steps: run.human_steps,
        interventions: run.interventions as usize,
        window_chunks: source.core.window_chunks,
        queries: source.core.queries,
        slowest_boundary_s: source.slowest_boundary_s,
        chunks: std::mem::take(&mut source.core.chunks),
    })
}

/// Applies the operator's verdict to an episode's last stored chunk: reward 1 at its last step on
/// a success; terminal unless the time limit cut a failed episode (truncated, still bootstraps).
pub fn seal_episode(chunks: &mut [ChunkTransition], verdict: Verdict, end: RigEnd) {
    let Some(t) = chunks.last_mut() else { return };
    if verdict == Verdict::Success
        && let Some(r) = t.rewards.last_mut()
    {
        *r = 1.0;
    }
    t.truncated = verdict == Verdict::Failure && end == RigEnd::TimeLimit;
    t.terminated = !t.truncated;
}

// ---------------------------------------------------------------------------------------------
// The run
// ---------------------------------------------------------------------------------------------

/// What the rig run needs besides the [`AdaptConfig`] (saved as `rig.json`).
#[derive(Debug, Clone, Serialize)]
pub struct RigAdaptSetup {
    /// The rig.
    pub rig: RigSetup,
    /// Longest episode, s (the Latch time limit unless shorter).
    pub time_limit_s: f64,
}

/// One online episode on the rig, as `state.json` and `rig_episodes.jsonl` keep it.
#[derive(Debug, Clone, Serialize)]
pub struct RigEpisodeRow {
    /// The run log's summary (outcome = the verdict).
    #[serde(flatten)]
    pub summary: EpisodeSummary,
    /// How the episode ended.
    pub end: RigEnd,
    /// Chunks stored.
    pub chunks: usize,
    /// Learner steps owed by the schedule but not yet taken when the episode ended.
    pub learner_behind_steps: u64,
    /// Learner step of the actor that drove (None: the reference, before warm-up).
    pub actor_step: Option<u64>,
    /// Longest chunk boundary, ms.
    pub slowest_boundary_ms: f64,
}

/// `results.json` of a rig run.
#[derive(Debug, Clone, Serialize)]
pub struct RigAdaptResults {
    /// The variant.
    pub variant: String,
    /// Backend name.
    pub backend: String,
    /// Operator-judged success over the evaluation trials.
    pub final_success: f64,
    /// 95% Wilson interval.
    pub final_success_interval: [f64; 2],
    /// Evaluation trials.
    pub trials: u64,
    /// The verdict of each evaluation trial.
    pub evaluation: Vec<Verdict>,
    /// Online episodes.
    pub online_episodes: u64,
    /// Online robot minutes.
    pub online_min: f64,
    /// Learner steps.
    pub learner_steps: u64,
    /// Chunks in the replay.
    pub replay_chunks: usize,
    /// Mean human-step share of the online episodes.
    pub human_step_ratio: f64,
    /// Longest chunk boundary over the run, ms.
    pub slowest_boundary_ms: f64,
    /// Ticks on which the driver's watchdog held.
    pub watchdog_holds: u64,
}

/// The learner of a rig run: on its thread while episodes run, at hand between them.
enum LearnerSlot {
    /// `ref-only`: nothing learns; the replay is kept for the record.
    None(Replay),
    /// On its thread.
    Running(BackgroundLearner<RefinerLearner>),
}

impl LearnerSlot {
    fn start(learner: RefinerLearner, cfg: &AdaptConfig) -> Result<Self> {
        let b = BackgroundLearner::spawn(learner, cfg.schedule())
            .context("cannot start the learner thread")?;
        Ok(LearnerSlot::Running(b))
    }

    fn running(&self) -> Option<&BackgroundLearner<RefinerLearner>> {
        match self {
            LearnerSlot::Running(b) => Some(b),
            LearnerSlot::None(_) => None,
        }
    }

    /// Stops the learner thread (`how`). Returns it with its learner steps and how many steps it
    /// was behind its schedule: the updates already owed that the control loop did not wait for.
    fn stop(self, how: Finish, cfg: &AdaptConfig) -> Result<(Stopped, u64, u64)> {
        match self {
            LearnerSlot::None(replay) => Ok((Stopped::None(replay), 0, 0)),
            LearnerSlot::Running(b) => {
                let learner = b.finish(how)?;
                let steps = learner.refiner.learner_step();
                let behind = cfg
                    .schedule()
                    .owed(learner.replay.len())
                    .saturating_sub(steps);
                Ok((Stopped::Learner(Box::new(learner)), steps, behind))
            }
        }
    }
}

/// The learner between episodes, its thread stopped.
enum Stopped {
    /// `ref-only`.
    None(Replay),
    /// The refiner on its replay.
    Learner(Box<RefinerLearner>),
}

impl Stopped {
    /// Stores an episode's chunks.
    fn store(&mut self, chunks: Vec<ChunkTransition>) -> Result<()> {
        for c in chunks {
            match self {
                Stopped::None(r) => r.push(c)?,
                Stopped::Learner(l) => l.store(c)?,
            }
        }
        Ok(())
    }

    /// Checkpoints the run with `state`; `actor` is the executing snapshot (None: the refiner's
    /// own actor, at the end of the run).
    fn save(
        &self,
        dir: &RunDir,
        state: &mut AdaptState,
        actor: Option<&(ActorSnapshot, u64)>,
    ) -> Result<()> {
        match self {
            Stopped::None(replay) => checkpoint::save(dir.path(), state, replay, None),
            Stopped::Learner(l) => {
                let snapshot = match actor {
                    Some((a, step)) => {
                        state.snapshot_step = *step;
                        state.warmed_up = true;
                        a.clone()
                    }
                    None => {
                        state.snapshot_step = state.learner_steps;
                        l.refiner.actor_snapshot()
                    }
                };
                checkpoint::save(dir.path(), state, &l.replay, Some((&l.refiner, &snapshot)))
            }
        }
    }

    /// Starts the learner thread again.
    fn restart(self, cfg: &AdaptConfig) -> Result<LearnerSlot> {
        match self {
            Stopped::None(r) => Ok(LearnerSlot::None(r)),
            Stopped::Learner(l) => LearnerSlot::start(*l, cfg),
        }
    }
}

/// The human take-over with `switch`, when a leader arm is configured.
fn leader(setup: &RigSetup, rig: &Rig, switch: &TakeoverSwitch) -> Result<Option<LeaderTakeover>> {
    let Some(iface) = &setup.leader_can else {
        return Ok(None);
    };
    let bus = crate::rig::open_can(iface).with_context(|| format!("leader arm on `{iface}`"))?;
    Ok(Some(LeaderTakeover::new(
        switch.clone(),
        LeaderArm::spawn(bus),
        rig.robot.commander().kinematics().clone(),
        LeaderTakeoverConfig::default(),
    )?))
}

/// Brings the arm to the start pose, runs one episode, parks the arm, and asks for the verdict.
#[allow(clippy::too_many_arguments)]
fn judged_episode(
    rig: &mut Rig,
    cfg: &AdaptConfig,
    nominal: &SceneConfig,
    router: &mut dyn WindowRouter,
    actor: &mut ActorSlot<'_>,
    spec: &RigEpisodeSpec<'_>,
    mode: RigMode<'_>,
    judge: &mut dyn Judge,
    what: &str,
) -> Result<(RigEpisodeLog, Verdict)> {
    let robot = &mut rig.robot;
    robot.activate()?;
    robot
        .move_to_joints(&rig.arm.start_pose_rad)
        .context("cannot reach the start pose")?;
    let obs = robot.read()?;
    let mut reference = scripted::scripted(cfg, nominal, StartPoses::nominal(nominal), &obs)?;
    let log = run_rig_episode(robot, &mut reference, router, actor, spec, mode);
    let parked = robot.deactivate();
    let log = log?;
    parked.context("cannot park the arm")?;
    let verdict = judge.verdict(what)?;
    Ok((log, verdict))
}

/// Runs (or resumes) online refinement on the rig in `dir`, the operator at `console`.
pub fn rig_adapt(
    cfg: &AdaptConfig,
    setup: &RigAdaptSetup,
    dir: &RunDir,
    start: Start,
    console: Box<dyn BufRead + Send>,
) -> Result<RigAdaptResults> {
    let routing = RigRouting::of(cfg)?;
    if let Some(m) = &cfg.reference_model {
        bail!(
            "the learned reference ({}) reads the objects' poses from the simulator; on the rig the scripted reference runs",
            m.display()
        );
    }
    let nominal = SceneConfig::load(&cfg.scene, None)
        .with_context(|| format!("cannot load the scene {}", cfg.scene.display()))?;
    let device = Device::flex();
    let (mut state, replay, refiner) = match start {
        Start::Fresh => {
            dir.write_json("config.json", cfg)?;
            (AdaptState::start(cfg), Replay::new(), None)
        }
        Start::Resume => {
            checkpoint::check_config(dir.path(), cfg)?;
            let c = checkpoint::load(dir.path(), cfg, &device)?;
            (c.state, c.replay, c.refiner)
        }
    };
    dir.write_json("rig.json", setup)?;
    let mut current = match (&refiner, state.warmed_up) {
        (Some((_, s)), true) => Some((s.clone(), state.snapshot_step)),
        _ => None,
    };
    let mut learner = match (cfg.variant.learns(), refiner) {
        (false, _) => LearnerSlot::None(replay),
        (true, Some((r, _))) => LearnerSlot::start(refiner_learner(r, replay, cfg), cfg)?,
        (true, None) => {
            LearnerSlot::start(refiner_learner(cfg.refiner.init(&device), replay, cfg), cfg)?
        }
    };
    let mut rig = open_rig(&setup.rig, &nominal.rig_config())?;
    let interrupted = rig.robot.stop_flag();
    for sig in [signal_hook::consts::SIGINT, signal_hook::consts::SIGTERM] {
        signal_hook::flag::register(sig, Arc::clone(&interrupted))
            .context("cannot install the quick-stop signal handler")?;
    }
    let switch = TakeoverSwitch::new();
    let mut human = leader(&setup.rig, &rig, &switch)?;
    let mut judge = OperatorConsole::spawn(console, human.as_ref().map(|_| switch.clone()));
    rig.robot.configure().context("cannot bring up the arm")?;
    let budget_s = cfg.budget_min * 60.0;
    let mut rows = judged_rows(dir, state.episodes_done);
    let mut slowest_s: f64 = 0.0;
    while state.online_s < budget_s {
        let i = state.episodes_done;
        let spec = RigEpisodeSpec {
            config: cfg,
            episode: i,
            time_limit_s: setup.time_limit_s,
        };
        let mode = RigMode::Collect {
            human: human.as_mut().map(|h| h as &mut dyn HumanInput),
            noise: Box::new(rng(cfg.seed, Stream::Exploration, i)),
            noise_std: if cfg.variant.learns() {
                cfg.exploration_std
            } else {
                0.0
            },
        };
        let mut router = routing.episode(&nominal);
        let mut slot = ActorSlot {
            current: current.take(),
            learner: learner.running(),
        };
        let r = judged_episode(
            &mut rig,
            cfg,
            &nominal,
            router.as_mut(),
            &mut slot,
            &spec,
            mode,
            &mut judge,
            &format!("online episode {i}"),
        );
        let (mut log, verdict) = match r {
            Ok(x) => x,
            Err(_) if interrupted.load(Ordering::SeqCst) => {
                bail!(
                    "interrupted (Ctrl-C) in online episode {i}: the arm was quick-stopped; `--resume` continues from the last judged episode"
                );
            }
            Err(e) => return Err(e.context(format!("online episode {i} stopped"))),
        };
        current = slot.current;
        let actor_step = current.as_ref().map(|(_, s)| *s);
        seal_episode(&mut log.chunks, verdict, log.end);
        let chunks = log.chunks.len();
        let (mut stopped, steps, behind) = learner.stop(Finish::Now, cfg)?;
        stopped.store(std::mem::take(&mut log.chunks))?;
        state.learner_steps = steps;
        state.episodes_done += 1;
        state.online_s += log.duration_s;
        let summary = summary(&log, verdict, steps, state.online_s / 60.0);
        state.episodes.push(summary.clone());
        stopped.save(dir, &mut state, current.as_ref())?;
        learner = stopped.restart(cfg)?;
        slowest_s = slowest_s.max(log.slowest_boundary_s);
        let row = RigEpisodeRow {
            summary,
            end: log.end,
            chunks,
            learner_behind_steps: behind,
            actor_step,
            slowest_boundary_ms: log.slowest_boundary_s * 1e3,
        };
        println!(
            "episode {i:>3}  {:<7}  {:6.1} s  {} chunks stored  {} human steps  learner {} steps ({} behind)  {:.1}/{:.1} online min",
            verdict.label(),
            log.duration_s,
            chunks,
            log.human_steps,
            state.learner_steps,
            behind,
            state.online_s / 60.0,
            cfg.budget_min
        );
        rows.push_str(&serde_json::to_string(&row)?);
        rows.push('\n');
        dir.write("rig_episodes.jsonl", rows.as_bytes())?;
    }
    // The final actor has its full schedule.
    let (stopped, steps, _) = learner.stop(Finish::Drain, cfg)?;
    state.learner_steps = steps;
    stopped.save(dir, &mut state, None)?;
    let (final_actor, replay_chunks) = match &stopped {
        Stopped::Learner(l) => (
            Some((l.refiner.actor_snapshot(), l.refiner.learner_step())),
            l.replay.len(),
        ),
        Stopped::None(r) => (None, r.len()),
    };
    let mut evaluation = Vec::new();
    for t in 0..cfg.eval_trials {
        let spec = RigEpisodeSpec {
            config: cfg,
            episode: t,
            time_limit_s: setup.time_limit_s,
        };
        let mut router = routing.episode(&nominal);
        let mut slot = ActorSlot {
            current: final_actor.clone(),
            learner: None,
        };
        let (log, verdict) = judged_episode(
            &mut rig,
            cfg,
            &nominal,
            router.as_mut(),
            &mut slot,
            &spec,
            RigMode::Evaluate,
            &mut judge,
            &format!("evaluation trial {t}"),
        )
        .with_context(|| format!("evaluation trial {t} stopped"))?;
        slowest_s = slowest_s.max(log.slowest_boundary_s);
        println!("evaluation {t:>3}  {}", verdict.label());
        evaluation.push(verdict);
    }
    let successes = evaluation
        .iter()
        .filter(|v| **v == Verdict::Success)
        .count() as u64;
    let trials = evaluation.len() as u64;
    let steps: u64 = state.episodes.iter().map(|e| e.steps).sum();
    let human: u64 = state.episodes.iter().map(|e| e.human_steps).sum();
    let results = RigAdaptResults {
        variant: cfg.variant.name().into(),
        backend: match setup.rig.link {
            crate::rig::Link::Emulator => "piper-emulator".into(),
            _ => "piper".into(),
        },
        final_success: successes as f64 / trials.max(1) as f64,
        final_success_interval: wilson_interval(successes, trials),
        trials,
        evaluation,
        online_episodes: state.episodes_done,
        online_min: state.online_s / 60.0,
        learner_steps: state.learner_steps,
        replay_chunks,
        human_step_ratio: human as f64 / steps.max(1) as f64,
        slowest_boundary_ms: slowest_s * 1e3,
        watchdog_holds: rig.robot.stats().watchdog_holds,
    };
    dir.write_json("results.json", &results)?;
    Ok(results)
}

/// The rows of `rig_episodes.jsonl` for the episodes a checkpoint holds (a resumed run drops
/// those of episodes it will run again).
fn judged_rows(dir: &RunDir, episodes_done: u64) -> String {
    let text = std::fs::read_to_string(dir.path().join("rig_episodes.jsonl")).unwrap_or_default();
    text.lines()
        .filter(|l| {
            serde_json::from_str::<serde_json::Value>(l)
                .ok()
                .and_then(|v| v.get("episode").and_then(serde_json::Value::as_u64))
                .is_some_and(|e| e < episodes_done)
        })
        .flat_map(|l| [l, "\n"])
        .collect()
}

fn summary(
    log: &RigEpisodeLog,
    verdict: Verdict,
    learner_step: u64,
    online_min: f64,
) -> EpisodeSummary {
    EpisodeSummary {
        episode: log.episode,
        outcome: verdict.label().into(),
        duration_s: log.duration_s,
        steps: log.steps,
        human_steps: log.human_steps,
        interventions: log.interventions,
        window_chunks: log.window_chunks,
        route_mismatches: 0,
        queries: log.queries,
        autonomous_success: verdict == Verdict::Success && log.human_steps == 0,
        learner_step,
        online_min,
    }
}

/// The Latch task's time limit on `scene`, capped by `cap_s`.
pub fn time_limit_s(scene: &SceneConfig, cap_s: Option<f64>) -> f64 {
    cap_s
        .unwrap_or(f64::INFINITY)
        .min(Task::Latch.time_limit_s(scene))
}

#[cfg(test)]
#[allow(clippy::unwrap_used)]
mod tests {
    use super::*;
    use torl_hw::types::{ACTION_DIM, ControlSource};

    fn chunk() -> ChunkTransition {
        ChunkTransition {
            episode: 0,
            chunk: 0,
            context: vec![0.0; 2],
            reference: vec![[0.0; ACTION_DIM]; 3],
            executed: vec![[0.0; ACTION_DIM]; 3],
            proprio: Vec::new(),
            wrench: [0.0; 12],
            wrench_history: Vec::new(),
            predicted_wrench: Vec::new(),
            rewards: vec![0.0; 3],
            terminated: false,
            truncated: false,
            next_context: vec![0.0; 2],
            sources: vec![ControlSource::Policy; 3],
        }
    }

    #[test]
    fn verdict_lines_parse_and_switch_lines_do_not() {
        assert_eq!(parse_verdict(" S\r\n"), Some(Verdict::Success));
        assert_eq!(parse_verdict("success"), Some(Verdict::Success));
        assert_eq!(parse_verdict("f"), Some(Verdict::Failure));
        assert_eq!(parse_verdict("N"), Some(Verdict::Failure));
        for line in ["t", "h", "", "maybe"] {
            assert_eq!(parse_verdict(line), None, "{line:?}");
        }
    }

    #[test]
    fn a_success_rewards_the_last_chunk_and_ends_it() {
        let mut c = vec![chunk(), chunk()];
        seal_episode(&mut c, Verdict::Success, RigEnd::PlanComplete);
        assert_eq!(c[1].rewards, vec![0.0, 0.0, 1.0]);
        assert!(c[1].terminated && !c[1].truncated);
        assert_eq!(c[0].rewards, vec![0.0; 3], "earlier chunks keep no reward");
        assert!(!c[0].terminated);
    }

    #[test]
    fn a_failure_at_the_time_limit_is_truncated_and_one_at_the_plan_end_is_terminal() {
        let mut c = vec![chunk()];
        seal_episode(&mut c, Verdict::Failure, RigEnd::TimeLimit);
        assert!(c[0].truncated && !c[0].terminated);
        assert_eq!(c[0].rewards, vec![0.0; 3]);
        let mut c = vec![chunk()];
        seal_episode(&mut c, Verdict::Failure, RigEnd::PlanComplete);
        assert!(c[0].terminated && !c[0].truncated);
        let mut c = vec![chunk()];
        seal_episode(&mut c, Verdict::Success, RigEnd::TimeLimit);
        assert!(c[0].terminated, "a success is absorbing even at the limit");
        seal_episode(&mut [], Verdict::Success, RigEnd::TimeLimit);
    }

    #[test]
    fn the_console_takes_verdicts_in_order_and_flips_the_switch() {
        let input = std::io::Cursor::new(b"t\ns\nbogus\nh\nf\n".to_vec());
        let switch = TakeoverSwitch::new();
        let mut c = OperatorConsole::spawn(input, Some(switch.clone()));
        assert_eq!(c.verdict("a").unwrap(), Verdict::Success);
        assert_eq!(c.verdict("b").unwrap(), Verdict::Failure);
        let e = c.verdict("episode 9").unwrap_err().to_string();
        assert!(e.contains("episode 9") && e.contains("closed"), "{e}");
        assert!(!switch.is_human(), "t then h leaves the policy in control");
    }
}
