//! `torl ablate`: the online-adaptation variants × seeds as parallel `torl adapt` children. The
//! settings are resolved here, once per run, by [`RunSettings::adapt_config`] (the same code
//! `torl adapt` uses); the library writes each into its run's directory for the child to read.

use super::adapt::RunSettings;
use super::executor::{ExecutorArgs, announce};
use super::jobs_or_cores;
use super::values::choice;
use anyhow::Result;
use std::path::PathBuf;
use torl_experiments::ablate;
use torl_experiments::adapt::config::{AdaptConfig, Router, Variant};
use torl_experiments::procs::GridRun;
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
    #[command(flatten)]
    executor: ExecutorArgs,
}

/// Runs `torl ablate`.
pub fn run(a: Args) -> Result<()> {
    if a.variants.is_empty() {
        anyhow::bail!("--variants is empty");
    }
    if a.seeds == 0 {
        anyhow::bail!("--seeds must be at least 1");
    }
    // Every run's settings, from the same code `torl adapt` resolves them with; the scene path
    // made absolute so a re-run from another directory resumes with the same settings (the
    // built-in scene's path names no file and stays as it is).
    let settings = |variant: Variant, seed: u64| -> Result<AdaptConfig> {
        let mut c = a
            .settings
            .adapt_config(variant, seed, Router::Oracle, None)?;
        if torl_hw::assets::builtin_text(&c.scene).is_none() {
            c.scene = std::path::absolute(&c.scene)?;
        }
        Ok(c)
    };
    // Check the settings once here, before the output directory exists.
    settings(a.variants[0], 1)?;
    a.executor.check()?;
    let window = a.settings.stage();
    let cfg = ablate::AblateConfig {
        window,
        variants: a.variants.clone(),
        seeds: a.seeds,
        jobs: jobs_or_cores(a.jobs),
    };
    let dir = RunDir::create(a.out.as_deref(), &format!("ablate-{}", window.name()))?;
    let exec = a.executor.executor(dir.path(), cfg.jobs)?;
    match ablate::ablate(&cfg, &dir, &settings, exec.as_ref())? {
        GridRun::Done(agg) => print!("{}", ablate::markdown(&agg)),
        GridRun::Submitted(sub) => announce(dir.path(), &sub)?,
    }
    println!("run directory: {}", dir.path().display());
    Ok(())
}
