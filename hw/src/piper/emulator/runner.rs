//! The emulator in real time: one [`PiperEmulator`] on its own thread against a [`CanBus`], a
//! frame handed on as it arrives, stepped and answered every millisecond.

use super::*;

/// Period of the runner's loop: receive, step, send feedback.
const TICK: Duration = Duration::from_millis(1);

/// What the runner thread and the handle share.
struct Shared {
    emulator: PiperEmulator,
    first_quick_stop: Option<Instant>,
}

/// A [`PiperEmulator`] running in real time on its own thread against a [`CanBus`].
///
/// Every ~1 ms the thread hands each received frame to [`PiperEmulator::handle`] as it arrives
/// (sending any reply), then calls [`PiperEmulator::step`] with the real elapsed time and sends
/// [`PiperEmulator::feedback`]; times are seconds since [`EmulatorHandle::spawn`]. The thread ends
/// quietly when the bus closes, on [`EmulatorHandle::stop`], or when the handle is dropped.
pub struct EmulatorHandle {
    shared: Arc<Mutex<Shared>>,
    stop: Arc<AtomicBool>,
    thread: Option<JoinHandle<()>>,
}

impl std::fmt::Debug for EmulatorHandle {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("EmulatorHandle")
            .field("running", &self.thread.is_some())
            .finish_non_exhaustive()
    }
}

/// Locks the shared state; a panic elsewhere while holding it does not poison the caller.
fn lock(shared: &Mutex<Shared>) -> MutexGuard<'_, Shared> {
    shared.lock().unwrap_or_else(PoisonError::into_inner)
}

impl EmulatorHandle {
    /// Starts the emulator thread on `bus`.
    pub fn spawn(bus: impl CanBus + 'static, config: EmulatorConfig) -> EmulatorHandle {
        let shared = Arc::new(Mutex::new(Shared {
            emulator: PiperEmulator::new(config),
            first_quick_stop: None,
        }));
        let stop = Arc::new(AtomicBool::new(false));
        let thread = {
            let (shared, stop) = (Arc::clone(&shared), Arc::clone(&stop));
            std::thread::spawn(move || {
                // The loop only ends on stop or a closed bus; other bus errors are not fatal.
                let _ = run(bus, &shared, &stop);
            })
        };
        EmulatorHandle {
            shared,
            stop,
            thread: Some(thread),
        }
    }

    /// Replaces the injected faults.
    pub fn set_faults(&self, faults: Faults) {
        lock(&self.shared).emulator.set_faults(faults);
    }

    /// A snapshot of the emulated arm.
    pub fn state(&self) -> EmulatorState {
        lock(&self.shared).emulator.state()
    }

    /// The gripper opening as a shareable reader (what emulated pads need), m.
    pub fn gripper_reader(&self) -> impl Fn() -> f64 + Send + 'static {
        let shared = Arc::clone(&self.shared);
        move || lock(&shared).emulator.state().gripper_m
    }

    /// The joints and gripper as a shareable reader: what a world following the arm needs
    /// (`--emulator-world`), read every millisecond without copying the rest of the state.
    pub fn motion_reader(&self) -> impl Fn() -> ArmMotion + Send + Sync + 'static {
        let shared = Arc::clone(&self.shared);
        move || {
            let s = lock(&shared);
            ArmMotion {
                q_rad: s.emulator.q,
                qd_rad_s: s.emulator.qd,
                gripper_m: s.emulator.gripper_m,
            }
        }
    }

    /// A shareable setter of [`PiperEmulator::set_gripper_stop`] (for a world following the arm).
    pub fn gripper_stop_setter(&self) -> impl Fn(Option<f64>) + Send + Sync + 'static {
        let shared = Arc::clone(&self.shared);
        move |stop| lock(&shared).emulator.set_gripper_stop(stop)
    }

    /// The wall-clock instant the first quick stop (0x150 B0 = 0x01) was received, for measuring
    /// the host's reaction time.
    pub fn first_quick_stop(&self) -> Option<Instant> {
        lock(&self.shared).first_quick_stop
    }

    /// Stops the thread and waits for it.
    pub fn stop(mut self) {
        self.shutdown();
    }

    fn shutdown(&mut self) {
        self.stop.store(true, Ordering::Relaxed);
        if let Some(thread) = self.thread.take() {
            // A panicked emulator thread has nothing more to report.
            let _ = thread.join();
        }
    }
}

impl Drop for EmulatorHandle {
    fn drop(&mut self) {
        self.shutdown();
    }
}

/// Sends frames; only a closed bus is an error (other send errors lose the frame, as on a
/// real bus).
fn send_all(bus: &mut impl CanBus, frames: &[Frame]) -> Result<(), BusError> {
    for frame in frames {
        if let Err(e @ BusError::Closed(_)) = bus.send(frame) {
            return Err(e);
        }
    }
    Ok(())
}

/// The runner loop; returns on stop (`Ok`) or when the bus closes (`Err`).
fn run(mut bus: impl CanBus, shared: &Mutex<Shared>, stop: &AtomicBool) -> Result<(), BusError> {
    let start = Instant::now();
    let mut last_t_s = 0.0;
    let mut deadline = start + TICK;
    while !stop.load(Ordering::Relaxed) {
        // Receive until the tick's deadline, handling each frame as it arrives.
        loop {
            let now = Instant::now();
            if now >= deadline {
                break;
            }
            match bus.recv(deadline - now) {
                Ok(Some(frame)) => {
                    let arrived = Instant::now();
                    let t_s = arrived.duration_since(start).as_secs_f64();
                    let replies = {
                        let mut s = lock(shared);
                        let replies = s.emulator.handle(&frame, t_s);
                        if s.first_quick_stop.is_none() && s.emulator.quick_stops > 0 {
                            s.first_quick_stop = Some(arrived);
                        }
                        replies
                    };
                    send_all(&mut bus, &replies)?;
                }
                Ok(None) => break,
                Err(e @ BusError::Closed(_)) => return Err(e),
                Err(_) => {
                    std::thread::sleep(deadline.saturating_duration_since(Instant::now()));
                    break;
                }
            }
        }
        let t_s = start.elapsed().as_secs_f64();
        let frames = {
            let mut s = lock(shared);
            s.emulator.step(t_s - last_t_s);
            s.emulator.feedback(t_s)
        };
        last_t_s = t_s;
        send_all(&mut bus, &frames)?;
        deadline += TICK;
        let now = Instant::now();
        if deadline < now {
            deadline = now + TICK;
        }
    }
    Ok(())
}
