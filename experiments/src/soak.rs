//! `torl piper soak`: the rig's loops together for a long time on the emulator, sampled.
//!
//! The 200 Hz command loop streams a hold of the start pose while the gripper opens and closes
//! (so the emulated pads' wrench moves), the policy side writes at the 20 Hz control rate, the
//! tactile input receives the emulated pads at 100 Hz, and the background learner of a Latch
//! refiner works off its schedule while one synthetic chunk of the window's shapes arrives every
//! K control steps, as on the rig. Every `sample_s` the run records the process's resident memory,
//! the command loop's lateness (p50, p99, max) and overruns over the interval, the oldest tactile
//! sample the control loop saw and the tactile counters, and the learner's rate. It writes
//! `soak.csv`, `soak.png`/`.svg` and `results.json` with the summary (memory growth per hour
//! after warm-up, lateness at the start and the end, overruns per hour, tactile loss).
//!
//! The replay grows by one chunk per K steps, as on the rig; its size is reported beside the
//! memory so the two can be told apart.

use crate::adapt::config::AdaptConfig;
use crate::plot::{Axis, Chart, Figure, Line, color};
use crate::rig::{Link, RigSetup, TactileReport, open_rig};
use crate::rundir::RunDir;
use anyhow::{Context, Result, bail};
use serde::Serialize;
use std::time::{Duration, Instant};
use torl_hw::rig::RigConfig;
use torl_hw::robot::Robot;
use torl_hw::tactile_udp::{IntakeCounters, TactileUdpConfig};
use torl_hw::types::Action;
use torl_rl::Device;
use torl_rl::background::{BackgroundLearner, Finish};
use torl_rl::replay::Replay;

/// Settings of a soak run.
#[derive(Debug, Clone, Serialize)]
pub struct SoakConfig {
    /// Length of the run, wall minutes. Default 60.
    pub minutes: f64,
    /// Time between samples, s. Default 60.
    pub sample_s: f64,
    /// Samples before this are warm-up: not in the memory-growth fit, minutes. Default 5.
    pub warmup_min: f64,
    /// Period of the gripper's open-close cycle, s. Default 10.
    pub gripper_period_s: f64,
    /// The learner's settings (the Latch window's refiner and schedule).
    pub learner: AdaptConfig,
}

/// One sample.
#[derive(Debug, Clone, Serialize)]
pub struct SoakSample {
    /// Wall minutes since the start.
    pub minute: f64,
    /// Resident memory, MiB.
    pub rss_mib: f64,
    /// Chunks in the learner's replay.
    pub replay_chunks: usize,
    /// Command-loop lateness over the interval: median, ms.
    pub lateness_p50_ms: f64,
    /// 99th percentile, ms.
    pub lateness_p99_ms: f64,
    /// Maximum, ms.
    pub lateness_max_ms: f64,
    /// Ticks later than one period, over the interval.
    pub overruns: u64,
    /// Age of the oldest tactile sample a control step saw over the interval, ms (steps that saw
    /// none are counted in `steps_without_tactile` instead).
    pub tactile_age_max_ms: f64,
    /// Control steps without a fresh tactile sample (none yet, or older than the input's
    /// `max_age_s`), over the interval.
    pub steps_without_tactile: u64,
    /// Tactile packets accepted, over the interval.
    pub tactile_accepted: u64,
    /// Tactile sequence numbers lost, over the interval.
    pub tactile_lost: u64,
    /// Learner steps per second over the interval.
    pub learner_updates_per_s: f64,
}

/// `results.json` of a soak.
#[derive(Debug, Clone, Serialize)]
pub struct SoakResults {
    /// The settings.
    pub config: SoakConfig,
    /// Every sample.
    pub samples: Vec<SoakSample>,
    /// Least-squares slope of resident memory after warm-up, MiB per hour (`None` with fewer
    /// than two samples after it).
    pub rss_growth_mib_per_h: Option<f64>,
    /// Replay growth over the same span, MiB per hour (its chunks' size).
    pub replay_growth_mib_per_h: Option<f64>,
    /// Lateness p99 and max of the first and the last sample, ms.
    pub lateness_first_last_ms: [[f64; 2]; 2],
    /// Overruns per hour over the run.
    pub overruns_per_h: f64,
    /// Tactile sequence numbers lost / (accepted + lost).
    pub tactile_loss_fraction: f64,
    /// The tactile input's counters at the end.
    pub tactile: Option<TactileReport>,
    /// Learner steps over the run.
    pub learner_steps: u64,
}

/// Resident memory of this process, MiB (from `/proc/self/status`; 0 where there is none).
pub fn rss_mib() -> f64 {
    let text = std::fs::read_to_string("/proc/self/status").unwrap_or_default();
    text.lines()
        .find_map(|l| l.strip_prefix("VmRSS:"))
        .and_then(|v| v.trim().trim_end_matches("kB").trim().parse::<f64>().ok())
        .map_or(0.0, |kb| kb / 1024.0)
}

/// Least-squares slope of `(x, y)`.
pub fn slope(points: &[(f64, f64)]) -> Option<f64> {
    if points.len() < 2 {
        return None;
    }
    let n = points.len() as f64;
    let (mx, my) = points
        .iter()
        .fold((0.0, 0.0), |(a, b), p| (a + p.0 / n, b + p.1 / n));
    let sxx: f64 = points.iter().map(|p| (p.0 - mx).powi(2)).sum();
    let sxy: f64 = points.iter().map(|p| (p.0 - mx) * (p.1 - my)).sum();
    (sxx > 0.0).then(|| sxy / sxx)
}

/// Bytes of one replay chunk of `chunk`'s shapes (its vectors' payload).
fn chunk_bytes(c: &torl_rl::replay::ChunkTransition) -> f64 {
    let f32s = c.context.len() + c.next_context.len();
    let f64s = c.proprio.len()
        + 7 * (c.reference.len() + c.executed.len())
        + 12 * (1 + c.wrench_history.len() + c.predicted_wrench.len())
        + c.rewards.len();
    (4 * f32s + 8 * f64s + c.sources.len()) as f64
}

/// Runs the soak on the emulator and writes `dir`.
pub fn soak(cfg: &SoakConfig, arm: &RigConfig, dir: &RunDir) -> Result<SoakResults> {
    if !(cfg.minutes > 0.0 && cfg.sample_s > 0.0 && cfg.gripper_period_s > 0.0) {
        bail!("soak: minutes, sample_s and gripper_period_s must be > 0");
    }
    let secs = |what: &str, s: f64| {
        Duration::try_from_secs_f64(s)
            .map_err(|_| anyhow::anyhow!("soak: {what} = {s} s is not a usable duration"))
    };
    let end = secs("minutes × 60", cfg.minutes * 60.0)?;
    let every = secs("sample_s", cfg.sample_s)?;
    dir.write_json("config.json", cfg)?;
    let setup = RigSetup {
        emulator_world: None,
        link: Link::Emulator,
        can_log: None,
        tactile_udp: None,
        tactile_peer: None,
        tactile_key: None,
        leader_can: None,
        tactile_calibration: None,
        driver: Default::default(),
    };
    let mut rig = open_rig(&setup, arm)?;
    let monitor = rig
        .tactile
        .clone()
        .context("the emulator has no tactile feed")?;
    let learner_cfg = &cfg.learner;
    let device = Device::flex();
    let learner = crate::adapt::refiner_learner(
        learner_cfg.refiner.init(&device),
        Replay::new(),
        learner_cfg,
    );
    let background = BackgroundLearner::spawn(learner, learner_cfg.schedule())
        .context("cannot start the learner thread")?;
    let robot = &mut rig.robot;
    robot
        .configure()
        .context("cannot bring up the emulated arm")?;
    robot
        .activate()
        .context("cannot activate the emulated arm")?;
    robot
        .move_to_joints(&arm.start_pose_rad)
        .context("cannot reach the start pose")?;
    robot.reset_loop_timing();
    let period_s = robot.spec().control_period_s;
    let k = learner_cfg.refiner.targets.chunk_len.max(1);
    let context_dim = learner_cfg.refiner.context_dim;
    let max_age_s = TactileUdpConfig::default().max_age_s;
    let t0 = Instant::now();
    let mut next_sample = every;
    let (mut step, mut chunks) = (0u64, 0usize);
    let mut last_counters = IntakeCounters::default();
    let (mut age_max_s, mut without) = (0.0f64, 0u64);
    let (mut last_steps, mut last_at) = (0u64, Duration::ZERO);
    let mut samples = Vec::new();
    let mut chunk_size = 0.0;
    while t0.elapsed() < end {
        let t_s = t0.elapsed().as_secs_f64();
        let phase = (t_s / cfg.gripper_period_s * std::f64::consts::TAU).sin();
        robot.write(&Action::hold(0.04 + 0.015 * phase))?;
        robot.advance(period_s)?;
        step += 1;
        match monitor.latest_age() {
            Some(a) if a.as_secs_f64() <= max_age_s => age_max_s = age_max_s.max(a.as_secs_f64()),
            Some(a) => {
                age_max_s = age_max_s.max(a.as_secs_f64());
                without += 1;
            }
            None => without += 1,
        }
        if step.is_multiple_of(k as u64) {
            let c = crate::bench::synthetic_chunk(chunks, context_dim);
            chunk_size = chunk_bytes(&c);
            background.push(c).context("the learner thread stopped")?;
            chunks += 1;
        }
        // The rig's loop picks up each published actor; so does this one (unread snapshots would
        // pile up in the channel).
        let _ = background.latest();
        let now = t0.elapsed();
        if now >= next_sample {
            let timing = robot.loop_timing();
            robot.reset_loop_timing();
            let counters = monitor.counters();
            let learner_steps = background.steps();
            let dt = (now - last_at).as_secs_f64();
            samples.push(SoakSample {
                minute: now.as_secs_f64() / 60.0,
                rss_mib: rss_mib(),
                replay_chunks: chunks,
                lateness_p50_ms: timing.lateness_p50_s * 1e3,
                lateness_p99_ms: timing.lateness_p99_s * 1e3,
                lateness_max_ms: timing.lateness_max_s * 1e3,
                overruns: timing.overruns,
                tactile_age_max_ms: age_max_s * 1e3,
                steps_without_tactile: without,
                tactile_accepted: counters.accepted - last_counters.accepted,
                tactile_lost: counters.lost.saturating_sub(last_counters.lost),
                learner_updates_per_s: (learner_steps - last_steps) as f64 / dt.max(1e-9),
            });
            // One line per sample on stdout (the record if the run is killed); the files are
            // written at the end, so no file sync ever stalls the control loop.
            let s = samples.last().map(soak_line).unwrap_or_default();
            println!("{s}");
            (last_counters, last_steps, last_at) = (counters, learner_steps, now);
            (age_max_s, without) = (0.0, 0);
            next_sample += every;
        }
    }
    let _ = robot.deactivate();
    let learner = background
        .finish(Finish::Now)
        .context("the learner thread failed")?;
    let after: Vec<&SoakSample> = samples
        .iter()
        .filter(|s| s.minute >= cfg.warmup_min)
        .collect();
    let per_h = |f: &dyn Fn(&SoakSample) -> f64| {
        slope(
            &after
                .iter()
                .map(|s| (s.minute / 60.0, f(s)))
                .collect::<Vec<_>>(),
        )
    };
    // Overruns are counted per sample; so is the time they are divided by.
    let hours = samples.last().map_or(0.0, |s| s.minute / 60.0);
    let total = monitor.counters();
    let edge = |s: Option<&SoakSample>| {
        s.map_or([f64::NAN; 2], |s| [s.lateness_p99_ms, s.lateness_max_ms])
    };
    let results = SoakResults {
        config: cfg.clone(),
        rss_growth_mib_per_h: per_h(&|s| s.rss_mib),
        replay_growth_mib_per_h: per_h(&|s| s.replay_chunks as f64 * chunk_size / 1048576.0),
        lateness_first_last_ms: [edge(samples.first()), edge(samples.last())],
        overruns_per_h: samples.iter().map(|s| s.overruns).sum::<u64>() as f64 / hours.max(1e-9),
        tactile_loss_fraction: total.lost as f64 / (total.accepted + total.lost).max(1) as f64,
        tactile: Some(TactileReport::of(&monitor)),
        learner_steps: learner.refiner.learner_step(),
        samples,
    };
    write_csv(dir, &results.samples)?;
    dir.write_json("results.json", &results)?;
    figure(&results).save(&dir.path().join("soak"))?;
    Ok(results)
}

fn soak_line(s: &SoakSample) -> String {
    format!(
        "{:6.1} min  RSS {:7.1} MiB  lateness p50 {:.3} p99 {:.3} max {:.3} ms  {} overruns  tactile age ≤ {:.1} ms, {} lost  learner {:.1}/s",
        s.minute,
        s.rss_mib,
        s.lateness_p50_ms,
        s.lateness_p99_ms,
        s.lateness_max_ms,
        s.overruns,
        s.tactile_age_max_ms,
        s.tactile_lost,
        s.learner_updates_per_s
    )
}

fn write_csv(dir: &RunDir, samples: &[SoakSample]) -> Result<()> {
    let mut csv = String::from(
        "minute,rss_mib,replay_chunks,lateness_p50_ms,lateness_p99_ms,lateness_max_ms,overruns,tactile_age_max_ms,steps_without_tactile,tactile_accepted,tactile_lost,learner_updates_per_s\n",
    );
    for s in samples {
        csv.push_str(&format!(
            "{:.3},{:.2},{},{:.4},{:.4},{:.4},{},{:.3},{},{},{},{:.3}\n",
            s.minute,
            s.rss_mib,
            s.replay_chunks,
            s.lateness_p50_ms,
            s.lateness_p99_ms,
            s.lateness_max_ms,
            s.overruns,
            s.tactile_age_max_ms,
            s.steps_without_tactile,
            s.tactile_accepted,
            s.tactile_lost,
            s.learner_updates_per_s
        ));
    }
    dir.write("soak.csv", csv.as_bytes())
}

/// Memory, lateness, tactile age and learner rate against wall minutes.
pub fn figure(r: &SoakResults) -> Figure {
    let x = || Axis::from_zero("wall time (min)");
    let pts = |f: &dyn Fn(&SoakSample) -> f64| -> Vec<(f64, f64)> {
        r.samples.iter().map(|s| (s.minute, f(s))).collect()
    };
    let line = |label: &str, i: usize, f: &dyn Fn(&SoakSample) -> f64| {
        Line::new(label, color(i), pts(f)).marked()
    };
    let memory =
        Chart::new("resident memory", x(), Axis::from_zero("MiB"))
            .line(line("RSS", 0, &|s| s.rss_mib));
    let lateness = Chart::new("200 Hz command loop", x(), Axis::from_zero("lateness (ms)"))
        .line(line("p50", 0, &|s| s.lateness_p50_ms))
        .line(line("p99", 1, &|s| s.lateness_p99_ms))
        .line(line("max", 3, &|s| s.lateness_max_ms));
    let tactile = Chart::new("tactile input", x(), Axis::from_zero("ms, or packets"))
        .line(line("oldest sample seen (ms)", 0, &|s| {
            s.tactile_age_max_ms
        }))
        .line(line("packets lost", 3, &|s| s.tactile_lost as f64));
    let learner = Chart::new("background learner", x(), Axis::from_zero("updates per s"))
        .line(line("learner", 2, &|s| s.learner_updates_per_s));
    Figure::new(vec![memory, lateness, tactile, learner])
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_slope_of_a_line_is_its_growth() {
        assert_eq!(slope(&[(0.0, 1.0)]), None);
        let s = slope(&[(0.0, 1.0), (1.0, 3.0), (2.0, 5.0)]);
        assert!(s.is_some_and(|v| (v - 2.0).abs() < 1e-12), "{s:?}");
    }

    #[test]
    fn resident_memory_reads_from_proc() {
        if std::path::Path::new("/proc/self/status").exists() {
            assert!(rss_mib() > 1.0);
        }
    }
}
