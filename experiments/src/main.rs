//! `torl`: one binary for the whole method. `torl run` runs episodes in the latch-box world;
//! `torl bench sim` measures the simulator.

use anyhow::{Context, Result};
use clap::{Parser, Subcommand, ValueEnum};
use std::path::PathBuf;
use torl_experiments::rundir::RunDir;
use torl_experiments::{bench, run, viz};
use torl_sim::expert::ExpertConfig;
use torl_sim::scene::{SceneConfig, default_scene_path};
use torl_sim::task::Task;

/// Tactile-guided online RL testbed: the latch-box world, the Piper arm, the TORL-VLA method.
#[derive(Debug, Parser)]
#[command(name = "torl", version)]
struct Cli {
    #[command(subcommand)]
    command: Command,
}

#[derive(Debug, Subcommand)]
enum Command {
    /// Run episodes of a policy on a task and write a run directory (config.json, episodes.jsonl/.csv,
    /// results.json).
    Run(RunArgs),
    /// Benchmarks.
    Bench {
        #[command(subcommand)]
        what: BenchWhat,
    },
}

#[derive(Debug, Subcommand)]
enum BenchWhat {
    /// Physics steps/s and real-time factor of the full scene with the expert running (one thread).
    Sim {
        /// Full-task episodes to run.
        #[arg(long, default_value_t = 3)]
        episodes: u64,
        /// Seed of the start poses.
        #[arg(long, default_value_t = 1)]
        seed: u64,
        /// Scene file (default: the built-in scenes/latch_box.toml).
        #[arg(long)]
        scene: Option<PathBuf>,
        /// Print JSON (`steps_per_s`, `real_time_factor`, shares) instead of text.
        #[arg(long)]
        json: bool,
    },
}

#[derive(Debug, Clone, Copy, ValueEnum)]
enum TaskArg {
    Cup,
    Latch,
    Egg,
    Full,
}

#[derive(Debug, Clone, Copy, ValueEnum)]
enum PolicyArg {
    /// The privileged scripted expert (true object poses).
    Expert,
}

#[derive(Debug, clap::Args)]
struct RunArgs {
    /// Which task: cup, latch, egg, or the full Cup → Latch → Egg sequence.
    #[arg(long, value_enum, default_value = "full")]
    task: TaskArg,
    /// Which policy drives the arm.
    #[arg(long, value_enum, default_value = "expert")]
    policy: PolicyArg,
    /// Number of episodes (start poses are randomised per episode from the seed).
    #[arg(long, default_value_t = 30)]
    episodes: u64,
    /// Run seed; every random stream derives from it.
    #[arg(long, default_value_t = 1)]
    seed: u64,
    /// Scene file (default: the built-in scenes/latch_box.toml).
    #[arg(long)]
    scene: Option<PathBuf>,
    /// Apply a shift preset from the scene's [shifts] table (e.g. low_friction, stiff_latch).
    #[arg(long)]
    shift: Option<String>,
    /// Make the expert fail on purpose: none, over-squeeze (close fully), lateral-offset (place beside the
    /// holder), shallow-press (stop short of the detent), open-mid-air, grasp-offset (grasp beside the
    /// object), press-down (push past the planned height).
    #[arg(long, default_value = "none")]
    perturb: String,
    /// Size of the perturbation: m for lateral-offset (0.006), grasp-offset (0.02) and press-down (0.03);
    /// fraction of the lock angle for shallow-press (0.7). Negative press-down releases higher.
    #[arg(long, allow_negative_numbers = true)]
    perturb_amount: Option<f64>,
    /// Write one JSON line per control step to this file (state, action, stage, objects, 12-D wrench).
    #[arg(long)]
    trace: Option<PathBuf>,
    /// Also write the 2 × 48 × 3 taxel forces into each trace line.
    #[arg(long, requires = "trace")]
    trace_taxels: bool,
    /// Save a rerun recording (scene, taxels, wrenches, stages, outcomes) to this .rrd file.
    #[arg(long)]
    rrd: Option<PathBuf>,
    /// Stream the recording to a rerun viewer (spawned if none is running; needs `rerun` on PATH).
    #[arg(long, conflicts_with = "rrd")]
    viewer: bool,
    /// Run directory (default: a fresh runs/<task>-<policy>-seed<S>-N).
    #[arg(long)]
    out: Option<PathBuf>,
}

fn task(t: TaskArg) -> Task {
    match t {
        TaskArg::Cup => Task::Cup,
        TaskArg::Latch => Task::Latch,
        TaskArg::Egg => Task::Egg,
        TaskArg::Full => Task::Full,
    }
}

fn load_scene(path: Option<PathBuf>, shift: Option<&str>) -> Result<(PathBuf, SceneConfig)> {
    let path = path.unwrap_or_else(default_scene_path);
    let scene = SceneConfig::load(&path, shift)?;
    Ok((path, scene))
}

fn cmd_run(a: RunArgs) -> Result<()> {
    let (scene_file, scene) = load_scene(a.scene, a.shift.as_deref())?;
    let expert = ExpertConfig {
        perturbation: run::perturbation(&a.perturb, a.perturb_amount)?,
        ..Default::default()
    };
    let task = task(a.task);
    let config = run::RunConfig {
        task,
        policy: match a.policy {
            PolicyArg::Expert => "expert".into(),
        },
        episodes: a.episodes,
        seed: a.seed,
        scene_file,
        shift: a.shift,
        scene,
        expert,
    };
    let recording = match (a.rrd, a.viewer) {
        (Some(path), _) => Some(viz::Sink::File(path)),
        (None, true) => Some(viz::Sink::Viewer),
        (None, false) => None,
    };
    if let Some(viz::Sink::File(path)) = &recording {
        // Refuse an unwritable path before any episode runs.
        viz::check_writable(path)?;
    }
    let stem = format!("{}-{}-seed{}", task.name(), config.policy, config.seed);
    let dir = RunDir::create(a.out.as_deref(), &stem)?;
    println!("run directory: {}", dir.path().display());
    let trace = a.trace.map(|path| run::TraceSpec {
        path,
        detail: if a.trace_taxels {
            run::TraceDetail::Taxels
        } else {
            run::TraceDetail::Wrench
        },
    });
    let results = run::run(&config, &dir, trace.as_ref(), recording.as_ref())?;
    print!("{}", run::summary_text(&results));
    Ok(())
}

fn cmd_bench_sim(episodes: u64, seed: u64, scene: Option<PathBuf>, json: bool) -> Result<()> {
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

fn main() {
    let cli = Cli::parse();
    let result = match cli.command {
        Command::Run(a) => cmd_run(a),
        Command::Bench {
            what:
                BenchWhat::Sim {
                    episodes,
                    seed,
                    scene,
                    json,
                },
        } => cmd_bench_sim(episodes, seed, scene, json),
    };
    if let Err(e) = result {
        eprintln!("error: {e:#}");
        std::process::exit(1);
    }
}
