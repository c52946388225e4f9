//! The Piper driver's [`Robot`] calls and the joint-space moves they are built from: bring-up
//! (`configure`, `activate` with the enable handshake), the 20 Hz `read`/`write`/`advance`, and the
//! park before the final quick stop (`deactivate`, drop). Every wait goes through the driver's
//! clock, so on a simulated clock the loop runs its ticks inside these waits.

use super::super::codec::{Command, EmergencyStop, MotorSelect, MoveMode};
use super::config::SendMode;
use super::control::lock;
use super::feedback::{CTRL_MODE_CAN, CTRL_MODE_TEACH, STATUS_ESTOP, STATUS_NORMAL};
use super::tick::LoopMode;
use super::tick::PiperFault;
use super::{PiperRobot, arm_status_name, fault, parse_firmware};
use crate::robot::{Lifecycle, Robot, RobotError, RobotSpec, check_period, require};
use crate::safety::SafetyLimits;
use crate::types::{ARM_DOF, Action, Applied, Observation, Pose};
use std::sync::atomic::Ordering;
use std::time::Duration;

impl PiperRobot {
    /// Moves in joint space to `q_goal_rad` at the configured move speed and waits until the
    /// measured joints are there (needs Active). Used to park, and to bring the arm to a start pose.
    pub fn move_to_joints(&mut self, q_goal_rad: &[f64; ARM_DOF]) -> Result<(), RobotError> {
        require("move_to_joints", Lifecycle::Active, self.state)?;
        let limits = self.config.joint_limits_rad;
        if let Some(i) =
            (0..ARM_DOF).find(|i| !(limits[*i].0..=limits[*i].1).contains(&q_goal_rad[*i]))
        {
            return Err(RobotError::InvalidAction(format!(
                "joint goal q_rad[{i}] = {} is outside the joint limits {:?}",
                q_goal_rad[i], limits[i]
            )));
        }
        let start = self.clock.now();
        let gripper_m = lock(&self.shared)
            .state
            .goal
            .as_ref()
            .map_or(0.0, |g| g.gripper_m);
        let from = self.fresh_q()?;
        let dist = (0..ARM_DOF)
            .map(|i| (q_goal_rad[i] - from[i]).abs())
            .fold(0.0, f64::max);
        let blend_s = (dist / self.config.move_speed_rad_s).max(self.config.control_period_s);
        self.set_goal(from, *q_goal_rad, gripper_m, blend_s);
        if self.config.send_mode == SendMode::DryRun {
            // Nothing moves in a dry run: the move is only counted, and the commander plans from
            // where the arm would be.
            self.wait_s(self.config.control_period_s);
            self.commander.reset(q_goal_rad);
            return Ok(());
        }
        loop {
            self.wait_s(self.config.control_period_s);
            self.check_running()?;
            let q = self.fresh_q()?;
            let off = (0..ARM_DOF)
                .map(|i| (q[i] - q_goal_rad[i]).abs())
                .fold(0.0, f64::max);
            if off <= self.config.move_tolerance_rad {
                break;
            }
            let now = self.clock.now();
            if now.saturating_sub(start).as_secs_f64() > self.config.move_timeout_s {
                return Err(fault(format!(
                    "joint move did not arrive within {} s (still {off:.3} rad off)",
                    self.config.move_timeout_s
                )));
            }
            // Keep the watchdog fed while the move runs.
            if let Some(g) = lock(&self.shared).state.goal.as_mut() {
                g.fed_at = now;
            }
        }
        let q = self.fresh_q()?;
        self.commander.reset(&q);
        Ok(())
    }

    /// Sends the enable command until all six enable bits read back (at least twice, as the
    /// vendor's demos do), or fails after `enable_timeout_s`.
    fn enable_motors(&mut self) -> Result<(), RobotError> {
        let start = self.clock.now();
        let mut sends = 0u32;
        loop {
            let enabled = lock(&self.shared).state.fb.clone();
            if enabled.all_enabled() && sends >= 2 {
                return Ok(());
            }
            let waited_s = self.clock.now().saturating_sub(start).as_secs_f64();
            if waited_s > self.config.enable_timeout_s {
                return Err(fault(format!(
                    "motors did not enable within {} s (enable bits J1..J6: {:?})",
                    self.config.enable_timeout_s, enabled.enabled
                )));
            }
            self.queue(Command::MotorEnable {
                motor: MotorSelect::All,
                enable: true,
            });
            sends += 1;
            self.wait_s(self.config.enable_retry_s);
        }
    }
}

impl Robot for PiperRobot {
    fn spec(&self) -> &RobotSpec {
        &self.spec
    }

    fn lifecycle(&self) -> Lifecycle {
        self.state
    }

    /// Opens the loop, waits for complete feedback and reads the firmware; nothing moves.
    fn configure(&mut self) -> Result<(), RobotError> {
        require("configure", Lifecycle::Unconfigured, self.state)?;
        let Some(bus) = self.bus.take() else {
            return Err(fault("the bus was already used".into()));
        };
        let name = bus.name().to_owned();
        self.start_loop(bus);
        let complete = self.wait_for(self.config.connect_timeout_s, |s| {
            let fb = &s.state.fb;
            (fb.joint_stamp().is_some() && fb.status_stamp.is_some()).then_some(())
        });
        if complete.is_none() {
            let frames = lock(&self.shared).state.fb.frames;
            self.shutdown_loop();
            return Err(fault(format!(
                "no complete feedback from the arm on `{name}` within {} s ({frames} frames): check \
                 power, that the arm is a follower (0x470 role 0xFC) and its feedback IDs are 0x2Ax",
                self.config.connect_timeout_s
            )));
        }
        // A dry run sends nothing at all, not even the firmware query.
        if self.config.send_mode == SendMode::Live {
            self.queue(Command::FirmwareQuery);
            self.wait_s(self.config.firmware_timeout_s);
            let reply = lock(&self.shared).state.fb.firmware_bytes.clone();
            match parse_firmware(&reply) {
                Ok(v) => self.firmware = Some(v),
                Err(e) => {
                    self.shutdown_loop();
                    return Err(fault(format!("unrecognised firmware reply: {e}")));
                }
            }
        }
        let mode = lock(&self.shared).state.fb.ctrl_mode;
        if mode == CTRL_MODE_TEACH {
            self.shutdown_loop();
            return Err(fault(
                "the arm is in teach mode (0x2A1 B0 = 2) and ignores motion commands".into(),
            ));
        }
        self.epoch = self.clock.now();
        self.state = Lifecycle::Inactive;
        Ok(())
    }

    /// Resumes a parked, quick-stopped arm, enables the motors until all six enable bits read
    /// back, selects CAN command mode + MOVE J and starts streaming a hold of the current pose.
    fn activate(&mut self) -> Result<(), RobotError> {
        require("activate", Lifecycle::Inactive, self.state)?;
        // Never start streaming beside another master.
        if let Some(f) = lock(&self.shared).state.master.first() {
            return Err(fault(format!(
                "refusing to activate: {} (this driver stays refused; restart torl once the other \
                 master is gone)",
                PiperFault::foreign_master(&f)
            )));
        }
        self.stop.store(false, Ordering::SeqCst);
        let q = self.fresh_q()?;
        let (status, was_stopped) = {
            let s = lock(&self.shared);
            (
                s.state.fb.arm_status,
                matches!(s.state.mode, LoopMode::Stopped(_)),
            )
        };
        let parked = (0..ARM_DOF)
            .all(|i| (q[i] - self.config.park_pose_rad[i]).abs() <= self.config.move_tolerance_rad);
        if status == STATUS_ESTOP || was_stopped {
            if !parked {
                return Err(fault(format!(
                    "the arm is quick-stopped away from its park pose (q = {q:.3?} rad); resuming \
                     would cut motor power and drop it. Support the arm and lower it to the park \
                     pose first"
                )));
            }
            self.queue(Command::MotionCtrl1 {
                emergency: EmergencyStop::Resume,
            });
            self.wait_s(self.config.enable_retry_s);
        } else if status != STATUS_NORMAL {
            return Err(fault(format!(
                "the arm reports {}; clear it before activating",
                arm_status_name(status)
            )));
        }
        {
            let mut s = lock(&self.shared);
            s.state.mode = LoopMode::Listen;
            s.state.quick_stop_at = None;
            s.state.goal = None;
            s.state.sent_rad = None;
        }
        if self.config.send_mode == SendMode::Live {
            self.enable_motors()?;
        }
        let gripper = lock(&self.shared).state.fb.gripper_m;
        self.set_goal(q, q, gripper, self.config.control_period_s);
        lock(&self.shared).state.mode = LoopMode::Stream;
        if self.config.send_mode == SendMode::Live {
            let in_mode = self.wait_for(self.config.enable_timeout_s, |s| {
                let fb = &s.state.fb;
                (fb.ctrl_mode == CTRL_MODE_CAN && fb.mode_feed == MoveMode::Joint.code())
                    .then_some(())
            });
            if in_mode.is_none() {
                lock(&self.shared).state.mode = LoopMode::Listen;
                return Err(fault(
                    "the arm did not enter CAN command mode with MOVE J".into(),
                ));
            }
        }
        self.commander.reset(&q);
        self.next_deadline = None;
        // The gap since the last episode's control steps is no period of the loop.
        self.control_timing.break_sequence();
        self.state = Lifecycle::Active;
        Ok(())
    }

    fn read(&mut self) -> Result<Observation, RobotError> {
        crate::robot::require_configured(self.state)?;
        let (fb, age_s) = self.fresh_feedback()?;
        let t_s = self.now_s();
        let joint_stamp_s = (t_s - age_s).max(0.0);
        let tactile = self.tactile.as_mut().and_then(|t| t.latest(t_s));
        Ok(Observation {
            t_s,
            joint_stamp_s,
            q_rad: fb.q_rad,
            qd_rad_s: fb.qd_rad_s,
            gripper_m: fb.gripper_m,
            ee_pose: Pose::from_isometry(&self.commander.kinematics().fk(&fb.q_rad)),
            ee_target: Pose::from_isometry(self.commander.target()),
            tactile,
        })
    }

    /// Solves IK for the action and hands the loop the new goal; refuses on stale feedback or after
    /// a quick stop.
    fn write(&mut self, action: &Action) -> Result<Applied, RobotError> {
        require("write", Lifecycle::Active, self.state)?;
        self.check_running()?;
        self.fresh_q()?;
        let before = *self.commander.q_target();
        let mut applied = self.commander.apply(action)?;
        let limits = self.config.joint_limits_rad;
        let (clamped, events) = crate::safety::clamp_joints(
            applied.q_target_rad,
            &before,
            &limits,
            &SafetyLimits {
                joint_margin_rad: 0.0,
                max_joint_step_rad: self.config.max_joint_speed_rad_s
                    * self.config.control_period_s,
                ..self.commander.limits().clone()
            },
        );
        for e in events {
            if !applied.limits.contains(&e) {
                applied.limits.push(e);
            }
        }
        applied.q_target_rad = clamped;
        let from = lock(&self.shared).state.sent_rad.unwrap_or(before);
        self.set_goal(
            from,
            clamped,
            applied.gripper_target_m,
            self.config.control_period_s,
        );
        Ok(applied)
    }

    /// Waits until the next control deadline (a fixed schedule of `period_s` steps).
    fn advance(&mut self, period_s: f64) -> Result<(), RobotError> {
        check_period(period_s)?;
        crate::robot::require_configured(self.state)?;
        let period = Duration::from_secs_f64(period_s);
        let now = self.clock.now();
        // A step that ran past the next deadline as well re-phases the schedule (an overrun).
        let (deadline, overrun) = match self.next_deadline {
            Some(d) if d + period > now => (d, false),
            Some(_) => (now + period, true),
            None => (now + period, false),
        };
        let scheduled = self.next_deadline.unwrap_or(deadline);
        self.wait_until(deadline);
        let woke = self.clock.now();
        self.control_timing
            .record(woke, woke.saturating_sub(scheduled), overrun);
        self.next_deadline = Some(deadline + period);
        self.check_running()
    }

    /// Parks the arm on its rest pose, then quick-stops it; never disables it.
    fn deactivate(&mut self) -> Result<(), RobotError> {
        require("deactivate", Lifecycle::Active, self.state)?;
        let parked = match self.check_running() {
            Ok(()) => {
                let park = self.config.park_pose_rad;
                self.move_to_joints(&park)
            }
            Err(e) => Err(e),
        };
        {
            let mut s = lock(&self.shared);
            if !matches!(s.state.mode, LoopMode::Stopped(_)) {
                s.state.mode = LoopMode::Listen;
            }
            s.state.goal = None;
        }
        self.queue(Command::MotionCtrl1 {
            emergency: EmergencyStop::QuickStop,
        });
        // Give the loop one tick to send it.
        self.wait(self.config.tick() * 2);
        self.state = Lifecycle::Inactive;
        parked
    }

    fn now_s(&self) -> f64 {
        self.clock.now().saturating_sub(self.epoch).as_secs_f64()
    }
}

impl Drop for PiperRobot {
    fn drop(&mut self) {
        if self.runner.is_started() {
            if self.state == Lifecycle::Active {
                // Leaving without a deactivate: stop the arm where it is.
                self.stop.store(true, Ordering::SeqCst);
                self.wait(self.config.tick() * 3);
            }
            self.shutdown_loop();
        }
    }
}
