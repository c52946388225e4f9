//! Human take-over on the rig: who is in control, and the human's action from a Piper leader arm.
//!
//! The paper's human interventions let an operator take over from the policy and hand back at any
//! step; every executed step is labelled [`ControlSource::Policy`] or [`ControlSource::Human`]. On
//! the rig:
//!
//! - a [`TakeoverSwitch`] (shared flag) says who is in control; [`KeyboardSwitch`] flips it from
//!   typed lines (`t` take over, `h` hand back, Enter toggles; [`switch_command`] is the pure rule);
//! - the human's motion comes from a second Piper in leader (teach-input) role, which transmits its
//!   joint targets (0x155–0x157) and gripper (0x159) on its own CAN bus. [`LeaderArm`] listens to
//!   that bus through the pure [`LeaderDecoder`];
//! - [`leader_action`] turns the leader's pose into the same 7-D [`Action`] the policy emits (a
//!   step-limited move of the follower's commanded TCP toward the leader's TCP), so the human's
//!   steps go through the same commander and safety limits as the policy's.
//!
//! [`LeaderTakeover`] puts these together behind [`HumanInput`].
//!
//! # When the human holds the switch but the leader is silent
//!
//! [`HumanInput::human_action`] returns `None` both when the policy is in control and when the
//! human is in control without a fresh leader command (counted in
//! [`LeaderTakeover::stale_leader_polls`]). The caller tells the two apart with
//! [`HumanInput::human_in_control`] and, in the second case, **holds position**
//! ([`Action::hold`] at the current gripper opening) and labels the step `human`: the policy never
//! moves the arm while the human holds the switch.

use crate::kinematics::ArmKinematics;
use crate::piper::bus::CanBus;
use crate::piper::codec::{
    CommandFrame, Frame, GRIPPER_STROKE_MAX_MICROMETRE, M_PER_MICROMETRE, decode_command,
};
use crate::safety::clamp_norm;
use crate::types::{ARM_DOF, Action, ControlSource};
use nalgebra::Isometry3;
use serde::{Deserialize, Serialize};
use std::io::BufRead;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{Arc, Mutex, PoisonError};
use std::thread::JoinHandle;
use std::time::{Duration, Instant};
use thiserror::Error;

/// Largest gripper opening a human action asks for, m (the Piper's 70 mm stroke).
pub const GRIPPER_MAX_M: f64 = GRIPPER_STROKE_MAX_MICROMETRE as f64 * M_PER_MICROMETRE;

/// How long the leader thread blocks in one `recv`; bounds how long dropping [`LeaderArm`] takes.
const LEADER_RECV_POLL: Duration = Duration::from_millis(20);

// ---------------------------------------------------------------------------------------------
// Switch
// ---------------------------------------------------------------------------------------------

/// Who is in control, shared between the keyboard thread and the control loop (clones share it).
/// Starts with the policy in control.
#[derive(Debug, Clone, Default)]
pub struct TakeoverSwitch {
    human: Arc<AtomicBool>,
}

impl TakeoverSwitch {
    /// A switch with the policy in control.
    pub fn new() -> Self {
        Self::default()
    }

    /// True while the human is in control.
    pub fn is_human(&self) -> bool {
        self.human.load(Ordering::SeqCst)
    }

    /// Gives control to the human (`true`) or the policy (`false`).
    pub fn set_human(&self, human: bool) {
        self.human.store(human, Ordering::SeqCst);
    }

    /// Flips who is in control; returns the new state (true = human).
    pub fn toggle(&self) -> bool {
        !self.human.fetch_xor(true, Ordering::SeqCst)
    }

    /// Applies a command; returns the new state (true = human).
    pub fn apply(&self, command: SwitchCommand) -> bool {
        match command {
            SwitchCommand::TakeOver => {
                self.set_human(true);
                true
            }
            SwitchCommand::HandBack => {
                self.set_human(false);
                false
            }
            SwitchCommand::Toggle => self.toggle(),
        }
    }

    /// The current label for an executed step.
    pub fn source(&self) -> ControlSource {
        if self.is_human() {
            ControlSource::Human
        } else {
            ControlSource::Policy
        }
    }
}

/// What one typed line asks the switch to do.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum SwitchCommand {
    /// `t`: the human takes over.
    TakeOver,
    /// `h`: hand back to the policy.
    HandBack,
    /// An empty line (just Enter): flip.
    Toggle,
}

/// The keyboard rule: after trimming whitespace (so `\r\n` and stray spaces do not matter), `t`
/// takes over, `h` hands back (either case), an empty line toggles; anything else is `None`.
pub fn switch_command(line: &str) -> Option<SwitchCommand> {
    let line = line.trim();
    if line.is_empty() {
        Some(SwitchCommand::Toggle)
    } else if line.eq_ignore_ascii_case("t") {
        Some(SwitchCommand::TakeOver)
    } else if line.eq_ignore_ascii_case("h") {
        Some(SwitchCommand::HandBack)
    } else {
        None
    }
}

/// The hint printed (stderr) for a line that is not a switch command.
pub const KEYBOARD_HINT: &str = "take-over switch: type `t` + Enter to take over, `h` + Enter to hand back, Enter alone toggles";

/// Drives a [`TakeoverSwitch`] from typed lines.
#[derive(Debug)]
pub struct KeyboardSwitch;

impl KeyboardSwitch {
    /// Starts a thread that reads `input` line by line and applies [`switch_command`] to `switch`;
    /// other lines print [`KEYBOARD_HINT`] on stderr and are ignored. The thread ends at EOF or on
    /// a read error (reported on stderr). Lines that are not UTF-8 are read lossily.
    ///
    /// # Panics
    ///
    /// Only if the OS cannot create a thread (as [`std::thread::spawn`]).
    pub fn spawn(
        switch: TakeoverSwitch,
        mut input: impl BufRead + Send + 'static,
    ) -> JoinHandle<()> {
        std::thread::spawn(move || {
            let mut buf = Vec::new();
            loop {
                buf.clear();
                match input.read_until(b'\n', &mut buf) {
                    Ok(0) => break,
                    Ok(_) => match switch_command(&String::from_utf8_lossy(&buf)) {
                        Some(command) => {
                            switch.apply(command);
                        }
                        None => eprintln!("{KEYBOARD_HINT}"),
                    },
                    Err(e) if e.kind() == std::io::ErrorKind::Interrupted => {}
                    Err(e) => {
                        eprintln!("take-over switch: cannot read input ({e}); switch keyboard off");
                        break;
                    }
                }
            }
        })
    }
}

// ---------------------------------------------------------------------------------------------
// Leader arm
// ---------------------------------------------------------------------------------------------

/// The leader arm's latest complete command.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct LeaderSample {
    /// Joint targets J1..J6, rad.
    pub q_rad: [f64; ARM_DOF],
    /// Gripper opening (stroke), m, as sent (not clamped).
    pub gripper_m: f64,
}

/// The pure state machine behind [`LeaderArm`]: keeps the newest value of each joint pair and of the
/// gripper from the leader's command frames.
#[derive(Debug, Clone, Default)]
pub struct LeaderDecoder {
    pairs: [Option<[f64; 2]>; 3],
    gripper_m: Option<f64>,
}

impl LeaderDecoder {
    /// A decoder that has seen nothing.
    pub fn new() -> Self {
        Self::default()
    }

    /// Takes one frame. Returns true when it was a joint-pair (0x155–0x157) or gripper (0x159)
    /// command and was stored — even if the values equal the previous ones, since a leader held still
    /// repeats itself and each repetition refreshes the sample; false for any other frame (ignored).
    pub fn push(&mut self, frame: &Frame) -> bool {
        match decode_command(frame) {
            Some(CommandFrame::JointPair { pair, q_rad }) => {
                match self.pairs.get_mut(usize::from(pair)) {
                    Some(slot) => {
                        *slot = Some(q_rad);
                        true
                    }
                    None => false,
                }
            }
            Some(CommandFrame::Gripper { stroke_m, .. }) => {
                self.gripper_m = Some(stroke_m);
                true
            }
            _ => false,
        }
    }

    /// The latest command once all three joint pairs and the gripper have been seen at least once.
    /// (A leader that never sends 0x159 never becomes complete: the follower's gripper must not be
    /// guessed.)
    pub fn sample(&self) -> Option<LeaderSample> {
        let [Some(a), Some(b), Some(c)] = self.pairs else {
            return None;
        };
        Some(LeaderSample {
            q_rad: [a[0], a[1], b[0], b[1], c[0], c[1]],
            gripper_m: self.gripper_m?,
        })
    }
}

type LeaderSlot = Arc<Mutex<Option<(LeaderSample, Instant)>>>;

/// Listens to a leader arm's CAN bus on a thread and keeps its latest complete command.
///
/// The thread wraps a [`LeaderDecoder`]; every accepted frame that leaves the decoder complete
/// stores the sample with the [`Instant`] of that frame. (Freshness is that of the newest accepted
/// frame; the Piper leader sends all four IDs together every cycle.) A bus error ends the thread
/// ([`fault`](Self::fault) says why) and the sample then goes stale. Dropping the `LeaderArm` stops
/// and joins the thread (within about 20 ms).
#[derive(Debug)]
pub struct LeaderArm {
    slot: LeaderSlot,
    fault: Arc<Mutex<Option<String>>>,
    stop: Arc<AtomicBool>,
    thread: Option<JoinHandle<()>>,
}

impl LeaderArm {
    /// Starts listening on `bus` (the leader's own CAN interface).
    ///
    /// # Panics
    ///
    /// Only if the OS cannot create a thread (as [`std::thread::spawn`]).
    pub fn spawn(mut bus: impl CanBus + 'static) -> LeaderArm {
        let slot: LeaderSlot = Arc::default();
        let fault: Arc<Mutex<Option<String>>> = Arc::default();
        let stop = Arc::new(AtomicBool::new(false));
        let thread = {
            let (slot, fault, stop) = (slot.clone(), fault.clone(), stop.clone());
            std::thread::spawn(move || {
                let mut decoder = LeaderDecoder::new();
                while !stop.load(Ordering::Relaxed) {
                    match bus.recv(LEADER_RECV_POLL) {
                        Ok(Some(frame)) => {
                            if decoder.push(&frame)
                                && let Some(sample) = decoder.sample()
                            {
                                *slot.lock().unwrap_or_else(PoisonError::into_inner) =
                                    Some((sample, Instant::now()));
                            }
                        }
                        Ok(None) => {}
                        Err(e) => {
                            *fault.lock().unwrap_or_else(PoisonError::into_inner) =
                                Some(format!("leader arm bus `{}`: {e}", bus.name()));
                            break;
                        }
                    }
                }
            })
        };
        LeaderArm {
            slot,
            fault,
            stop,
            thread: Some(thread),
        }
    }

    /// The latest complete command if it arrived within `max_age`; `None` until complete or when
    /// older.
    pub fn latest(&self, max_age: Duration) -> Option<LeaderSample> {
        let slot = self.slot.lock().unwrap_or_else(PoisonError::into_inner);
        let (sample, at) = slot.as_ref()?;
        (at.elapsed() <= max_age).then_some(*sample)
    }

    /// Why the listening thread stopped, if a bus error stopped it.
    pub fn fault(&self) -> Option<String> {
        self.fault
            .lock()
            .unwrap_or_else(PoisonError::into_inner)
            .clone()
    }
}

impl Drop for LeaderArm {
    fn drop(&mut self) {
        self.stop.store(true, Ordering::Relaxed);
        if let Some(thread) = self.thread.take() {
            // The thread does not panic; a join error would carry nothing to act on at drop.
            let _ = thread.join();
        }
    }
}

/// The 7-D action that moves the follower's commanded TCP toward the leader's TCP
/// (`kinematics.fk(&leader.q_rad)`), base frame:
///
/// - Δposition = leader position − commanded position, shortened to at most `max_translation_m` (m);
/// - Δrotation = axis-angle of (leader rotation × commanded rotation⁻¹), i.e. applied on the left,
///   shortened to at most `max_rotation_rad` (rad);
/// - gripper = the leader's stroke clamped to `[0, GRIPPER_MAX_M]` (0.07 m).
///
/// The limits must be finite and ≥ 0 ([`LeaderTakeover::new`] checks its config).
pub fn leader_action(
    kinematics: &ArmKinematics,
    leader: &LeaderSample,
    commanded_tcp: &Isometry3<f64>,
    max_translation_m: f64,
    max_rotation_rad: f64,
) -> Action {
    let target = kinematics.fk(&leader.q_rad);
    let dp = target.translation.vector - commanded_tcp.translation.vector;
    let dr = (target.rotation * commanded_tcp.rotation.inverse()).scaled_axis();
    let (dp, _) = clamp_norm(dp, max_translation_m);
    let (dr, _) = clamp_norm(dr, max_rotation_rad);
    Action {
        delta_position_m: [dp.x, dp.y, dp.z],
        delta_rotation_rad: [dr.x, dr.y, dr.z],
        gripper_m: leader.gripper_m.clamp(0.0, GRIPPER_MAX_M),
    }
}

// ---------------------------------------------------------------------------------------------
// Human input
// ---------------------------------------------------------------------------------------------

/// A human operator as the control loop sees it.
pub trait HumanInput: Send {
    /// The human's action for this step: `Some` when the human is in control and has a fresh
    /// command; `None` otherwise (see the module docs for what the caller does then).
    fn human_action(&mut self, commanded_tcp: &Isometry3<f64>) -> Option<Action>;

    /// True while the human holds control (whether or not a fresh command is available).
    fn human_in_control(&self) -> bool;

    /// Who controls the next step: the policy, the human with an action, or the human holding
    /// position (in control, but without a fresh command; the policy never moves meanwhile).
    fn poll(&mut self, commanded_tcp: &Isometry3<f64>) -> HumanControl {
        match self.human_action(commanded_tcp) {
            Some(a) => HumanControl::Human(a),
            None if self.human_in_control() => HumanControl::HumanHold,
            None => HumanControl::Policy,
        }
    }
}

/// Who controls the next control step (see [`HumanInput::poll`]).
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum HumanControl {
    /// The policy acts.
    Policy,
    /// The human acts with this action.
    Human(Action),
    /// The human holds the switch but has no fresh command: hold position.
    HumanHold,
}

/// Settings of [`LeaderTakeover`].
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct LeaderTakeoverConfig {
    /// Leader commands older than this are stale, s. Default 0.1.
    pub max_age_s: f64,
    /// Largest TCP translation per step toward the leader, m. Default 0.02.
    pub max_translation_step_m: f64,
    /// Largest TCP rotation per step toward the leader, rad. Default 0.2.
    pub max_rotation_step_rad: f64,
}

impl Default for LeaderTakeoverConfig {
    fn default() -> Self {
        LeaderTakeoverConfig {
            max_age_s: 0.1,
            max_translation_step_m: 0.02,
            max_rotation_step_rad: 0.2,
        }
    }
}

impl LeaderTakeoverConfig {
    fn validate(&self) -> Result<(), TakeoverError> {
        let fields = [
            ("max_age_s", self.max_age_s),
            ("max_translation_step_m", self.max_translation_step_m),
            ("max_rotation_step_rad", self.max_rotation_step_rad),
        ];
        match fields.iter().find(|(_, v)| !(v.is_finite() && *v > 0.0)) {
            Some(&(field, value)) => Err(TakeoverError::InvalidConfig { field, value }),
            None => Ok(()),
        }
    }
}

/// Why a [`LeaderTakeover`] could not be built.
#[derive(Debug, Clone, PartialEq, Error)]
pub enum TakeoverError {
    /// A configuration value is out of range.
    #[error("leader take-over config {field} = {value} must be finite and > 0")]
    InvalidConfig {
        /// The field name.
        field: &'static str,
        /// Its value.
        value: f64,
    },
}

/// Keyboard switch + leader arm: the rig's [`HumanInput`].
#[derive(Debug)]
pub struct LeaderTakeover {
    switch: TakeoverSwitch,
    leader: LeaderArm,
    kinematics: ArmKinematics,
    config: LeaderTakeoverConfig,
    max_age: Duration,
    stale_leader_polls: u64,
}

impl LeaderTakeover {
    /// Combines a switch, a listening leader arm and the follower's kinematics (the leader is the same
    /// arm model); errors for a config value that is not finite and > 0.
    pub fn new(
        switch: TakeoverSwitch,
        leader: LeaderArm,
        kinematics: ArmKinematics,
        config: LeaderTakeoverConfig,
    ) -> Result<Self, TakeoverError> {
        config.validate()?;
        let max_age = Duration::try_from_secs_f64(config.max_age_s).map_err(|_| {
            TakeoverError::InvalidConfig {
                field: "max_age_s",
                value: config.max_age_s,
            }
        })?;
        Ok(LeaderTakeover {
            switch,
            leader,
            kinematics,
            config,
            max_age,
            stale_leader_polls: 0,
        })
    }

    /// The switch (clone it to hand to a [`KeyboardSwitch`] or to read the step label).
    pub fn switch(&self) -> &TakeoverSwitch {
        &self.switch
    }

    /// The leader arm listener.
    pub fn leader(&self) -> &LeaderArm {
        &self.leader
    }

    /// The configuration.
    pub fn config(&self) -> &LeaderTakeoverConfig {
        &self.config
    }

    /// Polls made while the human was in control but the leader had no fresh complete command.
    pub fn stale_leader_polls(&self) -> u64 {
        self.stale_leader_polls
    }
}

impl HumanInput for LeaderTakeover {
    fn human_action(&mut self, commanded_tcp: &Isometry3<f64>) -> Option<Action> {
        if !self.switch.is_human() {
            return None;
        }
        let Some(sample) = self.leader.latest(self.max_age) else {
            self.stale_leader_polls += 1;
            return None;
        };
        Some(leader_action(
            &self.kinematics,
            &sample,
            commanded_tcp,
            self.config.max_translation_step_m,
            self.config.max_rotation_step_rad,
        ))
    }

    fn human_in_control(&self) -> bool {
        self.switch.is_human()
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::description::{RobotDescription, piper_urdf_path};
    use crate::piper::bus::InProcessBus;
    use crate::piper::codec::{Command, GripperCode, encode};
    use nalgebra::{UnitQuaternion, Vector3};
    use std::io::Cursor;

    fn piper() -> ArmKinematics {
        let d = RobotDescription::from_urdf_file(&piper_urdf_path()).unwrap();
        ArmKinematics::piper(&d).unwrap()
    }

    fn joint_frames(q: [f64; 6]) -> Vec<Frame> {
        encode(&Command::JointTargets { q_rad: q }).unwrap()
    }

    fn gripper_frame(stroke_m: f64) -> Frame {
        encode(&Command::Gripper {
            stroke_m,
            effort_nm: 1.0,
            code: GripperCode::Enable,
            set_zero: false,
        })
        .unwrap()[0]
    }

    const Q: [f64; 6] = [0.1, 0.8, -0.9, 0.05, 0.4, -0.2];

    #[test]
    fn switch_commands() {
        assert_eq!(switch_command("t"), Some(SwitchCommand::TakeOver));
        assert_eq!(switch_command("T\r\n"), Some(SwitchCommand::TakeOver));
        assert_eq!(switch_command("h\n"), Some(SwitchCommand::HandBack));
        assert_eq!(switch_command(""), Some(SwitchCommand::Toggle));
        assert_eq!(switch_command("\n"), Some(SwitchCommand::Toggle));
        assert_eq!(switch_command("x"), None);
        assert_eq!(switch_command("th"), None);
    }

    #[test]
    fn switch_is_shared_between_clones() {
        let a = TakeoverSwitch::new();
        let b = a.clone();
        assert!(!a.is_human());
        assert_eq!(a.source(), ControlSource::Policy);
        assert!(b.toggle());
        assert!(a.is_human());
        assert_eq!(a.source(), ControlSource::Human);
        assert!(!a.toggle());
        b.set_human(true);
        assert!(a.is_human());
        assert!(!a.apply(SwitchCommand::HandBack));
        assert!(!b.is_human());
    }

    #[test]
    fn keyboard_switch_over_a_cursor() {
        let run = |text: &'static str| {
            let switch = TakeoverSwitch::new();
            KeyboardSwitch::spawn(switch.clone(), Cursor::new(text.as_bytes()))
                .join()
                .unwrap();
            switch.is_human()
        };
        assert!(run("t\n"));
        assert!(!run("t\nh\n"));
        assert!(run("\n"));
        assert!(!run("\n\n"));
        assert!(run("x\nt\nnonsense\n"), "other lines are ignored");
        assert!(run("t"), "a last line without newline counts");
        assert!(!run(""), "EOF at once leaves the policy in control");
    }

    #[test]
    fn decoder_is_complete_only_after_all_pairs_and_gripper() {
        let mut d = LeaderDecoder::new();
        let frames = joint_frames(Q);
        assert_eq!(frames.len(), 3);
        assert!(d.push(&gripper_frame(0.05)));
        assert!(d.push(&frames[0]));
        assert!(d.push(&frames[2]));
        assert_eq!(d.sample(), None);
        let other = Frame {
            id: 0x2A5,
            data: [0; 8],
        };
        assert!(!d.push(&other), "feedback IDs are ignored");
        assert!(!d.push(&Frame {
            id: 0x151,
            data: [0; 8]
        }));
        assert_eq!(d.sample(), None);
        assert!(d.push(&frames[1]));
        let s = d.sample().unwrap();
        for (a, b) in s.q_rad.iter().zip(&Q) {
            assert!((a - b).abs() < 1e-4, "{s:?}");
        }
        assert!((s.gripper_m - 0.05).abs() < 1e-6);
        // Repeated identical frames still count as accepted (they refresh freshness).
        assert!(d.push(&frames[1]));

        let mut no_gripper = LeaderDecoder::new();
        for f in &frames {
            no_gripper.push(f);
        }
        assert_eq!(no_gripper.sample(), None, "the gripper is never guessed");
    }

    #[test]
    fn leader_over_an_in_process_bus() {
        let (mut leader_side, host_side) = InProcessBus::pair("leader");
        let leader = LeaderArm::spawn(host_side);
        let fresh = Duration::from_millis(500);
        assert_eq!(leader.latest(fresh), None);
        leader_side
            .send(&Frame {
                id: 0x2A1,
                data: [1; 8],
            })
            .unwrap();
        for f in joint_frames(Q) {
            leader_side.send(&f).unwrap();
        }
        leader_side.send(&gripper_frame(0.03)).unwrap();
        let deadline = Instant::now() + Duration::from_secs(2);
        let sample = loop {
            if let Some(s) = leader.latest(fresh) {
                break s;
            }
            assert!(Instant::now() < deadline, "no leader sample");
            std::thread::sleep(Duration::from_millis(2));
        };
        assert!((sample.q_rad[2] - Q[2]).abs() < 1e-4);
        assert!((sample.gripper_m - 0.03).abs() < 1e-6);
        std::thread::sleep(Duration::from_millis(60));
        assert_eq!(leader.latest(Duration::from_millis(30)), None, "stale");
        assert!(leader.latest(Duration::from_secs(5)).is_some());
        assert_eq!(leader.fault(), None);
        drop(leader_side);
        let deadline = Instant::now() + Duration::from_secs(2);
        while leader.fault().is_none() {
            assert!(Instant::now() < deadline, "closed bus not reported");
            std::thread::sleep(Duration::from_millis(2));
        }
        assert!(leader.fault().unwrap().contains("leader"));
    }

    fn apply(action: &Action, pose: &Isometry3<f64>) -> Isometry3<f64> {
        let dp = Vector3::from(action.delta_position_m);
        let dr = UnitQuaternion::from_scaled_axis(Vector3::from(action.delta_rotation_rad));
        Isometry3::from_parts((pose.translation.vector + dp).into(), dr * pose.rotation)
    }

    #[test]
    fn leader_action_reaches_a_near_leader() {
        let arm = piper();
        let commanded = arm.fk(&Q);
        let q_leader = Q.map(|q| q + 0.01);
        let leader = LeaderSample {
            q_rad: q_leader,
            gripper_m: 0.02,
        };
        let a = leader_action(&arm, &leader, &commanded, 0.02, 0.2);
        let reached = apply(&a, &commanded);
        let target = arm.fk(&q_leader);
        assert!((reached.translation.vector - target.translation.vector).norm() < 1e-12);
        assert!(reached.rotation.angle_to(&target.rotation) < 1e-9);
        assert_eq!(a.gripper_m, 0.02);
    }

    #[test]
    fn leader_action_shortens_long_moves() {
        let arm = piper();
        let commanded = arm.fk(&Q);
        let q_leader = [0.6, 1.2, -1.4, 0.5, -0.3, 0.7];
        let target = arm.fk(&q_leader);
        let leader = LeaderSample {
            q_rad: q_leader,
            gripper_m: 0.5,
        };
        let a = leader_action(&arm, &leader, &commanded, 0.02, 0.2);
        let dp = Vector3::from(a.delta_position_m);
        let dr = Vector3::from(a.delta_rotation_rad);
        assert!((dp.norm() - 0.02).abs() < 1e-12);
        assert!((dr.norm() - 0.2).abs() < 1e-12);
        let full_dp = target.translation.vector - commanded.translation.vector;
        let full_dr = (target.rotation * commanded.rotation.inverse()).scaled_axis();
        assert!(full_dp.norm() > 0.02 && full_dr.norm() > 0.2);
        assert!((dp.normalize() - full_dp.normalize()).norm() < 1e-12);
        assert!((dr.normalize() - full_dr.normalize()).norm() < 1e-12);
        assert_eq!(a.gripper_m, GRIPPER_MAX_M, "gripper clamped to 0.07");
        let closed = LeaderSample {
            q_rad: q_leader,
            gripper_m: -0.01,
        };
        assert_eq!(
            leader_action(&arm, &closed, &commanded, 0.02, 0.2).gripper_m,
            0.0
        );
    }

    #[test]
    fn takeover_follows_switch_and_counts_stale_polls() {
        let arm = piper();
        let (mut leader_side, host_side) = InProcessBus::pair("leader");
        let switch = TakeoverSwitch::new();
        let mut takeover = LeaderTakeover::new(
            switch.clone(),
            LeaderArm::spawn(host_side),
            arm.clone(),
            LeaderTakeoverConfig::default(),
        )
        .unwrap();
        let commanded = arm.fk(&Q);
        assert_eq!(takeover.human_action(&commanded), None);
        assert_eq!(takeover.stale_leader_polls(), 0, "policy in control");
        switch.set_human(true);
        assert!(takeover.human_in_control());
        assert_eq!(takeover.human_action(&commanded), None);
        assert_eq!(takeover.stale_leader_polls(), 1, "human but no leader");

        for f in joint_frames(Q) {
            leader_side.send(&f).unwrap();
        }
        leader_side.send(&gripper_frame(0.04)).unwrap();
        let deadline = Instant::now() + Duration::from_secs(2);
        while takeover.leader().latest(Duration::from_secs(1)).is_none() {
            assert!(Instant::now() < deadline);
            std::thread::sleep(Duration::from_millis(2));
        }
        let a = takeover.human_action(&commanded).unwrap();
        assert!(Vector3::from(a.delta_position_m).norm() < 1e-3, "{a:?}");
        assert!((a.gripper_m - 0.04).abs() < 1e-6);
        switch.set_human(false);
        assert_eq!(takeover.human_action(&commanded), None);
        assert!(!takeover.human_in_control());
    }

    #[test]
    fn takeover_config_defaults_and_validation() {
        let c = LeaderTakeoverConfig::default();
        assert_eq!(
            (
                c.max_age_s,
                c.max_translation_step_m,
                c.max_rotation_step_rad
            ),
            (0.1, 0.02, 0.2)
        );
        let (_a, b) = InProcessBus::pair("leader");
        let err = LeaderTakeover::new(
            TakeoverSwitch::new(),
            LeaderArm::spawn(b),
            piper(),
            LeaderTakeoverConfig {
                max_rotation_step_rad: f64::NAN,
                ..c
            },
        )
        .unwrap_err();
        assert!(matches!(
            err,
            TakeoverError::InvalidConfig {
                field: "max_rotation_step_rad",
                ..
            }
        ));
    }
}
