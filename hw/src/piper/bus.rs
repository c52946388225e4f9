//! CAN transports for the Piper: one tiny [`CanBus`] trait and its implementations.
//!
//! The driver and the emulator speak frames ([`Frame`]) through this trait only, so the same driver
//! code runs on the rig's SocketCAN interface, against the in-process emulator, or against a
//! recorded log:
//!
//! - [`SocketCanBus`] (Linux): a raw SocketCAN socket on e.g. `can0`, after checking that the
//!   interface exists, is a CAN device and is up.
//! - [`InProcessBus::pair`]: two connected ends in one process (driver ↔ emulator).
//! - [`LoggingBus`]: wraps any bus and writes every frame sent and received as a `candump -L` line
//!   (`--can-log FILE`); the file replays in can-utils' `canplayer` and in [`ReplayBus`]. In a dry
//!   run, the frames that would have been sent are logged under `<iface>-dry-run`.
//! - [`ReplayBus`]: plays the arm's side of a recorded log back, paced by its timestamps.

use super::codec::{self, CodecError, Frame, decode_command};
use std::fs::File;
use std::io::{BufWriter, Write};
use std::path::{Path, PathBuf};
use std::sync::mpsc::{Receiver, RecvTimeoutError, Sender, channel};
use std::time::{Duration, Instant, SystemTime, UNIX_EPOCH};
use thiserror::Error;

/// Why a bus could not be opened or used.
#[derive(Debug, Error)]
pub enum BusError {
    /// The named interface does not exist.
    #[error(
        "unknown CAN interface `{iface}`: {sysfs} does not exist (list interfaces with `ip link`)"
    )]
    UnknownInterface {
        /// The interface name given.
        iface: String,
        /// The sysfs path that was checked.
        sysfs: PathBuf,
    },
    /// The interface exists but is not a CAN device.
    #[error("`{iface}` is not a CAN interface (link type {link_type}, CAN is {CAN_LINK_TYPE})")]
    NotCan {
        /// The interface name.
        iface: String,
        /// Its link type from sysfs.
        link_type: String,
    },
    /// The interface is down.
    #[error(
        "CAN interface `{iface}` is {operstate}: bring it up with \
         `sudo ip link set {iface} up type can bitrate 1000000`"
    )]
    Down {
        /// The interface name.
        iface: String,
        /// Its operational state from sysfs.
        operstate: String,
    },
    /// An I/O error on the socket.
    #[error("CAN interface `{iface}`: {cause}")]
    Io {
        /// The interface name.
        iface: String,
        /// The OS error.
        cause: std::io::Error,
    },
    /// The other end of an in-process bus is gone.
    #[error("bus `{0}` is closed: the other end has gone away")]
    Closed(String),
    /// The candump log could not be written.
    #[error("cannot write CAN log {}: {cause}", .path.display())]
    Log {
        /// The log file.
        path: PathBuf,
        /// The I/O error.
        cause: std::io::Error,
    },
    /// A replayed log could not be read.
    #[error("cannot read CAN log {}: {cause}", .path.display())]
    ReplayIo {
        /// The log file.
        path: PathBuf,
        /// The I/O error.
        cause: std::io::Error,
    },
    /// A line of a replayed log is malformed.
    #[error("CAN log {}, line {line}: {cause}", .path.display())]
    ReplayLine {
        /// The log file.
        path: PathBuf,
        /// 1-based line number.
        line: usize,
        /// What is wrong with it.
        cause: CodecError,
    },
}

/// The Linux link type of CAN devices (`ARPHRD_CAN`), as `/sys/class/net/<iface>/type` reports it.
pub const CAN_LINK_TYPE: &str = "280";

/// A CAN transport: send frames, wait for frames.
pub trait CanBus: Send {
    /// Sends one frame.
    fn send(&mut self, frame: &Frame) -> Result<(), BusError>;
    /// Waits up to `timeout` for one frame; `Ok(None)` when none arrived.
    fn recv(&mut self, timeout: Duration) -> Result<Option<Frame>, BusError>;
    /// The interface name, as it appears in logs.
    fn name(&self) -> &str;
    /// Records a frame a dry run would have sent (it is not sent). Only logging buses keep it.
    fn note_unsent(&mut self, frame: &Frame) -> Result<(), BusError> {
        let _ = frame;
        Ok(())
    }
}

impl<B: CanBus + ?Sized> CanBus for Box<B> {
    fn send(&mut self, frame: &Frame) -> Result<(), BusError> {
        (**self).send(frame)
    }
    fn recv(&mut self, timeout: Duration) -> Result<Option<Frame>, BusError> {
        (**self).recv(timeout)
    }
    fn name(&self) -> &str {
        (**self).name()
    }
    fn note_unsent(&mut self, frame: &Frame) -> Result<(), BusError> {
        (**self).note_unsent(frame)
    }
}

// ---------------------------------------------------------------------------------------------
// In-process pair
// ---------------------------------------------------------------------------------------------

/// One end of an in-process, lossless, point-to-point bus.
#[derive(Debug)]
pub struct InProcessBus {
    name: String,
    tx: Sender<Frame>,
    rx: Receiver<Frame>,
}

impl InProcessBus {
    /// Two connected ends: what one sends, the other receives.
    pub fn pair(name: &str) -> (InProcessBus, InProcessBus) {
        let (tx_a, rx_b) = channel();
        let (tx_b, rx_a) = channel();
        (
            InProcessBus {
                name: name.to_owned(),
                tx: tx_a,
                rx: rx_a,
            },
            InProcessBus {
                name: name.to_owned(),
                tx: tx_b,
                rx: rx_b,
            },
        )
    }
}

impl CanBus for InProcessBus {
    fn send(&mut self, frame: &Frame) -> Result<(), BusError> {
        self.tx
            .send(*frame)
            .map_err(|_| BusError::Closed(self.name.clone()))
    }

    fn recv(&mut self, timeout: Duration) -> Result<Option<Frame>, BusError> {
        match self.rx.recv_timeout(timeout) {
            Ok(f) => Ok(Some(f)),
            Err(RecvTimeoutError::Timeout) => Ok(None),
            Err(RecvTimeoutError::Disconnected) => Err(BusError::Closed(self.name.clone())),
        }
    }

    fn name(&self) -> &str {
        &self.name
    }
}

// ---------------------------------------------------------------------------------------------
// candump logging
// ---------------------------------------------------------------------------------------------

/// How often a [`LoggingBus`] flushes its file, so a crash loses at most this much of the log.
const LOG_FLUSH_PERIOD: Duration = Duration::from_millis(200);

/// Wraps a bus and writes every frame sent and received to a `candump -L` file.
pub struct LoggingBus<B: CanBus> {
    inner: B,
    path: PathBuf,
    out: BufWriter<File>,
    last_flush: Instant,
}

impl<B: CanBus> LoggingBus<B> {
    /// Creates (truncates) the log file; an unwritable path is an error before any frame moves.
    pub fn create(inner: B, path: &Path) -> Result<Self, BusError> {
        let file = File::create(path).map_err(|cause| BusError::Log {
            path: path.to_owned(),
            cause,
        })?;
        Ok(LoggingBus {
            inner,
            path: path.to_owned(),
            out: BufWriter::new(file),
            last_flush: Instant::now(),
        })
    }

    fn log(&mut self, frame: &Frame) -> Result<(), BusError> {
        let iface = self.inner.name().to_owned();
        self.log_as(frame, &iface)
    }

    fn log_as(&mut self, frame: &Frame, iface: &str) -> Result<(), BusError> {
        let t_s = SystemTime::now()
            .duration_since(UNIX_EPOCH)
            .map(|d| d.as_secs_f64())
            .unwrap_or(0.0);
        let line = codec::to_candump(frame, t_s, iface);
        let io = writeln!(self.out, "{line}").and_then(|()| {
            if self.last_flush.elapsed() >= LOG_FLUSH_PERIOD {
                self.last_flush = Instant::now();
                self.out.flush()
            } else {
                Ok(())
            }
        });
        io.map_err(|cause| BusError::Log {
            path: self.path.clone(),
            cause,
        })
    }

    /// Flushes the log to the file.
    pub fn flush(&mut self) -> Result<(), BusError> {
        self.out.flush().map_err(|cause| BusError::Log {
            path: self.path.clone(),
            cause,
        })
    }
}

/// Suffix of the interface name on the log lines of frames a dry run did not send.
pub const DRY_RUN_SUFFIX: &str = "-dry-run";

impl<B: CanBus> CanBus for LoggingBus<B> {
    fn send(&mut self, frame: &Frame) -> Result<(), BusError> {
        self.inner.send(frame)?;
        self.log(frame)
    }

    /// Logs the frame under `<iface>-dry-run`, so the log shows what a dry run would have sent
    /// apart from what went on the wire.
    fn note_unsent(&mut self, frame: &Frame) -> Result<(), BusError> {
        let iface = format!("{}{DRY_RUN_SUFFIX}", self.inner.name());
        self.log_as(frame, &iface)
    }

    fn recv(&mut self, timeout: Duration) -> Result<Option<Frame>, BusError> {
        let got = self.inner.recv(timeout)?;
        if let Some(f) = &got {
            self.log(f)?;
        }
        Ok(got)
    }

    fn name(&self) -> &str {
        self.inner.name()
    }
}

impl<B: CanBus> Drop for LoggingBus<B> {
    fn drop(&mut self) {
        // Best effort: a flush error at drop has nowhere to go; `flush` reports it when called.
        let _ = self.out.flush();
    }
}

// ---------------------------------------------------------------------------------------------
// Replay
// ---------------------------------------------------------------------------------------------

/// True for frames the host sends to the arm (the ones a replay must not play back as feedback).
pub fn is_host_frame(frame: &Frame) -> bool {
    decode_command(frame).is_some()
}

/// Reads a whole `candump -L` log; a malformed line is an error naming the file and line.
pub fn read_candump_log(path: &Path) -> Result<Vec<(f64, Frame)>, BusError> {
    let text = std::fs::read_to_string(path).map_err(|cause| BusError::ReplayIo {
        path: path.to_owned(),
        cause,
    })?;
    text.lines()
        .enumerate()
        .filter(|(_, l)| !l.trim().is_empty())
        .map(|(i, l)| {
            codec::parse_candump(l.trim())
                .map(|(t, _, f)| (t, f))
                .map_err(|cause| BusError::ReplayLine {
                    path: path.to_owned(),
                    line: i + 1,
                    cause,
                })
        })
        .collect()
}

/// Plays back the arm's frames of a recorded log at their recorded pace; what the host sends is
/// accepted and dropped. After the last frame, `recv` times out (the driver sees stale feedback).
pub struct ReplayBus {
    name: String,
    frames: std::vec::IntoIter<(f64, Frame)>,
    next: Option<(f64, Frame)>,
    t0_log_s: f64,
    t0: Instant,
}

impl ReplayBus {
    /// Loads the log; it is parsed completely before any frame is played.
    pub fn open(path: &Path) -> Result<Self, BusError> {
        let arm: Vec<(f64, Frame)> = read_candump_log(path)?
            .into_iter()
            .filter(|(_, f)| !is_host_frame(f))
            .collect();
        let t0_log_s = arm.first().map_or(0.0, |(t, _)| *t);
        let mut frames = arm.into_iter();
        let next = frames.next();
        Ok(ReplayBus {
            name: format!("replay:{}", path.display()),
            frames,
            next,
            t0_log_s,
            t0: Instant::now(),
        })
    }
}

impl CanBus for ReplayBus {
    fn send(&mut self, _frame: &Frame) -> Result<(), BusError> {
        Ok(())
    }

    fn recv(&mut self, timeout: Duration) -> Result<Option<Frame>, BusError> {
        let Some((t, frame)) = self.next else {
            std::thread::sleep(timeout);
            return Ok(None);
        };
        let due = self.t0 + Duration::from_secs_f64((t - self.t0_log_s).max(0.0));
        let now = Instant::now();
        if due > now + timeout {
            std::thread::sleep(timeout);
            return Ok(None);
        }
        std::thread::sleep(due.saturating_duration_since(now));
        self.next = self.frames.next();
        Ok(Some(frame))
    }

    fn name(&self) -> &str {
        &self.name
    }
}

// ---------------------------------------------------------------------------------------------
// SocketCAN
// ---------------------------------------------------------------------------------------------

/// Checks that `iface` exists under `sysfs_net` (normally `/sys/class/net`), is a CAN device and
/// is up, so a wrong name or a down link is a clear error instead of a silent socket.
pub fn check_interface(sysfs_net: &Path, iface: &str) -> Result<(), BusError> {
    let dir = sysfs_net.join(iface);
    if iface.is_empty() || iface.contains('/') || !dir.is_dir() {
        return Err(BusError::UnknownInterface {
            iface: iface.to_owned(),
            sysfs: dir,
        });
    }
    let read = |file: &str| {
        std::fs::read_to_string(dir.join(file))
            .map(|s| s.trim().to_owned())
            .map_err(|cause| BusError::Io {
                iface: iface.to_owned(),
                cause,
            })
    };
    let link_type = read("type")?;
    if link_type != CAN_LINK_TYPE {
        return Err(BusError::NotCan {
            iface: iface.to_owned(),
            link_type,
        });
    }
    let operstate = read("operstate")?;
    // CAN links report "up"; some drivers report "unknown" while working.
    if operstate != "up" && operstate != "unknown" {
        return Err(BusError::Down {
            iface: iface.to_owned(),
            operstate,
        });
    }
    Ok(())
}

/// A raw SocketCAN socket (Linux).
#[cfg(target_os = "linux")]
pub struct SocketCanBus {
    name: String,
    socket: socketcan::CanSocket,
}

#[cfg(target_os = "linux")]
impl SocketCanBus {
    /// Where Linux lists network interfaces.
    pub const SYSFS_NET: &'static str = "/sys/class/net";

    /// Opens `iface` after [`check_interface`].
    pub fn open(iface: &str) -> Result<Self, BusError> {
        use socketcan::Socket;
        check_interface(Path::new(Self::SYSFS_NET), iface)?;
        let socket = socketcan::CanSocket::open(iface).map_err(|cause| BusError::Io {
            iface: iface.to_owned(),
            cause,
        })?;
        Ok(SocketCanBus {
            name: iface.to_owned(),
            socket,
        })
    }

    fn io(&self, cause: std::io::Error) -> BusError {
        BusError::Io {
            iface: self.name.clone(),
            cause,
        }
    }
}

#[cfg(target_os = "linux")]
impl CanBus for SocketCanBus {
    fn send(&mut self, frame: &Frame) -> Result<(), BusError> {
        use socketcan::{EmbeddedFrame, Socket, StandardId};
        let id = StandardId::new(frame.id).ok_or_else(|| {
            self.io(std::io::Error::new(
                std::io::ErrorKind::InvalidInput,
                format!("ID {:#X} is not a standard ID", frame.id),
            ))
        })?;
        let out = socketcan::CanFrame::new(id, &frame.data).ok_or_else(|| {
            self.io(std::io::Error::new(
                std::io::ErrorKind::InvalidInput,
                "cannot build the frame",
            ))
        })?;
        self.socket.write_frame(&out).map_err(|e| self.io(e))
    }

    fn recv(&mut self, timeout: Duration) -> Result<Option<Frame>, BusError> {
        use socketcan::{EmbeddedFrame, Id, Socket};
        let deadline = Instant::now() + timeout;
        loop {
            let left = deadline.saturating_duration_since(Instant::now());
            if left.is_zero() {
                return Ok(None);
            }
            let got = match self.socket.read_frame_timeout(left) {
                Ok(f) => f,
                Err(e)
                    if matches!(
                        e.kind(),
                        std::io::ErrorKind::WouldBlock | std::io::ErrorKind::TimedOut
                    ) =>
                {
                    return Ok(None);
                }
                Err(e) => return Err(self.io(e)),
            };
            // Only standard-ID data frames are Piper frames; error and extended frames are skipped.
            if let (socketcan::CanFrame::Data(_), Id::Standard(id)) = (&got, got.id()) {
                let mut data = [0u8; codec::FRAME_LEN];
                let n = got.data().len().min(codec::FRAME_LEN);
                data[..n].copy_from_slice(&got.data()[..n]);
                return Ok(Some(Frame {
                    id: id.as_raw(),
                    data,
                }));
            }
        }
    }

    fn name(&self) -> &str {
        &self.name
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn fake_iface(root: &Path, name: &str, link_type: &str, operstate: &str) {
        let dir = root.join(name);
        std::fs::create_dir_all(&dir).unwrap();
        std::fs::write(dir.join("type"), format!("{link_type}\n")).unwrap();
        std::fs::write(dir.join("operstate"), format!("{operstate}\n")).unwrap();
    }

    #[test]
    fn interface_checks_name_the_problem() {
        let root = std::env::temp_dir().join(format!("torl-sysfs-{}", std::process::id()));
        fake_iface(&root, "can0", CAN_LINK_TYPE, "up");
        fake_iface(&root, "can1", CAN_LINK_TYPE, "down");
        fake_iface(&root, "eth0", "1", "up");
        assert!(check_interface(&root, "can0").is_ok());
        let down = check_interface(&root, "can1").unwrap_err();
        assert!(matches!(down, BusError::Down { .. }), "{down}");
        assert!(down.to_string().contains("ip link set can1 up"));
        assert!(matches!(
            check_interface(&root, "eth0"),
            Err(BusError::NotCan { .. })
        ));
        let missing = check_interface(&root, "can7").unwrap_err();
        assert!(matches!(missing, BusError::UnknownInterface { .. }));
        assert!(missing.to_string().contains("can7"));
        assert!(matches!(
            check_interface(&root, "../can0"),
            Err(BusError::UnknownInterface { .. })
        ));
        std::fs::remove_dir_all(&root).unwrap();
    }

    #[test]
    fn in_process_pair_is_connected_both_ways() {
        let (mut a, mut b) = InProcessBus::pair("t");
        let f = Frame {
            id: 0x2A1,
            data: [1, 2, 3, 4, 5, 6, 7, 8],
        };
        a.send(&f).unwrap();
        assert_eq!(b.recv(Duration::from_millis(10)).unwrap(), Some(f));
        assert_eq!(b.recv(Duration::from_millis(1)).unwrap(), None);
        b.send(&f).unwrap();
        assert_eq!(a.recv(Duration::from_millis(10)).unwrap(), Some(f));
        drop(a);
        assert!(matches!(b.send(&f), Err(BusError::Closed(_))));
    }
}
