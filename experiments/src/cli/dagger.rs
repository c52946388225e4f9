//! `torl dagger`: the DAgger-style relabelling protocol as `train-ref`, `collect --dagger` and
//! `run` children, one chain per training seed. Every input is checked before the output
//! directory is written: the demonstrations open, the shift and the take-over settings load, the
//! model settings resolve.

use super::executor::{GridArgs, finish};
use super::values::choice;
use super::{read_toml_table, settings_or_default, shift_preset};
use anyhow::{Context, Result, bail};
use std::path::PathBuf;
use torl_experiments::dagger_rounds::{self, DaggerConfig};
use torl_policy::wrench_ref::config::RefVariant;
use torl_sim::dagger::TakeoverConfig;
use torl_sim::task::Task;

/// `torl dagger` options.
#[derive(Debug, clap::Args)]
pub struct Args {
    /// The task demonstrated, collected and evaluated.
    #[arg(long, value_parser = choice::<Task>())]
    task: Task,
    /// The demonstrations (a `torl collect` directory); repeat it for several. Every round
    /// trains on them and on every round's collection so far.
    #[arg(long, required = true)]
    dataset: Vec<PathBuf>,
    /// Relabelling rounds after round 0 (the paper's recipe on the demonstrations alone).
    #[arg(long, default_value_t = 2)]
    rounds: u32,
    /// Training seeds (1..=N), one independent chain each.
    #[arg(long, default_value_t = 3)]
    seeds: u64,
    /// Episodes collected per round.
    #[arg(long, default_value_t = 150)]
    episodes: u64,
    /// Passes over the training episodes of every `train-ref` (default: the model config's; the
    /// measured protocol of docs/design.md §6.1.2 uses 80).
    #[arg(long)]
    epochs: Option<usize>,
    /// TOML overriding model settings, for every `train-ref`.
    #[arg(long)]
    config: Option<PathBuf>,
    /// TOML overriding when the expert takes over in the collections (`learner_chunks`,
    /// `expert_chunks`; `torl collect --takeover`).
    #[arg(long)]
    takeover: Option<PathBuf>,
    /// Actions of each query run before the next one (K), in collection and evaluation.
    #[arg(long, default_value_t = 10)]
    steps_per_query: usize,
    /// Comma-separated flow-noise scales each model is evaluated at; the collections sample at
    /// the first.
    #[arg(long, value_delimiter = ',', default_value = "1,0")]
    flow_noise_scale: Vec<f32>,
    /// Trials per evaluation (the same start poses for every model).
    #[arg(long, default_value_t = 30)]
    trials: u64,
    /// Seed of the evaluation start poses.
    #[arg(long, default_value_t = 1000)]
    eval_seed: u64,
    /// A shift preset every model is also evaluated under ("none": nominal only).
    #[arg(long, default_value = "none")]
    shift: String,
    #[command(flatten)]
    grid: GridArgs,
}

/// Runs `torl dagger`.
pub fn run(a: Args) -> Result<()> {
    if a.rounds == 0 || a.seeds == 0 || a.trials == 0 || a.episodes == 0 {
        bail!(
            "--rounds, --seeds, --trials and --episodes must each be at least 1 (got {}, {}, {}, {})",
            a.rounds,
            a.seeds,
            a.trials,
            a.episodes
        );
    }
    if a.steps_per_query == 0 {
        bail!("--steps-per-query must be at least 1");
    }
    if let Some(x) = a
        .flow_noise_scale
        .iter()
        .find(|x| !(x.is_finite() && **x >= 0.0))
    {
        bail!("--flow-noise-scale {x}: each scale must be a finite number ≥ 0");
    }
    torl_experiments::lerobot::import::open_any(&a.dataset)?;
    let shift = shift_preset(a.shift)?;
    if let Some(t) = &a.takeover {
        let c: TakeoverConfig = settings_or_default(Some(t), "takeover")?;
        c.validate()
            .map_err(anyhow::Error::msg)
            .with_context(|| t.display().to_string())?;
    }
    let reference_overrides = match &a.config {
        Some(p) => read_toml_table(p)?,
        None => toml::Table::new(),
    };
    torl_experiments::train_ref::reference_config(
        RefVariant::Full,
        1,
        &reference_overrides,
        a.epochs,
    )
    .with_context(|| {
        a.config
            .as_ref()
            .map_or("the model settings".into(), |p| p.display().to_string())
    })?;
    let absolute = |p: &PathBuf| std::path::absolute(p);
    let cfg = DaggerConfig {
        task: a.task,
        demos: a.dataset.iter().map(absolute).collect::<Result<_, _>>()?,
        rounds: a.rounds,
        seeds: a.seeds,
        episodes: a.episodes,
        steps_per_query: a.steps_per_query,
        flow_noise_scales: a.flow_noise_scale,
        trials: a.trials,
        eval_seed: a.eval_seed,
        shift,
        epochs: a.epochs,
        reference_overrides,
        takeover: a.takeover.as_ref().map(absolute).transpose()?,
        jobs: a.grid.jobs(),
    };
    let (dir, exec) = a.grid.start("dagger")?;
    let run = dagger_rounds::dagger(&cfg, &dir, exec.as_ref())?;
    finish(&dir, run, dagger_rounds::markdown)
}
