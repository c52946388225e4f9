//! `torl ablate`: the online-adaptation variants × seeds as parallel `torl adapt` children, each
//! given the shared [`RunSettings`] as arguments.

use super::adapt::RunSettings;
use super::jobs_or_cores;
use super::values::choice;
use anyhow::Result;
use std::path::PathBuf;
use torl_experiments::ablate;
use torl_experiments::adapt::config::{Router, Variant};
use torl_experiments::rundir::RunDir;

/// `torl ablate` options.
#[derive(Debug, clap::Args)]
pub struct Args {
    /// Comma-separated variants.
    #[arg(
        long,
        value_parser = choice::<Variant>(),
        value_delimiter = ',',
        default_value = "full,no-ic,no-wrench,rlt,ref-only"
    )]
    variants: Vec<Variant>,
    /// Seeds per variant (1..=N).
    #[arg(long, default_value_t = 3)]
    seeds: u64,
    /// Runs at once (default: the number of cores); each run's learner uses one thread.
    #[arg(long)]
    jobs: Option<usize>,
    /// Output directory (default: a fresh runs/ablate-latch-N).
    #[arg(long)]
    out: Option<PathBuf>,
    #[command(flatten)]
    settings: RunSettings,
}

/// Runs `torl ablate`.
pub fn run(a: Args) -> Result<()> {
    if a.variants.is_empty() {
        anyhow::bail!("--variants is empty");
    }
    if a.seeds == 0 {
        anyhow::bail!("--seeds must be at least 1");
    }
    // Check the settings once here rather than in every child.
    a.settings
        .adapt_config(a.variants[0], 1, Router::Oracle, None)?;
    let cfg = ablate::AblateConfig {
        variants: a.variants.clone(),
        seeds: a.seeds,
        jobs: jobs_or_cores(a.jobs),
        adapt_args: a.settings.adapt_args()?,
    };
    let dir = RunDir::create(a.out.as_deref(), "ablate-latch")?;
    let agg = ablate::ablate(&cfg, &dir)?;
    print!("{}", ablate::markdown(&agg));
    println!("run directory: {}", dir.path().display());
    Ok(())
}
