//! `torl collect`: expert demonstrations into a dataset directory, resumable.

use super::settings_or_default;
use super::values::choice;
use anyhow::{Context, Result};
use std::path::PathBuf;
use torl_experiments::collect;
use torl_experiments::jobs::Jobs;
use torl_experiments::rundir::{Finished, RunDir, Start};
use torl_sim::expert::ExpertConfig;
use torl_sim::scene::find_scene;
use torl_sim::task::Task;

/// `torl collect` options.
#[derive(Debug, clap::Args)]
pub struct Args {
    /// Episodes to record (the paper used 539 demonstrations).
    #[arg(long, default_value_t = 539)]
    episodes: usize,
    /// Which task the expert demonstrates.
    #[arg(long, value_parser = choice::<Task>(), default_value = "full")]
    task: Task,
    /// Run seed; starts and perturbations derive from it.
    #[arg(long, default_value_t = 1)]
    seed: u64,
    /// Scene file (default: latch_box.toml as `torl --help` says, else the built-in one).
    #[arg(long)]
    scene: Option<PathBuf>,
    /// TOML overriding the coverage perturbations (`burst_probability`, `burst_steps`,
    /// `translation_std_m`, `rotation_std_rad`, `gripper_std_m`).
    #[arg(long)]
    coverage: Option<PathBuf>,
    /// Dataset directory (default: a fresh runs/collect-N).
    #[arg(long)]
    out: Option<PathBuf>,
    /// Episodes run at once, one per thread (default: one per core). The dataset is the same,
    /// byte for byte, for any number.
    #[arg(long)]
    jobs: Option<usize>,
    /// Continue the collection in --out (repeat the original command and add --resume).
    #[arg(long, requires = "out")]
    resume: bool,
}

/// Runs `torl collect`.
pub fn run(a: Args) -> Result<()> {
    if a.episodes == 0 {
        anyhow::bail!("--episodes must be at least 1");
    }
    let jobs = match a.jobs {
        Some(n) => Jobs::new(n).context("--jobs must be at least 1")?,
        None => Jobs::cores(),
    };
    let coverage: torl_sim::coverage::CoverageConfig =
        settings_or_default(a.coverage.as_deref(), "coverage")?;
    let cfg = collect::CollectConfig {
        seed: a.seed,
        episodes: a.episodes,
        scene: a.scene.map_or_else(find_scene, Ok)?,
        task: a.task,
        expert: ExpertConfig::default(),
        coverage,
    };
    let start = Start::from_resume_flag(a.resume);
    // A complete dataset resumes to itself; `collect` refuses other settings.
    let dir = RunDir::start(a.out.as_deref(), "collect", start, Finished::Continue)?;
    let s = collect::collect(&cfg, &dir, start, jobs)?;
    println!(
        "{} episodes ({} successes), {} steps, {} stages; dataset: {}",
        s.episodes,
        s.successes,
        s.steps,
        s.stages.len(),
        dir.path().display()
    );
    Ok(())
}
