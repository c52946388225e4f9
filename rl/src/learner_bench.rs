//! Speed of the exact learner update ([`crate::refiner::Refiner::update`]) on fixed random inputs,
//! or on batches sampled from a run's replay with the run's trained weights and Adam state (what
//! a run meets: trained networks and real inputs can hold values random ones never do, such as
//! subnormal floats, which are slow on x86).
//!
//! For figures comparable with `docs/learner-speed.md` and with the PyTorch twin
//! `scripts/learner_update.py`, run it on one thread: `RAYON_NUM_THREADS=1 torl bench learner`.
//!
//! The build profile matters: the dev profile of this workspace builds every dependency at
//! opt-level 3 without debug assertions, which is what the figures need (with burn/gemm's debug
//! assertions on, the update ran ~2.6× slower).
//!
//! gemm's AVX-512 kernels are compiled in (burn's `x86-v4`) and picked at run time; the JSON's
//! `avx512f` says whether they ran. On the 2-core AVX-512 build box, one thread, idle: 16.2–18.9
//! updates/s with the AVX2 kernels only, 27.1–27.9 with AVX-512, 29.1–30.7 with AVX-512 and the
//! one-pass Adam/EMA of [`crate::fused`]; `scripts/learner_update.py` (PyTorch 2.15, fused Adam)
//! ran 26.7–28.5 alongside. Raising glibc's malloc thresholds
//! (`GLIBC_TUNABLES=glibc.malloc.mmap_threshold=33554432:glibc.malloc.trim_threshold=1073741824`)
//! made no difference with AVX-512 (27.2–28.4).

use std::time::Instant;

use burn::tensor::Device;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use serde::{Deserialize, Serialize};

use crate::config::TargetConfig;
use crate::context::ActionScale;
use crate::refiner::{Batch, Refiner, RefinerConfig, RefinerError};
use crate::replay::Replay;

/// What [`bench_learner`] measured.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct LearnerBench {
    /// Learner updates (critic steps; one actor step per `actor_every`) per wall-clock second.
    pub updates_per_s: f64,
    /// Updates per second of process CPU time (all threads), from `/proc/self/stat`; `None` where
    /// that is unavailable. Less distorted than wall time on a shared box.
    pub cpu_updates_per_s: Option<f64>,
    /// Timed updates.
    pub updates: usize,
    /// Untimed warm-up updates before them.
    pub warmup: usize,
    /// Context width C.
    pub context_dim: usize,
    /// Action width A.
    pub action_dim: usize,
    /// Hidden width.
    pub hidden: usize,
    /// Actor hidden layers.
    pub actor_layers: usize,
    /// Critic hidden layers.
    pub critic_layers: usize,
    /// Batch size B.
    pub batch: usize,
    /// Critics trained: 4 with IC, 2 without.
    pub critics: usize,
    /// The burn backend.
    pub backend: String,
    /// Whether this CPU has AVX-512F, so gemm runs its AVX-512 kernels (detected at run time).
    pub avx512f: bool,
    /// `RAYON_NUM_THREADS` as set (`None`: rayon's default, one thread per core).
    pub rayon_threads: Option<String>,
    /// What the batches were: `random`, or `replay of N chunks`.
    pub inputs: String,
    /// The last update's task-critic loss (a sanity value: finite).
    pub last_critic_loss_task: f32,
}

/// Whether gemm's AVX-512 kernels (compiled in through burn's `x86-v4`) run on this CPU.
fn has_avx512f() -> bool {
    #[cfg(target_arch = "x86_64")]
    {
        std::arch::is_x86_feature_detected!("avx512f")
    }
    #[cfg(not(target_arch = "x86_64"))]
    {
        false
    }
}

/// A batch of uniform random values in [−1, 1] (returns in [0, 1], ~10% terminal, ~10% boundary).
pub fn random_batch(config: &RefinerConfig, batch_size: usize, seed: u64) -> Batch {
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let mut b = Batch::zeros(batch_size, config.context_dim, config.action_dim);
    for v in [
        &mut b.context,
        &mut b.next_context,
        &mut b.a_data,
        &mut b.a_ref,
        &mut b.a_bc,
    ] {
        v.iter_mut().for_each(|x| *x = rng.random_range(-1.0..1.0));
    }
    b.ret
        .iter_mut()
        .for_each(|x| *x = rng.random_range(0.0..1.0));
    b.discount.fill(config.targets.chunk_discount() as f32);
    for v in [&mut b.terminated, &mut b.boundary] {
        v.iter_mut()
            .for_each(|x| *x = if rng.random_bool(0.1) { 1.0 } else { 0.0 });
    }
    b
}

/// Where the batches of a bench come from.
pub enum Batches<'a> {
    /// One fixed batch of uniform random values ([`random_batch`]), reused every update.
    Random,
    /// A fresh batch sampled every update from a run's replay, as the run's learner does (the
    /// sampling and batch assembly are timed too).
    Replay {
        /// The stored chunks.
        replay: &'a Replay,
        /// The run's action normalisation.
        scale: &'a ActionScale,
        /// The run's target settings.
        targets: &'a TargetConfig,
    },
}

/// Runs `warmup` then `updates` timed learner updates of a fresh refiner (`config`, weights seeded
/// by `seed`) on one fixed random batch of `batch_size`, on burn's `flex` CPU backend.
pub fn bench_learner(
    config: &RefinerConfig,
    batch_size: usize,
    updates: usize,
    warmup: usize,
    seed: u64,
) -> Result<LearnerBench, RefinerError> {
    let device = Device::flex();
    let config = RefinerConfig {
        seed,
        ..config.clone()
    };
    let mut refiner = config.init(&device);
    bench_updates(
        &mut refiner,
        Batches::Random,
        batch_size,
        (warmup, updates),
        seed,
    )
}

/// Times `warmup` untimed then `updates` timed updates of `refiner` (a fresh one, or a run's
/// trained one with its Adam state) on batches of `batch_size` from `batches`.
pub fn bench_updates(
    refiner: &mut Refiner,
    batches: Batches<'_>,
    batch_size: usize,
    (warmup, updates): (usize, usize),
    seed: u64,
) -> Result<LearnerBench, RefinerError> {
    let config = refiner.config().clone();
    let mut batch = random_batch(&config, batch_size, seed ^ 0x5eed);
    let mut rng = ChaCha8Rng::seed_from_u64(seed ^ 0x5a3e);
    let mut refill = |batch: &mut Batch| -> Result<(), RefinerError> {
        if let Batches::Replay {
            replay,
            scale,
            targets,
        } = &batches
        {
            let indices = replay.sample_indices(batch_size, &mut rng);
            replay
                .fill_batch(&indices, scale, targets, batch)
                .map_err(|e| RefinerError::Batch(e.to_string()))?;
        }
        Ok(())
    };
    let mut last = f32::NAN;
    for _ in 0..warmup {
        refill(&mut batch)?;
        last = refiner.update(&batch)?.critic_loss_task;
    }
    let cpu0 = process_cpu_seconds();
    let t0 = Instant::now();
    for _ in 0..updates {
        refill(&mut batch)?;
        last = refiner.update(&batch)?.critic_loss_task;
    }
    let wall = t0.elapsed().as_secs_f64();
    let cpu = match (cpu0, process_cpu_seconds()) {
        (Some(a), Some(b)) if b > a => Some(updates as f64 / (b - a)),
        _ => None,
    };
    Ok(LearnerBench {
        updates_per_s: updates as f64 / wall.max(1e-9),
        cpu_updates_per_s: cpu,
        updates,
        warmup,
        context_dim: config.context_dim,
        action_dim: config.action_dim,
        hidden: config.hidden,
        actor_layers: config.actor_layers,
        critic_layers: config.critic_layers,
        batch: batch_size,
        critics: config.critics(),
        backend: "burn-flex".into(),
        avx512f: has_avx512f(),
        rayon_threads: std::env::var("RAYON_NUM_THREADS").ok(),
        inputs: match batches {
            Batches::Random => "random".into(),
            Batches::Replay { replay, .. } => format!("replay of {} chunks", replay.len()),
        },
        last_critic_loss_task: last,
    })
}

/// User + system CPU seconds of this process (Linux `/proc/self/stat`, assuming 100 ticks/s, the
/// kernel's fixed `USER_HZ` on Linux); `None` elsewhere.
fn process_cpu_seconds() -> Option<f64> {
    let stat = std::fs::read_to_string("/proc/self/stat").ok()?;
    // Fields after the parenthesised command name; utime and stime are fields 14 and 15.
    let rest = stat.rsplit_once(')')?.1;
    let f: Vec<&str> = rest.split_whitespace().collect();
    let utime: f64 = f.get(11)?.parse().ok()?;
    let stime: f64 = f.get(12)?.parse().ok()?;
    Some((utime + stime) / 100.0)
}
