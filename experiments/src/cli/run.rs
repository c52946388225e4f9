//! `torl run`: episodes of a policy on a task, in the simulator or on the Piper; its options,
//! their checks, and the summary it prints.

use super::piper::PiperArgs;
use super::values::{Perturb, RunOn, choice};
use super::{check_max_episode_s, load_scene};
use anyhow::{Context, Result};
use std::path::PathBuf;
use torl_experiments::jobs::Jobs;
use torl_experiments::run::{self, PolicyKind};
use torl_experiments::rundir::RunDir;
use torl_experiments::{rig, viz};
use torl_sim::expert::ExpertConfig;
use torl_sim::task::Task;

/// `torl run` options.
#[derive(Debug, clap::Args)]
pub struct Args {
    /// Which task: cup, latch, egg, or the full Cup → Latch → Egg sequence.
    #[arg(long, value_parser = choice::<Task>(), default_value = "full")]
    task: Task,
    /// Which policy drives the arm (default: expert in sim; the rig runs the reference, since the
    /// expert needs the simulator's true state).
    #[arg(long, value_parser = choice::<PolicyKind>())]
    policy: Option<PolicyKind>,
    /// With `--policy reference`: run the learned reference in this model directory (`model/` of
    /// a `torl train-ref` run) instead of the scripted one.
    #[arg(long)]
    checkpoint: Option<PathBuf>,
    /// With --checkpoint: actions of each query run before the next one (K of H).
    #[arg(long, default_value_t = 10, requires = "checkpoint")]
    steps_per_query: usize,
    /// With --checkpoint: scale of the noise the flow starts from (1 samples the learned
    /// distribution, 0 is deterministic).
    #[arg(long, default_value_t = 1.0, requires = "checkpoint")]
    flow_noise_scale: f32,
    /// Number of episodes (start poses are randomised per episode from the seed).
    #[arg(long, default_value_t = 30)]
    episodes: u64,
    /// Run seed; every random stream derives from it.
    #[arg(long, default_value_t = 1)]
    seed: u64,
    /// Scene file (default: latch_box.toml as `torl --help` says, else the built-in one).
    #[arg(long)]
    scene: Option<PathBuf>,
    /// Apply a shift preset from the scene's [shifts] table (e.g. low_friction, stiff_latch).
    #[arg(long)]
    shift: Option<String>,
    /// Make the expert fail on purpose: none, over-squeeze (close fully), lateral-offset (place beside the
    /// holder), shallow-press (stop short of the detent), open-mid-air, grasp-offset (grasp beside the
    /// object), press-down (push past the planned height).
    #[arg(long, value_parser = choice::<Perturb>(), default_value = "none")]
    perturb: Perturb,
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
    /// Where the episodes run: the simulator, or the Piper.
    #[arg(long, value_parser = choice::<RunOn>(), default_value = "sim")]
    backend: RunOn,
    #[command(flatten)]
    piper: PiperArgs,
    /// Episodes run at once in the simulator, one per thread (default: one per core; 1 with
    /// --rrd/--viewer). Every file but timing.json is the same for any number.
    #[arg(long)]
    jobs: Option<usize>,
    /// Cap each episode at this many seconds (default: the task's time limit).
    #[arg(long)]
    max_episode_s: Option<f64>,
}

impl Args {
    fn expert(&self) -> ExpertConfig {
        ExpertConfig {
            perturbation: self.perturb.perturbation(self.perturb_amount),
            ..Default::default()
        }
    }
}

/// Runs `torl run`.
pub fn run(a: Args) -> Result<()> {
    check_max_episode_s(a.max_episode_s)?;
    if a.backend == RunOn::Piper {
        return run_piper(a);
    }
    a.piper.refuse_on_sim()?;
    if a.checkpoint.is_some() && a.policy != Some(PolicyKind::Reference) {
        anyhow::bail!("--checkpoint is the learned reference's model: add --policy reference");
    }
    if a.steps_per_query == 0 {
        anyhow::bail!("--steps-per-query must be at least 1");
    }
    if !(a.flow_noise_scale.is_finite() && a.flow_noise_scale >= 0.0) {
        anyhow::bail!(
            "--flow-noise-scale {} must be a finite number ≥ 0",
            a.flow_noise_scale
        );
    }
    let expert = a.expert();
    let (scene_file, scene) = load_scene(a.scene, a.shift.as_deref())?;
    let config = run::RunConfig {
        task: a.task,
        policy: match (a.policy, &a.checkpoint) {
            (Some(PolicyKind::Reference), Some(_)) => PolicyKind::Learned,
            (Some(PolicyKind::Reference), None) => PolicyKind::Reference,
            (Some(p), _) => p,
            (None, _) => PolicyKind::Expert,
        },
        checkpoint: a.checkpoint.clone(),
        learned: run::LearnedExecution {
            steps_per_query: a.steps_per_query,
            flow_noise_scale: a.flow_noise_scale,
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
    let jobs = match (a.jobs, &recording) {
        (Some(n), Some(_)) if n > 1 => anyhow::bail!(
            "--rrd/--viewer record one episode at a time: leave --jobs out or set --jobs 1"
        ),
        (_, Some(_)) => Jobs::ONE,
        (Some(n), None) => Jobs::new(n).context("--jobs must be at least 1")?,
        (None, None) => Jobs::cores(),
    };
    if let Some(viz::Sink::File(path)) = &recording {
        // Refuse an unwritable path before any episode runs.
        viz::check_writable(path)?;
    }
    let stem = format!(
        "{}-{}-seed{}",
        a.task.name(),
        config.policy.name(),
        config.seed
    );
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
    let results = run::run(&config, &dir, jobs, trace.as_ref(), recording.as_ref())?;
    print!("{}", run::summary_text(&results));
    Ok(())
}

fn run_piper(a: Args) -> Result<()> {
    if a.checkpoint.is_some() {
        anyhow::bail!(
            "--checkpoint runs the learned reference, whose prefix reads the objects' poses from the simulator; on the rig the scripted reference runs"
        );
    }
    if a.rrd.is_some() || a.viewer {
        anyhow::bail!("--rrd/--viewer record the simulated scene; they need --backend sim");
    }
    if a.jobs.is_some_and(|n| n > 1) {
        anyhow::bail!(
            "--jobs runs simulated episodes side by side; the rig has one arm (--backend sim)"
        );
    }
    if a.shift.is_some() {
        anyhow::bail!("--shift changes the simulated world; the rig is what it is (--backend sim)");
    }
    if a.policy == Some(PolicyKind::Expert) {
        anyhow::bail!(
            "--policy expert plans from the simulator's true state; on the rig the scripted reference \
             runs (--policy reference, the default there)"
        );
    }
    let expert = a.expert();
    let (scene_file, scene) = load_scene(a.scene.clone(), None)?;
    let setup = a.piper.setup()?;
    let config = rig::RigRunConfig {
        task: a.task,
        policy: PolicyKind::Reference.name().into(),
        episodes: a.episodes,
        time_limit_s: a
            .max_episode_s
            .unwrap_or(f64::INFINITY)
            .min(a.task.time_limit_s(&scene)),
        scene_file,
        expert,
        scene,
        rig: setup,
    };
    let backend = a.piper.backend_name();
    let dir = RunDir::create(a.out.as_deref(), &format!("{}-{backend}", a.task.name()))?;
    println!("run directory: {}", dir.path().display());
    let r = rig::run(&config, &dir, a.trace.as_deref())?;
    let t = r.loop_timing;
    println!(
        "{} episode(s) on {}; 200 Hz loop: lateness p50 {:.3} ms, p99 {:.3} ms, period jitter p99 {:.3} ms, {} overruns; {} frames sent, {} received",
        r.episodes,
        r.backend,
        t.lateness_p50_s * 1e3,
        t.lateness_p99_s * 1e3,
        t.period_jitter_p99_s * 1e3,
        t.overruns,
        r.frames_sent,
        r.frames_received
    );
    let c = r.control_timing;
    println!(
        "20 Hz control loop: lateness p50 {:.3} ms, p99 {:.3} ms, max {:.3} ms, {} overruns",
        c.lateness_p50_s * 1e3,
        c.lateness_p99_s * 1e3,
        c.lateness_max_s * 1e3,
        c.overruns
    );
    if let Some(a) = r.tactile_age {
        println!(
            "tactile sample age at use: p50 {:.2} ms, p99 {:.2} ms, max {:.2} ms ({} steps)",
            a.p50_ms, a.p99_ms, a.max_ms, a.samples
        );
    }
    if let (Some(m), Some(w)) = (&r.task_monitor, &r.world) {
        println!(
            "judged by {}: {}/{} success; the world trailed real time by p50 {:.2} ms, p99 {:.2} ms, max {:.2} ms; {} pad packets sent, {} dropped",
            m.judged_by,
            m.successes,
            m.episodes,
            w.behind_p50_ms,
            w.behind_p99_ms,
            w.behind_max_ms,
            w.packets_sent,
            w.packets_dropped
        );
    }
    Ok(())
}
