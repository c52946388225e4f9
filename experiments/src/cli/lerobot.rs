//! `torl export lerobot` and `torl import lerobot`: torl datasets as LeRobotDataset v3.0 directories
//! and back (`torl_experiments::lerobot`, docs/lerobot.md).

use anyhow::{Context, Result};
use std::path::PathBuf;
use std::time::Instant;
use torl_experiments::lerobot::export::{ExportConfig, export};
use torl_experiments::lerobot::import::import_to;

/// `torl export` subcommands.
#[derive(Debug, clap::Subcommand)]
pub enum Export {
    /// Write a dataset as a LeRobotDataset v3.0 directory: demonstrations (a `torl collect`
    /// directory) or online rollouts (a `torl adapt` run directory, from its rollouts/). Per
    /// frame: joints and gripper, TCP pose and target, the 12-D wrench with its validity and
    /// sensor stamp, the object state, the executed and the reference action, the control source
    /// (policy/human), the stage (as LeRobot's subtask), reward and done flags, indices and
    /// timestamps at --fps; info.json with every feature's shape and names, stats.json, tasks
    /// and episode boundaries. OUT must not exist; it appears only once complete.
    Lerobot(ExportArgs),
}

/// `torl export lerobot` options.
#[derive(Debug, clap::Args)]
pub struct ExportArgs {
    /// A `torl collect` dataset directory, or a `torl adapt` run directory with rollouts/.
    src: PathBuf,
    /// The LeRobot dataset directory to create (its local root).
    out: PathBuf,
    /// Frames per second in info.json; frame i is stamped i / fps (the control rate).
    #[arg(long, default_value_t = ExportConfig::default().fps)]
    fps: u32,
    /// Largest data file, MB of values before compression (episodes never span files).
    #[arg(long, default_value_t = ExportConfig::default().data_file_mb)]
    data_file_mb: usize,
}

/// `torl import` subcommands.
#[derive(Debug, clap::Subcommand)]
pub enum Import {
    /// Write a LeRobotDataset v3.0 directory (one torl exported, or one recorded elsewhere with
    /// the features and subtasks torl needs: docs/lerobot.md §3) as a torl dataset that `train-stage` and `train-ref`
    /// read. They also read a LeRobot directory given to --dataset directly; this command makes
    /// the conversion once. OUT must not exist; it appears only once complete.
    Lerobot(ImportArgs),
}

/// `torl import lerobot` options.
#[derive(Debug, clap::Args)]
pub struct ImportArgs {
    /// The LeRobot dataset's local root (it holds meta/info.json).
    src: PathBuf,
    /// The torl dataset directory to create.
    out: PathBuf,
}

/// Runs `torl export …`.
pub fn run_export(what: Export) -> Result<()> {
    let Export::Lerobot(a) = what;
    let cfg = ExportConfig {
        fps: a.fps,
        data_file_mb: a.data_file_mb,
        ..ExportConfig::default()
    };
    let t0 = Instant::now();
    let s = export(&a.src, &a.out, &cfg)
        .with_context(|| format!("cannot export {} as a LeRobot dataset", a.src.display()))?;
    println!(
        "{}: {} episodes, {} frames in {} data file(s), {:.1} MB (source episode files {:.1} MB), {:.1} s",
        a.out.display(),
        s.episodes,
        s.frames,
        s.data_files,
        s.bytes as f64 / 1e6,
        s.source_bytes as f64 / 1e6,
        t0.elapsed().as_secs_f64()
    );
    Ok(())
}

/// Runs `torl import …`.
pub fn run_import(what: Import) -> Result<()> {
    let Import::Lerobot(a) = what;
    let n = import_to(&a.src, &a.out)
        .with_context(|| format!("cannot import the LeRobot dataset {}", a.src.display()))?;
    println!("{}: {n} episodes", a.out.display());
    Ok(())
}
