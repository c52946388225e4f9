//! What a rig run reports: `results.json` and its parts (the tactile input's account, the
//! ages of the samples used, a rehearsal's task-monitor verdicts).

use super::WorldReport;
use serde::Serialize;
use torl_hw::piper::driver::LoopTiming;
use torl_hw::piper::driver::master::MasterCounters;
use torl_hw::tactile_udp::{IntakeCounters, TactileMonitor};
use torl_sim::rig_episode::RigEpisodeResult;
use torl_sim::task::Task;

/// `results.json` of a rig run.
#[derive(Debug, Clone, Serialize)]
pub struct RigResults {
    /// The task planned.
    pub task: Task,
    /// Backend name.
    pub backend: String,
    /// Firmware version read at configure.
    pub firmware: Option<String>,
    /// Episodes run.
    pub episodes: u64,
    /// Per-episode results (success is the operator's call on the rig).
    pub per_episode: Vec<RigRunEpisode>,
    /// Timing of the 200 Hz command loop over the run.
    pub loop_timing: LoopTiming,
    /// Timing of the 20 Hz control loop over the run's episodes (wake-ups against deadlines).
    pub control_timing: LoopTiming,
    /// How old the tactile sample a control step used was (since it arrived), over the steps that
    /// had one (`None`: no tactile input).
    pub tactile_age: Option<AgeStats>,
    /// The emulator world's task monitor over the episodes (`--emulator-world` only): a stand-in
    /// for the operator's verdict.
    pub task_monitor: Option<MonitorSummary>,
    /// How the emulator world kept up with real time (`--emulator-world` only).
    pub world: Option<WorldReport>,
    /// Frames received and sent.
    pub frames_received: u64,
    /// Frames sent.
    pub frames_sent: u64,
    /// Ticks on which the watchdog held.
    pub watchdog_holds: u64,
    /// Control steps whose observation carried a fresh tactile sample.
    pub steps_with_tactile: u64,
    /// The tactile input: who was heard and what was refused (`None` without one).
    pub tactile: Option<TactileReport>,
    /// Command frames on the follower's bus from another master (and echoes of the driver's own).
    pub bus_masters: MasterCounters,
}

/// One episode of a rig run.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct RigRunEpisode {
    /// What the rig saw.
    #[serde(flatten)]
    pub result: RigEpisodeResult,
    /// The emulator world's task monitor's outcome label (`--emulator-world` only; a stand-in for
    /// the operator's verdict, never written for a real arm).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub task_monitor: Option<String>,
}

/// The task monitor's verdicts over a rehearsal run.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct MonitorSummary {
    /// Who judged: always the emulator world's task monitor.
    pub judged_by: String,
    /// Episodes judged a success.
    pub successes: u64,
    /// Episodes judged.
    pub episodes: u64,
}

/// Percentiles of an age, ms.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct AgeStats {
    /// Samples.
    pub samples: usize,
    /// Median, ms.
    pub p50_ms: f64,
    /// 99th percentile, ms.
    pub p99_ms: f64,
    /// Largest, ms.
    pub max_ms: f64,
}

impl AgeStats {
    /// The statistics of `ages_s` (s); `None` when empty.
    pub fn of(mut ages_s: Vec<f64>) -> Option<AgeStats> {
        if ages_s.is_empty() {
            return None;
        }
        ages_s.sort_by(f64::total_cmp);
        let at = |p: f64| ages_s[((ages_s.len() - 1) as f64 * p).round() as usize] * 1e3;
        Some(AgeStats {
            samples: ages_s.len(),
            p50_ms: at(0.5),
            p99_ms: at(0.99),
            max_ms: at(1.0),
        })
    }
}

/// Who judges the rehearsal's episodes.
pub const TASK_MONITOR_JUDGE: &str =
    "the emulator world's task monitor (a stand-in for the operator's verdict)";

/// The tactile input's account of a run.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct TactileReport {
    /// The sender heard.
    pub peer: Option<String>,
    /// What the intake accepted and refused.
    pub counters: IntakeCounters,
}

impl TactileReport {
    /// The report of `monitor` now.
    pub fn of(monitor: &TactileMonitor) -> TactileReport {
        TactileReport {
            peer: monitor.peer().map(|p| p.to_string()),
            counters: monitor.counters(),
        }
    }
}
