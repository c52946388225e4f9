//! The `torl` command line: the top-level [`Cli`], one module per subcommand (its options, their
//! checks, the call into the library and what it prints), the shared option groups
//! ([`piper::PiperArgs`], [`adapt::RunSettings`]) and the one parser of every domain enum
//! ([`values`]).

pub mod ablate;
pub mod ablate_ref;
pub mod action_scale;
pub mod adapt;
pub mod bench;
pub mod collect;
pub mod dagger;
pub mod evaluate;
pub mod executor;
pub mod figures;
pub mod lerobot;
pub mod pads;
pub mod paper_tables;
pub mod piper;
pub mod run;
pub mod train_ref;
pub mod train_stage;
pub mod values;

use anyhow::{Context, Result};
use clap::{Parser, Subcommand};
use std::path::{Path, PathBuf};
use torl_sim::scene::{SceneConfig, find_scene};

/// Tactile-guided online RL testbed: the latch-box world, the Piper arm, the TORL-VLA method.
///
/// Scene files: without --scene, a command loads latch_box.toml from the first of the
/// directories in $TORL_SCENES (a PATH-style list; when set, only those count), ./scenes/,
/// <exe dir>/../share/torl/scenes/ and <exe dir>/scenes/, and otherwise the copy built into the
/// binary (with its piper.urdf, path `<built-in>/...`). A scene's URDF is relative to the scene.
#[derive(Debug, Parser)]
#[command(name = "torl", version)]
pub struct Cli {
    #[command(subcommand)]
    command: Command,
}

#[derive(Debug, Subcommand)]
enum Command {
    /// Run episodes of a policy on a task and write a run directory (config.json, episodes.jsonl/.csv,
    /// results.json).
    Run(Box<run::Args>),
    /// Tactile pad tools: calibration (offsets, then a gain per pad from a known weight).
    Pads {
        #[command(subcommand)]
        what: pads::What,
    },
    /// Piper bring-up tools.
    Piper {
        #[command(subcommand)]
        what: piper::What,
    },
    /// Online refinement of one contact window under a shift (paper §3.2): collect with the
    /// simulated operator, learn with the intervention-censored critic, evaluate autonomously.
    /// Writes config.json, checkpoint/, episodes.jsonl, curve.csv and results.json.
    Adapt(Box<adapt::Args>),
    /// A task's autonomous trials (one subtask or the full task) with one `torl adapt` refiner per
    /// contact window, routed by the true stage or the gated stage estimator: success with its
    /// interval, failure labels, per-subtask completion, mean time of a success and successes per
    /// hour. Writes config.json and results.json.
    Evaluate(Box<evaluate::Args>),
    /// Run online-adaptation variants × seeds as parallel `torl adapt` processes, then write the
    /// aggregate: ablation.md (mean ± 95% CI), ablation.json and curves_<window>.png/.svg. Re-running the same
    /// command skips finished runs and resumes unfinished ones.
    Ablate(Box<ablate::Args>),
    /// Merge the finished runs of a grid directory (`torl ablate`, `ablate-ref`, `paper-tables`
    /// or `dagger`, run here or on Slurm) into its tables (and, for `ablate`, its figures); runs
    /// not finished yet are listed as pending or shown as "—".
    Report(executor::ReportArgs),
    /// Run one job of a grid from its task file: what a Slurm array task executes (each step
    /// skipped when done, resumed from its checkpoint when started).
    GridTask(executor::GridTaskArgs),
    /// The paper's Table 1 (online rows) and Table 2 (right) in sim: every variant × window × seed
    /// adapted with `torl adapt`, then every variant × seed evaluated on Cup, Latch, Egg and the
    /// full task with `torl evaluate`. Writes table1.md, table2.md, ft_success_vs_throughput.png,
    /// tables.json and status.md
    /// (which cells are done); the same command again skips done cells and resumes the rest.
    PaperTables(Box<paper_tables::Args>),
    /// Record expert demonstrations for the learned reference and the stage estimator: full-task
    /// episodes from randomised starts with coverage perturbations the expert corrects. Writes
    /// config.json, dataset.json and episodes/ (one binary file per episode); --resume continues
    /// a killed collection.
    Collect(Box<collect::Args>),
    /// Fit a contact window's action scale on recorded data (the reference's per-step actions in
    /// the window, min–max with a margin, floored, capped at the safety limits); prints the
    /// `[action_scale]` table `torl adapt --config` reads.
    ActionScale(Box<action_scale::Args>),
    /// Train the stage estimator on a `torl collect` dataset and measure it on held-out
    /// episodes: per-step accuracy (per stage), mismatches next to stage changes, route switches
    /// per episode with and without the route gate. Writes config.json, model/, curve.png, stages.png and
    /// results.json (and the data behind each figure).
    TrainStage(Box<train_stage::Args>),
    /// Train the learned wrench-aware reference (paper §3.1: wrench-history token, late fusion,
    /// soft MoE, zero-initialised bypass, joint action-wrench flow matching) on a `torl collect`
    /// dataset, or one of its ablations / baselines; then measure the held-out losses, the query
    /// latency and the future-wrench prediction. Writes config.json, checkpoint/ (every epoch;
    /// --resume), model/, curve.png, wrench*.png and results.json (and the data behind each figure).
    TrainRef(Box<train_ref::Args>),
    /// The reference ablation (paper Table 2 left) and offline baselines (Table 1): every variant
    /// × training seed trained with `train-ref`, then run on each task for the same trials under
    /// the same shift; writes ablation.md (successes out of the trials, mean ± 95% CI over seeds)
    /// and ablation.json. Re-running resumes.
    AblateRef(Box<ablate_ref::Args>),
    /// DAgger-style relabelling of the learned reference (a named option beside the paper's
    /// recipe; docs/design.md §6.1.2): per training seed, round 0 trains on the demonstrations,
    /// each further round collects episodes the last model drives and the privileged expert
    /// takes over (`collect --dagger`) and trains on everything so far; every model is run at
    /// each flow-noise scale, nominal and under --shift. Writes dagger.md and dagger.json
    /// (mean ± 95% CI over seeds); re-running resumes.
    Dagger(Box<dagger::Args>),
    /// Redraw every figure a run or grid directory supports, from its files only (no re-running):
    /// adaptation curves (one line per variant, mean and 95% band over seeds), IC diagnostics,
    /// full-task success against throughput, training curves, the reference's predicted vs
    /// measured wrench, the stage estimator along held-out episodes, and the wrench through a cup
    /// insertion from a `torl run --trace` file. PNG and SVG side by side.
    Figures(figures::Args),
    /// Export a dataset to another stack's format.
    Export {
        #[command(subcommand)]
        what: lerobot::Export,
    },
    /// Import a dataset from another stack's format.
    Import {
        #[command(subcommand)]
        what: lerobot::Import,
    },
    /// Benchmarks.
    Bench {
        #[command(subcommand)]
        what: bench::What,
    },
}

impl Cli {
    /// Runs the subcommand.
    pub fn run(self) -> Result<()> {
        match self.command {
            Command::Run(a) => run::run(*a),
            Command::Piper { what } => piper::run(what),
            Command::Pads { what } => pads::run(what),
            Command::Adapt(a) => adapt::run(*a),
            Command::Evaluate(a) => evaluate::run(*a),
            Command::Ablate(a) => ablate::run(*a),
            Command::Report(a) => executor::report(a),
            Command::GridTask(a) => executor::grid_task(a),
            Command::PaperTables(a) => paper_tables::run(*a),
            Command::Collect(a) => collect::run(*a),
            Command::TrainStage(a) => train_stage::run(*a),
            Command::ActionScale(a) => action_scale::run(*a),
            Command::TrainRef(a) => train_ref::run(*a),
            Command::AblateRef(a) => ablate_ref::run(*a),
            Command::Dagger(a) => dagger::run(*a),
            Command::Figures(a) => figures::run(a),
            Command::Export { what } => lerobot::run_export(what),
            Command::Import { what } => lerobot::run_import(what),
            Command::Bench { what } => bench::run(what),
        }
    }
}

/// The scene file (the built-in one by default), loaded with `shift` applied.
fn load_scene(path: Option<PathBuf>, shift: Option<&str>) -> Result<(PathBuf, SceneConfig)> {
    let path = path.map_or_else(find_scene, Ok)?;
    let scene = SceneConfig::load(&path, shift)?;
    Ok((path, scene))
}

/// Settings from a TOML file (unknown fields refused by the type), or the defaults without one;
/// errors name the file.
fn settings_or_default<T: Default + serde::de::DeserializeOwned>(
    path: Option<&Path>,
    what: &str,
) -> Result<T> {
    let Some(p) = path else {
        return Ok(T::default());
    };
    let text =
        std::fs::read_to_string(p).with_context(|| format!("cannot read {}", p.display()))?;
    toml::from_str(&text).with_context(|| format!("{}: bad {what} settings", p.display()))
}

/// A TOML file as a table (for settings merged over defaults); errors name the file.
fn read_toml_table(path: &Path) -> Result<toml::Table> {
    let text =
        std::fs::read_to_string(path).with_context(|| format!("cannot read {}", path.display()))?;
    toml::from_str(&text).with_context(|| format!("{}: not valid TOML", path.display()))
}

/// A grid's `--shift NAME` (`none`: the nominal scene), checked against the default scene's
/// presets before anything runs.
fn shift_preset(name: String) -> Result<Option<String>> {
    if name == "none" {
        return Ok(None);
    }
    SceneConfig::load(&find_scene()?, Some(&name)).with_context(|| format!("--shift {name}"))?;
    Ok(Some(name))
}

/// Refuses a `--max-episode-s` that is not a positive number of seconds.
fn check_max_episode_s(m: Option<f64>) -> Result<()> {
    if let Some(m) = m
        && !(m.is_finite() && m > 0.0)
    {
        anyhow::bail!("--max-episode-s {m} must be a positive number of seconds");
    }
    Ok(())
}

/// The episodes run at once for `--jobs` and `--rrd`: a recording shows one at a time, so it
/// takes one job and refuses more; otherwise `--jobs`, or one per core.
fn episode_jobs(jobs: Option<usize>, rrd: Option<&Path>) -> Result<torl_experiments::jobs::Jobs> {
    use torl_experiments::jobs::Jobs;
    Ok(match (jobs, rrd) {
        (Some(n), Some(_)) if n > 1 => {
            anyhow::bail!("--rrd records one trial at a time: leave --jobs out or set --jobs 1")
        }
        (_, Some(_)) => Jobs::ONE,
        (Some(n), None) => Jobs::new(n).context("--jobs must be at least 1")?,
        (None, None) => Jobs::cores(),
    })
}

/// `--jobs`, or the number of cores.
fn jobs_or_cores(jobs: Option<usize>) -> usize {
    jobs.unwrap_or_else(|| {
        std::thread::available_parallelism().map_or(1, std::num::NonZeroUsize::get)
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use clap::CommandFactory;

    #[test]
    fn the_command_line_is_consistent_and_every_option_is_explained() {
        Cli::command().debug_assert();
        fn walk(cmd: &clap::Command, path: &str) {
            for a in cmd.get_arguments() {
                let id = a.get_id().as_str();
                if id == "help" || id == "version" || a.is_positional() {
                    continue;
                }
                assert!(
                    a.get_help().is_some() || a.get_long_help().is_some(),
                    "`{path} --{id}` has no help"
                );
            }
            for sub in cmd.get_subcommands() {
                assert!(
                    sub.get_about().is_some(),
                    "`{path} {}` has no help",
                    sub.get_name()
                );
                walk(sub, &format!("{path} {}", sub.get_name()));
            }
        }
        walk(&Cli::command(), "torl");
    }
}
