//! The emulated arm on the caller's clock: a [`CanBus`] whose far side is a [`PiperEmulator`]
//! stepped lazily to the clock's time on every bus call, with no thread.
//!
//! [`super::emulator::EmulatorHandle`] runs the emulator in real time on its own thread, which is
//! what `--piper-emulator` and `torl bench piper` need, but a test on it waits for real time and
//! depends on how the scheduler shares the cores. On a [`crate::clock::SimClock`] shared with the
//! driver ([`super::lockstep_piper`]) the emulator instead advances in the same 1 ms steps at the
//! same simulated times on every run: a `recv` that finds nothing moves the clock to the
//! emulator's next step (or the timeout), so frames arrive at the times the emulator sends them,
//! and the driver's safety reactions can be asserted to the tick.

use super::bus::{BusError, CanBus};
use super::codec::Frame;
use super::emulator::{EmulatorConfig, EmulatorState, Faults, PiperEmulator};
use crate::clock::Clock;
use std::collections::VecDeque;
use std::sync::{Arc, Mutex, MutexGuard, PoisonError};
use std::time::Duration;

/// The emulator's step, as the real-time runner's (1 ms).
pub const EMULATOR_STEP: Duration = Duration::from_millis(1);

/// The emulated arm and what it has sent that the host has not read yet.
#[derive(Debug)]
struct Arm {
    emulator: PiperEmulator,
    /// Clock time of the emulator's time zero.
    t0: Duration,
    /// Clock time the emulator has been stepped to.
    stepped_to: Duration,
    /// Frames sent by the arm, oldest first.
    inbox: VecDeque<Frame>,
    /// Clock time the first quick stop reached the arm.
    first_quick_stop: Option<Duration>,
}

impl Arm {
    /// Emulator time of clock time `t`, s.
    fn t_s(&self, t: Duration) -> f64 {
        t.saturating_sub(self.t0).as_secs_f64()
    }

    /// Steps the emulator in [`EMULATOR_STEP`]s up to clock time `now`, queueing its feedback.
    fn catch_up(&mut self, now: Duration) {
        while self.stepped_to + EMULATOR_STEP <= now {
            self.stepped_to += EMULATOR_STEP;
            self.emulator.step(EMULATOR_STEP.as_secs_f64());
            let t_s = self.t_s(self.stepped_to);
            self.inbox.extend(self.emulator.feedback(t_s));
        }
    }
}

fn lock(arm: &Mutex<Arm>) -> MutexGuard<'_, Arm> {
    arm.lock().unwrap_or_else(PoisonError::into_inner)
}

/// The host's end of the bus to a lockstep emulator.
#[derive(Debug)]
pub struct LockstepBus {
    arm: Arc<Mutex<Arm>>,
    clock: Arc<dyn Clock>,
    name: String,
}

/// The test's view of a lockstep emulator: its state, its faults, when the quick stop arrived.
#[derive(Debug, Clone)]
pub struct LockstepHandle {
    arm: Arc<Mutex<Arm>>,
}

/// An emulated arm whose time zero is `clock`'s time now, and the bus to it.
pub fn lockstep_pair(
    name: &str,
    config: EmulatorConfig,
    clock: Arc<dyn Clock>,
) -> (LockstepBus, LockstepHandle) {
    let now = clock.now();
    let arm = Arc::new(Mutex::new(Arm {
        emulator: PiperEmulator::new(config),
        t0: now,
        stepped_to: now,
        inbox: VecDeque::new(),
        first_quick_stop: None,
    }));
    let handle = LockstepHandle {
        arm: Arc::clone(&arm),
    };
    let bus = LockstepBus {
        arm,
        clock,
        name: name.to_owned(),
    };
    (bus, handle)
}

impl CanBus for LockstepBus {
    /// Hands the frame to the emulator at the clock's time and queues its replies.
    fn send(&mut self, frame: &Frame) -> Result<(), BusError> {
        let now = self.clock.now();
        let mut arm = lock(&self.arm);
        arm.catch_up(now);
        let t_s = arm.t_s(now);
        let replies = arm.emulator.handle(frame, t_s);
        arm.inbox.extend(replies);
        if arm.first_quick_stop.is_none() && arm.emulator.state().quick_stops > 0 {
            arm.first_quick_stop = Some(now);
        }
        Ok(())
    }

    /// The oldest frame the arm has sent by now; when there is none, waits on the clock (a
    /// simulated one jumps) step by step for up to `timeout`.
    fn recv(&mut self, timeout: Duration) -> Result<Option<Frame>, BusError> {
        let deadline = self.clock.now().saturating_add(timeout);
        loop {
            let next_step = {
                let mut arm = lock(&self.arm);
                arm.catch_up(self.clock.now());
                if let Some(f) = arm.inbox.pop_front() {
                    return Ok(Some(f));
                }
                arm.stepped_to + EMULATOR_STEP
            };
            if self.clock.now() >= deadline {
                return Ok(None);
            }
            self.clock.sleep_until(next_step.min(deadline));
        }
    }

    fn name(&self) -> &str {
        &self.name
    }
}

impl LockstepHandle {
    /// Replaces the injected faults.
    pub fn set_faults(&self, faults: Faults) {
        lock(&self.arm).emulator.set_faults(faults);
    }

    /// A snapshot of the emulated arm.
    pub fn state(&self) -> EmulatorState {
        lock(&self.arm).emulator.state()
    }

    /// The clock time the first quick stop (0x150 B0 = 0x01) reached the arm.
    pub fn first_quick_stop(&self) -> Option<Duration> {
        lock(&self.arm).first_quick_stop
    }
}

#[cfg(test)]
#[allow(clippy::unwrap_used, clippy::expect_used)]
mod tests {
    use super::*;
    use crate::clock::SimClock;
    use crate::piper::codec::{self, Feedback};

    #[test]
    fn recv_moves_a_sim_clock_to_the_emulators_next_frames() {
        let clock = SimClock::new();
        let (mut bus, _handle) =
            lockstep_pair("test", EmulatorConfig::default(), Arc::new(clock.clone()));
        // Fast feedback is due at t = 0 (the first step) and every 5 ms after.
        let first = bus.recv(Duration::from_millis(20)).unwrap().unwrap();
        assert_eq!(clock.now(), EMULATOR_STEP, "the first step's frames");
        assert!(!matches!(codec::decode(&first), Feedback::Unknown { .. }));
        while bus.recv(Duration::ZERO).unwrap().is_some() {}
        assert!(bus.recv(Duration::from_millis(2)).unwrap().is_none());
        assert_eq!(
            clock.now(),
            Duration::from_millis(3),
            "a timeout moves the clock"
        );
    }

    #[test]
    fn a_silent_arm_sends_nothing_and_the_quick_stop_is_timed() {
        let clock = SimClock::new();
        let (mut bus, handle) =
            lockstep_pair("test", EmulatorConfig::default(), Arc::new(clock.clone()));
        handle.set_faults(Faults {
            silent: true,
            ..Faults::default()
        });
        assert!(bus.recv(Duration::from_millis(50)).unwrap().is_none());
        assert_eq!(clock.now(), Duration::from_millis(50));
        let stop = codec::encode(&codec::Command::MotionCtrl1 {
            emergency: codec::EmergencyStop::QuickStop,
        })
        .unwrap();
        bus.send(&stop[0]).unwrap();
        assert_eq!(handle.first_quick_stop(), Some(Duration::from_millis(50)));
        assert!(handle.state().estopped);
    }
}
