//! `torl collect --backend piper`: demonstrations recorded on the rig by leader-arm teleoperation,
//! into the same dataset format as the simulator's (`torl_policy::dataset`; `torl export lerobot`
//! writes it as LeRobot v3). The stage estimator and the reference need the rig's own
//! demonstrations: its pads, its servo, its objects.
//!
//! Every step is the demonstrator's: the follower mirrors the leader arm through the host's safety
//! layer (the one `Robot::write` path, so its limits hold), and a stale leader holds the arm. The
//! demonstrator marks stages on the console: each `n` + Enter moves to the next stage of the task's
//! list (`Subtask::phases` of each subtask in order, starting at the first), `e` + Enter ends the
//! episode, and after it a verdict (`s` / `f` + Enter) becomes the episode's outcome. Nothing here
//! judges success: the verdict is the demonstrator's.
//!
//! The episode is one run of the episode loop (`torl_hw::runner`) with a source that plans holds,
//! the demonstrator as the human of every step, and an end driven by the console's keys or the time
//! limit. The console is a trait, so tests script it.

use crate::adapt::rig::{Verdict, parse_verdict};
use anyhow::{Result, anyhow};
use nalgebra::Isometry3;
use std::io::BufRead;
use std::sync::mpsc::{Receiver, channel};
use torl_hw::intervention::{HumanControl, HumanInput};
use torl_hw::robot::Robot;
use torl_hw::runner::{
    self, Chunk, ChunkSource, EpisodeEnd, Human, Observer, PartError, Parts, Progress, StepInfo,
};
use torl_hw::stage::{Stage, Subtask};
use torl_hw::types::{Action, Observation};
use torl_sim::rig_episode::rig_step_record;
use torl_sim::task::Task;

/// What the demonstrator types during an episode.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum DemoKey {
    /// The next stage of the task's list begins.
    NextStage,
    /// The demonstration is over.
    End,
}

/// The demonstrator's console.
pub trait DemoConsole {
    /// The next key typed and not yet taken, if any (called once per control step; never
    /// blocks).
    fn key(&mut self) -> Option<DemoKey>;
    /// The verdict on the episode just recorded (`what` names it in a prompt; may block).
    fn verdict(&mut self, what: &str) -> Result<Verdict>;
}

/// The console on a text input (stdin on the rig): `n` next stage, `e` end, `s` / `f` verdict,
/// each + Enter, read on a thread in the order typed.
pub struct TypedConsole {
    keys: Receiver<DemoKey>,
    verdicts: Receiver<Verdict>,
}

/// What the console prints for a line it does not know.
const HINT: &str = "demonstration console: `n` + Enter marks the next stage, `e` + Enter ends the episode, `s` or `f` + Enter judges it";

impl TypedConsole {
    /// Starts the reader thread on `input`; it ends at EOF.
    pub fn spawn(input: impl BufRead + Send + 'static) -> Self {
        let (key_tx, keys) = channel();
        let (verdict_tx, verdicts) = channel();
        std::thread::spawn(move || {
            for line in input.lines() {
                let Ok(line) = line else { break };
                let sent = match line.trim().to_ascii_lowercase().as_str() {
                    "n" | "next" => key_tx.send(DemoKey::NextStage).is_ok(),
                    "e" | "end" => key_tx.send(DemoKey::End).is_ok(),
                    other => match parse_verdict(other) {
                        Some(v) => verdict_tx.send(v).is_ok(),
                        None => {
                            eprintln!("{HINT}");
                            true
                        }
                    },
                };
                if !sent {
                    break;
                }
            }
        });
        TypedConsole { keys, verdicts }
    }
}

impl DemoConsole for TypedConsole {
    fn key(&mut self) -> Option<DemoKey> {
        self.keys.try_recv().ok()
    }

    fn verdict(&mut self, what: &str) -> Result<Verdict> {
        eprintln!("{what}: success? type `s` or `f` + Enter");
        self.verdicts.recv().map_err(|_| {
            anyhow!("no verdict for {what}: the console input closed (the episode was not stored)")
        })
    }
}

/// The stages a demonstration of `task` steps through, in order.
pub fn stage_list(task: Task) -> Vec<Stage> {
    task.subtasks()
        .iter()
        .flat_map(|&subtask: &Subtask| {
            subtask
                .phases()
                .iter()
                .map(move |&phase| Stage { subtask, phase })
        })
        .collect()
}

/// How a demonstration ended.
#[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum DemoStop {
    /// The demonstrator ended it.
    Ended,
    /// The time limit came first.
    TimeLimit,
}

/// A source that plans one hold at every boundary: the demonstrator drives every step.
struct Holds;

impl<R: ?Sized> ChunkSource<R, DemoStop> for Holds {
    type View = ();

    fn view(&self) -> &() {
        &()
    }

    fn plan(
        &mut self,
        _robot: &R,
        obs: &Observation,
        _stage: Option<Stage>,
    ) -> Result<Option<Chunk>, PartError> {
        Ok(Some(Chunk {
            actions: vec![Action::hold(obs.gripper_m)],
            note: None,
        }))
    }
}

/// The leader arm as the human of every step (a stale leader holds the arm; counted).
struct Demonstrator<'a> {
    leader: &'a mut dyn HumanInput,
    holds: u64,
}

impl<R: ?Sized> Human<R> for Demonstrator<'_> {
    fn poll(&mut self, _: &R, commanded: &Isometry3<f64>, _: Option<Stage>) -> HumanControl {
        match self.leader.poll(commanded) {
            HumanControl::Human(a) => HumanControl::Human(a),
            HumanControl::Policy | HumanControl::HumanHold => {
                self.holds += 1;
                HumanControl::HumanHold
            }
        }
    }
}

/// The end of a demonstration: the console's keys, or the time limit on the robot clock.
struct KeyedEnd<'a> {
    stages: Vec<Stage>,
    at: usize,
    console: &'a mut dyn DemoConsole,
    t0_s: f64,
    limit_s: f64,
}

impl<R: ?Sized> EpisodeEnd<R> for KeyedEnd<'_> {
    type Outcome = DemoStop;

    fn stage(&self) -> Option<Stage> {
        self.stages.get(self.at).copied()
    }

    fn check(&mut self, _: &R, obs: &Observation, _: bool) -> Progress<DemoStop> {
        // One key a step: keys typed faster take effect on the following steps, in order.
        match self.console.key() {
            Some(DemoKey::NextStage) => self.at = (self.at + 1).min(self.stages.len() - 1),
            Some(DemoKey::End) => return Progress::Done(DemoStop::Ended),
            None => {}
        }
        if obs.t_s - self.t0_s >= self.limit_s {
            return Progress::Done(DemoStop::TimeLimit);
        }
        Progress::Running(self.stages.get(self.at).copied())
    }

    fn plan_exhausted(&mut self) -> Option<DemoStop> {
        None
    }
}

/// Every step as a dataset row ([`crate::collect::row`]): no object state (the rig has none), the
/// executed action as its own label, the stage the demonstrator marked.
struct DemoRows {
    episode: u64,
    t0_s: f64,
    last_stage: String,
    rows: Vec<(String, Vec<f32>)>,
}

impl<R: ?Sized> Observer<R, (), DemoStop> for DemoRows {
    fn step(&mut self, _: &R, _: &(), step: &StepInfo<'_, DemoStop>) {
        let stage = match step.progress {
            Progress::Running(Some(s)) => s.to_string(),
            // The last row carries the outcome; the verdict replaces this once typed.
            _ => self.last_stage.clone(),
        };
        self.last_stage.clone_from(&stage);
        let mut record = rig_step_record(self.episode, self.t0_s, stage.clone(), step, None);
        // The stamp on the episode's clock, as its rows' `t_s`.
        record.tactile_stamp_s = record.tactile_stamp_s.map(|t| t - self.t0_s);
        self.rows.push((stage, crate::collect::row(&record, 0)));
    }
}

/// One recorded demonstration.
#[derive(Debug, Clone)]
pub struct Demonstration {
    /// Its rows with their stage names (the last one's becomes the verdict's label once judged).
    pub rows: Vec<(String, Vec<f32>)>,
    /// How it stopped.
    pub stop: DemoStop,
    /// Steps during which the leader was stale (the arm held).
    pub held_steps: u64,
}

/// Records demonstration `episode` of `task` on an Active `robot`, driven by `leader` and marked
/// on `console`, for at most `time_limit_s`. The caller activates the robot, moves it to the start
/// pose, parks it afterwards and then asks for the verdict.
pub fn record_demonstration(
    robot: &mut dyn Robot,
    leader: &mut dyn HumanInput,
    console: &mut dyn DemoConsole,
    task: Task,
    episode: u64,
    time_limit_s: f64,
) -> Result<Demonstration> {
    let t0 = robot.now_s();
    let mut rows = DemoRows {
        episode,
        t0_s: t0,
        last_stage: String::new(),
        rows: Vec::new(),
    };
    let mut human = Demonstrator { leader, holds: 0 };
    let stop = {
        let mut end = KeyedEnd {
            stages: stage_list(task),
            at: 0,
            console: &mut *console,
            t0_s: t0,
            limit_s: time_limit_s,
        };
        runner::run_episode(
            robot,
            Parts {
                source: &mut Holds,
                human: &mut human,
                perturb: None,
                end: &mut end,
                observer: &mut rows,
            },
        )
        .map_err(|e| anyhow!("demonstration {episode}: {e}"))?
    };
    Ok(Demonstration {
        rows: rows.rows,
        stop: stop.outcome,
        held_steps: human.holds,
    })
}

/// Everything a rig collection depends on (`config.json`).
#[derive(Debug, Clone, serde::Serialize)]
pub struct RigCollectConfig {
    /// The task demonstrated.
    pub task: Task,
    /// Episodes planned.
    pub episodes: usize,
    /// Longest demonstration, s.
    pub time_limit_s: f64,
    /// The rig.
    pub rig: crate::rig::RigSetup,
}

/// What a rig collection recorded.
#[derive(Debug, Clone, PartialEq, serde::Serialize)]
pub struct RigCollectSummary {
    /// Episodes in the dataset.
    pub episodes: usize,
    /// Of them, judged successes.
    pub successes: usize,
    /// Steps recorded.
    pub steps: u64,
    /// Steps the arm held for a stale leader.
    pub held_steps: u64,
}

/// Records (or continues) the demonstrations of `cfg` into the dataset in `dir` on `rig`, with
/// `leader` driving and `console` marking and judging. Each episode starts at the rig's start pose
/// and parks the arm at its end; an episode is in the dataset once judged, so a killed collection
/// resumes at the first unjudged episode (`--resume`).
pub fn collect_on_rig(
    cfg: &RigCollectConfig,
    rig: &mut crate::rig::Rig,
    leader: &mut dyn HumanInput,
    console: &mut dyn DemoConsole,
    dir: &crate::rundir::RunDir,
    start: torl_policy::start::Start,
) -> Result<RigCollectSummary> {
    use anyhow::Context;
    use torl_policy::dataset::DatasetWriter;
    use torl_policy::start::Start;
    let mut writer = match start {
        Start::Fresh => {
            let w = DatasetWriter::create(dir.path(), cfg.episodes)?;
            dir.write_json("config.json", cfg)?;
            w
        }
        Start::Resume => DatasetWriter::resume(dir.path())?,
    };
    let mut held_steps = 0;
    for e in writer.manifest().episodes.len()..cfg.episodes {
        let robot = &mut rig.robot;
        robot.activate()?;
        robot
            .move_to_joints(&rig.arm.start_pose_rad)
            .context("cannot reach the start pose")?;
        eprintln!(
            "demonstration {e}: drive with the leader arm (`n` + Enter: next stage, `e` + Enter: end)"
        );
        let demo =
            record_demonstration(robot, leader, console, cfg.task, e as u64, cfg.time_limit_s);
        let parked = robot.deactivate();
        let mut demo = demo?;
        parked.context("cannot park the arm")?;
        // Judged with the arm parked.
        let verdict = console.verdict(&format!("demonstration {e}"))?;
        if let Some(last) = demo.rows.last_mut() {
            last.0 = verdict.label().to_owned();
        }
        held_steps += demo.held_steps;
        let steps = demo.rows.len();
        writer.push_labelled_episode(e as u64, verdict.label(), demo.rows)?;
        println!(
            "demonstration {e}: {} steps, {:?}, {}",
            steps,
            demo.stop,
            verdict.label()
        );
    }
    let m = writer.manifest();
    Ok(RigCollectSummary {
        episodes: m.episodes.len(),
        successes: m.episodes.iter().filter(|x| x.outcome == "success").count(),
        steps: m.episodes.iter().map(|x| x.steps).sum(),
        held_steps,
    })
}
