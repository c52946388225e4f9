//! The receiving end: a socket, a thread that offers every datagram to the [`Intake`] and keeps
//! the newest accepted sample, and a [`TactileMonitor`] through which the run reads counters and
//! notices while the source itself sits inside the driver.

use super::intake::{Intake, IntakeConfig, IntakeCounters, Notice};
use super::{TactileError, TactilePacket, TactileSource, TactileUdpConfig, fresh_frame};
use crate::tactile_cal::PadCalibration;
use crate::types::TactileFrame;
use std::net::{SocketAddr, UdpSocket};
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{Arc, Mutex, MutexGuard, PoisonError};
use std::thread::JoinHandle;
use std::time::{Duration, Instant};

/// Receive buffer: larger than the largest valid packet, so an oversized datagram is seen as one.
const RECV_BUF_LEN: usize = 2048;
/// How long the receiver thread blocks in one `recv`; bounds how long dropping the source takes.
const RECV_POLL: Duration = Duration::from_millis(50);
/// Pause after an unexpected socket error, so a persistent one does not spin the thread.
const ERROR_BACKOFF: Duration = Duration::from_millis(10);
/// Notices kept until read; later ones are dropped (their counters still count).
const MAX_NOTICES: usize = 16;

/// What the receiver thread shares.
#[derive(Debug, Default)]
struct Shared {
    /// The newest accepted packet and the host instant it arrived.
    latest: Option<(TactilePacket, Instant)>,
    counters: IntakeCounters,
    peer: Option<SocketAddr>,
    notices: Vec<Notice>,
}

fn lock(s: &Mutex<Shared>) -> MutexGuard<'_, Shared> {
    s.lock().unwrap_or_else(PoisonError::into_inner)
}

/// A read-only view of a running [`UdpTactileSource`]: its counters, its peer, what it has to
/// announce, and the age of its newest sample.
#[derive(Debug, Clone)]
pub struct TactileMonitor(Arc<Mutex<Shared>>);

impl TactileMonitor {
    /// The intake's counters so far.
    pub fn counters(&self) -> IntakeCounters {
        lock(&self.0).counters
    }

    /// The sender heard, once known.
    pub fn peer(&self) -> Option<SocketAddr> {
        lock(&self.0).peer
    }

    /// The notices since the last call (oldest first).
    pub fn take_notices(&self) -> Vec<Notice> {
        std::mem::take(&mut lock(&self.0).notices)
    }

    /// How long ago the newest accepted sample arrived.
    pub fn latest_age(&self) -> Option<Duration> {
        lock(&self.0).latest.as_ref().map(|(_, at)| at.elapsed())
    }
}

/// Receives tactile packets on a UDP socket.
///
/// [`bind`](Self::bind) starts a receiver thread that blocks on the socket, offers every datagram
/// to an [`Intake`] and keeps the newest accepted one (by arrival) with its arrival [`Instant`].
/// Dropping the source stops and joins the thread (within about 50 ms).
#[derive(Debug)]
pub struct UdpTactileSource {
    config: TactileUdpConfig,
    calibration: Option<PadCalibration>,
    local_addr: SocketAddr,
    shared: Arc<Mutex<Shared>>,
    stop: Arc<AtomicBool>,
    thread: Option<JoinHandle<()>>,
}

impl UdpTactileSource {
    /// Binds `addr` (e.g. [`super::DEFAULT_BIND`], or port 0 for any free port) and starts
    /// receiving under `intake`'s rules.
    pub fn bind(
        addr: &str,
        config: TactileUdpConfig,
        intake: IntakeConfig,
    ) -> Result<Self, TactileError> {
        if !(config.max_age_s.is_finite() && config.max_age_s > 0.0) {
            return Err(TactileError::InvalidConfig {
                field: "max_age_s",
                value: config.max_age_s,
            });
        }
        let bind_err = |cause| TactileError::Bind {
            addr: addr.to_owned(),
            cause,
        };
        let socket = UdpSocket::bind(addr).map_err(bind_err)?;
        socket.set_read_timeout(Some(RECV_POLL)).map_err(bind_err)?;
        let local_addr = socket.local_addr().map_err(bind_err)?;
        let shared = Arc::new(Mutex::new(Shared {
            peer: intake.peer,
            ..Shared::default()
        }));
        let stop = Arc::new(AtomicBool::new(false));
        let thread = {
            let (shared, stop) = (shared.clone(), stop.clone());
            let intake = Intake::new(intake);
            std::thread::Builder::new()
                .name("tactile-udp".into())
                .spawn(move || receive_loop(&socket, intake, &shared, &stop))
                .map_err(TactileError::Thread)?
        };
        Ok(UdpTactileSource {
            config,
            calibration: None,
            local_addr,
            shared,
            stop,
            thread: Some(thread),
        })
    }

    /// Applies `calibration` (`torl pads calibrate`) to every frame this source returns.
    pub fn with_calibration(mut self, calibration: PadCalibration) -> Self {
        self.calibration = Some(calibration);
        self
    }

    /// The bound address (with the actual port when bound to port 0).
    pub fn local_addr(&self) -> SocketAddr {
        self.local_addr
    }

    /// A view of counters, peer and notices that outlives moving the source into the driver.
    pub fn monitor(&self) -> TactileMonitor {
        TactileMonitor(self.shared.clone())
    }

    /// Datagrams dropped because they did not decode.
    pub fn malformed_packets(&self) -> u64 {
        lock(&self.shared).counters.malformed
    }

    /// Packets accepted.
    pub fn packets_received(&self) -> u64 {
        lock(&self.shared).counters.accepted
    }

    /// The newest accepted packet as sent (sender's stamp) and how long ago it arrived, fresh or
    /// not.
    pub fn latest_packet(&self) -> Option<(TactilePacket, Duration)> {
        let s = lock(&self.shared);
        s.latest.as_ref().map(|(p, at)| (p.clone(), at.elapsed()))
    }
}

impl TactileSource for UdpTactileSource {
    /// The newest accepted packet stamped `now_s − age`, where age is the time since it arrived,
    /// calibrated when a calibration is set; `None` when nothing arrived yet or age exceeds
    /// `max_age_s`.
    fn latest(&mut self, now_s: f64) -> Option<TactileFrame> {
        let s = lock(&self.shared);
        let (packet, arrived) = s.latest.as_ref()?;
        let mut frame = fresh_frame(
            packet,
            arrived.elapsed().as_secs_f64(),
            now_s,
            self.config.max_age_s,
        )?;
        if let Some(c) = &self.calibration {
            c.apply(&mut frame);
        }
        Some(frame)
    }
}

impl Drop for UdpTactileSource {
    fn drop(&mut self) {
        self.stop.store(true, Ordering::Relaxed);
        if let Some(thread) = self.thread.take() {
            // The thread never panics; a join error would carry nothing to act on at drop.
            let _ = thread.join();
        }
    }
}

fn receive_loop(socket: &UdpSocket, mut intake: Intake, shared: &Mutex<Shared>, stop: &AtomicBool) {
    let mut buf = [0u8; RECV_BUF_LEN];
    let started = Instant::now();
    while !stop.load(Ordering::Relaxed) {
        match socket.recv_from(&mut buf) {
            Ok((n, from)) => {
                let at = Instant::now();
                let (taken, notice) = intake.offer(from, &buf[..n], at - started);
                let mut s = lock(shared);
                if let Ok(packet) = taken {
                    s.latest = Some((packet, at));
                }
                s.counters = intake.counters();
                s.peer = intake.peer();
                if let Some(n) = notice
                    && s.notices.len() < MAX_NOTICES
                {
                    s.notices.push(n);
                }
            }
            Err(e)
                if matches!(
                    e.kind(),
                    std::io::ErrorKind::WouldBlock
                        | std::io::ErrorKind::TimedOut
                        | std::io::ErrorKind::Interrupted
                ) => {}
            // Anything else (e.g. an ICMP error reported on the socket) is transient for a bound
            // UDP receiver: keep listening.
            Err(_) => std::thread::sleep(ERROR_BACKOFF),
        }
    }
}
