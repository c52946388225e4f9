//! What an adaptation run reports: the log of online episodes, the curve points, the run state a
//! checkpoint keeps, the final evaluation and `results.json`, and the files written from them
//! (`episodes.jsonl`, `curve.csv`, `curve.png`, `results.json`).

use super::config::{self, AdaptConfig};
use super::diagnostics::Diagnostics;
use super::episode::EpisodeLog;
use crate::rundir::RunDir;
use anyhow::Result;
use serde::{Deserialize, Serialize};

/// One online episode, as the run's log keeps it.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct EpisodeSummary {
    /// Episode index.
    pub episode: u64,
    /// Outcome label.
    pub outcome: String,
    /// Simulated duration, s.
    pub duration_s: f64,
    /// Control steps.
    pub steps: u64,
    /// Human-controlled steps.
    pub human_steps: u64,
    /// Take-overs.
    pub interventions: usize,
    /// Chunks routed to the window.
    pub window_chunks: u64,
    /// Queries whose route differed from the true stage's (learned router).
    #[serde(default)]
    pub route_mismatches: u64,
    /// Queries.
    #[serde(default)]
    pub queries: u64,
    /// Success with no human step.
    pub autonomous_success: bool,
    /// Learner steps when the episode ended.
    pub learner_step: u64,
    /// Online minutes when the episode ended.
    pub online_min: f64,
}

impl EpisodeSummary {
    pub(super) fn new(log: &EpisodeLog, learner_step: u64, online_min: f64) -> Self {
        EpisodeSummary {
            episode: log.episode,
            outcome: log.outcome.label(),
            duration_s: log.duration_s,
            steps: log.steps,
            human_steps: log.human_steps,
            interventions: log.interventions,
            window_chunks: log.window_chunks,
            route_mismatches: log.route_mismatches,
            queries: log.queries,
            autonomous_success: log.autonomous_success(),
            learner_step,
            online_min,
        }
    }
}

/// One point of the adaptation curve. The first is at 0 online minutes (the reference alone,
/// evaluated before any episode; it has no online episodes, so its online rates read 0).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct CurvePoint {
    /// Online simulated minutes.
    pub online_min: f64,
    /// Learner steps so far.
    pub learner_steps: u64,
    /// Chunks in replay.
    pub replay_chunks: usize,
    /// Online episodes in the last `curve_window_min`.
    pub window_episodes: usize,
    /// Autonomous successes / episodes over that window (0 without episodes).
    pub online_success_rate: f64,
    /// Autonomous successes per 10 minutes of robot time plus the assumed reset time per trial.
    pub throughput_per_10_min: f64,
    /// Autonomous successes in the curve's evaluation trials (None without trials).
    pub eval_successes: Option<u64>,
    /// Evaluation trials run.
    pub eval_trials: u64,
}

/// What a run has done so far (checkpointed).
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
pub struct AdaptState {
    /// Online episodes finished.
    pub episodes_done: u64,
    /// Online simulated robot time, s.
    pub online_s: f64,
    /// Learner steps.
    pub learner_steps: u64,
    /// Warm-up updates done and the actor drives.
    pub warmed_up: bool,
    /// The learner step of the executing snapshot.
    pub snapshot_step: u64,
    /// Next curve point, online minutes.
    pub next_curve_min: f64,
    /// Next checkpoint, learner steps.
    pub next_checkpoint_step: u64,
    /// The curve so far.
    pub curve: Vec<CurvePoint>,
    /// Every online episode.
    pub episodes: Vec<EpisodeSummary>,
    /// Wall time spent in learner updates, s.
    pub update_wall_s: f64,
    /// Wall time of the whole run (before this process), s.
    pub wall_s: f64,
}

impl AdaptState {
    /// The state of a run that has not started: first curve point and checkpoint ahead.
    pub fn start(cfg: &AdaptConfig) -> Self {
        AdaptState {
            next_curve_min: cfg.curve_every_min,
            next_checkpoint_step: cfg.checkpoint_every,
            ..AdaptState::default()
        }
    }
}

/// The final evaluation.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Evaluation {
    /// Trials.
    pub trials: u64,
    /// Autonomous successes.
    pub successes: u64,
    /// Outcome counts.
    pub outcomes: std::collections::BTreeMap<String, u64>,
    /// Per subtask of the task, in order: trials that completed it (a full-task trial that fails
    /// in the latch completed the cup).
    #[serde(default)]
    pub subtask_successes: Vec<u64>,
    /// Simulated duration of each successful trial, s, in trial order.
    #[serde(default)]
    pub success_durations_s: Vec<f64>,
    /// Simulated duration of all trials, s.
    #[serde(default)]
    pub duration_s: f64,
    /// Reference queries (route decisions).
    #[serde(default)]
    pub queries: u64,
    /// Queries whose route differed from the true stage's window (0 for the oracle).
    #[serde(default)]
    pub route_mismatches: u64,
}

impl Evaluation {
    /// No trials yet, for a task of `subtasks` subtasks.
    pub fn empty(subtasks: usize) -> Self {
        Evaluation {
            trials: 0,
            successes: 0,
            outcomes: Default::default(),
            subtask_successes: vec![0; subtasks],
            success_durations_s: Vec::new(),
            duration_s: 0.0,
            queries: 0,
            route_mismatches: 0,
        }
    }

    /// Adds one trial: its autonomous success, outcome label, subtasks completed and duration.
    pub fn add(&mut self, success: bool, outcome: String, subtasks_done: usize, duration_s: f64) {
        self.trials += 1;
        self.duration_s += duration_s;
        self.successes += u64::from(success);
        *self.outcomes.entry(outcome).or_insert(0) += 1;
        for done in self.subtask_successes.iter_mut().take(subtasks_done) {
            *done += 1;
        }
        if success {
            self.success_durations_s.push(duration_s);
        }
    }

    /// Mean duration of the successful trials, s (None without one).
    pub fn mean_success_s(&self) -> Option<f64> {
        let n = self.success_durations_s.len();
        (n > 0).then(|| self.success_durations_s.iter().sum::<f64>() / n as f64)
    }

    /// Successes per hour of robot time when every trial costs its duration plus `reset_s`.
    pub fn successes_per_hour(&self, reset_s: f64) -> f64 {
        let robot_s = self.duration_s + reset_s * self.trials as f64;
        if robot_s > 0.0 {
            self.successes as f64 * 3600.0 / robot_s
        } else {
            0.0
        }
    }
}

/// `results.json`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct AdaptResults {
    /// The window adapted (runs from before other windows existed adapted the latch).
    #[serde(default = "latch")]
    pub window: config::Window,
    /// The variant.
    pub variant: String,
    /// Run seed.
    pub seed: u64,
    /// Final success rate over the evaluation trials.
    pub final_success: f64,
    /// 95% Wilson interval of the final success rate.
    pub final_success_interval: [f64; 2],
    /// Final evaluation trials.
    pub trials: u64,
    /// The final evaluation.
    pub evaluation: Evaluation,
    /// The adaptation curve.
    pub curve: Vec<CurvePoint>,
    /// Appendix A.4 diagnostics.
    pub diagnostics: Diagnostics,
    /// Online episodes.
    pub online_episodes: u64,
    /// Online simulated minutes.
    pub online_min: f64,
    /// Learner steps.
    pub learner_steps: u64,
    /// Chunks in the final replay.
    pub replay_chunks: usize,
    /// Mean learner updates per wall second.
    pub updates_per_s: f64,
    /// Wall time of the whole run, s.
    pub wall_s: f64,
    /// Wall time of the run's last checkpoint write, s (0 if this process wrote none). It appends
    /// only the chunks stored since the one before, so it does not grow with the run.
    #[serde(default)]
    pub checkpoint_write_s: f64,
    /// How the online episodes' routes compared with the true stage's.
    pub routing: RoutingSummary,
}

/// Routing over the online episodes.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct RoutingSummary {
    /// The router.
    pub router: config::Router,
    /// Reference queries (one route decision each).
    pub queries: u64,
    /// Queries whose route differed from the true stage's window (0 for the oracle).
    pub mismatches: u64,
}

fn latch() -> config::Window {
    config::Window::Latch
}

/// 95% Wilson score interval of `k` successes in `n` trials.
pub fn wilson_interval(k: u64, n: u64) -> [f64; 2] {
    if n == 0 {
        return [0.0, 1.0];
    }
    let z = 1.959_964;
    let (n, p) = (n as f64, k as f64 / n as f64);
    let d = 1.0 + z * z / n;
    let c = (p + z * z / (2.0 * n)) / d;
    let h = z * ((p * (1.0 - p) / n + z * z / (4.0 * n * n)).sqrt()) / d;
    [(c - h).max(0.0), (c + h).min(1.0)]
}

pub(super) fn write_outputs(
    dir: &RunDir,
    state: &AdaptState,
    results: &AdaptResults,
) -> Result<()> {
    let mut jsonl = String::new();
    for e in &state.episodes {
        jsonl.push_str(&serde_json::to_string(e)?);
        jsonl.push('\n');
    }
    dir.write("episodes.jsonl", jsonl.as_bytes())?;
    let mut csv = String::from(
        "online_min,learner_steps,replay_chunks,window_episodes,online_success_rate,throughput_per_10_min,eval_successes,eval_trials\n",
    );
    for p in &results.curve {
        csv.push_str(&format!(
            "{},{},{},{},{:.4},{:.4},{},{}\n",
            p.online_min,
            p.learner_steps,
            p.replay_chunks,
            p.window_episodes,
            p.online_success_rate,
            p.throughput_per_10_min,
            p.eval_successes.map(|v| v.to_string()).unwrap_or_default(),
            p.eval_trials
        ));
    }
    dir.write("curve.csv", csv.as_bytes())?;
    dir.write_json("results.json", results)?;
    crate::figures::adaptation_run(dir.path(), results)?;
    Ok(())
}
