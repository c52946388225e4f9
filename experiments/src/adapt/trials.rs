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
    let est = StageEstimator::load(&r.model, &Device::flex())
        .with_context(|| format!("cannot load the stage estimator in {}", r.model.display()))?;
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

/// Which episode to run, and how.
pub(crate) struct EpisodeRun {
    pub(crate) task: Task,
    pub(crate) episode: u64,
    pub(crate) starts: StartPoses,
    /// Online collection (operator, exploration noise) rather than evaluation.
    pub(crate) collect: bool,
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
        collect,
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
            Some((estimator, gate)) => Routing::Learned { estimator, gate },
            None => Routing::Oracle,
        },
        config: cfg,
        layout: &cfg.layout,
        task,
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

/// `trials` autonomous trials of `task`, `jobs` at a time; `set` picks a disjoint family of start
/// poses. The first thread uses `w`; the others build their own worlds. A recording needs `jobs = 1`.
pub(crate) fn evaluate(
    w: &mut Worlds,
    cfg: &AdaptConfig,
    task: Task,
    policy: &WindowPolicy<'_>,
    (trials, set): (u64, u64),
    jobs: Jobs,
    record: Option<(&mut RecordingObserver, Option<&Refiner>)>,
) -> Result<Evaluation> {
    if record.is_some() && jobs != Jobs::ONE {
        bail!("a recording shows one episode at a time: evaluate with one job");
    }
    let seed = derive(cfg.seed, Stream::Evaluation, set);
    let mut e = Evaluation::empty(task.subtasks().len());
    let recording = record.is_some();
    let record = Mutex::new(record);
    let make = lend_first(w, || worlds(cfg));
    let trial = |w: &mut Lent<'_, Worlds>, i: u64| -> Result<EpisodeLog> {
        let starts = StartPoses::sample(&w.shifted, seed, i);
        let one = EpisodeRun {
            task,
            episode: i,
            starts,
            collect: false,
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
        Ok(())
    })?;
    Ok(e)
}
