//! `torl ablate-ref`: the reference ablation and offline baselines as `train-ref` and `run`
//! children. The model settings (`--config`, `--epochs`) are resolved per training run by the
//! library (the same code `torl train-ref` uses) and written into each run's directory.

use super::executor::{GridArgs, finish};
use super::values::{choice, from_name};
use super::{read_toml_table, shift_preset};
use anyhow::{Context, Result};
use std::path::PathBuf;
use torl_experiments::ablate_ref;
use torl_policy::wrench_ref::config::RefVariant;
use torl_sim::task::Task;

/// `--seeds-of`'s `variant=N`.
fn parse_variant_seeds(s: &str) -> Result<(RefVariant, u64), String> {
    let (v, n) = s
        .split_once('=')
        .ok_or_else(|| format!("`{s}`: expected variant=N"))?;
    let n: u64 = n
        .parse()
        .map_err(|_| format!("`{s}`: {n} is not a number of seeds"))?;
    if n == 0 {
        return Err(format!("`{s}`: at least one seed"));
    }
    Ok((from_name(v).map_err(|e| format!("`{s}`: {e}"))?, n))
}

/// `torl ablate-ref` options.
#[derive(Debug, clap::Args)]
pub struct Args {
    /// The dataset directory (from `torl collect`); repeat it to train on several at once (e.g.
    /// full-task demos and per-subtask ones), merged with their held-out fractions kept.
    #[arg(long, required = true)]
    dataset: Vec<PathBuf>,
    /// Comma-separated variants (default: the four ablations, the full model and the three
    /// baselines).
    #[arg(
        long,
        value_delimiter = ',',
        value_parser = choice::<RefVariant>(),
        default_value = "full,no-wht,no-fwp,no-moe,no-bypass,pi05,ta-vla,force-vla"
    )]
    variants: Vec<RefVariant>,
    /// Training seeds per variant (1..=N).
    #[arg(long, default_value_t = 3)]
    seeds: u64,
    /// Comma-separated `variant=N` pairs giving some variants another number of seeds than
    /// --seeds (e.g. `full=3,no-moe=3` with `--seeds 1`).
    #[arg(long, value_delimiter = ',', value_parser = parse_variant_seeds)]
    seeds_of: Vec<(RefVariant, u64)>,
    /// Actions of each query run before the next one (K of H), passed to every `run`.
    #[arg(long, default_value_t = 10)]
    steps_per_query: usize,
    /// Scale of the flow's starting noise, passed to every `run`.
    #[arg(long, default_value_t = 1.0)]
    flow_noise_scale: f32,
    /// Comma-separated tasks evaluated.
    #[arg(
        long,
        value_parser = choice::<Task>(),
        value_delimiter = ',',
        default_value = "cup,latch,egg"
    )]
    tasks: Vec<Task>,
    /// Trials per task (the same start poses for every variant).
    #[arg(long, default_value_t = 30)]
    trials: u64,
    /// Seed of the evaluation start poses.
    #[arg(long, default_value_t = 1000)]
    eval_seed: u64,
    /// Shift preset of the evaluation ("none" for the nominal scene).
    #[arg(long, default_value = "worn_keeper")]
    shift: String,
    /// Passes over the training episodes (default: the model config's).
    #[arg(long)]
    epochs: Option<usize>,
    /// TOML overriding model settings, for every `train-ref`.
    #[arg(long)]
    config: Option<PathBuf>,
    #[command(flatten)]
    grid: GridArgs,
}

/// Runs `torl ablate-ref`.
pub fn run(a: Args) -> Result<()> {
    if a.variants.is_empty() || a.tasks.is_empty() || a.seeds == 0 || a.trials == 0 {
        anyhow::bail!("--variants, --tasks, --seeds and --trials must each name at least one");
    }
    if let Some((v, _)) = a.seeds_of.iter().find(|(v, _)| !a.variants.contains(v)) {
        anyhow::bail!("--seeds-of names {}, which --variants leaves out", v.name());
    }
    if a.steps_per_query == 0 {
        anyhow::bail!("--steps-per-query must be at least 1");
    }
    if a.tasks.contains(&Task::Full) {
        anyhow::bail!("--tasks takes cup, latch and egg (the table's columns)");
    }
    torl_experiments::lerobot::import::open_any(&a.dataset)?;
    let shift = shift_preset(a.shift)?;
    let datasets = a
        .dataset
        .iter()
        .map(std::path::absolute)
        .collect::<std::io::Result<Vec<_>>>()?;
    let reference_overrides = match &a.config {
        Some(p) => read_toml_table(p)?,
        None => toml::Table::new(),
    };
    // Every variant's model settings are checked before the output directory exists.
    for &v in &a.variants {
        torl_experiments::train_ref::reference_config(v, 1, &reference_overrides, a.epochs)
            .with_context(|| {
                let file = a
                    .config
                    .as_ref()
                    .map_or(String::new(), |p| format!("{}: ", p.display()));
                format!("{file}the model settings of {}", v.name())
            })?;
    }
    let cfg = ablate_ref::AblateRefConfig {
        datasets,
        variants: a.variants,
        seeds: a.seeds,
        seeds_of: a.seeds_of,
        steps_per_query: a.steps_per_query,
        flow_noise_scale: a.flow_noise_scale,
        tasks: a.tasks,
        trials: a.trials,
        eval_seed: a.eval_seed,
        shift,
        jobs: a.grid.jobs(),
        epochs: a.epochs,
        reference_overrides,
    };
    let (dir, exec) = a.grid.start("ablate-ref")?;
    let run = ablate_ref::ablate_ref(&cfg, &dir, exec.as_ref())?;
    finish(&dir, run, |agg| {
        ablate_ref::markdown(agg, cfg.shift.as_deref())
    })
}
