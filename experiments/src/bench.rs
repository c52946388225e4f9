//! `torl bench sim`: physics throughput of the full latch-box scene with the expert running, on one
//! thread: steps per second, real-time factor, and where the wall time goes.

use anyhow::{Context, Result};
use serde::Serialize;
use torl_sim::episode::run_expert_episode;
use torl_sim::expert::ExpertConfig;
use torl_sim::robot::SimRobot;
use torl_sim::scene::SceneConfig;
use torl_sim::task::Task;
use torl_sim::world::StartPoses;

/// What `torl bench sim` measures.
#[derive(Debug, Clone, Serialize)]
pub struct SimBench {
    /// Full-task episodes run.
    pub episodes: u64,
    /// Physics steps taken.
    pub steps: u64,
    /// Simulated time, s.
    pub sim_time_s: f64,
    /// Wall time, s.
    pub wall_time_s: f64,
    /// Physics steps per wall second.
    pub steps_per_s: f64,
    /// Simulated seconds per wall second.
    pub real_time_factor: f64,
    /// Share of wall time in rapier's pipeline step.
    pub physics_share: f64,
    /// Share in the latch/egg/unsafe-contact monitors.
    pub monitors_share: f64,
    /// Share in the tactile pad model (contact readback, taxel spreading, sensor).
    pub tactile_share: f64,
    /// Share in everything else (expert, IK and limits, stage labels, world rebuilds).
    pub other_share: f64,
    /// Inside the physics step: share of wall time in collision detection.
    pub collision_detection_share: f64,
    /// Inside the physics step: share of wall time in the constraint solver (incl. multibody arm).
    pub solver_share: f64,
    /// Inside the physics step: share of wall time in island construction.
    pub islands_share: f64,
}

/// Runs `episodes` full-task expert episodes (seeded) and measures them.
pub fn bench_sim(scene: &SceneConfig, episodes: u64, seed: u64) -> Result<SimBench> {
    let mut robot =
        SimRobot::new(scene, StartPoses::nominal(scene)).context("cannot build the simulator")?;
    let expert = ExpertConfig::default();
    robot.enable_profiling();
    let (mut steps, mut sim_s, mut physics_s, mut monitors_s, mut tactile_s) =
        (0u64, 0.0, 0.0, 0.0, 0.0);
    let (mut cd_s, mut solver_s, mut islands_s) = (0.0, 0.0, 0.0);
    let started = std::time::Instant::now();
    for i in 0..episodes {
        run_expert_episode(
            &mut robot,
            Task::Full,
            &expert,
            i,
            StartPoses::sample(scene, seed, i),
            &mut |_| {},
        )?;
        let w = robot.world();
        steps += w.steps();
        sim_s += w.time_s();
        physics_s += w.timing().physics_s;
        monitors_s += w.timing().monitors_s;
        tactile_s += w.timing().tactile_s;
        cd_s += w.timing().collision_detection_s;
        solver_s += w.timing().solver_s;
        islands_s += w.timing().islands_s;
    }
    let wall = started.elapsed().as_secs_f64();
    Ok(SimBench {
        episodes,
        steps,
        sim_time_s: sim_s,
        wall_time_s: wall,
        steps_per_s: steps as f64 / wall,
        real_time_factor: sim_s / wall,
        physics_share: physics_s / wall,
        monitors_share: monitors_s / wall,
        tactile_share: tactile_s / wall,
        other_share: (1.0 - (physics_s + monitors_s + tactile_s) / wall).max(0.0),
        collision_detection_share: cd_s / wall,
        solver_share: solver_s / wall,
        islands_share: islands_s / wall,
    })
}

/// `torl bench learner --run DIR`: the learner update of an adaptation run, timed on its own
/// checkpoint: the trained refiner with its Adam state, and batches sampled from its replay.
pub fn bench_learner_on_run(
    run: &std::path::Path,
    batch: Option<usize>,
    (warmup, updates): (usize, usize),
) -> Result<torl_rl::learner_bench::LearnerBench> {
    use crate::adapt::{checkpoint, config::AdaptConfig};
    use torl_rl::learner_bench::{Batches, bench_updates};
    let path = run.join("config.json");
    let cfg: AdaptConfig = serde_json::from_str(
        &std::fs::read_to_string(&path)
            .with_context(|| format!("cannot read {}", path.display()))?,
    )
    .with_context(|| format!("{} is not an adaptation run's config", path.display()))?;
    let device = torl_rl::Device::flex();
    let loaded = checkpoint::load(run, &cfg, &device)?;
    let Some((mut refiner, _)) = loaded.refiner else {
        anyhow::bail!(
            "{} has no trained refiner yet (no checkpoint, or the ref-only variant)",
            run.display()
        );
    };
    if loaded.replay.is_empty() {
        anyhow::bail!("{}: the replay is empty", run.display());
    }
    let batches = Batches::Replay {
        replay: &loaded.replay,
        scale: &cfg.action_scale,
        targets: &cfg.refiner.targets,
    };
    Ok(bench_updates(
        &mut refiner,
        batches,
        batch.unwrap_or(cfg.batch_size),
        (warmup, updates),
        cfg.seed,
    )?)
}
