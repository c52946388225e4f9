//! The `torl` child invocations that the learned-reference grids (`ablate-ref`, `dagger`) compose:
//! a training run of the reference from its settings file, and a closed-loop evaluation of a
//! trained model. Each is a [`Step`] done once its run has written `results.json`, so a grid
//! re-run skips it, and a started training run resumes from its checkpoint.

use crate::procs::Step;
use anyhow::{Context, Result};
use std::path::{Path, PathBuf};
use torl_sim::task::Task;

/// The file in each training run's directory holding its complete model settings, as `torl
/// train-ref --config` reads them.
pub const TRAIN_CONFIG: &str = "reference.toml";

/// The file a finished run (`train-ref`, `run`) writes last.
const RESULTS: &str = "results.json";

/// `torl train-ref` on `datasets` into `train`, with the settings in `train/`[`TRAIN_CONFIG`]
/// (written by the grid before it starts), resumed when `train` holds a started run.
pub fn train_ref_step(datasets: &[PathBuf], train: &Path) -> Step {
    let mut args: Vec<String> = vec!["train-ref".into()];
    for d in datasets {
        args.extend(["--dataset".into(), d.display().to_string()]);
    }
    args.extend(
        [
            "--config",
            &train.join(TRAIN_CONFIG).display().to_string(),
            "--out",
            &train.display().to_string(),
        ]
        .map(String::from),
    );
    Step {
        args,
        done: train.join(RESULTS),
        resume_in: Some(train.to_path_buf()),
    }
}

/// How a grid evaluates a trained reference in closed loop.
#[derive(Debug, Clone, PartialEq)]
pub struct Evaluation<'a> {
    /// The task.
    pub task: Task,
    /// Trials.
    pub trials: u64,
    /// Seed of the start poses (the same for every model a grid compares).
    pub eval_seed: u64,
    /// Actions of each query run before the next (K).
    pub steps_per_query: usize,
    /// Scale of the flow's starting noise.
    pub flow_noise_scale: f32,
    /// Shift preset (`None`: the nominal scene).
    pub shift: Option<&'a str>,
}

/// `torl run --policy reference` of the model in `model` as `e` says, into `out`, on one thread
/// (grids run their jobs side by side).
pub fn run_reference_step(model: &Path, e: &Evaluation<'_>, out: &Path) -> Step {
    let mut args: Vec<String> = [
        "run",
        "--task",
        e.task.name(),
        "--policy",
        "reference",
        "--checkpoint",
        &model.display().to_string(),
        "--episodes",
        &e.trials.to_string(),
        "--seed",
        &e.eval_seed.to_string(),
        "--out",
        &out.display().to_string(),
        "--steps-per-query",
        &e.steps_per_query.to_string(),
        "--flow-noise-scale",
        &e.flow_noise_scale.to_string(),
        "--jobs",
        "1",
    ]
    .map(String::from)
    .to_vec();
    if let Some(s) = e.shift {
        args.extend(["--shift".into(), s.into()]);
    }
    Step {
        args,
        done: out.join(RESULTS),
        resume_in: None,
    }
}

/// The successes a finished `torl run` in `dir` counted, or `None` while it has not finished.
pub fn successes(dir: &Path) -> Result<Option<u64>> {
    let path = dir.join(RESULTS);
    if !path.exists() {
        return Ok(None);
    }
    let text = std::fs::read_to_string(&path)
        .with_context(|| format!("cannot read {}", path.display()))?;
    let v: serde_json::Value = serde_json::from_str(&text)
        .with_context(|| format!("{} is not a run's results", path.display()))?;
    v["successes"]
        .as_u64()
        .map(Some)
        .with_context(|| format!("{}: no `successes`", path.display()))
}
