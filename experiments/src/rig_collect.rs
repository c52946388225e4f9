//! `torl collect --backend piper`: demonstrations recorded on the rig by leader-arm teleoperation,
//! into the same dataset format as the simulator's (`torl_policy::dataset`; `torl export lerobot`
//! writes it as LeRobot v3). The stage estimator and the reference need the rig's own
//! demonstrations: its pads, its servo, its objects.
//!
//! Every step is the demonstrator's: the follower mirrors the leader arm through the host's safety
//! layer (the one `Robot::write` path, so its limits hold), and a stale leader holds the arm. The
//! demonstrator marks stages on the console: each Enter alone moves to the next stage of the task's
//! list (`Subtask::phases` of each subtask in order, starting at the first), `e` + Enter ends the
//! episode, and after it a verdict (`s` / `f` + Enter) becomes the episode's outcome. Nothing here
//! judges success: the verdict is the demonstrator's.
//!
//! The episode is one run of the episode loop (`torl_hw::runner`) with a source that plans holds,
//! the demonstrator as the human of every step, and an end driven by the console's keys or the time
//! limit. The console is a trait, so tests script it.

use crate::adapt::rig::{Verdict, parse_verdict};
use anyhow::{Result, anyhow, bail};
use nalgebra::Isometry3;
use std::io::BufRead;
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::mpsc::RecvTimeoutError;
use std::sync::mpsc::{Receiver, channel};
use std::time::Duration;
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
    /// A demonstration is about to start: forget anything typed since the last verdict.
    fn begin(&mut self) {}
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
    stop: Option<Arc<AtomicBool>>,
}

/// What the console prints for a line it does not know.
const HINT: &str = "demonstration console: Enter marks the next stage, `e` + Enter ends the episode, `s` or `f` + Enter judges it";

impl TypedConsole {
    /// Starts the reader thread on `input`; it ends at EOF.
    pub fn spawn(input: impl BufRead + Send + 'static) -> Self {
        let (key_tx, keys) = channel();
        let (verdict_tx, verdicts) = channel();
        std::thread::spawn(move || {
            for line in input.lines() {
                let Ok(line) = line else { break };
                let sent = match line.trim().to_ascii_lowercase().as_str() {
                    "" | "next" => key_tx.send(DemoKey::NextStage).is_ok(),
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
        TypedConsole {
            keys,
            verdicts,
            stop: None,
        }
    }

    /// Gives up waiting for a verdict once `stop` is set (the driver's quick-stop flag, raised
    /// by Ctrl-C), so an interrupt at the prompt ends the collection.
    pub fn with_stop(mut self, stop: Arc<AtomicBool>) -> Self {
        self.stop = Some(stop);
        self
    }
}

impl DemoConsole for TypedConsole {
    fn begin(&mut self) {
        while self.keys.try_recv().is_ok() || self.verdicts.try_recv().is_ok() {}
    }

    fn key(&mut self) -> Option<DemoKey> {
        self.keys.try_recv().ok()
    }

    fn verdict(&mut self, what: &str) -> Result<Verdict> {
        eprintln!("{what}: success? type `s` or `f` + Enter");
        // Keys typed before the prompt belong to the episode that ended.
        while self.keys.try_recv().is_ok() {}
        loop {
            match self.verdicts.recv_timeout(Duration::from_millis(100)) {
                Ok(v) => return Ok(v),
                Err(RecvTimeoutError::Timeout) => {
                    if self.stop.as_ref().is_some_and(|s| s.load(Ordering::SeqCst)) {
                        bail!("interrupted at the verdict of {what} (the episode was not stored)");
                    }
                }
                Err(RecvTimeoutError::Disconnected) => bail!(
                    "no verdict for {what}: the console input closed (the episode was not stored)"
                ),
            }
        }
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
        let record = rig_step_record(self.episode, self.t0_s, stage.clone(), step, None);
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
    /// How close the leader must be before a demonstration starts.
    pub align: AlignConfig,
    /// The rig.
    pub rig: crate::rig::RigSetup,
}

/// How close the leader must come to the follower, parked at its start pose, before a
/// demonstration records: the follower would otherwise run toward wherever the leader was left (at
/// up to the take-over's step limits, 0.4 m/s at 20 Hz).
#[derive(Debug, Clone, PartialEq, serde::Serialize)]
pub struct AlignConfig {
    /// Largest TCP distance, m. Default 0.01.
    pub translation_m: f64,
    /// Largest TCP rotation, rad. Default 0.05.
    pub rotation_rad: f64,
    /// Largest gripper difference, m. Default 0.01.
    pub gripper_m: f64,
    /// Longest wait, s, before the collection stops with the reason. Default 120.
    pub timeout_s: f64,
}

impl Default for AlignConfig {
    fn default() -> Self {
        AlignConfig {
            translation_m: 0.01,
            rotation_rad: 0.05,
            gripper_m: 0.01,
            timeout_s: 120.0,
        }
    }
}

/// Holds the Active `robot` where it is until `leader` is within `align` of it; an error after
/// `align.timeout_s` (or once `stop` is set) says how far the leader still is.
pub fn wait_for_leader(
    robot: &mut dyn Robot,
    leader: &mut dyn HumanInput,
    align: &AlignConfig,
    stop: &AtomicBool,
) -> Result<()> {
    let period = robot.spec().control_period_s;
    let t0 = robot.now_s();
    let mut far = None;
    loop {
        let obs = robot.read()?;
        if let Some(a) = leader.human_action(&obs.ee_pose.to_isometry()) {
            let norm = |v: [f64; 3]| v.iter().map(|x| x * x).sum::<f64>().sqrt();
            let (dp, dr) = (norm(a.delta_position_m), norm(a.delta_rotation_rad));
            let dg = (a.gripper_m - obs.gripper_m).abs();
            if dp <= align.translation_m && dr <= align.rotation_rad && dg <= align.gripper_m {
                return Ok(());
            }
            far = Some((dp, dr, dg));
        }
        if stop.load(Ordering::SeqCst) {
            bail!("interrupted while waiting for the leader arm");
        }
        if robot.now_s() - t0 > align.timeout_s {
            let at = far.map_or("no fresh command from it".to_owned(), |(p, r, g)| {
                format!("still ≥ {p:.3} m, {r:.3} rad, gripper {g:.3} m away")
            });
            bail!(
                "the leader arm did not come within {} m, {} rad and {} m of the follower's start pose in {} s ({at}); hold the leader there before each demonstration",
                align.translation_m,
                align.rotation_rad,
                align.gripper_m,
                align.timeout_s
            );
        }
        robot.write(&Action::hold(obs.gripper_m))?;
        robot.advance(period)?;
    }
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
    let mut writer = crate::collect::dataset_writer(dir, start, cfg.episodes, cfg)?;
    let mut held_steps = 0;
    let stop = rig.robot.stop_flag();
    for e in writer.manifest().episodes.len()..cfg.episodes {
        // `activate` clears the quick-stop flag: an interrupt seen so far ends the collection.
        if stop.load(Ordering::SeqCst) {
            bail!("interrupted before demonstration {e}");
        }
        let robot = &mut rig.robot;
        robot.activate()?;
        eprintln!("demonstration {e}: bring the leader arm to the follower's start pose");
        let ready = robot
            .move_to_joints(&rig.arm.start_pose_rad)
            .context("cannot reach the start pose")
            .and_then(|()| wait_for_leader(robot, leader, &cfg.align, &stop))
            // A rehearsal's world starts each demonstration afresh (docs/piper.md §8).
            .and_then(|()| match &rig.world {
                Some(w) => w.reset(cfg.task, e as u64, None),
                None => Ok(()),
            });
        if let Err(err) = ready {
            return Err(match robot.deactivate() {
                Ok(()) => err,
                Err(p) => err.context(format!("and the arm could not be parked: {p}")),
            });
        }
        console.begin();
        eprintln!(
            "demonstration {e}: drive with the leader arm (Enter: next stage, `e` + Enter: end)"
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

#[cfg(test)]
#[allow(clippy::unwrap_used)]
mod tests {
    use super::*;

    /// Enter alone marks a stage and `e` ends; what was typed before a demonstration begins, or
    /// before its verdict is asked, does not carry into it.
    #[test]
    fn the_console_keeps_keys_and_verdicts_to_their_own_episode() {
        let input = std::io::Cursor::new(b"s\ne\n".to_vec());
        let mut c = TypedConsole::spawn(input);
        std::thread::sleep(Duration::from_millis(100));
        c.begin();
        assert_eq!(
            c.key(),
            None,
            "the stray `e` and `s` were typed before the episode"
        );
        let input = std::io::Cursor::new(b"\nnext\ne\nf\n".to_vec());
        let mut c = TypedConsole::spawn(input);
        std::thread::sleep(Duration::from_millis(100));
        assert_eq!(c.key(), Some(DemoKey::NextStage));
        assert_eq!(c.key(), Some(DemoKey::NextStage));
        assert_eq!(c.verdict("d").unwrap(), Verdict::Failure);
        assert_eq!(
            c.key(),
            None,
            "the `e` before the prompt went with the verdict"
        );
    }
}
