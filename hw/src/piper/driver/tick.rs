//! The control loop's decisions as a pure state machine: [`ControlState::tick`] maps (state, time,
//! received frames) to the commands of one tick, with no bus, thread or clock in sight.
//!
//! The safety rules (interrupt, stale feedback, arm error, command watchdog, limits) are rules
//! about time. Kept here, apart from the I/O shell in `control`, they are tested tick by tick at
//! exact times, and the shell that runs them on the rig's 200 Hz thread and the one that steps
//! them on a simulated clock cannot disagree about them.

use super::super::codec::{self, Command, CtrlMode, Frame, GripperCode, MitMode, MoveMode};
use super::config::PiperConfig;
use super::feedback::{ArmFeedback, STATUS_NORMAL, arm_status_name};
use super::master::MasterGuard;
use crate::types::ARM_DOF;
use std::collections::VecDeque;
use std::time::Duration;

/// Why the driver stopped the arm or refused to go on.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum PiperFault {
    /// The stop flag was raised (Ctrl-C or shutdown).
    #[error("interrupted: quick stop on request")]
    Interrupted,
    /// Joint feedback stopped arriving.
    #[error("stale feedback: no joint feedback for {age_s:.3} s (limit {limit_s:.3} s)")]
    StaleFeedback {
        /// Age of the newest joint feedback, s.
        age_s: f64,
        /// The limit, s.
        limit_s: f64,
    },
    /// The arm reported an error state.
    #[error("arm error state: {0}")]
    ArmError(String),
    /// The policy stopped sending goals.
    #[error("command watchdog: no new command for {age_s:.3} s (limit {limit_s:.3} s)")]
    Watchdog {
        /// Time since the last goal, s.
        age_s: f64,
        /// The limit, s.
        limit_s: f64,
    },
    /// The bus failed.
    #[error("CAN bus: {0}")]
    Bus(String),
    /// A command frame this driver did not send arrived: another master on the follower's bus.
    #[error(
        "another master on the follower's bus: command frame 0x{id:03X} [{data}] that torl did not \
         send ({cause}); quick stop. One master per bus: disconnect it, or put a leader arm on its \
         own interface (--leader-can)"
    )]
    ForeignMaster {
        /// Its identifier.
        id: u16,
        /// Its data bytes, hex.
        data: String,
        /// Who most likely sent it.
        cause: &'static str,
    },
}

impl PiperFault {
    /// The fault for a foreign command frame.
    pub fn foreign_master(f: &super::master::ForeignCommand) -> PiperFault {
        PiperFault::ForeignMaster {
            id: f.id,
            data: f
                .data
                .iter()
                .map(|b| format!("{b:02X}"))
                .collect::<Vec<_>>()
                .join(" "),
            cause: super::master::likely_cause(f.id),
        }
    }
}

/// The health check of one tick: the fault to stop on, if any. Pure, for tests.
pub(crate) fn health_fault(
    fb: &ArmFeedback,
    now: Duration,
    feedback_timeout_s: f64,
) -> Option<PiperFault> {
    let age_s = fb.joint_age_s(now);
    if age_s > feedback_timeout_s {
        return Some(PiperFault::StaleFeedback {
            age_s,
            limit_s: feedback_timeout_s,
        });
    }
    if fb.arm_status != STATUS_NORMAL {
        return Some(PiperFault::ArmError(arm_status_name(fb.arm_status)));
    }
    let comms: Vec<usize> = (0..ARM_DOF)
        .filter(|i| fb.comm_errors[*i])
        .map(|i| i + 1)
        .collect();
    if !comms.is_empty() {
        return Some(PiperFault::ArmError(format!(
            "communication error on joint(s) {comms:?}"
        )));
    }
    None
}

/// The command watchdog's verdict for a goal of age `age_s`. Pure, for tests.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum WatchdogState {
    /// A recent goal: follow it.
    Fresh,
    /// No new goal for a while: hold the last target.
    Hold,
    /// No new goal for too long: quick stop.
    Stop,
}

/// Classifies the age of the newest goal.
pub fn watchdog_state(age_s: f64, hold_s: f64, stop_s: f64) -> WatchdogState {
    if age_s >= stop_s {
        WatchdogState::Stop
    } else if age_s >= hold_s {
        WatchdogState::Hold
    } else {
        WatchdogState::Fresh
    }
}

/// The target of one tick: linear interpolation from `from` to `to` at fraction `s` ∈ [0, 1],
/// clamped to at most `max_step` from `previous` and into `limits`. Pure, for tests.
pub fn tick_target(
    from: &[f64; ARM_DOF],
    to: &[f64; ARM_DOF],
    s: f64,
    previous: &[f64; ARM_DOF],
    max_step: f64,
    limits: &[(f64, f64); ARM_DOF],
) -> [f64; ARM_DOF] {
    let s = s.clamp(0.0, 1.0);
    std::array::from_fn(|i| {
        let want = from[i] + (to[i] - from[i]) * s;
        let stepped = want.clamp(previous[i] - max_step, previous[i] + max_step);
        stepped.clamp(limits[i].0, limits[i].1)
    })
}

/// What the loop is doing.
#[derive(Debug, Clone, PartialEq)]
pub(crate) enum LoopMode {
    /// Reading feedback only; nothing is streamed (lifecycle Inactive).
    Listen,
    /// Streaming joint targets towards the goal.
    Stream,
    /// Quick-stopped because of a fault; nothing more is sent.
    Stopped(PiperFault),
}

/// The newest goal handed to the loop.
#[derive(Debug, Clone, PartialEq)]
pub(crate) struct Goal {
    /// Joint targets the interpolation starts from, rad.
    pub(crate) from_rad: [f64; ARM_DOF],
    /// Joint targets it ends on, rad.
    pub(crate) to_rad: [f64; ARM_DOF],
    /// Gripper opening target, m.
    pub(crate) gripper_m: f64,
    /// Gripper effort, N·m.
    pub(crate) effort_nm: f64,
    /// Clock time the interpolation from `from_rad` started.
    pub(crate) set_at: Duration,
    /// Clock time the watchdog was last fed (a new goal, or a running joint move).
    pub(crate) fed_at: Duration,
    /// Time the interpolation takes, s.
    pub(crate) blend_s: f64,
}

/// What one tick puts on the bus, in order.
#[derive(Debug, Clone, PartialEq, Default)]
pub(crate) struct TickOutput {
    /// Commands to send (or, in a dry run, to count).
    pub(crate) commands: Vec<Command>,
    /// After them, the quick stop: sent in every send mode, because stopping is always safe.
    pub(crate) quick_stop: bool,
}

/// Everything the loop decides from; the API side writes goals and one-shot commands into it.
#[derive(Debug, Clone)]
pub(crate) struct ControlState {
    /// The arm's latest feedback.
    pub(crate) fb: ArmFeedback,
    /// What the loop is doing.
    pub(crate) mode: LoopMode,
    /// The newest goal, if any.
    pub(crate) goal: Option<Goal>,
    /// The joint targets last streamed, rad.
    pub(crate) sent_rad: Option<[f64; ARM_DOF]>,
    /// One-shot commands to send at the next tick.
    pub(crate) outbox: VecDeque<Command>,
    /// Ticks on which the watchdog held the last target.
    pub(crate) holds: u64,
    /// Clock time of the first quick stop since the last activate.
    pub(crate) quick_stop_at: Option<Duration>,
    /// Who else commands the arm.
    pub(crate) master: MasterGuard,
}

impl Default for ControlState {
    fn default() -> Self {
        ControlState {
            fb: ArmFeedback::default(),
            mode: LoopMode::Listen,
            goal: None,
            sent_rad: None,
            outbox: VecDeque::new(),
            holds: 0,
            quick_stop_at: None,
            master: MasterGuard::default(),
        }
    }
}

impl ControlState {
    /// Folds one frame received at clock time `at` into the feedback.
    pub(crate) fn receive(&mut self, frame: &Frame, at: Duration) {
        self.master.received(frame, at);
        self.fb.apply(frame, at);
    }

    /// Enters the sticky `Stopped` mode at `now` (the caller sends the quick stop).
    pub(crate) fn stop(&mut self, why: PiperFault, now: Duration) {
        self.quick_stop_at.get_or_insert(now);
        self.mode = LoopMode::Stopped(why);
        self.goal = None;
    }

    /// One tick at clock time `now`: the queued one-shot commands, then the safety checks in the
    /// order of the module docs, then the streamed targets. `stop_requested` is the stop flag.
    pub(crate) fn tick(
        &mut self,
        now: Duration,
        stop_requested: bool,
        config: &PiperConfig,
    ) -> TickOutput {
        let mut out = TickOutput {
            commands: self.outbox.drain(..).collect(),
            quick_stop: false,
        };
        if stop_requested && !matches!(self.mode, LoopMode::Stopped(_)) {
            self.stop(PiperFault::Interrupted, now);
            out.quick_stop = true;
            return out;
        }
        // Another master while streaming: stop at once. While listening nothing is commanded;
        // `activate` refuses to start with the foreign frame on record.
        if self.mode == LoopMode::Stream
            && let Some(f) = self.master.take_unhandled()
        {
            self.stop(PiperFault::foreign_master(&f), now);
            out.quick_stop = true;
            return out;
        }
        if self.mode != LoopMode::Stream {
            return out;
        }
        if let Some(f) = health_fault(&self.fb, now, config.feedback_timeout_s) {
            self.stop(f, now);
            out.quick_stop = true;
            return out;
        }
        let Some(goal) = self.goal.clone() else {
            return out;
        };
        let age_s = now.saturating_sub(goal.fed_at).as_secs_f64();
        match watchdog_state(age_s, config.watchdog_hold_s, config.watchdog_stop_s) {
            WatchdogState::Stop => {
                let why = PiperFault::Watchdog {
                    age_s,
                    limit_s: config.watchdog_stop_s,
                };
                self.stop(why, now);
                out.quick_stop = true;
                return out;
            }
            WatchdogState::Hold => self.holds += 1,
            WatchdogState::Fresh => {}
        }
        let blended_s = now.saturating_sub(goal.set_at).as_secs_f64();
        let previous = self.sent_rad.unwrap_or(self.fb.q_rad);
        let target = tick_target(
            &goal.from_rad,
            &goal.to_rad,
            blended_s / goal.blend_s.max(1e-9),
            &previous,
            config.max_step_per_tick_rad(),
            &config.joint_limits_rad,
        );
        self.sent_rad = Some(target);
        let gripper_max = f64::from(codec::GRIPPER_STROKE_MAX_MICROMETRE) * codec::M_PER_MICROMETRE;
        out.commands.extend([
            Command::ModeCtrl {
                ctrl_mode: CtrlMode::CanCommand,
                move_mode: MoveMode::Joint,
                speed_percent: config.speed_percent,
                mit: MitMode::PositionVelocity,
            },
            Command::JointTargets { q_rad: target },
            Command::Gripper {
                stroke_m: goal.gripper_m.clamp(0.0, gripper_max),
                effort_nm: goal.effort_nm.min(config.gripper_effort_cap_nm),
                code: GripperCode::Enable,
                set_zero: false,
            },
        ]);
        out
    }
}

#[cfg(test)]
#[allow(clippy::unwrap_used, clippy::expect_used)]
mod tests {
    use super::*;
    use crate::piper::codec::{Feedback, encode_feedback};

    const MS: Duration = Duration::from_millis(1);

    fn fb_at(now: Duration) -> ArmFeedback {
        ArmFeedback {
            pair_stamps: [Some(now); 3],
            status_stamp: Some(now),
            ..ArmFeedback::default()
        }
    }

    /// A streaming state whose feedback says the arm is at `q`, at time 0, with a goal to `to`.
    fn streaming(q: [f64; ARM_DOF], to: [f64; ARM_DOF]) -> ControlState {
        let mut s = ControlState::default();
        for pair in 0..3u8 {
            let i = usize::from(pair) * 2;
            let f = encode_feedback(&Feedback::JointPair {
                pair,
                q_rad: [q[i], q[i + 1]],
            })
            .unwrap();
            s.receive(&f, Duration::ZERO);
        }
        s.mode = LoopMode::Stream;
        s.goal = Some(Goal {
            from_rad: q,
            to_rad: to,
            gripper_m: 0.05,
            effort_nm: 1.0,
            set_at: Duration::ZERO,
            fed_at: Duration::ZERO,
            blend_s: 0.05,
        });
        s
    }

    /// Feeds the joint feedback again at `at` (the arm is still where it was).
    fn refresh(s: &mut ControlState, at: Duration) {
        s.fb.pair_stamps = [Some(at); 3];
    }

    fn targets(out: &TickOutput) -> Option<[f64; ARM_DOF]> {
        out.commands.iter().find_map(|c| match c {
            Command::JointTargets { q_rad } => Some(*q_rad),
            _ => None,
        })
    }

    const READY: [f64; ARM_DOF] = [0.0, 1.0, -1.0, 0.0, 0.0, 0.0];

    #[test]
    fn health_flags_stale_feedback_error_state_and_comms() {
        let t0 = Duration::from_secs(1);
        let fb = fb_at(t0);
        assert_eq!(health_fault(&fb, t0, 0.05), None);
        assert_eq!(health_fault(&fb, t0 + 50 * MS, 0.05), None, "at the limit");
        assert!(matches!(
            health_fault(&fb, t0 + 51 * MS, 0.05),
            Some(PiperFault::StaleFeedback { .. })
        ));
        let mut err = fb_at(t0);
        err.arm_status = 0x07;
        let f = health_fault(&err, t0, 0.05).unwrap();
        assert!(f.to_string().contains("collision"), "{f}");
        let mut comms = fb_at(t0);
        comms.comm_errors[2] = true;
        assert!(
            health_fault(&comms, t0, 0.05)
                .unwrap()
                .to_string()
                .contains("[3]")
        );
        assert!(matches!(
            health_fault(&ArmFeedback::default(), t0, 0.05),
            Some(PiperFault::StaleFeedback { .. })
        ));
    }

    #[test]
    fn watchdog_holds_then_stops() {
        assert_eq!(watchdog_state(0.01, 0.1, 0.5), WatchdogState::Fresh);
        assert_eq!(watchdog_state(0.1, 0.1, 0.5), WatchdogState::Hold);
        assert_eq!(watchdog_state(0.49, 0.1, 0.5), WatchdogState::Hold);
        assert_eq!(watchdog_state(0.5, 0.1, 0.5), WatchdogState::Stop);
    }

    #[test]
    fn tick_target_interpolates_and_limits_each_tick() {
        let lim = super::super::config::PIPER_JOINT_LIMITS_RAD;
        let from = READY;
        let mut to = from;
        to[0] = 0.1;
        let half = tick_target(&from, &to, 0.5, &from, 1.0, &lim);
        assert!((half[0] - 0.05).abs() < 1e-12);
        let limited = tick_target(&from, &to, 1.0, &from, 0.015, &lim);
        assert!((limited[0] - 0.015).abs() < 1e-12);
        to[1] = 5.0;
        let clamped = tick_target(&from, &to, 1.0, &to, 10.0, &lim);
        assert_eq!(clamped[1], lim[1].1);
        assert_eq!(tick_target(&from, &to, -3.0, &from, 1.0, &lim), from);
    }

    #[test]
    fn a_tick_streams_mode_targets_and_gripper_after_the_outbox() {
        let config = PiperConfig::default();
        let mut to = READY;
        to[0] = 0.1;
        let mut s = streaming(READY, to);
        s.outbox.push_back(Command::FirmwareQuery);
        let out = s.tick(5 * MS, false, &config);
        assert!(!out.quick_stop);
        assert_eq!(out.commands.len(), 4);
        assert_eq!(out.commands[0], Command::FirmwareQuery);
        assert!(matches!(out.commands[1], Command::ModeCtrl { .. }));
        assert!(matches!(out.commands[3], Command::Gripper { .. }));
        // 5 ms into a 50 ms blend of 0.1 rad, within the 3 rad/s × 5 ms = 0.015 rad step.
        let q = targets(&out).unwrap();
        assert!((q[0] - 0.01).abs() < 1e-12, "{q:?}");
        assert!(s.outbox.is_empty());
    }

    #[test]
    fn each_tick_steps_at_most_the_joint_speed_limit() {
        let config = PiperConfig::default();
        let mut to = READY;
        to[0] = 1.0;
        let mut s = streaming(READY, to);
        let step = config.max_step_per_tick_rad();
        let mut previous = READY[0];
        for k in 1..=10u32 {
            let now = 5 * MS * k;
            refresh(&mut s, now);
            let q = targets(&s.tick(now, false, &config)).unwrap();
            assert!(
                q[0] - previous <= step + 1e-12,
                "tick {k}: {previous} → {}",
                q[0]
            );
            previous = q[0];
        }
        assert!((previous - 10.0 * step).abs() < 1e-9, "{previous}");
    }

    #[test]
    fn the_watchdog_holds_from_hold_s_and_stops_at_stop_s() {
        let config = PiperConfig::default();
        let mut s = streaming(READY, READY);
        let mut stopped_at = None;
        let mut first_hold = None;
        for k in 1..=200u32 {
            let now = 5 * MS * k;
            refresh(&mut s, now);
            let holds = s.holds;
            let out = s.tick(now, false, &config);
            if s.holds > holds && first_hold.is_none() {
                first_hold = Some(now);
            }
            if out.quick_stop {
                stopped_at = Some(now);
                break;
            }
        }
        assert_eq!(first_hold, Some(Duration::from_millis(100)));
        assert_eq!(stopped_at, Some(Duration::from_millis(500)));
        assert!(matches!(
            s.mode,
            LoopMode::Stopped(PiperFault::Watchdog { .. })
        ));
        assert_eq!(s.quick_stop_at, stopped_at);
        assert_eq!(s.goal, None);
        let after = s.tick(Duration::from_millis(505), false, &config);
        assert_eq!(after, TickOutput::default(), "a stopped loop sends nothing");
    }

    #[test]
    fn stale_feedback_stops_on_the_first_tick_past_the_timeout() {
        let config = PiperConfig::default();
        let mut s = streaming(READY, READY);
        assert!(
            !s.tick(50 * MS, false, &config).quick_stop,
            "50 ms is the limit"
        );
        let out = s.tick(55 * MS, false, &config);
        assert!(out.quick_stop);
        assert!(matches!(
            s.mode,
            LoopMode::Stopped(PiperFault::StaleFeedback { .. })
        ));
    }

    #[test]
    fn an_arm_error_stops_and_a_stop_request_stops_even_when_listening() {
        let config = PiperConfig::default();
        let mut s = streaming(READY, READY);
        s.fb.arm_status = 0x07;
        assert!(s.tick(5 * MS, false, &config).quick_stop);
        let mut listening = ControlState::default();
        let out = listening.tick(5 * MS, true, &config);
        assert!(out.quick_stop);
        assert_eq!(listening.mode, LoopMode::Stopped(PiperFault::Interrupted));
        assert!(
            !listening.tick(10 * MS, true, &config).quick_stop,
            "the stop is sent once"
        );
    }

    #[test]
    fn listening_sends_only_the_outbox() {
        let config = PiperConfig::default();
        let mut s = ControlState::default();
        s.outbox.push_back(Command::FirmwareQuery);
        let out = s.tick(5 * MS, false, &config);
        assert_eq!(out.commands, vec![Command::FirmwareQuery]);
        assert!(!out.quick_stop);
    }
}
