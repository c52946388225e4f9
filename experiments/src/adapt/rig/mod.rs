//! `torl adapt --backend piper`: online refinement on the rig (paper §3.2 on the real robot). The
//! refiner, replay, schedule, variants and checkpoints are the simulator's `torl adapt`; what the rig
//! changes:
//! - **The learner runs beside the 20 Hz loop**
//!   ([`BackgroundLearner`](torl_rl::background::BackgroundLearner)): each finished episode's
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
//!   the order typed): nothing on the rig can judge it. In a rehearsal with physics
//!   (`--emulator-world`, docs/piper.md §8) the world's task monitor judges instead, the run's
//!   simulated operator takes over where no leader arm is connected ([`WorldOperator`]), and a
//!   learned router is audited step by step against the world's stages ([`StageAudit`]).
//! - **The final evaluation** is `eval_trials` autonomous episodes (no take-over, no exploration
//!   noise, no updates), judged the same way.
//!
//! A checkpoint is written after every online episode, with the arm parked: a killed run resumes
//! from its last judged episode (the episode in flight, never judged, is lost). A killed
//! evaluation starts again from its first trial.

mod console;
mod episode;
mod learner;
mod rehearsal;
use super::checkpoint;
use super::config::{AdaptConfig, Window};
pub use super::route::{BeliefRouter, EstimatorRouter, WindowRouter};
use super::scripted;
use super::{AdaptState, EpisodeSummary, Start, refiner_learner, wilson_interval};
use crate::rig::{Rig, RigSetup, open_rig};
use crate::rundir::RunDir;
use anyhow::{Context, Result, bail};
pub use console::{Judge, OperatorConsole, Verdict, parse_verdict};
pub use episode::*;
use learner::{LearnerSlot, Stopped};
pub use rehearsal::{WorldOperator, verdict_of};
use serde::Serialize;
use std::io::BufRead;
use std::sync::Arc;
use std::sync::atomic::Ordering;
use torl_hw::intervention::{
    HumanInput, LeaderArm, LeaderTakeover, LeaderTakeoverConfig, TakeoverSwitch,
};
use torl_hw::robot::Robot;
use torl_hw::runner::RigEnd;
use torl_rl::Device;
use torl_rl::background::Finish;
use torl_rl::replay::Replay;
use torl_sim::operator::SimOperator;
use torl_sim::scene::SceneConfig;
use torl_sim::seed::{Stream, rng};
use torl_sim::world::StartPoses;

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
    /// The emulator world's task monitor's outcome label, which made the verdict (rehearsal
    /// only).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub task_monitor: Option<String>,
    /// The learned router's per-step stage estimates against the world's ground truth
    /// (rehearsal with `--router learned` only).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub stage_audit: Option<StageAudit>,
}

/// `results.json` of a rig run.
#[derive(Debug, Clone, Serialize)]
pub struct RigAdaptResults {
    /// The variant.
    pub variant: String,
    /// Backend name.
    pub backend: String,
    /// Who judged the episodes: the operator, or in a rehearsal the world's task monitor.
    pub judged_by: String,
    /// Success over the evaluation trials.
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
    /// Timing of the 20 Hz control loop over the run.
    pub control_timing: torl_hw::piper::driver::LoopTiming,
    /// The learned router's per-step stage estimates against the ground truth, over the online
    /// episodes and the evaluation (rehearsal with `--router learned` only).
    pub stage_audit: Option<StageAudit>,
    /// How the emulator world kept up with real time (rehearsal only).
    pub world: Option<crate::rig::WorldReport>,
    /// The tactile input: who was heard and what was refused (`None` without one).
    pub tactile: Option<crate::rig::TactileReport>,
    /// Command frames on the follower's bus from another master (and echoes of the driver's own).
    pub bus_masters: torl_hw::piper::driver::master::MasterCounters,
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
) -> Result<Judged> {
    // Evaluation trials draw a rehearsal's hidden variations from the evaluation stream (set
    // `u64::MAX`, as the simulator's final evaluation).
    let set = spec.evaluation.then_some(u64::MAX);
    rig.begin_episode(cfg.stage.task(), spec.episode, set)?;
    let robot = &mut rig.robot;
    let obs = robot.read()?;
    let mut reference = scripted::scripted(
        cfg,
        cfg.stage.task(),
        nominal,
        StartPoses::nominal(nominal),
        &obs,
    )?;
    let world = rig.world.as_ref();
    let mut settled = || world.is_some_and(|w| w.decided().is_some());
    let settle = world.map(|w| {
        (
            &mut settled as torl_hw::runner::Settled<'_>,
            w.settle_steps(robot.spec().control_period_s),
        )
    });
    let log = run_rig_episode(robot, &mut reference, router, actor, spec, mode, settle);
    // A rehearsal's world is judged before the arm parks: parking is no part of the episode.
    let monitor = world.map(crate::rig::WorldFeed::judge).transpose();
    let parked = robot.deactivate();
    let log = log?;
    parked.context("cannot park the arm")?;
    let monitor = monitor?;
    let verdict = match monitor {
        Some(o) => verdict_of(o),
        None => judge.verdict(what)?,
    };
    Ok(Judged {
        log,
        verdict,
        task_monitor: monitor.map(|o| o.label()),
    })
}

/// A rig episode with its verdict.
struct Judged {
    log: RigEpisodeLog,
    verdict: Verdict,
    /// The world's task monitor's outcome label that made the verdict (rehearsal only).
    task_monitor: Option<String>,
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
    let mut rollouts = super::rollouts::rollout_writer(cfg, dir, start, state.episodes_done)?;
    let mut slowest_s: f64 = 0.0;
    let view = rig.world.as_ref().map(crate::rig::WorldFeed::view);
    let truth_of = view.clone().map(|v| move || v.truth());
    let truth = truth_of.as_ref().map(|t| t as Truth<'_>);
    let mut audit: Option<StageAudit> = None;
    let judged_by = match &rig.world {
        Some(_) => crate::rig::TASK_MONITOR_JUDGE.to_owned(),
        None => "the operator at the console".to_owned(),
    };
    if rig.world.is_some() {
        eprintln!("rehearsal: {judged_by} judges every episode");
    }
    while state.online_s < budget_s {
        let i = state.episodes_done;
        let spec = RigEpisodeSpec {
            config: cfg,
            episode: i,
            time_limit_s: setup.time_limit_s,
            evaluation: false,
            truth,
        };
        // Without a leader arm, a rehearsal's scripted operator takes over.
        let mut scripted = match (&view, &human) {
            (Some(v), None) => Some(WorldOperator::new(
                v.clone(),
                SimOperator::new(
                    cfg.operator.clone(),
                    cfg.expert.clone(),
                    rng(cfg.seed, Stream::Operator, i),
                ),
            )),
            _ => None,
        };
        let person = human.as_mut().map(|h| h as &mut dyn HumanInput);
        let mode = RigMode::Collect {
            human: person.or(scripted.as_mut().map(|h| h as &mut dyn HumanInput)),
            noise: Box::new(rng(cfg.seed, Stream::Exploration, i)),
            noise_std: cfg.exploration_noise(),
        };
        let mut router = routing.episode(&nominal, cfg.stage);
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
        let Judged {
            mut log,
            verdict,
            task_monitor,
        } = match r {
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
        if let Some(w) = rollouts.as_mut() {
            let mut steps = std::mem::take(&mut log.rows);
            if let Some(last) = steps.last_mut() {
                last.0 = verdict.label().to_owned();
            }
            w.push_labelled_episode(i, verdict.label(), steps)
                .context("recording the rollout")?;
        }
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
        if let Some(a) = &log.stage_audit {
            audit.get_or_insert_default().merge(a);
        }
        let row = RigEpisodeRow {
            summary,
            end: log.end,
            chunks,
            learner_behind_steps: behind,
            actor_step,
            slowest_boundary_ms: log.slowest_boundary_s * 1e3,
            task_monitor,
            stage_audit: log.stage_audit.clone(),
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
            evaluation: true,
            truth,
        };
        let mut router = routing.episode(&nominal, cfg.stage);
        let mut slot = ActorSlot {
            current: final_actor.clone(),
            learner: None,
        };
        let Judged {
            log,
            verdict,
            task_monitor,
        } = judged_episode(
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
        if let Some(a) = &log.stage_audit {
            audit.get_or_insert_default().merge(a);
        }
        println!(
            "evaluation {t:>3}  {}{}",
            verdict.label(),
            task_monitor
                .map(|o| format!("  (task monitor: {o})"))
                .unwrap_or_default()
        );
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
        judged_by,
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
        control_timing: rig.robot.control_timing(),
        stage_audit: audit,
        world: rig.world.as_ref().map(crate::rig::WorldFeed::report),
        tactile: rig.tactile.as_ref().map(crate::rig::TactileReport::of),
        bus_masters: rig.robot.stats().bus_masters,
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

/// The time limit of `window`'s task on `scene`, capped by `cap_s`.
pub fn time_limit_s(scene: &SceneConfig, window: Window, cap_s: Option<f64>) -> f64 {
    cap_s
        .unwrap_or(f64::INFINITY)
        .min(window.task().time_limit_s(scene))
}
