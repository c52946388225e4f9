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

/// What `torl bench checkpoint` measured: the cost of storing a replay at a checkpoint.
#[derive(Debug, Clone, Serialize)]
pub struct CheckpointBench {
    /// Chunks in the replay at the checkpoint.
    pub chunks: usize,
    /// Of them, stored since the previous checkpoint.
    pub new_chunks: usize,
    /// Bytes of the whole replay as JSON.
    pub replay_bytes: u64,
    /// Wall time of the append of the new chunks to the replay log (this build's checkpoint), s.
    pub append_s: f64,
    /// Bytes the append wrote.
    pub append_bytes: u64,
    /// Wall time of writing the whole replay as one JSON file and renaming it into place (what a
    /// checkpoint cost before the log: `serde_json::to_vec`, write, rename), s.
    pub whole_rewrite_s: f64,
}

/// The context width of the Latch window's refiner with the full variant's layout.
const LATCH_CONTEXT_DIM: usize = 329;

/// A chunk shaped like a Latch-window chunk of `torl adapt` (a `context_dim` context, K = 10
/// steps, wrench history and prediction), with values that vary per chunk.
pub(crate) fn synthetic_chunk(i: usize, context_dim: usize) -> torl_rl::replay::ChunkTransition {
    use torl_hw::types::ControlSource;
    let x = |k: usize| ((i * 7919 + k * 104_729) % 10_007) as f64 / 10_007.0 - 0.5;
    let row7 = |k: usize| std::array::from_fn::<f64, 7, _>(|j| x(k * 7 + j));
    let row12 = |k: usize| std::array::from_fn::<f64, 12, _>(|j| x(k * 12 + j));
    torl_rl::replay::ChunkTransition {
        episode: (i / 7) as u64,
        chunk: (i % 7) as u64,
        context: (0..context_dim).map(|k| x(k) as f32).collect(),
        reference: (0..10).map(row7).collect(),
        executed: (10..20).map(row7).collect(),
        proprio: (0..7).map(x).collect(),
        wrench: row12(3),
        wrench_history: (0..10).map(row12).collect(),
        predicted_wrench: (10..20).map(row12).collect(),
        rewards: vec![0.0; 10],
        terminated: false,
        truncated: false,
        next_context: (context_dim..2 * context_dim)
            .map(|k| x(k) as f32)
            .collect(),
        sources: vec![ControlSource::Policy; 10],
    }
}

/// Times the replay part of one checkpoint with `chunks` stored, `new_chunks` of them since the
/// previous one, in `dir`: the append this build does, and the whole-file rewrite it replaced.
pub fn bench_checkpoint(
    dir: &std::path::Path,
    chunks: usize,
    new_chunks: usize,
) -> Result<CheckpointBench> {
    use torl_rl::replay::Replay;
    use torl_rl::replay_log::{self, LogMark};
    if new_chunks > chunks || chunks == 0 {
        anyhow::bail!("--new must be at most --chunks, and --chunks at least 1");
    }
    std::fs::create_dir_all(dir).with_context(|| format!("cannot create {}", dir.display()))?;
    let mut before = Replay::new();
    for i in 0..chunks - new_chunks {
        before.push(synthetic_chunk(i, LATCH_CONTEXT_DIM))?;
    }
    let mut all = before.clone();
    for i in chunks - new_chunks..chunks {
        all.push(synthetic_chunk(i, LATCH_CONTEXT_DIM))?;
    }
    let log = dir.join("replay.jsonl");
    let _ = std::fs::remove_file(&log);
    let mark = replay_log::append(&log, &before, LogMark::default())?;
    let t = std::time::Instant::now();
    let after = replay_log::append(&log, &all, mark)?;
    let append_s = t.elapsed().as_secs_f64();
    let whole = dir.join("replay.json");
    let t = std::time::Instant::now();
    let bytes = serde_json::to_vec(&all)?;
    let tmp = whole.with_extension("tmp");
    std::fs::write(&tmp, &bytes).with_context(|| format!("cannot write {}", tmp.display()))?;
    std::fs::File::open(&tmp)
        .and_then(|f| f.sync_data())
        .with_context(|| format!("cannot sync {}", tmp.display()))?;
    std::fs::rename(&tmp, &whole).with_context(|| format!("cannot move {}", tmp.display()))?;
    let whole_rewrite_s = t.elapsed().as_secs_f64();
    let _ = std::fs::remove_file(&log);
    let _ = std::fs::remove_file(&whole);
    Ok(CheckpointBench {
        chunks,
        new_chunks,
        replay_bytes: bytes.len() as u64,
        append_s,
        append_bytes: after.bytes - mark.bytes,
        whole_rewrite_s,
    })
}
