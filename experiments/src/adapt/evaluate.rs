//! `torl evaluate`: autonomous trials of a task (one subtask, or the full Cup → Latch → Egg task)
//! with a stage-specific refiner in each contact window, as the paper evaluates its rows (Table 1):
//! success with its Wilson interval, failure labels, per-subtask completion, the mean time of the
//! successful trials, and successes per hour of robot time.
//!
//! The refiners come from `torl adapt` run directories, one per window; a window without one runs
//! the reference (with none at all, this is "TORL w/o RL"). The episodes are `torl adapt`'s own
//! evaluation episodes (one runner), routed by the true stage or by the stage estimator through the
//! route gate, each routed chunk driven by its window's actor.

use super::checkpoint;
use super::config::{AdaptConfig, LearnedRouter, Router, Variant, Window};
use super::episode::{WindowActor, WindowPolicy};
use super::results::{Evaluation, wilson_interval};
use super::trials::{evaluate, worlds};
use crate::jobs::Jobs;
use crate::rundir::RunDir;
use crate::viz::{Recorder, RecordingObserver, Sink};
use anyhow::{Context, Result, bail};
use serde::{Deserialize, Serialize};
use std::path::{Path, PathBuf};
use torl_rl::Device;
use torl_rl::context::ActionScale;
use torl_rl::refiner::ActorSnapshot;
use torl_sim::task::{ContactWindow, Task};

/// The shift preset a task meets by default: each window's own, merged for the egg and the full
/// task (`egg_windows`, `all_windows` in the scene file).
pub fn task_shift(task: Task) -> &'static str {
    match task {
        Task::Cup => Window::Cup.shift(),
        Task::Latch => Window::Latch.shift(),
        Task::Egg => "egg_windows",
        Task::Full => "all_windows",
    }
}

/// The windows met in `task`'s episodes, in order.
pub fn task_windows(task: Task) -> Vec<Window> {
    Window::ALL
        .into_iter()
        .filter(|w| task.subtasks().contains(&w.task().subtasks()[0]))
        .collect()
}

/// One window's refiner, as the evaluation found it.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct RefinerRun {
    /// The window.
    pub window: Window,
    /// The `torl adapt` run directory.
    pub run: PathBuf,
    /// Its variant.
    pub variant: Variant,
    /// Learner step of the refiner evaluated (its last checkpoint).
    pub learner_step: u64,
    /// Whether the run got past warm-up; a run that did not ran the reference in its window
    /// throughout, and so does its window here.
    pub warmed_up: bool,
    /// Learner steps the run ended at (its results.json), when it has finished.
    pub run_learner_steps: Option<u64>,
}

/// Everything `torl evaluate` ran, saved as its `config.json`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct EvaluateConfig {
    /// The task.
    pub task: Task,
    /// Shift preset.
    pub shift: String,
    /// Seed of the trials' start poses and sensor noise.
    pub seed: u64,
    /// Trials.
    pub trials: u64,
    /// Route source.
    pub router: Router,
    /// Reset time assumed per trial for successes per hour, s.
    pub reset_overhead_s: f64,
    /// The refiners, one per window that has one.
    pub refiners: Vec<RefinerRun>,
    /// The episodes' settings (the refiners' shared ones; defaults without a refiner).
    pub episodes: AdaptConfig,
}

/// `results.json` of `torl evaluate`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct EvaluateResults {
    /// The task.
    pub task: Task,
    /// Shift preset.
    pub shift: String,
    /// Success rate.
    pub success: f64,
    /// Its 95% Wilson interval.
    pub success_interval: [f64; 2],
    /// Per subtask of the task: name, trials completing it, and its Wilson interval.
    pub subtasks: Vec<(String, u64, [f64; 2])>,
    /// Mean simulated time of the successful trials, s (the paper's "FT Avg. Time").
    pub mean_success_s: Option<f64>,
    /// Successes per hour of robot time: trial durations plus the reset overhead.
    pub successes_per_hour: f64,
    /// The trials (with their route decisions and mismatches).
    pub evaluation: Evaluation,
}

/// What the command line asks for.
pub struct EvaluateRequest {
    /// The task.
    pub task: Task,
    /// Shift preset (None: [`task_shift`]).
    pub shift: Option<String>,
    /// Seed.
    pub seed: u64,
    /// Trials.
    pub trials: u64,
    /// Scene file.
    pub scene: PathBuf,
    /// `torl adapt` run directories, one per window.
    pub refiners: Vec<PathBuf>,
    /// Route source.
    pub router: Router,
    /// The estimator for the learned router.
    pub stage_model: Option<PathBuf>,
    /// The learned reference (`model/` of a `torl train-ref` run), when no refiner names it.
    pub reference_model: Option<PathBuf>,
}

/// The settings every refiner of one evaluation must share, since the episode builds one context
/// for all of them (each keeps its own window's `action_scale`).
const SHARED: [&str; 6] = [
    "variant",
    "layout",
    "wrench_history_stride_steps",
    "reference",
    "expert",
    "reference_model",
];

fn run_config(run: &Path) -> Result<AdaptConfig> {
    let path = run.join("config.json");
    let text = std::fs::read_to_string(&path).with_context(|| {
        format!(
            "cannot read {} (is {} a `torl adapt` run?)",
            path.display(),
            run.display()
        )
    })?;
    serde_json::from_str(&text)
        .with_context(|| format!("{} is not an adapt config", path.display()))
}

/// Resolves the request: reads every refiner run, checks they fit the task and each other.
pub fn resolve(req: EvaluateRequest) -> Result<EvaluateConfig> {
    let windows = task_windows(req.task);
    let mut runs: Vec<(PathBuf, AdaptConfig)> = Vec::new();
    for dir in &req.refiners {
        let cfg = run_config(dir)?;
        if !windows.contains(&cfg.stage) {
            bail!(
                "{} adapted the {} window, which the {} task does not have (its windows: {})",
                dir.display(),
                cfg.stage.name(),
                req.task.name(),
                windows
                    .iter()
                    .map(|w| w.name())
                    .collect::<Vec<_>>()
                    .join(", ")
            );
        }
        if let Some((other, _)) = runs.iter().find(|(_, c)| c.stage == cfg.stage) {
            bail!(
                "two refiners for the {} window: {} and {}",
                cfg.stage.name(),
                other.display(),
                dir.display()
            );
        }
        if let Some((first, c0)) = runs.first() {
            let (a, b) = (serde_json::to_value(c0)?, serde_json::to_value(&cfg)?);
            if let Some(field) = SHARED.iter().find(|f| a.get(**f) != b.get(**f)) {
                bail!(
                    "the refiners of {} and {} differ in `{field}`; one evaluation runs one variant on one reference",
                    first.display(),
                    dir.display()
                );
            }
        }
        runs.push((dir.clone(), cfg));
    }
    let mut episodes = match runs.first() {
        Some((_, c)) => c.clone(),
        None => AdaptConfig::for_window(Window::Latch, Variant::RefOnly, req.scene.clone()),
    };
    if let Some(dir) = &req.reference_model {
        let dir = std::path::absolute(dir)?;
        match (runs.first(), &episodes.reference_model) {
            (Some((run, _)), given) if given.as_ref() != Some(&dir) => bail!(
                "the refiners of {} refine {}, not the reference {}",
                run.display(),
                given
                    .as_ref()
                    .map_or("the scripted reference".into(), |g| g.display().to_string()),
                dir.display()
            ),
            _ => {}
        }
        let m = torl_policy::wrench_ref::load_config(&dir)
            .with_context(|| format!("cannot read the learned reference in {}", dir.display()))?;
        episodes.layout.z_dim = m.d_model;
        episodes.reference_model = Some(dir);
    }
    episodes.scene = req.scene;
    episodes.seed = req.seed;
    episodes.shift = req.shift.unwrap_or_else(|| task_shift(req.task).into());
    episodes.router = req.router;
    episodes.learned_router = req.stage_model.map(|model| LearnedRouter {
        model,
        gate: Default::default(),
    });
    let episodes = episodes
        .resolve()
        .map_err(|e| anyhow::anyhow!("invalid evaluation setting: {e}"))?;
    let refiners = runs
        .iter()
        .map(|(dir, cfg)| {
            let state = checkpoint::state(dir)?;
            Ok(RefinerRun {
                window: cfg.stage,
                run: std::path::absolute(dir)?,
                variant: cfg.variant,
                learner_step: state.as_ref().map_or(0, |s| s.learner_steps),
                warmed_up: state.is_some_and(|s| s.warmed_up),
                run_learner_steps: finished_learner_steps(dir),
            })
        })
        .collect::<Result<Vec<_>>>()?;
    Ok(EvaluateConfig {
        task: req.task,
        shift: episodes.shift.clone(),
        seed: req.seed,
        trials: req.trials,
        router: req.router,
        reset_overhead_s: episodes.reset_overhead_s,
        refiners,
        episodes,
    })
}

fn finished_learner_steps(run: &Path) -> Option<u64> {
    let text = std::fs::read_to_string(run.join("results.json")).ok()?;
    let v: serde_json::Value = serde_json::from_str(&text).ok()?;
    v.get("learner_steps")?.as_u64()
}

/// Runs the evaluation of `cfg` into `dir`; with `recording`, every trial is recorded for rerun
/// (one job), the route and the window that drives each chunk included.
pub fn run(
    cfg: &EvaluateConfig,
    dir: &RunDir,
    jobs: Jobs,
    recording: Option<&Sink>,
) -> Result<EvaluateResults> {
    dir.write_json("config.json", cfg)?;
    let device = Device::flex();
    let mut actors: Vec<(ContactWindow, Option<ActorSnapshot>, ActionScale)> = Vec::new();
    for r in &cfg.refiners {
        let run_cfg = run_config(&r.run)?;
        let actor = if run_cfg.variant.learns() && r.warmed_up {
            let refiner = checkpoint::load_refiner(&r.run, &run_cfg, &device)?;
            Some(refiner.actor_snapshot())
        } else {
            None
        };
        actors.push((r.window.contact_window(), actor, run_cfg.action_scale));
    }
    let list: Vec<WindowActor<'_>> = actors
        .iter()
        .map(|(window, actor, scale)| WindowActor {
            window: *window,
            actor: actor.as_ref(),
            scale,
        })
        .collect();
    let policy = WindowPolicy::Windows(&list);
    let mut w = worlds(&cfg.episodes)?;
    let mut recorder = match recording {
        Some(sink) => Some(RecordingObserver {
            recorder: Recorder::open(sink)?,
            error: None,
        }),
        None => None,
    };
    let e = evaluate(
        &mut w,
        &cfg.episodes,
        cfg.task,
        &policy,
        (cfg.trials, u64::MAX),
        jobs,
        recorder.as_mut().map(|r| (r, None)),
        None,
    )?;
    if let Some(r) = recorder {
        r.recorder.finish()?;
    }
    let subtasks = cfg
        .task
        .subtasks()
        .iter()
        .zip(&e.subtask_successes)
        .map(|(s, k)| (s.name().to_owned(), *k, wilson_interval(*k, e.trials)))
        .collect();
    let results = EvaluateResults {
        task: cfg.task,
        shift: cfg.shift.clone(),
        success: e.successes as f64 / e.trials.max(1) as f64,
        success_interval: wilson_interval(e.successes, e.trials),
        subtasks,
        mean_success_s: e.mean_success_s(),
        successes_per_hour: e.successes_per_hour(cfg.reset_overhead_s),
        evaluation: e,
    };
    dir.write_json("results.json", &results)?;
    Ok(results)
}

#[cfg(test)]
#[allow(clippy::unwrap_used)]
mod tests {
    use super::*;

    #[test]
    fn each_task_meets_its_windows_under_a_shift_the_scene_has() {
        let shifts = torl_sim::scene::SceneConfig::load_default()
            .unwrap()
            .shift_names();
        let names = |t| task_windows(t).iter().map(|w| w.name()).collect::<Vec<_>>();
        assert_eq!(names(Task::Cup), ["cup"]);
        assert_eq!(names(Task::Egg), ["egg-grasp", "egg-place"]);
        assert_eq!(
            names(Task::Full),
            ["cup", "latch", "egg-grasp", "egg-place"]
        );
        for t in [Task::Cup, Task::Latch, Task::Egg, Task::Full] {
            assert!(
                shifts.contains(&task_shift(t).to_owned()),
                "{}",
                task_shift(t)
            );
        }
    }
}
