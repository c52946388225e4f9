//! `torl adapt`: stage-specific online reference adaptation with the intervention-censored critic
//! (paper §3.2) on one contact window, then the final autonomous evaluation.
//!
//! # Schedule (deterministic in sim: same seed, same run)
//! 1. Online episodes under the shift, the simulated operator watching. Until warm-up is done the
//!    reference drives the window (with exploration noise); after it, the actor snapshot does.
//! 2. Every stored window chunk is followed by the learner steps the [`Schedule`] owes: when the
//!    replay first holds `warmup_chunks`, `warmup_updates` steps at once (then the actor takes
//!    over), `utd` per chunk after that. Each is the step the rig's background learner takes
//!    ([`scheduled_step`] of a [`RefinerLearner`]).
//! 3. The executing actor is a snapshot taken at the end of warm-up, then every `snapshot_every`
//!    learner steps.
//! 4. Every `curve_every_min` simulated minutes: a curve point (online success and throughput over
//!    the last `curve_window_min`, plus `curve_eval_trials` autonomous trials) and a checkpoint;
//!    another checkpoint at the first episode end after every `checkpoint_every` learner steps.
//! 5. When the budget of simulated robot time is spent: `eval_trials` autonomous trials (no
//!    operator, no noise, no updates) with the final actor, then the diagnostics.
//!
//! In sim the learner runs in lockstep between episodes (the replay order and every update are then fixed by
//! the seed); every random stream is derived from `(seed, stream, index)`, so resuming from a
//! checkpoint continues the same run. A simulated episode in flight cannot be checkpointed (the
//! rapier state is not saved): a resumed run re-runs it from its start, bit for bit.

pub mod checkpoint;
pub mod config;
pub mod diagnostics;
pub mod episode;
pub mod rig;
pub mod route;
pub mod scripted;
pub mod window;

use crate::rundir::RunDir;
use crate::viz::{Recorder, RecordingObserver, Sink};
use anyhow::{Context, Result, bail};
use config::AdaptConfig;
use diagnostics::Diagnostics;
use episode::{EpisodeLog, EpisodeSpec, Mode, Routing, Watch, WindowPolicy};
use indicatif::{ProgressBar, ProgressStyle};
use serde::{Deserialize, Serialize};
use std::time::Instant;
use torl_hw::robot::Robot;
use torl_policy::ReferencePolicy;
use torl_policy::stage::StageEstimator;
use torl_policy::start::Start;
use torl_policy::wrench_ref::WrenchRef;
use torl_rl::Device;
use torl_rl::background::{Learn, RefinerLearner, Schedule, scheduled_step};
use torl_rl::refiner::{ActorSnapshot, Refiner};
use torl_rl::replay::{ChunkTransition, Replay};
use torl_rl::routing::GateConfig;
use torl_sim::SimRobot;
use torl_sim::operator::SimOperator;
use torl_sim::scene::SceneConfig;
use torl_sim::seed::{Stream, derive, rng};
use torl_sim::task::ContactWindow;
use torl_sim::world::StartPoses;

/// One online episode, as the run's log keeps it.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct EpisodeSummary {
    /// Episode index.
    pub episode: u64,
    /// Outcome label.
    pub outcome: String,
    /// Simulated duration, s.
    pub duration_s: f64,
    /// Control steps.
    pub steps: u64,
    /// Human-controlled steps.
    pub human_steps: u64,
    /// Take-overs.
    pub interventions: usize,
    /// Chunks routed to the window.
    pub window_chunks: u64,
    /// Queries whose route differed from the true stage's (learned router).
    #[serde(default)]
    pub route_mismatches: u64,
    /// Queries.
    #[serde(default)]
    pub queries: u64,
    /// Success with no human step.
    pub autonomous_success: bool,
    /// Learner steps when the episode ended.
    pub learner_step: u64,
    /// Online minutes when the episode ended.
    pub online_min: f64,
}

impl EpisodeSummary {
    fn new(log: &EpisodeLog, learner_step: u64, online_min: f64) -> Self {
        EpisodeSummary {
            episode: log.episode,
            outcome: log.outcome.label(),
            duration_s: log.duration_s,
            steps: log.steps,
            human_steps: log.human_steps,
            interventions: log.interventions,
            window_chunks: log.window_chunks,
            route_mismatches: log.route_mismatches,
            queries: log.queries,
            autonomous_success: log.autonomous_success(),
            learner_step,
            online_min,
        }
    }
}

/// One point of the adaptation curve.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct CurvePoint {
    /// Online simulated minutes.
    pub online_min: f64,
    /// Learner steps so far.
    pub learner_steps: u64,
    /// Chunks in replay.
    pub replay_chunks: usize,
    /// Online episodes in the last `curve_window_min`.
    pub window_episodes: usize,
    /// Autonomous successes / episodes over that window.
    pub online_success_rate: f64,
    /// Autonomous successes per 10 minutes of robot time plus the assumed reset time per trial.
    pub throughput_per_10_min: f64,
    /// Autonomous successes in the curve's evaluation trials (None without trials).
    pub eval_successes: Option<u64>,
    /// Evaluation trials run.
    pub eval_trials: u64,
}

/// What a run has done so far (checkpointed).
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
pub struct AdaptState {
    /// Online episodes finished.
    pub episodes_done: u64,
    /// Online simulated robot time, s.
    pub online_s: f64,
    /// Learner steps.
    pub learner_steps: u64,
    /// Warm-up updates done and the actor drives.
    pub warmed_up: bool,
    /// The learner step of the executing snapshot.
    pub snapshot_step: u64,
    /// Next curve point, online minutes.
    pub next_curve_min: f64,
    /// Next checkpoint, learner steps.
    pub next_checkpoint_step: u64,
    /// The curve so far.
    pub curve: Vec<CurvePoint>,
    /// Every online episode.
    pub episodes: Vec<EpisodeSummary>,
    /// Wall time spent in learner updates, s.
    pub update_wall_s: f64,
    /// Wall time of the whole run (before this process), s.
    pub wall_s: f64,
}

impl AdaptState {
    /// The state of a run that has not started: first curve point and checkpoint ahead.
    pub fn start(cfg: &AdaptConfig) -> Self {
        AdaptState {
            next_curve_min: cfg.curve_every_min,
            next_checkpoint_step: cfg.checkpoint_every,
            ..AdaptState::default()
        }
    }
}

/// The final evaluation.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Evaluation {
    /// Trials.
    pub trials: u64,
    /// Autonomous successes.
    pub successes: u64,
    /// Outcome counts.
    pub outcomes: std::collections::BTreeMap<String, u64>,
}

/// `results.json`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct AdaptResults {
    /// The variant.
    pub variant: String,
    /// Run seed.
    pub seed: u64,
    /// Final success rate over the evaluation trials.
    pub final_success: f64,
    /// 95% Wilson interval of the final success rate.
    pub final_success_interval: [f64; 2],
    /// Final evaluation trials.
    pub trials: u64,
    /// The final evaluation.
    pub evaluation: Evaluation,
    /// The adaptation curve.
    pub curve: Vec<CurvePoint>,
    /// Appendix A.4 diagnostics.
    pub diagnostics: Diagnostics,
    /// Online episodes.
    pub online_episodes: u64,
    /// Online simulated minutes.
    pub online_min: f64,
    /// Learner steps.
    pub learner_steps: u64,
    /// Chunks in the final replay.
    pub replay_chunks: usize,
    /// Mean learner updates per wall second.
    pub updates_per_s: f64,
    /// Wall time of the whole run, s.
    pub wall_s: f64,
    /// How the online episodes' routes compared with the true stage's.
    pub routing: RoutingSummary,
}

/// Routing over the online episodes.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct RoutingSummary {
    /// The router.
    pub router: config::Router,
    /// Reference queries (one route decision each).
    pub queries: u64,
    /// Queries whose route differed from the true stage's window (0 for the oracle).
    pub mismatches: u64,
}

/// 95% Wilson score interval of `k` successes in `n` trials.
pub fn wilson_interval(k: u64, n: u64) -> [f64; 2] {
    if n == 0 {
        return [0.0, 1.0];
    }
    let z = 1.959_964;
    let (n, p) = (n as f64, k as f64 / n as f64);
    let d = 1.0 + z * z / n;
    let c = (p + z * z / (2.0 * n)) / d;
    let h = z * ((p * (1.0 - p) / n + z * z / (4.0 * n * n)).sqrt()) / d;
    [(c - h).max(0.0), (c + h).min(1.0)]
}

/// The lockstep learner: the refiner on its replay, stepping with the same [`RefinerLearner`]
/// step as the rig's background thread, and the executing snapshot.
struct Learner {
    learner: RefinerLearner,
    snapshot: ActorSnapshot,
}

impl Learner {
    /// Learner steps the schedule owes now.
    fn owed(&self, schedule: &Schedule) -> u64 {
        schedule
            .owed(self.learner.stored())
            .saturating_sub(self.learner.steps())
    }

    /// Takes every owed step, picking up each snapshot the schedule makes due.
    fn catch_up(&mut self, schedule: &Schedule, state: &mut AdaptState) -> Result<()> {
        let t0 = Instant::now();
        for _ in 0..self.owed(schedule) {
            if let Some(p) = scheduled_step(&mut self.learner, schedule).context("learner step")? {
                self.snapshot = p.actor;
                state.snapshot_step = p.learner_step;
            }
        }
        state.learner_steps = self.learner.steps();
        state.update_wall_s += t0.elapsed().as_secs_f64();
        Ok(())
    }
}

/// The learner of `cfg` on `replay`: batch `n` is sampled with the stream `(seed, Replay, n)`.
fn refiner_learner(refiner: Refiner, replay: Replay, cfg: &AdaptConfig) -> RefinerLearner {
    let seed = cfg.seed;
    RefinerLearner::new(
        refiner,
        replay,
        cfg.batch_size,
        cfg.action_scale.clone(),
        Box::new(move |n| rng(seed, Stream::Replay, n)),
    )
}

/// The run's replay and, when the variant learns, the learner that owns it.
enum Store {
    /// `ref-only`: nothing learns; the replay is kept for the record and the diagnostics.
    Replay(Replay),
    /// The lockstep learner, owning the replay.
    Learner(Box<Learner>),
}

impl Store {
    /// The store of `cfg` on `replay`: the loaded refiner and snapshot, or (for a learning variant
    /// without them) a fresh refiner.
    fn new(
        cfg: &AdaptConfig,
        replay: Replay,
        refiner: Option<(Refiner, ActorSnapshot)>,
        device: &Device,
    ) -> Self {
        if !cfg.variant.learns() {
            return Store::Replay(replay);
        }
        let (refiner, snapshot) = refiner.unwrap_or_else(|| {
            let r = cfg.refiner.init(device);
            let s = r.actor_snapshot();
            (r, s)
        });
        Store::Learner(Box::new(Learner {
            learner: refiner_learner(refiner, replay, cfg),
            snapshot,
        }))
    }

    fn replay(&self) -> &Replay {
        match self {
            Store::Replay(r) => r,
            Store::Learner(l) => &l.learner.replay,
        }
    }

    fn learner(&self) -> Option<&Learner> {
        match self {
            Store::Replay(_) => None,
            Store::Learner(l) => Some(l),
        }
    }

    fn refiner(&self) -> Option<&Refiner> {
        self.learner().map(|l| &l.learner.refiner)
    }

    fn push(&mut self, chunk: ChunkTransition) -> Result<()> {
        match self {
            Store::Replay(r) => r.push(chunk)?,
            Store::Learner(l) => l.learner.store(chunk)?,
        }
        Ok(())
    }
}

/// The world, the scenes, the router and the learned reference of a run.
struct Worlds {
    robot: SimRobot,
    nominal: SceneConfig,
    shifted: SceneConfig,
    /// The learned router's estimator and gate.
    learned: Option<(StageEstimator, GateConfig)>,
    /// The learned reference (None: the scripted one, built per episode).
    reference: Option<WrenchRef>,
}

/// Loads the learned reference of `cfg` and checks it fits the run's context.
fn learned_reference(cfg: &AdaptConfig) -> Result<Option<WrenchRef>> {
    let Some(dir) = &cfg.reference_model else {
        return Ok(None);
    };
    let m = WrenchRef::load(dir, None, &Device::flex())
        .with_context(|| format!("cannot load the learned reference in {}", dir.display()))?;
    let (h, z) = (m.config().horizon, m.config().d_model);
    if h < cfg.refiner.targets.chunk_len || z != cfg.layout.z_dim {
        bail!(
            "the learned reference in {} (horizon {h}, token z of {z}) does not fit this run (chunks of {}, z of {})",
            dir.display(),
            cfg.refiner.targets.chunk_len,
            cfg.layout.z_dim
        );
    }
    Ok(Some(m))
}

/// Loads the learned router's estimator and checks it can name the run's window.
fn learned_router(cfg: &AdaptConfig) -> Result<Option<(StageEstimator, GateConfig)>> {
    let Some(r) = &cfg.learned_router else {
        return Ok(None);
    };
    let est = StageEstimator::load(&r.model, &Device::flex())
        .with_context(|| format!("cannot load the stage estimator in {}", r.model.display()))?;
    if !est
        .classes()
        .iter()
        .any(|c| c.contact_window() == Some(ContactWindow::Latch))
    {
        bail!(
            "the stage estimator in {} knows no stage of the latch window (it knows {}); train it on `torl collect --task latch` or full-task demonstrations",
            r.model.display(),
            est.classes()
                .iter()
                .map(ToString::to_string)
                .collect::<Vec<_>>()
                .join(", ")
        );
    }
    Ok(Some((est, r.gate.clone())))
}

fn worlds(cfg: &AdaptConfig) -> Result<Worlds> {
    let nominal = SceneConfig::load(&cfg.scene, None)
        .with_context(|| format!("cannot load the scene {}", cfg.scene.display()))?;
    let shifted = SceneConfig::load(&cfg.scene, Some(&cfg.shift))
        .with_context(|| format!("cannot load the scene {}", cfg.scene.display()))?;
    let robot = SimRobot::new(&shifted, StartPoses::nominal(&shifted))
        .context("cannot build the simulator")?;
    Ok(Worlds {
        robot,
        nominal,
        shifted,
        learned: learned_router(cfg)?,
        reference: learned_reference(cfg)?,
    })
}

/// Runs one episode of index `episode` from `starts`.
fn episode(
    w: &mut Worlds,
    cfg: &AdaptConfig,
    episode: u64,
    starts: StartPoses,
    policy: &WindowPolicy<'_>,
    collect: bool,
    watch: Option<Watch<'_>>,
) -> Result<EpisodeLog> {
    episode::reset(&mut w.robot, starts)?;
    let obs = w.robot.read().context("reading the first observation")?;
    let mut scripted_ref = None;
    let reference: &mut dyn ReferencePolicy = match w.reference.as_mut() {
        Some(m) => {
            m.reseed(derive(cfg.seed, Stream::Reference, episode));
            m
        }
        None => scripted_ref.insert(scripted::scripted(cfg, &w.nominal, starts, &obs)?),
    };
    let spec = EpisodeSpec {
        routing: match &w.learned {
            Some((estimator, gate)) => Routing::Learned { estimator, gate },
            None => Routing::Oracle,
        },
        config: cfg,
        layout: &cfg.layout,
        episode,
        starts,
    };
    let log = if collect {
        let mut operator = SimOperator::new(
            cfg.operator.clone(),
            cfg.expert.clone(),
            rng(cfg.seed, Stream::Operator, episode),
        );
        let mut noise = rng(cfg.seed, Stream::Exploration, episode);
        let noise_std = if cfg.variant.learns() {
            cfg.exploration_std
        } else {
            0.0
        };
        episode::run_episode(
            &mut w.robot,
            reference,
            &spec,
            policy,
            Mode::Collect {
                operator: &mut operator,
                noise: &mut noise,
                noise_std,
            },
            watch,
        )?
    } else {
        episode::run_episode(
            &mut w.robot,
            reference,
            &spec,
            policy,
            Mode::Evaluate,
            watch,
        )?
    };
    w.robot.deactivate().context("deactivating the simulator")?;
    Ok(log)
}

/// `trials` autonomous trials; `set` picks a disjoint family of start poses.
fn evaluate(
    w: &mut Worlds,
    cfg: &AdaptConfig,
    policy: &WindowPolicy<'_>,
    trials: u64,
    set: u64,
    mut record: Option<(&mut RecordingObserver, Option<&Refiner>)>,
) -> Result<Evaluation> {
    let seed = derive(cfg.seed, Stream::Evaluation, set);
    let mut e = Evaluation {
        trials,
        successes: 0,
        outcomes: Default::default(),
    };
    for i in 0..trials {
        let starts = StartPoses::sample(&w.shifted, seed, i);
        let watch = record.as_mut().map(|(r, critics)| Watch {
            recording: r,
            critics: *critics,
        });
        let log = episode(w, cfg, i, starts, policy, false, watch)?;
        e.successes += u64::from(log.autonomous_success());
        *e.outcomes.entry(log.outcome.label()).or_insert(0) += 1;
    }
    Ok(e)
}

fn bar(budget_min: f64) -> ProgressBar {
    let bar = ProgressBar::new((budget_min * 10.0).round() as u64);
    if let Ok(style) = ProgressStyle::with_template("{bar:30} {msg}  {elapsed} (eta {eta})") {
        bar.set_style(style);
    }
    bar
}

/// Runs (or resumes) `cfg` in `dir`. With `recording`, the first online episode and the first one
/// after every curve point, and every final evaluation trial, are recorded for rerun (scene, pads,
/// wrenches, stage, source, route and critic values).
pub fn adapt(
    cfg: &AdaptConfig,
    dir: &RunDir,
    start: Start,
    recording: Option<&Sink>,
) -> Result<AdaptResults> {
    if cfg.router == config::Router::Belief {
        bail!(
            "`router = belief` is the rig's router (the scripted reference's belief); in sim use `oracle` or `learned`"
        );
    }
    let started = Instant::now();
    let mut recorder = match recording {
        Some(sink) => Some(RecordingObserver {
            recorder: Recorder::open(sink)?,
            error: None,
        }),
        None => None,
    };
    let mut record_next = true;
    let mut w = worlds(cfg)?;
    let device = Device::flex();
    let (mut state, mut store) = match start {
        Start::Fresh => {
            dir.write_json("config.json", cfg)?;
            let store = Store::new(cfg, Replay::new(), None, &device);
            (AdaptState::start(cfg), store)
        }
        Start::Resume => {
            checkpoint::check_config(dir.path(), cfg)?;
            let c = checkpoint::load(dir.path(), cfg, &device)?;
            (c.state, Store::new(cfg, c.replay, c.refiner, &device))
        }
    };
    let mut snapshots: Vec<(f64, ActorSnapshot)> =
        checkpoint::load_curve_actors(dir.path(), store.refiner(), &state)?;
    let budget_s = cfg.budget_min * 60.0;
    let schedule = cfg.schedule();
    let bar = bar(cfg.budget_min);
    let run_wall0 = state.wall_s;
    let progress_msg = |s: &AdaptState| {
        let recent = &s.episodes[s.episodes.len().saturating_sub(20)..];
        let rate = recent.iter().filter(|e| e.autonomous_success).count() as f64
            / recent.len().max(1) as f64;
        let ups = if s.update_wall_s > 0.0 {
            s.learner_steps as f64 / s.update_wall_s
        } else {
            0.0
        };
        format!(
            "online {:.1}/{:.1} min · success(last 20) {:.0}% · {} updates, {:.1}/s",
            s.online_s / 60.0,
            cfg.budget_min,
            100.0 * rate,
            s.learner_steps,
            ups
        )
    };
    bar.set_position((state.online_s / 6.0) as u64);
    bar.set_message(progress_msg(&state));
    while state.online_s < budget_s {
        let ep = state.episodes_done;
        let starts = StartPoses::sample(&w.shifted, cfg.seed, ep);
        let log = {
            let policy = match store.learner() {
                Some(l) if state.warmed_up => WindowPolicy::Refiner(&l.snapshot),
                _ => WindowPolicy::Reference,
            };
            let watch = recorder.as_mut().filter(|_| record_next).map(|r| Watch {
                recording: r,
                critics: store.refiner(),
            });
            record_next = false;
            episode(&mut w, cfg, ep, starts, &policy, true, watch)
                .with_context(|| format!("online episode {ep}"))?
        };
        state.online_s += log.duration_s;
        state.episodes_done += 1;
        for chunk in log.chunks.iter().cloned() {
            store.push(chunk).context("storing a chunk")?;
            let Store::Learner(l) = &mut store else {
                continue;
            };
            let owed = l.owed(&schedule);
            if !state.warmed_up && owed > 0 {
                bar.set_message(format!("warm-up: {owed} updates"));
            }
            l.catch_up(&schedule, &mut state)?;
            state.warmed_up |= l.learner.stored() >= cfg.warmup_chunks;
        }
        state.episodes.push(EpisodeSummary::new(
            &log,
            state.learner_steps,
            state.online_s / 60.0,
        ));
        let mut save = false;
        while state.online_s / 60.0 >= state.next_curve_min {
            let point = curve_point(&mut w, cfg, &state, store.replay(), store.learner())?;
            // One line per curve point, also when stdout is a log file (the bar is then hidden).
            let line = format!(
                "{:6.1} online min  {:>6} updates  {:>5} chunks  online success {:5.1}%  eval {}/{}  throughput {:.1}/10 min",
                point.online_min,
                point.learner_steps,
                point.replay_chunks,
                100.0 * point.online_success_rate,
                point.eval_successes.map_or("-".into(), |k| k.to_string()),
                point.eval_trials,
                point.throughput_per_10_min
            );
            bar.suspend(|| println!("{line}"));
            state.curve.push(point);
            if let Some(r) = store.refiner() {
                let s = r.actor_snapshot();
                checkpoint::save_curve_actor(dir.path(), state.next_curve_min, &s)?;
                snapshots.push((state.next_curve_min, s));
            }
            state.next_curve_min += cfg.curve_every_min;
            record_next = true;
            save = true;
        }
        if state.learner_steps >= state.next_checkpoint_step {
            state.next_checkpoint_step =
                (state.learner_steps / cfg.checkpoint_every + 1) * cfg.checkpoint_every;
            save = true;
        }
        if save {
            state.wall_s = run_wall0 + started.elapsed().as_secs_f64();
            checkpoint::save(
                dir.path(),
                &state,
                store.replay(),
                store.learner().map(|l| (&l.learner.refiner, &l.snapshot)),
            )?;
        }
        bar.set_position((state.online_s / 6.0).min(budget_s / 6.0) as u64);
        bar.set_message(progress_msg(&state));
    }
    bar.finish_and_clear();
    // The final evaluation uses the final actor, not the last snapshot.
    let final_actor = store.refiner().map(Refiner::actor_snapshot);
    let policy = match (&final_actor, state.warmed_up) {
        (Some(a), true) => WindowPolicy::Refiner(a),
        _ => WindowPolicy::Reference,
    };
    let record = recorder.as_mut().map(|r| (r, store.refiner()));
    let evaluation = evaluate(&mut w, cfg, &policy, cfg.eval_trials, u64::MAX, record)?;
    if let Some(r) = recorder {
        r.recorder.finish()?;
    }
    let diagnostics = diagnostics::diagnose(
        store.refiner(),
        store.replay(),
        &snapshots,
        &state.episodes,
        &cfg.refiner.targets,
        &cfg.action_scale,
    )?;
    let wall_s = run_wall0 + started.elapsed().as_secs_f64();
    let results = AdaptResults {
        variant: cfg.variant.name().into(),
        seed: cfg.seed,
        final_success: evaluation.successes as f64 / evaluation.trials.max(1) as f64,
        final_success_interval: wilson_interval(evaluation.successes, evaluation.trials),
        trials: evaluation.trials,
        evaluation,
        curve: state.curve.clone(),
        diagnostics,
        online_episodes: state.episodes_done,
        online_min: state.online_s / 60.0,
        learner_steps: state.learner_steps,
        replay_chunks: store.replay().len(),
        updates_per_s: if state.update_wall_s > 0.0 {
            state.learner_steps as f64 / state.update_wall_s
        } else {
            0.0
        },
        wall_s,
        routing: RoutingSummary {
            router: cfg.router,
            queries: state.episodes.iter().map(|e| e.queries).sum(),
            mismatches: state.episodes.iter().map(|e| e.route_mismatches).sum(),
        },
    };
    write_outputs(dir, &state, &results)?;
    Ok(results)
}

fn curve_point(
    w: &mut Worlds,
    cfg: &AdaptConfig,
    state: &AdaptState,
    replay: &Replay,
    learner: Option<&Learner>,
) -> Result<CurvePoint> {
    let from_min = state.next_curve_min - cfg.curve_window_min;
    let recent: Vec<&EpisodeSummary> = state
        .episodes
        .iter()
        .filter(|e| e.online_min > from_min && e.online_min <= state.online_s / 60.0)
        .collect();
    let successes = recent.iter().filter(|e| e.autonomous_success).count();
    let robot_s: f64 = recent.iter().map(|e| e.duration_s).sum::<f64>()
        + cfg.reset_overhead_s * recent.len() as f64;
    let eval = if cfg.curve_eval_trials > 0 {
        let policy = match learner {
            Some(l) if state.warmed_up => WindowPolicy::Refiner(&l.snapshot),
            _ => WindowPolicy::Reference,
        };
        let set = (state.next_curve_min / cfg.curve_every_min).round() as u64;
        Some(evaluate(w, cfg, &policy, cfg.curve_eval_trials, set, None)?.successes)
    } else {
        None
    };
    Ok(CurvePoint {
        online_min: state.next_curve_min,
        learner_steps: state.learner_steps,
        replay_chunks: replay.len(),
        window_episodes: recent.len(),
        online_success_rate: successes as f64 / recent.len().max(1) as f64,
        throughput_per_10_min: if robot_s > 0.0 {
            successes as f64 * 600.0 / robot_s
        } else {
            0.0
        },
        eval_successes: eval,
        eval_trials: cfg.curve_eval_trials,
    })
}

fn write_outputs(dir: &RunDir, state: &AdaptState, results: &AdaptResults) -> Result<()> {
    let mut jsonl = String::new();
    for e in &state.episodes {
        jsonl.push_str(&serde_json::to_string(e)?);
        jsonl.push('\n');
    }
    dir.write("episodes.jsonl", jsonl.as_bytes())?;
    let mut csv = String::from(
        "online_min,learner_steps,replay_chunks,window_episodes,online_success_rate,throughput_per_10_min,eval_successes,eval_trials\n",
    );
    for p in &results.curve {
        csv.push_str(&format!(
            "{},{},{},{},{:.4},{:.4},{},{}\n",
            p.online_min,
            p.learner_steps,
            p.replay_chunks,
            p.window_episodes,
            p.online_success_rate,
            p.throughput_per_10_min,
            p.eval_successes.map(|v| v.to_string()).unwrap_or_default(),
            p.eval_trials
        ));
    }
    dir.write("curve.csv", csv.as_bytes())?;
    curve_png(&dir.path().join("curve.png"), results)?;
    dir.write_json("results.json", results)?;
    Ok(())
}

/// This run's adaptation curve: success (evaluation trials and online) and throughput.
fn curve_png(path: &std::path::Path, r: &AdaptResults) -> Result<()> {
    use crate::plot::{Chart, PALETTE, Series, save_charts};
    let pts = |f: &dyn Fn(&CurvePoint) -> Option<f64>| -> Vec<(f64, f64)> {
        r.curve
            .iter()
            .filter_map(|p| f(p).map(|y| (p.online_min, y)))
            .collect()
    };
    let eval = pts(&|p| {
        p.eval_successes
            .filter(|_| p.eval_trials > 0)
            .map(|k| k as f64 / p.eval_trials as f64)
    });
    let online = pts(&|p| Some(p.online_success_rate));
    let line = |label: &str, points, i: usize| Series {
        label: label.into(),
        points,
        color: PALETTE[i],
        thickness: 3,
    };
    let charts = [
        Chart {
            title: format!("Latch {} seed {}", r.variant, r.seed),
            x_label: "online min".into(),
            y_label: "success".into(),
            series: vec![line("eval trials", eval, 0), line("online", online, 1)],
            y_range: Some((0.0, 1.0)),
        },
        Chart {
            title: "Throughput".into(),
            x_label: "online min".into(),
            y_label: "successes per 10 min".into(),
            series: vec![line("online", pts(&|p| Some(p.throughput_per_10_min)), 1)],
            y_range: None,
        },
    ];
    save_charts(path, &charts, 640, 420)
}
