//! `torl action-scale`: a contact window's action scale fitted on recorded data, printed (and
//! with `--out`, written) as the `[action_scale]` table `torl adapt --config` reads.

use super::values::choice;
use anyhow::{Context, Result};
use std::path::PathBuf;
use torl_experiments::adapt::config::Window;
use torl_experiments::adapt::window_scale::fit_window;
use torl_policy::dataset::Dataset;
use torl_rl::context::ActionScale;
use torl_rl::scale_fit::ScaleFit;

/// `torl action-scale` options.
#[derive(Debug, clap::Args)]
pub struct Args {
    /// A dataset directory (`torl collect`, or the `rollouts/` of a `torl adapt` run); repeat it
    /// to fit on several.
    #[arg(long, required = true)]
    dataset: Vec<PathBuf>,
    /// The window: cup, latch, egg-grasp, egg-place.
    #[arg(long, value_parser = choice::<Window>())]
    stage: Window,
    /// The reference's largest step maps to 1 / margin (> 1).
    #[arg(long, default_value_t = ScaleFit::default().margin)]
    margin: f64,
    /// The smallest range of a dimension, as a fraction of the safety-limit scale (in (0, 1]).
    #[arg(long, default_value_t = ScaleFit::default().floor_fraction)]
    floor_fraction: f64,
    /// Steps of a routed chunk (the fit also covers the chunk_len − 1 steps after the window's
    /// last row, which a chunk routed there runs).
    #[arg(long, default_value_t = torl_rl::context::ContextLayout::default().chunk_len)]
    chunk_len: usize,
    /// Also write the table to this TOML file (for `torl adapt --config`).
    #[arg(long)]
    out: Option<PathBuf>,
}

/// The `[action_scale]` table of `scale`, as TOML.
fn table(scale: &ActionScale) -> Result<String> {
    #[derive(serde::Serialize)]
    struct File<'a> {
        action_scale: &'a ActionScale,
    }
    Ok(toml::to_string(&File {
        action_scale: scale,
    })?)
}

/// Runs `torl action-scale`.
pub fn run(a: Args) -> Result<()> {
    let dataset = Dataset::open_all(&a.dataset).context("cannot open the dataset")?;
    let fit = ScaleFit {
        margin: a.margin,
        floor_fraction: a.floor_fraction,
    };
    let (scale, rows) = fit_window(
        &dataset,
        a.stage.contact_window(),
        a.chunk_len,
        &fit,
        &ActionScale::default(),
    )
    .with_context(|| format!("cannot fit the {} window's scale", a.stage.name()))?;
    let text = table(&scale)?;
    eprintln!(
        "fitted on {rows} rows in the {} window (default of that window: {:?})",
        a.stage.name(),
        a.stage.action_scale()
    );
    print!("{text}");
    if let Some(out) = &a.out {
        torl_experiments::rundir::write_atomic(out, text.as_bytes())
            .with_context(|| format!("cannot write {}", out.display()))?;
    }
    Ok(())
}
