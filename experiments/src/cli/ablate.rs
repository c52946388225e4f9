//! `torl ablate`: the online-adaptation variants × seeds as parallel `torl adapt` children. The
//! settings are resolved here, once per run, by [`RunSettings::adapt_config`] (the same code
//! `torl adapt` uses); the library writes each into its run's directory for the child to read.

use super::adapt::RunSettings;
use super::executor::{GridArgs, finish};
use super::values::choice;
use anyhow::Result;
use torl_experiments::ablate;
use torl_experiments::adapt::config::{AdaptConfig, Router, Variant};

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
    #[command(flatten)]
    settings: RunSettings,
    #[command(flatten)]
    grid: GridArgs,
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
    let window = a.settings.stage();
    let cfg = ablate::AblateConfig {
        window,
        variants: a.variants.clone(),
        seeds: a.seeds,
        jobs: a.grid.jobs(),
    };
    let (dir, exec) = a.grid.start(&format!("ablate-{}", window.name()))?;
    let run = ablate::ablate(&cfg, &dir, &settings, exec.as_ref())?;
    finish(&dir, run, ablate::markdown)
}
