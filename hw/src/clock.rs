//! Time as an injected dependency, so that timing logic can be tested without waiting for it.
//!
//! The Piper driver's safety reactions (stale feedback, command watchdog) are rules about time.
//! Read from the wall clock, their tests run in real time and flake on a loaded machine; read from
//! a [`Clock`], the same code runs on the rig's [`SystemClock`] and, in tests, on a [`SimClock`]
//! that jumps to whatever time is slept until — deterministic and as fast as the CPU allows.
//!
//! Times are [`Duration`]s since the clock's own epoch (its creation), never [`std::time::Instant`]s,
//! so a simulated clock can name any time.

use std::fmt;
use std::sync::Arc;
use std::sync::atomic::{AtomicU64, Ordering};
use std::time::{Duration, Instant};

/// A source of time and a way to wait for it.
pub trait Clock: Send + Sync + fmt::Debug {
    /// The time now, since the clock's epoch.
    fn now(&self) -> Duration;

    /// Returns at time `t` (at once when `t` has passed): a real clock sleeps, a simulated clock
    /// jumps there.
    fn sleep_until(&self, t: Duration);

    /// Returns `d` from now (see [`Clock::sleep_until`]).
    fn sleep(&self, d: Duration) {
        self.sleep_until(self.now().saturating_add(d));
    }

    /// Whether time passes by itself. True for [`SystemClock`]: a loop may run on its own thread
    /// and sleep. False for [`SimClock`]: time passes only when someone sleeps on it, so a loop
    /// must be stepped by whoever waits (the Piper driver then runs its control loop in the
    /// caller's thread whenever the caller waits).
    fn is_real_time(&self) -> bool;
}

/// The operating system's monotonic clock; its epoch is its creation.
#[derive(Debug, Clone, Copy)]
pub struct SystemClock {
    epoch: Instant,
}

impl SystemClock {
    /// A system clock whose epoch is now.
    pub fn new() -> Self {
        SystemClock {
            epoch: Instant::now(),
        }
    }
}

impl Default for SystemClock {
    fn default() -> Self {
        SystemClock::new()
    }
}

impl Clock for SystemClock {
    fn now(&self) -> Duration {
        self.epoch.elapsed()
    }

    fn sleep_until(&self, t: Duration) {
        let now = self.now();
        if t > now {
            std::thread::sleep(t - now);
        }
    }

    fn is_real_time(&self) -> bool {
        true
    }
}

/// A simulated clock: it starts at zero and moves only when slept on or advanced, and then at
/// once. Clones share one time, so a driver and an emulated arm can run on the same clock.
#[derive(Debug, Clone, Default)]
pub struct SimClock {
    nanos: Arc<AtomicU64>,
}

impl SimClock {
    /// A simulated clock at time zero.
    pub fn new() -> Self {
        SimClock::default()
    }

    /// Moves the clock `d` forward. Whoever runs on this clock sees the jump at its next look;
    /// nothing runs during it (a driver's loop does not tick), so tests advance time through the
    /// code under test (`Robot::advance`) rather than this.
    pub fn advance(&self, d: Duration) {
        self.nanos.fetch_add(to_nanos(d), Ordering::SeqCst);
    }
}

/// A duration in whole nanoseconds, saturating (u64 nanoseconds cover 584 years).
fn to_nanos(d: Duration) -> u64 {
    u64::try_from(d.as_nanos()).unwrap_or(u64::MAX)
}

impl Clock for SimClock {
    fn now(&self) -> Duration {
        Duration::from_nanos(self.nanos.load(Ordering::SeqCst))
    }

    fn sleep_until(&self, t: Duration) {
        self.nanos.fetch_max(to_nanos(t), Ordering::SeqCst);
    }

    fn is_real_time(&self) -> bool {
        false
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn sim_clock_jumps_to_sleeps_and_never_goes_back() {
        let c = SimClock::new();
        assert_eq!(c.now(), Duration::ZERO);
        c.sleep(Duration::from_millis(5));
        assert_eq!(c.now(), Duration::from_millis(5));
        c.sleep_until(Duration::from_millis(2));
        assert_eq!(c.now(), Duration::from_millis(5), "sleeping into the past");
        let shared = c.clone();
        shared.advance(Duration::from_millis(1));
        assert_eq!(c.now(), Duration::from_millis(6), "clones share one time");
        assert!(!c.is_real_time());
    }

    #[test]
    fn system_clock_sleeps_to_the_deadline() {
        let c = SystemClock::new();
        let t = c.now() + Duration::from_millis(3);
        c.sleep_until(t);
        assert!(c.now() >= t);
        assert!(c.is_real_time());
    }
}
