//! `torl bench learner | piper | checkpoint | sim`: the benchmarks' options and what they print.

use super::load_scene;
use anyhow::{Context, Result};
use clap::Subcommand;
use std::path::PathBuf;
use torl_experiments::{bench, piper_bench};

/// `torl bench` subcommands.
#[derive(Debug, Subcommand)]
pub enum What {
    /// Updates/s of the exact Latch refiner update (twin task + twin IC critics, actor every 2nd
    /// step, Adam, EMA) on fixed random inputs, or on a run's checkpoint and replay (`--run`). For
    /// figures to compare, run it on one thread:
    /// `RAYON_NUM_THREADS=1`; `scripts/learner_update.py` is the PyTorch twin with the same flags.
    Learner {
        /// Batch size (default 256; with --run, the run's).
        #[arg(long)]
        batch: Option<usize>,
        /// Timed updates.
        #[arg(long, default_value_t = 40)]
        updates: usize,
        /// Untimed warm-up updates.
        #[arg(long, default_value_t = 4)]
        warmup: usize,
        /// The no-ic variant: 2 critics, no hinge.
        #[arg(long, conflicts_with = "run")]
        no_ic: bool,
        /// Time the update of this `torl adapt` run directory instead: its checkpoint's trained
        /// refiner and Adam state, a batch sampled from its replay every update (default batch:
        /// the run's).
        #[arg(long)]
        run: Option<PathBuf>,
        /// Print JSON (`updates_per_s` and the sizes) instead of text.
        #[arg(long)]
        json: bool,
    },
    /// The Piper driver on the emulator: 200 Hz loop jitter while streaming, and the reaction time of
    /// each safety stop (watchdog, stale feedback, arm error, Ctrl-C).
    Piper {
        /// Seconds of streaming for the loop timing.
        #[arg(long, default_value_t = 10.0)]
        seconds: f64,
        /// Print JSON instead of text.
        #[arg(long)]
        json: bool,
    },
    /// The replay's share of a checkpoint of `torl adapt`: appending the chunks stored since the
    /// last checkpoint to the replay log (this build) against rewriting the whole replay as one
    /// JSON file (before), on a replay of Latch-window-shaped chunks. Both are synced to disk.
    Checkpoint {
        /// Chunks in the replay (a paper-budget Latch run stores a few thousand).
        #[arg(long, default_value_t = 5000)]
        chunks: usize,
        /// Of them, stored since the previous checkpoint.
        #[arg(long, default_value_t = 300)]
        new: usize,
        /// Scratch directory (default: one under the system's temporary directory).
        #[arg(long)]
        dir: Option<PathBuf>,
        /// Print JSON instead of text.
        #[arg(long)]
        json: bool,
    },
    /// Physics steps/s and real-time factor of the full scene with the expert running (one thread).
    Sim {
        /// Full-task episodes to run.
        #[arg(long, default_value_t = 3)]
        episodes: u64,
        /// Seed of the start poses.
        #[arg(long, default_value_t = 1)]
        seed: u64,
        /// Scene file (default: latch_box.toml as `torl --help` says, else the built-in one).
        #[arg(long)]
        scene: Option<PathBuf>,
        /// Print JSON (`steps_per_s`, `real_time_factor`, shares) instead of text.
        #[arg(long)]
        json: bool,
    },
}

/// Runs `torl bench <what>`.
pub fn run(what: What) -> Result<()> {
    match what {
        What::Learner {
            batch,
            updates,
            warmup,
            no_ic,
            run,
            json,
        } => learner(batch, updates, warmup, no_ic, run, json),
        What::Piper { seconds, json } => piper(seconds, json),
        What::Checkpoint {
            chunks,
            new,
            dir,
            json,
        } => checkpoint(chunks, new, dir, json),
        What::Sim {
            episodes,
            seed,
            scene,
            json,
        } => sim(episodes, seed, scene, json),
    }
}

fn learner(
    batch: Option<usize>,
    updates: usize,
    warmup: usize,
    no_ic: bool,
    run: Option<PathBuf>,
    json: bool,
) -> Result<()> {
    if batch == Some(0) || updates == 0 {
        anyhow::bail!("--batch and --updates must be at least 1");
    }
    let config = torl_rl::refiner::RefinerConfig {
        ic: if no_ic {
            torl_rl::refiner::IcMode::Off
        } else {
            torl_rl::refiner::IcMode::On
        },
        ..Default::default()
    };
    let b = match run {
        Some(dir) => bench::bench_learner_on_run(&dir, batch, (warmup, updates))?,
        None => torl_rl::learner_bench::bench_learner(
            &config,
            batch.unwrap_or(256),
            updates,
            warmup,
            1,
        )?,
    };
    if json {
        println!("{}", serde_json::to_string_pretty(&b)?);
    } else {
        println!(
            "{:.1} updates/s wall ({} per CPU-second) on {}, batch {}, context {}, action {}, hidden {}, {}/{} layers, {} critics, {}{}, RAYON_NUM_THREADS={}",
            b.updates_per_s,
            b.cpu_updates_per_s
                .map_or("n/a".to_owned(), |c| format!("{c:.1}")),
            b.inputs,
            b.batch,
            b.context_dim,
            b.action_dim,
            b.hidden,
            b.actor_layers,
            b.critic_layers,
            b.critics,
            b.backend,
            if b.avx512f {
                " (AVX-512 gemm)"
            } else {
                " (AVX2 gemm)"
            },
            b.rayon_threads.as_deref().unwrap_or("unset")
        );
    }
    Ok(())
}

fn checkpoint(chunks: usize, new: usize, dir: Option<PathBuf>, json: bool) -> Result<()> {
    let dir = dir.unwrap_or_else(|| {
        std::env::temp_dir().join(format!("torl-bench-checkpoint-{}", std::process::id()))
    });
    let b = bench::bench_checkpoint(&dir, chunks, new)?;
    let _ = std::fs::remove_dir(&dir);
    if json {
        println!("{}", serde_json::to_string_pretty(&b)?);
    } else {
        println!(
            "replay of {} chunks ({:.1} MB as JSON), {} new: append {:.4} s ({:.2} MB), whole rewrite {:.4} s",
            b.chunks,
            b.replay_bytes as f64 / 1e6,
            b.new_chunks,
            b.append_s,
            b.append_bytes as f64 / 1e6,
            b.whole_rewrite_s
        );
    }
    Ok(())
}

fn piper(seconds: f64, json: bool) -> Result<()> {
    let b = piper_bench::bench_piper(seconds)?;
    if json {
        println!("{}", serde_json::to_string_pretty(&b)?);
    } else {
        print!("{}", piper_bench::bench_text(&b));
    }
    Ok(())
}

fn sim(episodes: u64, seed: u64, scene: Option<PathBuf>, json: bool) -> Result<()> {
    let (_, scene) = load_scene(scene, None)?;
    let b = bench::bench_sim(&scene, episodes, seed)?;
    if json {
        println!(
            "{}",
            serde_json::to_string_pretty(&b).context("cannot serialise")?
        );
    } else {
        println!(
            "{} steps in {:.2} s wall: {:.0} steps/s, {:.1}x real time\n  physics {:.0}% (collision detection {:.0}%, solver {:.0}%, islands {:.0}%), monitors {:.0}%, tactile {:.1}%, expert+IK+labels {:.0}%",
            b.steps,
            b.wall_time_s,
            b.steps_per_s,
            b.real_time_factor,
            100.0 * b.physics_share,
            100.0 * b.collision_detection_share,
            100.0 * b.solver_share,
            100.0 * b.islands_share,
            100.0 * b.monitors_share,
            100.0 * b.tactile_share,
            100.0 * b.other_share
        );
    }
    Ok(())
}
