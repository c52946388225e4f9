//! The thin I/O shell around the control loop's pure decisions ([`super::tick`]): it owns the bus,
//! receives frames and stamps them with the clock, calls [`ControlState::tick`] once per period,
//! and sends what the tick decided.
//!
//! One shell, two ways to run it, chosen by the clock ([`Clock::is_real_time`]):
//! - on a real-time clock (the rig) it runs on its own 200 Hz thread, as the arm needs;
//! - on a simulated clock there is no thread: whenever the driver's caller waits, the shell runs
//!   the ticks that fall due in the wait, in the caller's thread. With a bus whose far side runs on
//!   the same clock (`piper::lockstep`) the whole driver is then deterministic.

use super::super::bus::{BusError, CanBus};
use super::super::codec::{self, Command, EmergencyStop};
use super::config::{PiperConfig, SendMode};
use super::tick::{ControlState, PiperFault, TickOutput};
use crate::clock::Clock;
use serde::{Deserialize, Serialize};
use std::collections::VecDeque;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{Arc, Mutex, MutexGuard};
use std::thread::JoinHandle;
use std::time::Duration;

/// Timing of the command loop.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct LoopTiming {
    /// Ticks measured.
    pub ticks: usize,
    /// Nominal tick period, s.
    pub period_s: f64,
    /// Median lateness of a tick after its deadline, s.
    pub lateness_p50_s: f64,
    /// 99th-percentile lateness, s.
    pub lateness_p99_s: f64,
    /// Largest lateness, s.
    pub lateness_max_s: f64,
    /// Median |measured period − nominal period|, s.
    pub period_jitter_p50_s: f64,
    /// 99th-percentile |measured period − nominal period|, s.
    pub period_jitter_p99_s: f64,
    /// Ticks that started more than one period late (the loop then re-phases).
    pub overruns: u64,
}

/// How many tick times the loop keeps for [`LoopTiming`].
const TIMING_WINDOW: usize = 1 << 16;

/// When the last ticks started and how late.
#[derive(Debug, Default)]
pub(crate) struct TimingLog {
    starts: VecDeque<Duration>,
    lateness_s: VecDeque<f64>,
    /// Per start: whether it follows the previous one in the same run of ticks (a period apart,
    /// nominally), so their gap is a period measurement.
    follows: VecDeque<bool>,
    /// The next start begins a new run of ticks ([`TimingLog::break_sequence`]).
    broken: bool,
    overruns: u64,
}

impl TimingLog {
    pub(crate) fn record(&mut self, start: Duration, late: Duration, overrun: bool) {
        if self.starts.len() >= TIMING_WINDOW {
            self.starts.pop_front();
            self.lateness_s.pop_front();
            self.follows.pop_front();
        }
        self.starts.push_back(start);
        self.lateness_s.push_back(late.as_secs_f64());
        self.follows.push_back(!std::mem::take(&mut self.broken));
        self.overruns += u64::from(overrun);
    }

    /// The next tick starts a new run (e.g. the next episode's control steps): its gap to the
    /// last one is not a period.
    pub(crate) fn break_sequence(&mut self) {
        self.broken = true;
    }

    /// The statistics of the ticks kept, against the nominal `period_s`.
    pub(crate) fn summary(&self, period_s: f64) -> LoopTiming {
        let mut late: Vec<f64> = self.lateness_s.iter().copied().collect();
        let starts: Vec<Duration> = self.starts.iter().copied().collect();
        let mut jitter: Vec<f64> = starts
            .windows(2)
            .zip(self.follows.iter().skip(1))
            .filter(|(_, follows)| **follows)
            .map(|(w, _)| (w[1].saturating_sub(w[0]).as_secs_f64() - period_s).abs())
            .collect();
        LoopTiming {
            ticks: late.len(),
            period_s,
            lateness_p50_s: percentile(&mut late, 0.5),
            lateness_p99_s: percentile(&mut late, 0.99),
            lateness_max_s: percentile(&mut late, 1.0),
            period_jitter_p50_s: percentile(&mut jitter, 0.5),
            period_jitter_p99_s: percentile(&mut jitter, 0.99),
            overruns: self.overruns,
        }
    }

    /// Forgets the ticks so far.
    pub(crate) fn clear(&mut self) {
        *self = TimingLog::default();
    }
}

fn percentile(v: &mut [f64], p: f64) -> f64 {
    if v.is_empty() {
        return 0.0;
    }
    v.sort_by(f64::total_cmp);
    let i = ((v.len() - 1) as f64 * p).round() as usize;
    v[i.min(v.len() - 1)]
}

/// State shared between the driver's API and the loop.
#[derive(Debug, Default)]
pub(crate) struct Shared {
    /// What the loop decides from.
    pub(crate) state: ControlState,
    /// Frames sent to the bus.
    pub(crate) frames_sent: u64,
    /// Frames a dry run would have sent.
    pub(crate) frames_suppressed: u64,
    /// The loop's tick times.
    pub(crate) timing: TimingLog,
}

/// Locks the shared state.
pub(crate) fn lock(shared: &Mutex<Shared>) -> MutexGuard<'_, Shared> {
    // A panic in the other thread leaves the data as consistent as it was; keep going so the arm
    // can still be stopped.
    shared.lock().unwrap_or_else(|p| p.into_inner())
}

/// Everything the loop owns.
pub(crate) struct LoopShell {
    bus: Box<dyn CanBus>,
    shared: Arc<Mutex<Shared>>,
    stop: Arc<AtomicBool>,
    config: PiperConfig,
    clock: Arc<dyn Clock>,
    /// When the next tick is due.
    deadline: Duration,
    /// The loop ended on a bus failure (and quick-stopped).
    ended: bool,
}

impl LoopShell {
    fn new(
        bus: Box<dyn CanBus>,
        shared: Arc<Mutex<Shared>>,
        stop: Arc<AtomicBool>,
        config: PiperConfig,
        clock: Arc<dyn Clock>,
    ) -> Self {
        let deadline = clock.now() + config.tick();
        LoopShell {
            bus,
            shared,
            stop,
            config,
            clock,
            deadline,
            ended: false,
        }
    }

    /// One period: receive until the deadline, then tick. A bus failure quick-stops the arm and
    /// ends the loop.
    fn cycle(&mut self) {
        if let Err(e) = self.receive_until(self.deadline) {
            self.fail(e);
            return;
        }
        let tick = self.config.tick();
        let now = self.clock.now();
        let late = now.saturating_sub(self.deadline);
        lock(&self.shared).timing.record(now, late, late > tick);
        self.deadline = if late > tick {
            now + tick
        } else {
            self.deadline + tick
        };
        let out = {
            let mut s = lock(&self.shared);
            s.state
                .tick(now, self.stop.load(Ordering::SeqCst), &self.config)
        };
        if let Err(e) = self.send_output(&out) {
            self.fail(e);
        }
    }

    /// The loop thread's body: periods until `quit` or a bus failure.
    fn run(mut self, quit: &AtomicBool) {
        while !quit.load(Ordering::SeqCst) && !self.ended {
            self.cycle();
        }
    }

    /// Runs the periods due by clock time `t`, then receives until `t`, as the thread would.
    fn run_until(&mut self, t: Duration) {
        while !self.ended && self.deadline <= t {
            self.cycle();
        }
        if !self.ended
            && let Err(e) = self.receive_until(t)
        {
            self.fail(e);
        }
        self.clock.sleep_until(t);
    }

    /// Receives frames until the deadline, folding each into the feedback as it arrives.
    fn receive_until(&mut self, deadline: Duration) -> Result<(), BusError> {
        loop {
            let left = deadline.saturating_sub(self.clock.now());
            match self.bus.recv(left)? {
                Some(f) => {
                    let at = self.clock.now();
                    lock(&self.shared).state.receive(&f, at);
                }
                None => {
                    // The bus waited on its own clock; make sure this one reached the deadline.
                    self.clock.sleep_until(deadline);
                    return Ok(());
                }
            }
            if self.clock.now() >= deadline {
                return Ok(());
            }
        }
    }

    /// Puts one tick's output on the bus: its commands, then the quick stop if it decided one.
    fn send_output(&mut self, out: &TickOutput) -> Result<(), BusError> {
        for cmd in &out.commands {
            self.send(cmd)?;
        }
        if out.quick_stop {
            self.send_quick_stop();
        }
        Ok(())
    }

    fn send(&mut self, cmd: &Command) -> Result<(), BusError> {
        let frames = match codec::encode(cmd) {
            Ok(f) => f,
            // Targets are clamped before encoding, so this means a bug; refuse to send it.
            Err(e) => return Err(BusError::Closed(format!("encode: {e}"))),
        };
        for f in &frames {
            match self.config.send_mode {
                SendMode::Live => {
                    self.bus.send(f)?;
                    let now = self.clock.now();
                    let mut s = lock(&self.shared);
                    s.frames_sent += 1;
                    s.state.master.sent(f, now);
                }
                SendMode::DryRun => {
                    self.bus.note_unsent(f)?;
                    lock(&self.shared).frames_suppressed += 1;
                }
            }
        }
        Ok(())
    }

    /// Sends the quick stop, in every send mode: stopping is always safe.
    fn send_quick_stop(&mut self) {
        let frames = codec::encode(&Command::MotionCtrl1 {
            emergency: EmergencyStop::QuickStop,
        })
        .unwrap_or_default();
        let now = self.clock.now();
        for f in &frames {
            // The bus may be what failed; there is nothing else to try.
            let _ = self.bus.send(f);
            lock(&self.shared).state.master.sent(f, now);
        }
        lock(&self.shared).frames_sent += frames.len() as u64;
    }

    /// Stops the arm on a bus failure and ends the loop.
    fn fail(&mut self, e: BusError) {
        let now = self.clock.now();
        lock(&self.shared)
            .state
            .stop(PiperFault::Bus(e.to_string()), now);
        self.send_quick_stop();
        self.ended = true;
    }
}

/// How the loop runs, if it has been started.
pub(crate) enum Runner {
    /// Not started (before `configure`), or shut down.
    Idle,
    /// On its own thread (real-time clock).
    Thread {
        /// Ends the thread.
        quit: Arc<AtomicBool>,
        /// The thread.
        handle: JoinHandle<()>,
    },
    /// Stepped in the caller's thread whenever the driver waits (simulated clock).
    Inline(Box<LoopShell>),
}

impl Runner {
    /// Starts the loop on `bus`: a thread when `clock` is real-time, inline steps otherwise.
    pub(crate) fn start(
        bus: Box<dyn CanBus>,
        shared: Arc<Mutex<Shared>>,
        stop: Arc<AtomicBool>,
        config: PiperConfig,
        clock: Arc<dyn Clock>,
    ) -> Runner {
        let real_time = clock.is_real_time();
        let shell = LoopShell::new(bus, shared, stop, config, clock);
        if !real_time {
            return Runner::Inline(Box::new(shell));
        }
        let quit = Arc::new(AtomicBool::new(false));
        let q = Arc::clone(&quit);
        let handle = std::thread::spawn(move || shell.run(&q));
        Runner::Thread { quit, handle }
    }

    /// Whether the loop was started and not shut down.
    pub(crate) fn is_started(&self) -> bool {
        !matches!(self, Runner::Idle)
    }

    /// Returns at clock time `t`; an inline loop runs its ticks on the way.
    pub(crate) fn wait_until(&mut self, clock: &dyn Clock, t: Duration) {
        match self {
            Runner::Inline(shell) => shell.run_until(t),
            Runner::Idle | Runner::Thread { .. } => clock.sleep_until(t),
        }
    }

    /// Ends the loop (joining its thread) and releases the bus.
    pub(crate) fn shutdown(&mut self) {
        if let Runner::Thread { quit, handle } = std::mem::replace(self, Runner::Idle) {
            quit.store(true, Ordering::SeqCst);
            // A panicked loop thread has nothing left to stop.
            let _ = handle.join();
        }
    }
}
