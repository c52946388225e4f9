//! `torl train-stage`: the stage estimator trained on collected demonstrations and measured on
//! held-out episodes.

use super::settings_or_default;
use anyhow::Result;
use std::path::PathBuf;
use torl_experiments::rundir::RunDir;
use torl_experiments::train_stage;

/// `torl train-stage` options.
#[derive(Debug, clap::Args)]
pub struct Args {
    /// The dataset directory (from `torl collect`); repeat it to train on several at once (e.g.
    /// full-task demos and per-subtask ones), merged with their held-out fractions kept.
    #[arg(long, required = true)]
    dataset: Vec<PathBuf>,
    /// Run directory (default: a fresh runs/stage-N).
    #[arg(long)]
    out: Option<PathBuf>,
    /// TOML overriding the estimator settings (`hidden`, `layers`, `lr`, `batch_size`, `epochs`,
    /// `holdout_fraction`, `boundary_window_steps`, `seed`, `[features]`).
    #[arg(long)]
    config: Option<PathBuf>,
}

/// Runs `torl train-stage`.
pub fn run(a: Args) -> Result<()> {
    let estimator: torl_policy::stage::StageEstimatorConfig =
        settings_or_default(a.config.as_deref(), "estimator")?;
    let cfg = train_stage::TrainStageConfig {
        datasets: a.dataset,
        estimator,
        gate: torl_rl::routing::GateConfig::default(),
        chunk_len: 10,
    };
    let dir = RunDir::create(a.out.as_deref(), "stage")?;
    let r = train_stage::train_stage(&cfg, &dir)?;
    println!(
        "held-out accuracy {:.1}% over {} steps of {} episodes ({:.0}% of the mismatches within {} steps of a stage change); route switches per episode: truth {:.1}, raw {:.1}, gated {:.1}; trained in {:.0} s",
        100.0 * r.heldout_accuracy,
        r.heldout_steps,
        r.heldout_episodes,
        100.0 * r.mismatches_near_boundary,
        cfg.estimator.boundary_window_steps,
        r.route_switches_per_episode.truth,
        r.route_switches_per_episode.raw,
        r.route_switches_per_episode.gated,
        r.train_wall_s
    );
    println!("run directory: {}", dir.path().display());
    Ok(())
}
