//! `torl evaluate`: a task's autonomous trials with one `torl adapt` refiner per contact window
//! (the paper's subtask and full-task rows), and what it prints.

use super::values::choice;
use anyhow::Result;
use std::path::PathBuf;
use torl_experiments::adapt::config::Router;
use torl_experiments::adapt::evaluate::{self, EvaluateRequest};
use torl_experiments::rundir::RunDir;
use torl_experiments::viz;
use torl_sim::scene::find_scene;
use torl_sim::task::Task;

/// `torl evaluate` options.
#[derive(Debug, clap::Args)]
pub struct Args {
    /// The task: one subtask, or the full Cup → Latch → Egg sequence.
    #[arg(long, value_parser = choice::<Task>(), default_value = "full")]
    task: Task,
    /// A `torl adapt` run directory whose refiner drives its window (repeat: one per window, e.g.
    /// cup, latch, egg-grasp and egg-place for the full task). Windows without one run the
    /// reference; with none, this evaluates the reference alone ("TORL w/o RL").
    #[arg(long = "refiner")]
    refiners: Vec<PathBuf>,
    /// Shift preset (default: the task's: cup misregistered_holder, latch worn_keeper, egg
    /// egg_windows, full all_windows).
    #[arg(long)]
    shift: Option<String>,
    /// Seed of the trials' start poses and sensor noise.
    #[arg(long, default_value_t = 1)]
    seed: u64,
    /// Autonomous trials.
    #[arg(long, default_value_t = 30)]
    trials: u64,
    /// Route source: the ground-truth stage (oracle) or the stage estimator through the route
    /// gate (learned, with --stage-model).
    #[arg(long, value_parser = choice::<Router>(), default_value = "oracle")]
    router: Router,
    /// The stage estimator for `--router learned` (`model/` of a `torl train-stage` run).
    #[arg(long)]
    stage_model: Option<PathBuf>,
    /// The learned reference (`model/` of a `torl train-ref` run) the trials run on, instead of
    /// the scripted one; the refiners' runs must have refined the same one.
    #[arg(long)]
    reference_model: Option<PathBuf>,
    /// Scene file (default: latch_box.toml as `torl --help` says, else the built-in one).
    #[arg(long)]
    scene: Option<PathBuf>,
    /// Trials run at once, one per thread (default: one per core); results are the same for any
    /// number.
    #[arg(long)]
    jobs: Option<usize>,
    /// Save a rerun recording of every trial to this .rrd file (scene, pads, wrenches, true stage,
    /// control source, route and the window whose refiner drives each chunk); one job.
    #[arg(long)]
    rrd: Option<PathBuf>,
    /// Output directory (default: a fresh runs/evaluate-<task>-N).
    #[arg(long)]
    out: Option<PathBuf>,
}

/// Runs `torl evaluate`.
pub fn run(a: Args) -> Result<()> {
    if a.router == Router::Belief {
        anyhow::bail!("--router belief is the rig's router; in sim use oracle or learned");
    }
    let jobs = super::episode_jobs(a.jobs, a.rrd.as_deref())?;
    let cfg = evaluate::resolve(EvaluateRequest {
        task: a.task,
        shift: a.shift,
        seed: a.seed,
        trials: a.trials,
        scene: a.scene.map_or_else(find_scene, Ok)?,
        refiners: a.refiners,
        router: a.router,
        stage_model: a.stage_model,
        reference_model: a.reference_model,
    })?;
    for r in &cfg.refiners {
        if let Some(end) = r.run_learner_steps
            && end != r.learner_step
        {
            eprintln!(
                "note: {} ended at learner step {end}, its last checkpoint (evaluated) is at step {}",
                r.run.display(),
                r.learner_step
            );
        }
    }
    let dir = RunDir::create(a.out.as_deref(), &format!("evaluate-{}", a.task.name()))?;
    let sink = a.rrd.map(viz::Sink::File);
    let r = evaluate::run(&cfg, &dir, jobs, sink.as_ref())?;
    let pct = |i: [f64; 2]| format!("95% CI {:.0}–{:.0}%", 100.0 * i[0], 100.0 * i[1]);
    println!(
        "{} under {}: {}/{} successes ({:.0}%, {}); mean time of a success {}; {:.1} successes per hour (reset {:.0} s a trial)",
        cfg.task.name(),
        cfg.shift,
        r.evaluation.successes,
        r.evaluation.trials,
        100.0 * r.success,
        pct(r.success_interval),
        r.mean_success_s.map_or("-".into(), |s| format!("{s:.1} s")),
        r.successes_per_hour,
        cfg.reset_overhead_s
    );
    for (name, k, i) in &r.subtasks {
        println!(
            "  {name:<6} completed {k}/{} ({})",
            r.evaluation.trials,
            pct(*i)
        );
    }
    for (label, n) in &r.evaluation.outcomes {
        println!("  {label:<26} {n}");
    }
    if cfg.router == Router::Learned {
        println!(
            "learned router: {} of {} route decisions differ from the true stage's",
            r.evaluation.route_mismatches, r.evaluation.queries
        );
    }
    println!("run directory: {}", dir.path().display());
    Ok(())
}
