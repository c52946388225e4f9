//! `torl run`: episodes of a policy on a task in the latch-box world, with a progress bar, one line per
//! episode, a summary, a run directory and an optional per-step JSON-lines trace.

use crate::jobs::{Jobs, for_each_in_order};
use crate::learned_episode::run_learned_episode;
use crate::rundir::RunDir;
use crate::viz::{Recorder, RecordingObserver, Sink};
use anyhow::{Context, Result, bail};
use indicatif::{ProgressBar, ProgressStyle};
use serde::Serialize;
use std::collections::BTreeMap;
use std::io::{BufWriter, Write};
use std::path::PathBuf;
use std::sync::Mutex;
use torl_policy::wrench_ref::WrenchRef;
use torl_sim::belief::{BeliefConfig, NominalBelief};
use torl_sim::episode::{
    Assist, EpisodeObserver, EpisodeResult, PlanFrom, StepRecord, run_planned_episode,
};
use torl_sim::expert::ExpertConfig;
use torl_sim::robot::SimRobot;
use torl_sim::scene::SceneConfig;
use torl_sim::seed::{Stream, derive};
use torl_sim::task::{Outcome, Task};
use torl_sim::world::StartPoses;
use torl_sim::world::World;

/// Everything that determines a run (saved as `config.json`).
#[derive(Debug, Clone, Serialize)]
pub struct RunConfig {
    /// The task.
    pub task: Task,
    /// Which policy drives the arm.
    pub policy: PolicyKind,
    /// Episodes to run.
    pub episodes: u64,
    /// Run seed; episode start poses derive from it.
    pub seed: u64,
    /// Scene file.
    pub scene_file: PathBuf,
    /// Shift preset applied, if any.
    pub shift: Option<String>,
    /// The resolved scene.
    pub scene: SceneConfig,
    /// The expert's settings (perturbation included).
    pub expert: ExpertConfig,
    /// The learned reference's model directory (`model/` of a `torl train-ref` run).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub checkpoint: Option<PathBuf>,
    /// How the learned reference runs (with `checkpoint`).
    pub learned: LearnedExecution,
}

/// How the learned reference is executed.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct LearnedExecution {
    /// Actions of each query that run before the next query (K). Default 10 (paper: the first K of
    /// H = 50).
    pub steps_per_query: usize,
    /// Scale of the noise the flow integration starts from: 1 samples the learned distribution,
    /// 0 integrates from its centre (deterministic). Default 1.
    pub flow_noise_scale: f32,
}

impl Default for LearnedExecution {
    fn default() -> Self {
        LearnedExecution {
            steps_per_query: 10,
            flow_noise_scale: 1.0,
        }
    }
}

/// The policies `torl run` can run in the simulator.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize)]
#[serde(rename_all = "snake_case")]
pub enum PolicyKind {
    /// The privileged scripted expert: plans every chunk from the true state.
    Expert,
    /// The scripted reference: the same expert planning on the nominal kinematic belief, built on
    /// the unshifted scene (movable objects as perceived at the start, then moving only with the
    /// gripper; fixtures, friction and stiffness nominal). Imperfect under shift, as the paper's
    /// reference is.
    Reference,
    /// The learned wrench-aware reference (`torl train-ref`), with receding horizon: the first K
    /// of every H-step chunk.
    Learned,
}

impl PolicyKind {
    /// The name used in run directories and summaries.
    pub fn name(self) -> &'static str {
        match self {
            PolicyKind::Expert => "expert",
            PolicyKind::Reference => "reference",
            PolicyKind::Learned => "learned-reference",
        }
    }
}

/// The machine-readable summary (`results.json`).
#[derive(Debug, Clone, Serialize)]
pub struct RunResults {
    /// The task.
    pub task: Task,
    /// Policy name.
    pub policy: String,
    /// Episodes run.
    pub episodes: u64,
    /// Successful episodes.
    pub successes: u64,
    /// successes / episodes.
    pub success_rate: f64,
    /// Outcome label → count (every label present, zero counts included).
    pub outcomes: BTreeMap<String, u64>,
    /// Mean simulated episode duration, s.
    pub mean_episode_time_s: f64,
    /// Wall time of the whole run, s (in `timing.json`, not here: `results.json` depends on the
    /// config alone).
    #[serde(skip)]
    pub wall_time_s: f64,
    /// Per-episode results.
    pub per_episode: Vec<EpisodeResult>,
}

/// Summarises episode results.
pub fn summarise(config: &RunConfig, results: Vec<EpisodeResult>, wall_time_s: f64) -> RunResults {
    let mut outcomes: BTreeMap<String, u64> = Outcome::ALL.iter().map(|o| (o.label(), 0)).collect();
    for r in &results {
        *outcomes.entry(r.outcome.label()).or_default() += 1;
    }
    let n = results.len() as u64;
    let successes = results
        .iter()
        .filter(|r| r.outcome == Outcome::Success)
        .count() as u64;
    let mean = if n == 0 {
        0.0
    } else {
        results.iter().map(|r| r.duration_s).sum::<f64>() / n as f64
    };
    RunResults {
        task: config.task,
        policy: config.policy.name().to_owned(),
        episodes: n,
        successes,
        success_rate: if n == 0 {
            0.0
        } else {
            successes as f64 / n as f64
        },
        outcomes,
        mean_episode_time_s: mean,
        wall_time_s,
        per_episode: results,
    }
}

fn progress(n: u64) -> ProgressBar {
    let bar = ProgressBar::new(n);
    if let Ok(style) =
        ProgressStyle::with_template("{bar:30} {pos}/{len} episodes  {elapsed} (eta {eta})")
    {
        bar.set_style(style);
    }
    bar
}

/// What the per-step trace holds.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum TraceDetail {
    /// State, action, stage, object states and the 12-D wrench.
    Wrench,
    /// All of that plus the 2 × 48 × 3 taxel forces.
    Taxels,
}

/// Where and how much to trace.
#[derive(Debug, Clone)]
pub struct TraceSpec {
    /// The JSON-lines file.
    pub path: PathBuf,
    /// How much each line holds.
    pub detail: TraceDetail,
}

fn write_trace_line(
    w: &mut impl Write,
    rec: &StepRecord,
    detail: TraceDetail,
) -> std::io::Result<()> {
    match detail {
        TraceDetail::Taxels => serde_json::to_writer(&mut *w, rec)?,
        TraceDetail::Wrench => serde_json::to_writer(
            &mut *w,
            &StepRecord {
                taxels_n: Vec::new(),
                ..rec.clone()
            },
        )?,
    }
    w.write_all(b"\n")
}

/// Feeds one episode's steps to its trace buffer and the recording, whichever are on.
struct EpisodeTrace<'r> {
    trace: Option<(Vec<u8>, TraceDetail)>,
    recording: Option<&'r mut RecordingObserver>,
}

impl EpisodeObserver for EpisodeTrace<'_> {
    fn begin(&mut self, episode: u64, world: &World) {
        if let Some(r) = self.recording.as_mut() {
            r.begin(episode, world);
        }
    }
    fn step(&mut self, record: &StepRecord, world: &World) {
        if let Some((w, detail)) = self.trace.as_mut() {
            // Writing into a Vec cannot fail.
            let _ = write_trace_line(w, record, *detail);
        }
        if let Some(r) = self.recording.as_mut() {
            r.step(record, world);
        }
    }
    fn end(&mut self, result: &EpisodeResult) {
        if let Some(r) = self.recording.as_mut() {
            r.end(result);
        }
    }
}

/// What one thread of `torl run --jobs N` owns: a simulator and, for the learned reference, its
/// own copy of the model.
struct Worker {
    robot: SimRobot,
    learned: Option<WrenchRef>,
}

/// One finished episode: its result and its trace lines.
struct Finished {
    result: EpisodeResult,
    trace: Vec<u8>,
}

/// Runs the episodes, `jobs` at a time, writing the run directory and (optionally) the trace and a
/// rerun recording. Every file but `timing.json` is the same for any `jobs`: episodes are
/// independent (their seeds derive from the run seed and their index, the world is rebuilt for
/// each) and are written in episode order. A recording needs `jobs = 1`.
pub fn run(
    config: &RunConfig,
    dir: &RunDir,
    jobs: Jobs,
    trace: Option<&TraceSpec>,
    recording: Option<&Sink>,
) -> Result<RunResults> {
    if recording.is_some() && jobs != Jobs::ONE {
        bail!("a recording shows one episode at a time: run it with --jobs 1");
    }
    dir.write_json("config.json", config)?;
    let mut trace_file = match trace {
        Some(t) => Some(BufWriter::new(
            std::fs::File::create(&t.path)
                .with_context(|| format!("cannot create trace file {}", t.path.display()))?,
        )),
        None => None,
    };
    let recording = match recording {
        Some(sink) => Some(Mutex::new(RecordingObserver {
            recorder: Recorder::open(sink)?,
            error: None,
        })),
        None => None,
    };
    // The reference plans on the unshifted scene: a shift is what it does not know about.
    let nominal_scene = match config.policy {
        PolicyKind::Expert | PolicyKind::Learned => None,
        PolicyKind::Reference => Some(SceneConfig::load(&config.scene_file, None).with_context(
            || {
                format!(
                    "cannot load the nominal scene {}",
                    config.scene_file.display()
                )
            },
        )?),
    };
    let make = || -> Result<Worker> {
        let robot = SimRobot::new(&config.scene, StartPoses::nominal(&config.scene)).with_context(
            || {
                format!(
                    "cannot build the simulator from {}",
                    config.scene_file.display()
                )
            },
        )?;
        let learned = match (&config.checkpoint, config.policy) {
            (Some(dir), PolicyKind::Learned) => Some(
                WrenchRef::load(dir, None, &torl_rl::Device::flex())
                    .with_context(|| {
                        format!("cannot load the learned reference in {}", dir.display())
                    })?
                    .with_noise_scale(config.learned.flow_noise_scale),
            ),
            _ => None,
        };
        Ok(Worker { robot, learned })
    };
    let episode = |w: &mut Worker, i: u64| -> Result<Finished> {
        let starts = StartPoses::sample(&config.scene, config.seed, i);
        let mut guard = match &recording {
            Some(m) => Some(
                m.lock()
                    .map_err(|_| anyhow::anyhow!("the recording failed in another episode"))?,
            ),
            None => None,
        };
        let mut observer = EpisodeTrace {
            trace: trace.map(|t| (Vec::new(), t.detail)),
            recording: guard.as_deref_mut(),
        };
        let r = match w.learned.as_mut() {
            Some(model) => {
                // Flow noise per episode: the same episode samples the same noise in any run.
                model.reseed(derive(config.seed, Stream::Reference, i));
                run_learned_episode(
                    &mut w.robot,
                    model,
                    config.task,
                    i,
                    starts,
                    config.learned.steps_per_query,
                    &mut observer,
                )
            }
            None => {
                let mut belief = match &nominal_scene {
                    None => None,
                    Some(nominal) => Some(
                        NominalBelief::new(nominal, starts, BeliefConfig::default())
                            .context("cannot build the reference's belief")?,
                    ),
                };
                let plan_from = match belief.as_mut() {
                    Some(b) => PlanFrom::Belief(b),
                    None => PlanFrom::TrueState,
                };
                run_planned_episode(
                    &mut w.robot,
                    config.task,
                    &config.expert,
                    i,
                    starts,
                    plan_from,
                    Assist::Nobody,
                    &mut observer,
                )
                .map_err(anyhow::Error::from)
            }
        }
        .with_context(|| format!("episode {i} failed"))?;
        let trace = observer.trace.map(|(lines, _)| lines).unwrap_or_default();
        if let Some(e) = guard.as_mut().and_then(|g| g.error.take()) {
            return Err(e.context("cannot write the recording"));
        }
        Ok(Finished { result: r, trace })
    };
    let bar = progress(config.episodes);
    let started = std::time::Instant::now();
    let mut results = Vec::new();
    let mut episodes_jsonl = String::new();
    for_each_in_order(jobs, 0..config.episodes, make, episode, |i, f| {
        let r = f.result;
        if let Some(w) = trace_file.as_mut() {
            w.write_all(&f.trace).context("cannot write the trace")?;
        }
        let line = format!(
            "episode {:>3}/{}  {:<26} {:6.2} s",
            i + 1,
            config.episodes,
            r.outcome.label(),
            r.duration_s
        );
        bar.suspend(|| println!("{line}"));
        bar.inc(1);
        episodes_jsonl.push_str(&serde_json::to_string(&r)?);
        episodes_jsonl.push('\n');
        dir.write("episodes.jsonl", episodes_jsonl.as_bytes())?;
        results.push(r);
        Ok(())
    })?;
    bar.finish_and_clear();
    if let Some(mut w) = trace_file.take() {
        w.flush().context("cannot write the trace")?;
    }
    if let Some(r) = recording {
        let r = r
            .into_inner()
            .map_err(|_| anyhow::anyhow!("the recording failed in an episode"))?;
        r.recorder.finish()?;
    }
    let wall_time_s = started.elapsed().as_secs_f64();
    let summary = summarise(config, results, wall_time_s);
    dir.write(
        "episodes.csv",
        episodes_csv(&summary.per_episode).as_bytes(),
    )?;
    dir.write_json("results.json", &summary)?;
    dir.write_json(
        "timing.json",
        &Timing {
            wall_time_s,
            jobs: jobs.get(),
        },
    )?;
    Ok(summary)
}

/// How long a run took (`timing.json`): the one file that differs between runs of one config.
#[derive(Debug, Clone, Serialize)]
pub struct Timing {
    /// Wall time of the whole run, s.
    pub wall_time_s: f64,
    /// Episodes run at once (`--jobs`).
    pub jobs: usize,
}

fn episodes_csv(results: &[EpisodeResult]) -> String {
    let mut s = String::from(
        "episode,outcome,duration_s,steps,cup_x_m,cup_y_m,egg_x_m,egg_y_m,egg_peak_force_n\n",
    );
    for r in results {
        s.push_str(&format!(
            "{},{},{:.3},{},{:.4},{:.4},{:.4},{:.4},{:.3}\n",
            r.episode,
            r.outcome.label(),
            r.duration_s,
            r.steps,
            r.starts.cup_xy_m[0],
            r.starts.cup_xy_m[1],
            r.starts.egg_nest_xy_m[0],
            r.starts.egg_nest_xy_m[1],
            r.egg_peak_force_n
        ));
    }
    s
}

/// The summary printed at the end of a run.
pub fn summary_text(r: &RunResults) -> String {
    let mut s = format!(
        "{} / {}: {}/{} successes ({:.1}%), mean episode {:.2} s simulated, {:.1} s wall\n",
        r.task.name(),
        r.policy,
        r.successes,
        r.episodes,
        100.0 * r.success_rate,
        r.mean_episode_time_s,
        r.wall_time_s
    );
    for (label, n) in r.outcomes.iter().filter(|(_, n)| **n > 0) {
        s.push_str(&format!("  {label:<26} {n}\n"));
    }
    s
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn summary_counts_every_label_and_the_mean_time() {
        let scene = SceneConfig::load_default().unwrap();
        let config = RunConfig {
            task: Task::Cup,
            policy: PolicyKind::Expert,
            checkpoint: None,
            learned: LearnedExecution::default(),
            episodes: 2,
            seed: 1,
            scene_file: PathBuf::new(),
            shift: None,
            scene: scene.clone(),
            expert: ExpertConfig::default(),
        };
        let ep = |i: u64, outcome, t| EpisodeResult {
            episode: i,
            outcome,
            duration_s: t,
            steps: 10,
            starts: StartPoses::nominal(&scene),
            egg_peak_force_n: 0.0,
        };
        let r = summarise(
            &config,
            vec![ep(0, Outcome::Success, 10.0), ep(1, Outcome::CupDrop, 4.0)],
            1.0,
        );
        assert_eq!((r.episodes, r.successes), (2, 1));
        assert_eq!(r.outcomes["cup_drop"], 1);
        assert_eq!(r.outcomes["latch_rebound"], 0);
        assert_eq!(r.outcomes.len(), Outcome::ALL.len());
        assert!((r.mean_episode_time_s - 7.0).abs() < 1e-12);
        assert!(summary_text(&r).contains("1/2 successes"));
    }
}
