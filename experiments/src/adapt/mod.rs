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
pub mod evaluate;
pub mod overcredit;
pub mod results;
pub mod rig;
pub mod rollouts;
pub mod route;
pub mod scripted;
mod trials;
pub mod window;
pub mod window_scale;

use results::write_outputs;
pub use results::{
    AdaptResults, AdaptState, CurvePoint, EpisodeSummary, Evaluation, RoutingSummary,
    wilson_interval,
};
pub(crate) use trials::learned_router;
use trials::{EpisodeRun, RunKind, Worlds, episode, evaluate, worlds};

use crate::jobs::Jobs;
use crate::rundir::RunDir;
use crate::viz::{Recorder, RecordingObserver, Sink};
use anyhow::{Context, Result, bail};
use config::AdaptConfig;
use episode::{EpisodeLog, Watch, WindowPolicy};
use indicatif::{ProgressBar, ProgressStyle};
use rollouts::{rollout_writer, write_rollout};
use std::time::Instant;
use torl_policy::start::Start;
use torl_rl::Device;
use torl_rl::background::{Learn, RefinerLearner, Schedule, scheduled_step};
use torl_rl::refiner::{ActorSnapshot, Refiner};
use torl_rl::replay::{ChunkTransition, Replay};
use torl_sim::seed::{Stream, rng};
use torl_sim::world::StartPoses;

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
/// The refiner learning on `replay` with `cfg`'s batch, action scale and replay stream.
pub(crate) fn refiner_learner(
    refiner: Refiner,
    replay: Replay,
    cfg: &AdaptConfig,
) -> RefinerLearner {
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

    /// Checkpoints `state` with this store's replay and learner; returns the write's wall time, s.
    fn checkpoint(&self, dir: &RunDir, state: &AdaptState) -> Result<f64> {
        let writing = Instant::now();
        checkpoint::save(
            dir.path(),
            state,
            self.replay(),
            self.learner().map(|l| (&l.learner.refiner, &l.snapshot)),
        )?;
        Ok(writing.elapsed().as_secs_f64())
    }

    fn push(&mut self, chunk: ChunkTransition) -> Result<()> {
        match self {
            Store::Replay(r) => r.push(chunk)?,
            Store::Learner(l) => l.learner.store(chunk)?,
        }
        Ok(())
    }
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
    jobs: Jobs,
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
            println!(
                "resuming {} at {:.2} online min ({} episodes, {} learner steps)",
                dir.path().display(),
                c.state.online_s / 60.0,
                c.state.episodes_done,
                c.state.learner_steps
            );
            (c.state, Store::new(cfg, c.replay, c.refiner, &device))
        }
    };
    let mut rollouts = rollout_writer(cfg, dir, start, state.episodes_done)?;
    let mut checkpoint_write_s = 0.0;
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
    // The curve starts at 0 online minutes: the reference alone, before any learning.
    if state.curve.is_empty() && state.episodes_done == 0 && cfg.curve_eval_trials > 0 {
        let point = curve_point(&mut w, cfg, &state, 0.0, &store, jobs)?;
        add_curve_point(dir, &mut state, &store, &mut snapshots, point, &bar)?;
    }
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
            let one = EpisodeRun {
                task: cfg.stage.task(),
                episode: ep,
                starts,
                kind: RunKind::Collect,
            };
            episode(&mut w, cfg, &one, &policy, watch)
                .with_context(|| format!("online episode {ep}"))?
        };
        if let Some(w) = rollouts.as_mut() {
            write_rollout(w, &log).context("recording the rollout")?;
        }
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
            let at_min = state.next_curve_min;
            let point = curve_point(&mut w, cfg, &state, at_min, &store, jobs)?;
            add_curve_point(dir, &mut state, &store, &mut snapshots, point, &bar)?;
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
            checkpoint_write_s = store.checkpoint(dir, &state)?;
        }
        bar.set_position((state.online_s / 6.0).min(budget_s / 6.0) as u64);
        bar.set_message(progress_msg(&state));
    }
    bar.finish_and_clear();
    // The final refiner is checkpointed: it is what the final evaluation runs and what
    // `torl evaluate` loads.
    if store.learner().is_some() {
        state.wall_s = run_wall0 + started.elapsed().as_secs_f64();
        checkpoint_write_s = store.checkpoint(dir, &state)?;
    }
    // The final evaluation uses the final actor, not the last snapshot.
    let final_actor = store.refiner().map(Refiner::actor_snapshot);
    let policy = match (&final_actor, state.warmed_up) {
        (Some(a), true) => WindowPolicy::Refiner(a),
        _ => WindowPolicy::Reference,
    };
    let record = recorder.as_mut().map(|r| (r, store.refiner()));
    // The final trials run with the operator as a shadow (which changes nothing they do): where it
    // would take over, and, for a refiner that drove, the held-out critic diagnostics.
    let probed = store.refiner().filter(|_| state.warmed_up);
    let mut probe = Vec::new();
    let evaluation = evaluate(
        &mut w,
        cfg,
        cfg.stage.task(),
        &policy,
        (cfg.eval_trials, u64::MAX),
        jobs,
        record,
        Some(&mut probe),
    )?;
    let heldout = match probed {
        Some(r) => Some(heldout(&mut w, cfg, &policy, r, &probe)?),
        None => None,
    };
    let operator_calls = Some(diagnostics::OperatorCalls::of(&probe));
    if let Some(r) = recorder {
        r.recorder.finish()?;
    }
    // A refiner that never got past warm-up never drove; its untrained critics and actor say
    // nothing.
    let diagnostics = diagnostics::diagnose(
        store.refiner().filter(|_| state.warmed_up),
        store.replay(),
        &snapshots,
        &state.episodes,
        &cfg.refiner.targets,
        &cfg.action_scale,
    )?;
    let diagnostics = diagnostics::Diagnostics {
        heldout,
        operator_calls,
        ..diagnostics
    };
    let wall_s = run_wall0 + started.elapsed().as_secs_f64();
    let results = AdaptResults {
        window: cfg.stage,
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
        checkpoint_write_s,
        routing: RoutingSummary {
            router: cfg.router,
            queries: state.episodes.iter().map(|e| e.queries).sum(),
            mismatches: state.episodes.iter().map(|e| e.route_mismatches).sum(),
        },
    };
    write_outputs(dir, &state, &results)?;
    Ok(results)
}

/// The held-out diagnostics of the final evaluation's probed trials `logs` (`overcredit`): each
/// shadow boundary's counterfactual is the same trial re-run with the reference's chunk there.
fn heldout(
    w: &mut Worlds,
    cfg: &AdaptConfig,
    policy: &WindowPolicy<'_>,
    refiner: &Refiner,
    logs: &[EpisodeLog],
) -> Result<overcredit::HeldOut> {
    let task = cfg.stage.task();
    overcredit::measure(
        refiner,
        logs,
        &cfg.refiner.targets,
        &cfg.action_scale,
        |episode, chunk| {
            let one = EpisodeRun {
                task,
                episode,
                starts: trials::trial_starts(w, cfg, u64::MAX, episode),
                kind: RunKind::Probe {
                    reference_at: Some(chunk),
                },
            };
            trials::episode(w, cfg, &one, policy, None)
                .with_context(|| format!("counterfactual of trial {episode} at chunk {chunk}"))
        },
    )
}

/// Records `point`: prints its line (also when stdout is a log file and the bar is hidden),
/// appends it to the curve, and keeps the actor of the moment for the hinge diagnostic.
fn add_curve_point(
    dir: &RunDir,
    state: &mut AdaptState,
    store: &Store,
    snapshots: &mut Vec<(f64, ActorSnapshot)>,
    point: CurvePoint,
    bar: &ProgressBar,
) -> Result<()> {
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
    if let Some(r) = store.refiner() {
        let s = r.actor_snapshot();
        checkpoint::save_curve_actor(dir.path(), point.online_min, &s)?;
        snapshots.push((point.online_min, s));
    }
    state.curve.push(point);
    Ok(())
}

/// The curve point at `at_min` online minutes: online success and throughput over the episodes
/// of the last `curve_window_min` (none at 0 min), and `curve_eval_trials` autonomous trials of
/// the current policy.
fn curve_point(
    w: &mut Worlds,
    cfg: &AdaptConfig,
    state: &AdaptState,
    at_min: f64,
    store: &Store,
    jobs: Jobs,
) -> Result<CurvePoint> {
    let (replay, learner) = (store.replay(), store.learner());
    let from_min = at_min - cfg.curve_window_min;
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
        let set = (at_min / cfg.curve_every_min).round() as u64;
        let task = cfg.stage.task();
        let trials = (cfg.curve_eval_trials, set);
        Some(evaluate(w, cfg, task, &policy, trials, jobs, None, None)?.successes)
    } else {
        None
    };
    Ok(CurvePoint {
        online_min: at_min,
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
