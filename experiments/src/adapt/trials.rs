//! The worlds of an adaptation or evaluation run and the episodes run in them: the simulator on
//! the shifted scene, the nominal scene the reference plans on, the learned router and reference
//! when the run has them; one episode (collection or evaluation) through
//! [`episode::run_episode`]; and a set of autonomous trials, `--jobs` at a time, for the final
//! and curve evaluations of `torl adapt` and for `torl evaluate`.

use super::config::AdaptConfig;
use super::episode::{self, EpisodeLog, EpisodeSpec, Mode, Routing, Watch, WindowPolicy};
use super::results::Evaluation;
use super::scripted;
use crate::jobs::{Jobs, Lent, for_each_in_order, lend_first};
use crate::viz::RecordingObserver;
use anyhow::{Context, Result, bail};
use std::sync::Mutex;
use torl_hw::robot::Robot;
use torl_policy::ReferencePolicy;
use torl_policy::stage::StageEstimator;
use torl_policy::wrench_ref::WrenchRef;
use torl_rl::Device;
use torl_rl::refiner::Refiner;
use torl_rl::routing::GateConfig;
use torl_sim::SimRobot;
use torl_sim::operator::SimOperator;
use torl_sim::scene::SceneConfig;
use torl_sim::seed::{Stream, derive, rng};
use torl_sim::task::Task;
use torl_sim::world::StartPoses;

/// The world, the scenes, the router and the learned reference of a run.
pub(crate) struct Worlds {
    pub(crate) robot: SimRobot,
    pub(crate) nominal: SceneConfig,
    pub(crate) shifted: SceneConfig,
    /// The learned router's estimator and gate.
    pub(crate) learned: Option<(StageEstimator, GateConfig)>,
    /// The learned reference (None: the scripted one, built per episode).
    pub(crate) reference: Option<WrenchRef>,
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
pub(crate) fn learned_router(cfg: &AdaptConfig) -> Result<Option<(StageEstimator, GateConfig)>> {
    let Some(r) = &cfg.learned_router else {
        return Ok(None);
    };
    let est = StageEstimator::load(&r.model, &Device::flex()).with_context(|| {
        let inner = r.model.join("model");
        let hint = if inner.is_dir() {
            format!(
                " (a `torl train-stage` run keeps it in {})",
                inner.display()
            )
        } else {
            String::new()
        };
        format!(
            "cannot load the stage estimator in {}{hint}",
            r.model.display()
        )
    })?;
    let window = cfg.stage.contact_window();
    if !est
        .classes()
        .iter()
        .any(|c| c.contact_window() == Some(window))
    {
        bail!(
            "the stage estimator in {} knows no stage of the {} window (it knows {}); train it on `torl collect --task {}` or full-task demonstrations",
            r.model.display(),
            cfg.stage.name(),
            est.classes()
                .iter()
                .map(ToString::to_string)
                .collect::<Vec<_>>()
                .join(", "),
            cfg.stage.task().name()
        );
    }
    Ok(Some((est, r.gate.clone())))
}

pub(crate) fn worlds(cfg: &AdaptConfig) -> Result<Worlds> {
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

/// How an episode runs.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub(crate) enum RunKind {
    /// Online collection: the operator, exploration noise.
    Collect,
    /// Autonomous evaluation.
    Evaluate,
    /// Autonomous evaluation with the run's operator as a shadow (`episode::Mode::Probe`), the
    /// reference's chunk at routed chunk `reference_at` when given.
    Probe { reference_at: Option<u64> },
}

/// Which episode to run, and how.
pub(crate) struct EpisodeRun {
    pub(crate) task: Task,
    pub(crate) episode: u64,
    pub(crate) starts: StartPoses,
    pub(crate) kind: RunKind,
}

/// Runs one episode.
pub(crate) fn episode(
    w: &mut Worlds,
    cfg: &AdaptConfig,
    run: &EpisodeRun,
    policy: &WindowPolicy<'_>,
    watch: Option<Watch<'_>>,
) -> Result<EpisodeLog> {
    let EpisodeRun {
        task,
        episode,
        starts,
        kind,
    } = *run;
    episode::reset(&mut w.robot, starts)?;
    let obs = w.robot.read().context("reading the first observation")?;
    let mut scripted_ref = None;
    let reference: &mut dyn ReferencePolicy = match w.reference.as_mut() {
        Some(m) => {
            m.reseed(derive(cfg.seed, Stream::Reference, episode));
            m
        }
        None => scripted_ref.insert(scripted::scripted(cfg, task, &w.nominal, starts, &obs)?),
    };
    let spec = EpisodeSpec {
        routing: match &w.learned {
            Some((estimator, gate)) => Routing::Learned {
                estimator,
                gate,
                nominal: &w.nominal,
            },
            None => Routing::Oracle,
        },
        config: cfg,
        layout: &cfg.layout,
        task,
        episode,
        starts,
        reference_at: match kind {
            RunKind::Probe { reference_at } => reference_at,
            _ => None,
        },
    };
    let log = if kind == RunKind::Collect {
        let mut operator = SimOperator::new(
            cfg.operator.clone(),
            cfg.expert.clone(),
            rng(cfg.seed, Stream::Operator, episode),
        );
        let mut noise = rng(cfg.seed, Stream::Exploration, episode);
        let noise_std = cfg.exploration_noise();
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
    } else if kind == RunKind::Evaluate {
        episode::run_episode(
            &mut w.robot,
            reference,
            &spec,
            policy,
            Mode::Evaluate,
            watch,
        )?
    } else {
        let mut shadow = SimOperator::shadow(cfg.operator.clone(), cfg.expert.clone());
        let mode = Mode::Probe {
            shadow: &mut shadow,
        };
        episode::run_episode(&mut w.robot, reference, &spec, policy, mode, watch)?
    };
    w.robot.deactivate().context("deactivating the simulator")?;
    Ok(log)
}

/// The start poses of trial `i` of evaluation set `set`.
pub(crate) fn trial_starts(w: &Worlds, cfg: &AdaptConfig, set: u64, i: u64) -> StartPoses {
    StartPoses::sample(&w.shifted, derive(cfg.seed, Stream::Evaluation, set), i)
}

/// `trials` autonomous trials of `task`, `jobs` at a time; `set` picks a disjoint family of start
/// poses. The first thread uses `w`; the others build their own worlds. A recording needs `jobs = 1`.
/// With `probe`, every trial runs with the run's operator as a shadow (which changes nothing the
/// trial does) and its log is kept there, in trial order.
#[allow(clippy::too_many_arguments)]
pub(crate) fn evaluate(
    w: &mut Worlds,
    cfg: &AdaptConfig,
    task: Task,
    policy: &WindowPolicy<'_>,
    (trials, set): (u64, u64),
    jobs: Jobs,
    record: Option<(&mut RecordingObserver, Option<&Refiner>)>,
    mut probe: Option<&mut Vec<EpisodeLog>>,
) -> Result<Evaluation> {
    if record.is_some() && jobs != Jobs::ONE {
        bail!("a recording shows one episode at a time: evaluate with one job");
    }
    let kind = match probe {
        Some(_) => RunKind::Probe { reference_at: None },
        None => RunKind::Evaluate,
    };
    let mut e = Evaluation::empty(task.subtasks().len());
    let recording = record.is_some();
    let record = Mutex::new(record);
    let make = lend_first(w, || worlds(cfg));
    let trial = |w: &mut Lent<'_, Worlds>, i: u64| -> Result<EpisodeLog> {
        let one = EpisodeRun {
            task,
            episode: i,
            starts: trial_starts(w, cfg, set, i),
            kind,
        };
        if recording {
            // One job (checked above): the lock is never contended.
            let mut record = record
                .lock()
                .map_err(|_| anyhow::anyhow!("the recording failed in another trial"))?;
            let watch = record.as_mut().map(|(r, critics)| Watch {
                recording: r,
                critics: *critics,
            });
            episode(w, cfg, &one, policy, watch)
        } else {
            episode(w, cfg, &one, policy, None)
        }
    };
    for_each_in_order(jobs, 0..trials, make, trial, |_, log| {
        e.add(
            log.autonomous_success(),
            log.outcome.label(),
            log.subtasks_done,
            log.duration_s,
        );
        e.queries += log.queries;
        e.route_mismatches += log.route_mismatches;
        if let Some(p) = probe.as_mut() {
            p.push(log);
        }
        Ok(())
    })?;
    Ok(e)
}
