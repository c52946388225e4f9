//! `torl train-stage`: the stage estimator trained on collected demonstrations and measured on
//! held-out episodes.

use super::settings_or_default;
use anyhow::Result;
use std::path::PathBuf;
use torl_experiments::rundir::RunDir;
use torl_experiments::train_stage;
use torl_policy::stage::ObjectSource;

/// `--objects`: [`ObjectSource`] on the command line.
#[derive(Debug, Clone, Copy, clap::ValueEnum)]
enum Objects {
    /// The nominal belief replayed over each episode.
    Belief,
    /// The recorded object state.
    True,
}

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
    /// `holdout_fraction`, `boundary_window_steps`, `seed`, `feature_std_floor`, `[features]`: `history_len`,
    /// `history_stride_steps`, `objects`).
    #[arg(long)]
    config: Option<PathBuf>,
    /// Where the object features come from: `belief`, the nominal belief replayed over each
    /// episode (what the rig can feed: the default), or `true`, the recorded object state (sim
    /// only). Overrides `[features] objects` of `--config`.
    #[arg(long, value_enum)]
    objects: Option<Objects>,
    /// The nominal scene whose belief the object features come from (see `torl --help` for the
    /// default scene).
    #[arg(long)]
    scene: Option<PathBuf>,
}

/// Runs `torl train-stage`.
pub fn run(a: Args) -> Result<()> {
    let mut estimator: torl_policy::stage::StageEstimatorConfig =
        settings_or_default(a.config.as_deref(), "estimator")?;
    match a.objects {
        Some(Objects::True) => estimator.features.objects = ObjectSource::True,
        Some(Objects::Belief) => estimator.features.objects = ObjectSource::Belief,
        None => {}
    }
    let cfg = train_stage::TrainStageConfig {
        datasets: a.dataset,
        estimator,
        scene: a.scene.map_or_else(torl_sim::scene::find_scene, Ok)?,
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
    if !r.near_constant_features.is_empty() {
        println!(
            "nearly constant in the training data (a run that moves them is outside it): {}",
            r.near_constant_features.join(", ")
        );
    }
    println!("run directory: {}", dir.path().display());
    Ok(())
}
