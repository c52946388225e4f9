//! The latch-box world behind an emulated rig: [`WorldFollower`] drives the world's arm with the
//! joint state another arm reports (the frame-level Piper emulator, on the rig path), steps the
//! physics up to the caller's clock, and hands out what the virtual pads sense and what the task
//! monitor judges. It is the physics half of a rig rehearsal (docs/piper.md §8): the objects and
//! fixtures respond to the emulated arm, the pads' frames go to the driver over the rig's own UDP
//! tactile input, and outcomes and stages come from the physical state, as in sim.
//!
//! A pure core: time is an argument, no thread, no socket. The shell that runs it in real time
//! beside the emulator lives with the rig runner.
//!
//! # What the coupling models, and what it does not
//! - The world's arm follows the reported joints (position and velocity) through the scene's
//!   stiff PD joint motors, the same ones [`crate::SimRobot`] drives, so it lags the emulated arm
//!   by a few milliseconds and yields a little to contact. The emulated arm never feels the
//!   objects: it is a perfect position servo, so a jam the real arm would stall on shows here as
//!   a contact force on the pads and the objects, not as a tracking error on the bus.
//! - The world's gripper target is the opening the caller gives (on the rig path, where the
//!   emulated jaw's servo has driven it), so a grasp squeezes with the world's gripper stiffness
//!   and force limit; the caller reads the world's blocked opening back
//!   ([`World::gripper_opening_m`]).
//! - Pad frames carry the sim's sensor model (rate, noise, drift, gain error, saturation: the
//!   scene's `[tactile.sensor]`); their stamps are on the caller's clock.

use crate::robot::SimError;
use crate::scene::SceneConfig;
use crate::task::{Outcome, Phase, Progress, Stage, Task, TaskMonitor};
use crate::world::{StartPoses, World};
use torl_hw::description::RobotDescription;
use torl_hw::types::{ARM_DOF, TactileFrame};

/// What the emulated arm reports at one instant.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ArmSample {
    /// Joint positions, rad.
    pub q_rad: [f64; ARM_DOF],
    /// Joint velocities, rad/s.
    pub qd_rad_s: [f64; ARM_DOF],
    /// Gripper opening, m.
    pub gripper_m: f64,
}

/// The motion of an arm whose position arrives in steps (the emulated Piper moves to each 200 Hz
/// command within a millisecond, so its position is a staircase and its per-millisecond speed a
/// train of spikes), smoothed over the last `window_s`: the mean position and the mean speed.
/// Joint motors driven with the staircase and the spikes shake a held object out of the grasp
/// and make the pads chatter on a handle; with the window they follow the arm's actual motion,
/// as a real arm's servo smooths between its commands, `window_s / 2` late.
#[derive(Debug, Clone)]
pub struct MotionWindow {
    window_s: f64,
    samples: std::collections::VecDeque<(f64, [f64; ARM_DOF])>,
}

impl MotionWindow {
    /// The means over `window_s` (s; 0: the latest position and the speed between the last two
    /// samples).
    pub fn new(window_s: f64) -> Self {
        MotionWindow {
            window_s,
            samples: Default::default(),
        }
    }

    /// Adds the position `q_rad` at time `t_s`; returns the mean of the positions kept (rad) and
    /// the mean speed since the oldest one (rad/s; zero until two samples span some time). Kept
    /// are the samples inside the window and the last one at or before its start; time going
    /// back starts over.
    pub fn push(&mut self, t_s: f64, q_rad: [f64; ARM_DOF]) -> ([f64; ARM_DOF], [f64; ARM_DOF]) {
        if self.samples.back().is_some_and(|(t, _)| *t > t_s) {
            self.samples.clear();
        }
        self.samples.push_back((t_s, q_rad));
        while self.samples.len() > 2 && self.samples[1].0 <= t_s - self.window_s {
            self.samples.pop_front();
        }
        let (t0, q0) = self.samples[0];
        let dt = t_s - t0;
        let n = self.samples.len() as f64;
        let (mut q, mut qd) = ([0.0; ARM_DOF], [0.0; ARM_DOF]);
        for j in 0..ARM_DOF {
            q[j] = self.samples.iter().map(|(_, s)| s[j]).sum::<f64>() / n;
            if dt > 0.0 {
                qd[j] = (q_rad[j] - q0[j]) / dt;
            }
        }
        if self.window_s == 0.0 {
            q = q_rad;
        }
        (q, qd)
    }
}

/// The world following an emulated arm through one episode at a time; see the module docs.
pub struct WorldFollower {
    scene: SceneConfig,
    description: RobotDescription,
    task: Task,
    world: World,
    monitor: TaskMonitor,
    /// Caller time of world time zero, s.
    origin_s: f64,
    /// World time of the next task-monitor check, s.
    next_check_s: f64,
    /// The stage at the last check.
    stage: Stage,
    /// The monitor's first decision this episode.
    decided: Option<Outcome>,
    /// The verdict once [`WorldFollower::judge`] was called; the monitor then stops.
    judged: Option<Outcome>,
    /// Stamp (world time) of the last tactile frame handed out.
    last_frame_s: Option<f64>,
    /// A human is dealing with a failure they may still undo: such a failure is not final yet.
    human_engaged: bool,
}

impl WorldFollower {
    /// The world of `scene` for a `task` episode with the objects at `starts`, its arm where
    /// `arm` is; caller time `now_s` becomes the world's time zero.
    pub fn new(
        scene: &SceneConfig,
        task: Task,
        starts: StartPoses,
        arm: &ArmSample,
        now_s: f64,
    ) -> Result<Self, SimError> {
        let description = RobotDescription::from_urdf_file(&scene.urdf_path())?;
        let world = World::new(scene, &description, &arm.q_rad, starts)?;
        let monitor = TaskMonitor::new(task);
        let mut f = WorldFollower {
            scene: scene.clone(),
            description,
            task,
            stage: first_stage(&monitor),
            world,
            monitor,
            origin_s: now_s,
            next_check_s: 0.0,
            decided: None,
            judged: None,
            last_frame_s: None,
            human_engaged: false,
        };
        f.drive(arm);
        Ok(f)
    }

    /// Rebuilds the world for a new `task` episode (objects at `starts`, the arm where `arm` is),
    /// its time zero at caller time `now_s`.
    pub fn reset(
        &mut self,
        task: Task,
        starts: StartPoses,
        arm: &ArmSample,
        now_s: f64,
    ) -> Result<(), SimError> {
        self.world = World::new(&self.scene, &self.description, &arm.q_rad, starts)?;
        self.task = task;
        self.monitor = TaskMonitor::new(task);
        self.stage = first_stage(&self.monitor);
        self.origin_s = now_s;
        self.next_check_s = 0.0;
        self.decided = None;
        self.judged = None;
        self.last_frame_s = None;
        self.human_engaged = false;
        self.drive(arm);
        Ok(())
    }

    fn drive(&mut self, arm: &ArmSample) {
        self.world.set_arm_targets(&arm.q_rad, &arm.qd_rad_s);
        self.world.set_gripper_target(arm.gripper_m);
    }

    /// Steps the world, its arm driven by `arm`, until its clock reaches caller time `now_s`;
    /// the task monitor checks the state every control period. Returns the physics steps taken
    /// (0 when the world is already there).
    pub fn follow(&mut self, now_s: f64, arm: &ArmSample) -> usize {
        self.drive(arm);
        let dt = self.scene.physics.dt_s;
        let until = now_s - self.origin_s;
        let mut steps = 0;
        while self.world.time_s() + dt <= until + 1e-12 {
            self.world.step();
            steps += 1;
            if self.world.time_s() + 1e-12 >= self.next_check_s {
                self.next_check_s += crate::robot::CONTROL_PERIOD_S;
                self.check();
            }
        }
        steps
    }

    fn check(&mut self) {
        if self.judged.is_some() || self.decided.is_some() {
            return;
        }
        match self.monitor.update(&self.world.state(), self.world.scene()) {
            Progress::Running(stage) => self.stage = stage,
            // As in the simulator's episode end: while a human deals with a failure they may
            // still undo, it is not the outcome.
            Progress::Done(o)
                if self.human_engaged && o != Outcome::Success && !o.is_irreversible() => {}
            Progress::Done(o) => self.decided = Some(o),
        }
    }

    /// Whether a human is dealing with a failure they may still undo (the run's operator says);
    /// such a failure does not end the judging meanwhile.
    pub fn set_human_engaged(&mut self, engaged: bool) {
        self.human_engaged = engaged;
    }

    /// The pads' newest sample, once per sample, stamped on the caller's clock (`None` when no
    /// new one was taken since the last call).
    pub fn take_frame(&mut self) -> Option<TactileFrame> {
        let mut frame = self.world.tactile_frame()?;
        if self.last_frame_s == Some(frame.stamp_s) {
            return None;
        }
        self.last_frame_s = Some(frame.stamp_s);
        frame.stamp_s += self.origin_s;
        Some(frame)
    }

    /// The world's time on the caller's clock, s.
    pub fn now_s(&self) -> f64 {
        self.origin_s + self.world.time_s()
    }

    /// The world (its true state, for the operator and for diagnostics).
    pub fn world(&self) -> &World {
        &self.world
    }

    /// The task of this episode.
    pub fn task(&self) -> Task {
        self.task
    }

    /// The ground-truth stage at the last check (the last running stage once the monitor has
    /// decided).
    pub fn stage(&self) -> Stage {
        self.stage
    }

    /// The monitor's decision so far: the first outcome it reached (`None`: still running).
    pub fn decided(&self) -> Option<Outcome> {
        self.judged.or(self.decided)
    }

    /// Ends the episode's judging now: the monitor's first outcome if it reached one, else what the
    /// physical state decides, as at the sim's time limit. Later calls return the same verdict
    /// (what the arm does afterwards, parking, changes nothing).
    pub fn judge(&mut self) -> Outcome {
        if let Some(o) = self.judged {
            return o;
        }
        let o = self.decided.unwrap_or_else(|| {
            self.monitor
                .final_outcome(&self.world.state(), self.world.scene())
        });
        self.judged = Some(o);
        o
    }
}

fn first_stage(monitor: &TaskMonitor) -> Stage {
    Stage {
        subtask: monitor.subtask(),
        phase: Phase::Approach,
    }
}

#[cfg(test)]
#[allow(clippy::unwrap_used)]
mod tests {
    use super::*;
    use crate::scene::default_scene_path;

    fn still(scene: &SceneConfig) -> ArmSample {
        ArmSample {
            q_rad: scene.arm.q_initial_rad,
            qd_rad_s: [0.0; ARM_DOF],
            gripper_m: scene.gripper.initial_opening_m,
        }
    }

    #[test]
    fn the_motion_window_smooths_a_staircase_into_a_ramp() {
        // The window's start falls between samples, so it always spans the 5 ms back to the
        // sample at or before it.
        let mut w = MotionWindow::new(0.0045);
        let mut q = [0.0; ARM_DOF];
        assert_eq!(w.push(0.0, q), (q, [0.0; ARM_DOF]), "one sample: no speed");
        // 1 mrad steps every 5 ms, sampled every millisecond: 0.2 rad/s on average, spikes of
        // 1 rad/s in the millisecond of each step.
        let (mut speeds, mut means) = (Vec::new(), Vec::new());
        for k in 1..=40 {
            if k % 5 == 0 {
                q[0] += 1e-3;
            }
            let (mean, qd) = w.push(k as f64 * 1e-3, q);
            means.push(mean[0]);
            speeds.push(qd[0]);
        }
        for v in &speeds[10..] {
            assert!((v - 0.2).abs() < 1e-6, "{speeds:?}");
        }
        // The mean of the six positions kept climbs by a sixth or a third of a step at a time,
        // never by the whole step.
        for m in means[10..].windows(2) {
            assert!((0.0..=0.34e-3).contains(&(m[1] - m[0])), "{means:?}");
        }
        // Time going back (a new episode's clock) starts over.
        assert_eq!(w.push(0.0, q), (q, [0.0; ARM_DOF]));
    }

    #[test]
    fn the_world_steps_to_the_callers_clock_and_hands_out_each_pad_sample_once() {
        let scene = SceneConfig::load(&default_scene_path(), None).unwrap();
        let arm = still(&scene);
        let mut f =
            WorldFollower::new(&scene, Task::Latch, StartPoses::nominal(&scene), &arm, 10.0)
                .unwrap();
        assert_eq!(f.follow(10.0, &arm), 0, "already there");
        assert_eq!(f.follow(10.1, &arm), 100, "1 ms steps");
        assert!((f.now_s() - 10.1).abs() < 1e-9);
        let frame = f.take_frame().expect("the pads sample at 200 Hz");
        assert!(frame.stamp_s > 10.09 && frame.stamp_s <= 10.1 + 1e-9);
        assert_eq!(frame.taxels_n.len(), 96);
        assert!(f.take_frame().is_none(), "each sample once");
        f.follow(10.11, &arm);
        assert!(f.take_frame().is_some());
        // Nothing happens to a latch nobody touches: still approaching, nothing decided.
        assert_eq!(f.stage().phase, Phase::Approach);
        assert_eq!(f.decided(), None);
        let v = f.judge();
        assert_eq!(v, Outcome::LatchMissed);
        f.follow(11.0, &arm);
        assert_eq!(f.judge(), v, "the verdict stays");
        f.reset(Task::Cup, StartPoses::nominal(&scene), &arm, 20.0)
            .unwrap();
        assert_eq!(f.decided(), None);
        assert!((f.now_s() - 20.0).abs() < 1e-9);
    }
}
