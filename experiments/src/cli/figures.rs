//! `torl figures`: redraws the figures of run and grid directories (or a trace file) from their
//! files.

use anyhow::{Context, Result};
use std::path::PathBuf;

/// `torl figures` options.
#[derive(Debug, clap::Args)]
pub struct Args {
    /// Run or grid directories (`torl adapt`, `ablate`, `paper-tables`, `train-ref`,
    /// `train-stage`) or per-step trace files (`torl run --trace FILE`); each figure is written
    /// beside the files it is drawn from.
    #[arg(required = true)]
    paths: Vec<PathBuf>,
}

/// Runs `torl figures`.
pub fn run(a: Args) -> Result<()> {
    for p in &a.paths {
        let drawn = torl_experiments::figures::regenerate(p)
            .with_context(|| format!("cannot draw the figures of {}", p.display()))?;
        for r in drawn {
            println!("{}  {}", r.png.display(), r.svg.display());
        }
    }
    Ok(())
}
