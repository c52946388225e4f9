//! Tactile input for the rig over UDP: a small fixed packet, a receiver that keeps the newest
//! sample, a sender, and the synthetic grip model the emulator uses.
//!
//! The Piper has no fingertip sensors. The rig's tactile pads come with their own vendor SDK, so a
//! separate bridge process reads the pads and sends one UDP datagram per sample to torl; torl never
//! links the vendor SDK. The emulator sends the same packets (from [`synthetic_grip_wrench`]), so
//! the receive path is exercised without pads.
//!
//! # Packet layout (version 1)
//!
//! One datagram per sample, all multi-byte fields little-endian:
//!
//! | Bytes        | Type          | Field                                                          |
//! |--------------|---------------|----------------------------------------------------------------|
//! | 0–3          | `[u8; 4]`     | magic `b"TRLT"`                                                |
//! | 4            | `u8`          | version, `1`                                                   |
//! | 5            | `u8`          | flags: bit 0 = taxels present; all other bits must be 0        |
//! | 6–7          | `[u8; 2]`     | reserved, sent as 0, ignored on receipt                        |
//! | 8–15         | `f64`         | `stamp_s`: sample time on the sender's clock, s                |
//! | 16–63        | `12 × f32`    | wrench `[L fx fy fz τx τy τz, R fx fy fz τx τy τz]`, N and N·m, each pad's frame |
//! | 64–1215      | `96 × 3 × f32`| only when flag bit 0 is set: taxel forces `[fx fy fz]`, N; left pad's 48 row-major, then the right pad's |
//!
//! A packet is exactly [`PACKET_LEN`] (64) bytes, or [`PACKET_LEN_WITH_TAXELS`] (1216) with taxels.
//! [`decode_packet`] is total: any bytes give a packet or a [`PacketError`] naming the problem
//! (length, magic, version, flags, or the first non-finite value). [`encode_packet`] never clamps: a
//! non-finite value, one that does not fit an `f32`, or a taxel list that is not exactly 96 long is
//! an error.
//!
//! # Clocks
//!
//! The sender's `stamp_s` travels in the packet but the host decides freshness: the receiver
//! records the [`Instant`] each valid packet arrived, and [`UdpTactileSource::latest`] expresses
//! that arrival on the caller's clock as `now_s − (time since arrival)`, returning nothing once the
//! sample is older than [`TactileUdpConfig::max_age_s`]. The two clocks never need to agree.

use crate::types::{TAXELS_PER_PAD, TactileFrame, WRENCH_DIM};
use serde::{Deserialize, Serialize};
use std::fmt;
use std::net::{SocketAddr, ToSocketAddrs, UdpSocket};
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::sync::{Arc, Mutex, PoisonError};
use std::thread::JoinHandle;
use std::time::{Duration, Instant};
use thiserror::Error;

/// Packet magic, bytes 0–3.
pub const MAGIC: [u8; 4] = *b"TRLT";
/// The packet version this build writes and reads, byte 4.
pub const VERSION: u8 = 1;
/// Flag bit (byte 5): the packet carries taxel forces.
pub const FLAG_TAXELS: u8 = 1 << 0;
/// Taxels in a packet that carries them: both pads.
pub const TAXEL_COUNT: usize = 2 * TAXELS_PER_PAD;
/// Length of a packet without taxels, bytes.
pub const PACKET_LEN: usize = STAMP_END + WRENCH_DIM * F32_LEN;
/// Length of a packet with taxels, bytes.
pub const PACKET_LEN_WITH_TAXELS: usize = PACKET_LEN + TAXEL_COUNT * 3 * F32_LEN;

const F32_LEN: usize = 4;
const VERSION_AT: usize = 4;
const FLAGS_AT: usize = 5;
const STAMP_AT: usize = 8;
const STAMP_END: usize = STAMP_AT + 8;
/// Receive buffer: larger than the largest valid packet, so an oversized datagram is seen as one.
const RECV_BUF_LEN: usize = 2048;
/// How long the receiver thread blocks in one `recv`; bounds how long dropping the source takes.
const RECV_POLL: Duration = Duration::from_millis(50);
/// Pause after an unexpected socket error, so a persistent one does not spin the thread.
const ERROR_BACKOFF: Duration = Duration::from_millis(10);

// ---------------------------------------------------------------------------------------------
// Packet
// ---------------------------------------------------------------------------------------------

/// One tactile sample as it travels in a packet.
#[derive(Debug, Clone, PartialEq)]
pub struct TactilePacket {
    /// Sample time on the sender's clock, s (kept for logs; the host clock decides freshness).
    pub stamp_s: f64,
    /// Fingertip wrench `[L fx fy fz τx τy τz, R ...]` in each pad's frame, N and N·m.
    pub wrench: [f64; WRENCH_DIM],
    /// Per-taxel force `[fx, fy, fz]`, N: exactly [`TAXEL_COUNT`] entries (left pad row-major, then
    /// right) when present.
    pub taxels_n: Option<Vec<[f64; 3]>>,
}

impl TactilePacket {
    /// The sample as a [`TactileFrame`] stamped `stamp_s` (caller's clock); no taxels → empty list.
    pub fn to_frame(&self, stamp_s: f64) -> TactileFrame {
        TactileFrame {
            stamp_s,
            wrench: self.wrench,
            taxels_n: self.taxels_n.clone().unwrap_or_default(),
        }
    }
}

/// A value's place in a packet, for error messages.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum PacketField {
    /// `stamp_s`.
    Stamp,
    /// `wrench[i]`.
    Wrench(usize),
    /// `taxels_n[taxel][axis]`.
    Taxel {
        /// Taxel index, 0..96 (left pad 0..48).
        taxel: usize,
        /// Force component, 0..3 (x, y, z).
        axis: usize,
    },
}

impl fmt::Display for PacketField {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            PacketField::Stamp => write!(f, "stamp_s"),
            PacketField::Wrench(i) => write!(f, "wrench[{i}]"),
            PacketField::Taxel { taxel, axis } => write!(f, "taxels_n[{taxel}][{axis}]"),
        }
    }
}

/// Why bytes are not a tactile packet, or a packet cannot be encoded.
#[derive(Debug, Clone, PartialEq, Error)]
pub enum PacketError {
    /// The datagram length does not match its flags (or is shorter than a header).
    #[error("tactile packet is {got} bytes, expected {expected}")]
    WrongLength {
        /// The length the flags call for (64 when the header itself is cut short).
        expected: usize,
        /// The length received.
        got: usize,
    },
    /// Bytes 0–3 are not `b"TRLT"`.
    #[error("tactile packet magic is b\"{}\", expected b\"TRLT\"", .got.escape_ascii())]
    BadMagic {
        /// The four bytes received.
        got: [u8; 4],
    },
    /// Byte 4 is not a version this build reads.
    #[error("tactile packet version {got} is not supported (this build reads version {VERSION})")]
    UnsupportedVersion {
        /// The version received.
        got: u8,
    },
    /// Byte 5 has bits other than bit 0 set.
    #[error("tactile packet flags {flags:#04x} set unknown bits {:#04x}", .flags & !FLAG_TAXELS)]
    UnknownFlags {
        /// The flags byte received.
        flags: u8,
    },
    /// A value is NaN or infinite.
    #[error("tactile packet {field} = {value} is not finite")]
    NonFinite {
        /// Where the value is.
        field: PacketField,
        /// The value.
        value: f64,
    },
    /// Encoding only: a finite value does not fit an `f32`.
    #[error("tactile packet {field} = {value} does not fit an f32")]
    NotF32 {
        /// Where the value is.
        field: PacketField,
        /// The value.
        value: f64,
    },
    /// Encoding only: taxels are present but not exactly [`TAXEL_COUNT`].
    #[error("tactile packet taxels_n has {got} entries, a packet carries exactly {TAXEL_COUNT}")]
    WrongTaxelCount {
        /// The number of taxels given.
        got: usize,
    },
}

/// Encodes a packet in the version-1 layout (module docs).
///
/// Errors for a non-finite value, a value that does not fit an `f32`, or a taxel list that is not
/// exactly [`TAXEL_COUNT`] long; nothing is clamped.
pub fn encode_packet(packet: &TactilePacket) -> Result<Vec<u8>, PacketError> {
    if !packet.stamp_s.is_finite() {
        return Err(PacketError::NonFinite {
            field: PacketField::Stamp,
            value: packet.stamp_s,
        });
    }
    let taxels = match &packet.taxels_n {
        Some(t) if t.len() != TAXEL_COUNT => {
            return Err(PacketError::WrongTaxelCount { got: t.len() });
        }
        other => other.as_deref(),
    };
    let (flags, len) = match taxels {
        Some(_) => (FLAG_TAXELS, PACKET_LEN_WITH_TAXELS),
        None => (0, PACKET_LEN),
    };
    let mut out = Vec::with_capacity(len);
    out.extend_from_slice(&MAGIC);
    out.extend_from_slice(&[VERSION, flags, 0, 0]);
    out.extend_from_slice(&packet.stamp_s.to_le_bytes());
    for (i, &v) in packet.wrench.iter().enumerate() {
        out.extend_from_slice(&to_f32(v, PacketField::Wrench(i))?.to_le_bytes());
    }
    for (taxel, force) in taxels.unwrap_or_default().iter().enumerate() {
        for (axis, &v) in force.iter().enumerate() {
            let field = PacketField::Taxel { taxel, axis };
            out.extend_from_slice(&to_f32(v, field)?.to_le_bytes());
        }
    }
    Ok(out)
}

/// Decodes one datagram; total (any bytes give a packet or an error, never a panic).
///
/// Checks, in order: at least a header, magic, version, flags, the exact length for those flags,
/// then that every value is finite (the first offender is named). Reserved bytes 6–7 are ignored.
pub fn decode_packet(bytes: &[u8]) -> Result<TactilePacket, PacketError> {
    let wrong_length = |expected| PacketError::WrongLength {
        expected,
        got: bytes.len(),
    };
    if bytes.len() < STAMP_AT {
        // Too short to read the flags: report the shortest valid length.
        return Err(wrong_length(PACKET_LEN));
    }
    let magic = [bytes[0], bytes[1], bytes[2], bytes[3]];
    if magic != MAGIC {
        return Err(PacketError::BadMagic { got: magic });
    }
    if bytes[VERSION_AT] != VERSION {
        return Err(PacketError::UnsupportedVersion {
            got: bytes[VERSION_AT],
        });
    }
    let flags = bytes[FLAGS_AT];
    if flags & !FLAG_TAXELS != 0 {
        return Err(PacketError::UnknownFlags { flags });
    }
    let has_taxels = flags & FLAG_TAXELS != 0;
    let expected = if has_taxels {
        PACKET_LEN_WITH_TAXELS
    } else {
        PACKET_LEN
    };
    if bytes.len() != expected {
        return Err(wrong_length(expected));
    }

    let mut stamp = [0u8; 8];
    stamp.copy_from_slice(&bytes[STAMP_AT..STAMP_END]);
    let stamp_s = f64::from_le_bytes(stamp);
    if !stamp_s.is_finite() {
        return Err(PacketError::NonFinite {
            field: PacketField::Stamp,
            value: stamp_s,
        });
    }
    let mut values = bytes[STAMP_END..].chunks_exact(F32_LEN).map(|c| {
        let mut b = [0u8; F32_LEN];
        b.copy_from_slice(c);
        f64::from(f32::from_le_bytes(b))
    });
    let mut next = |field: PacketField| -> Result<f64, PacketError> {
        // The length check above guarantees enough values; a missing one reads as NaN.
        let value = values.next().unwrap_or(f64::NAN);
        if value.is_finite() {
            Ok(value)
        } else {
            Err(PacketError::NonFinite { field, value })
        }
    };
    let mut wrench = [0.0; WRENCH_DIM];
    for (i, w) in wrench.iter_mut().enumerate() {
        *w = next(PacketField::Wrench(i))?;
    }
    let taxels_n = if has_taxels {
        let mut taxels = Vec::with_capacity(TAXEL_COUNT);
        for taxel in 0..TAXEL_COUNT {
            let mut force = [0.0; 3];
            for (axis, f) in force.iter_mut().enumerate() {
                *f = next(PacketField::Taxel { taxel, axis })?;
            }
            taxels.push(force);
        }
        Some(taxels)
    } else {
        None
    };
    Ok(TactilePacket {
        stamp_s,
        wrench,
        taxels_n,
    })
}

fn to_f32(value: f64, field: PacketField) -> Result<f32, PacketError> {
    if !value.is_finite() {
        return Err(PacketError::NonFinite { field, value });
    }
    let v = value as f32;
    if v.is_finite() {
        Ok(v)
    } else {
        Err(PacketError::NotF32 { field, value })
    }
}

// ---------------------------------------------------------------------------------------------
// Receiving and sending
// ---------------------------------------------------------------------------------------------

/// A tactile sensor as the control loop sees it.
pub trait TactileSource: Send {
    /// The newest sample if it is fresh, stamped on the caller's clock (`now_s`, s); `None` when
    /// there is none yet or it is too old.
    fn latest(&mut self, now_s: f64) -> Option<TactileFrame>;
}

/// Settings of [`UdpTactileSource`].
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct TactileUdpConfig {
    /// Samples that arrived longer ago than this are not returned, s. Default 0.1.
    pub max_age_s: f64,
}

impl Default for TactileUdpConfig {
    fn default() -> Self {
        TactileUdpConfig { max_age_s: 0.1 }
    }
}

/// Why the tactile UDP link could not be set up or used.
#[derive(Debug, Error)]
pub enum TactileError {
    /// The receive socket could not be bound or configured.
    #[error("cannot bind tactile UDP socket on `{addr}`: {cause}")]
    Bind {
        /// The address given.
        addr: String,
        /// The OS error.
        cause: std::io::Error,
    },
    /// The send socket could not be set up for the target.
    #[error("cannot open tactile UDP link to `{target}`: {cause}")]
    Connect {
        /// The target address given.
        target: String,
        /// The OS error.
        cause: std::io::Error,
    },
    /// A packet could not be sent.
    #[error("cannot send tactile packet to `{target}`: {cause}")]
    Send {
        /// The target address.
        target: String,
        /// The OS error.
        cause: std::io::Error,
    },
    /// The packet could not be encoded.
    #[error(transparent)]
    Packet(#[from] PacketError),
    /// The receiver thread could not be started.
    #[error("cannot start the tactile UDP receiver thread: {0}")]
    Thread(std::io::Error),
    /// A configuration value is out of range.
    #[error("tactile UDP config {field} = {value} must be finite and > 0")]
    InvalidConfig {
        /// The field name.
        field: &'static str,
        /// Its value.
        value: f64,
    },
}

/// The newest valid packet and the host instant it arrived.
type Slot = Arc<Mutex<Option<(TactilePacket, Instant)>>>;

/// Receives tactile packets on a UDP socket.
///
/// [`bind`](Self::bind) starts a receiver thread that blocks on the socket, decodes every datagram,
/// keeps the newest valid one (by arrival) with its arrival [`Instant`], and counts and drops the
/// malformed ones. Dropping the source stops and joins the thread (within about 50 ms).
#[derive(Debug)]
pub struct UdpTactileSource {
    config: TactileUdpConfig,
    local_addr: SocketAddr,
    slot: Slot,
    malformed: Arc<AtomicU64>,
    received: Arc<AtomicU64>,
    stop: Arc<AtomicBool>,
    thread: Option<JoinHandle<()>>,
}

impl UdpTactileSource {
    /// Binds `addr` (e.g. `"0.0.0.0:9870"`, or port 0 for any free port) and starts receiving.
    pub fn bind(addr: &str, config: TactileUdpConfig) -> Result<Self, TactileError> {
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
        let slot: Slot = Arc::default();
        let malformed = Arc::new(AtomicU64::new(0));
        let received = Arc::new(AtomicU64::new(0));
        let stop = Arc::new(AtomicBool::new(false));
        let thread = {
            let (slot, malformed, received, stop) = (
                slot.clone(),
                malformed.clone(),
                received.clone(),
                stop.clone(),
            );
            std::thread::Builder::new()
                .name("tactile-udp".into())
                .spawn(move || receive_loop(&socket, &slot, &malformed, &received, &stop))
                .map_err(TactileError::Thread)?
        };
        Ok(UdpTactileSource {
            config,
            local_addr,
            slot,
            malformed,
            received,
            stop,
            thread: Some(thread),
        })
    }

    /// The bound address (with the actual port when bound to port 0).
    pub fn local_addr(&self) -> SocketAddr {
        self.local_addr
    }

    /// Datagrams dropped because they did not decode.
    pub fn malformed_packets(&self) -> u64 {
        self.malformed.load(Ordering::Relaxed)
    }

    /// Valid packets received.
    pub fn packets_received(&self) -> u64 {
        self.received.load(Ordering::Relaxed)
    }

    /// The newest valid packet as sent (sender's stamp) and how long ago it arrived, fresh or not.
    pub fn latest_packet(&self) -> Option<(TactilePacket, Duration)> {
        let slot = self.slot.lock().unwrap_or_else(PoisonError::into_inner);
        slot.as_ref().map(|(p, at)| (p.clone(), at.elapsed()))
    }
}

impl TactileSource for UdpTactileSource {
    /// The newest packet stamped `now_s − age`, where age is the time since it arrived; `None` when
    /// nothing arrived yet or age exceeds `max_age_s`.
    fn latest(&mut self, now_s: f64) -> Option<TactileFrame> {
        let slot = self.slot.lock().unwrap_or_else(PoisonError::into_inner);
        let (packet, arrived) = slot.as_ref()?;
        fresh_frame(
            packet,
            arrived.elapsed().as_secs_f64(),
            now_s,
            self.config.max_age_s,
        )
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

/// The freshness rule: a packet that arrived `age_s` ago is returned, stamped `now_s − age_s`, while
/// `age_s ≤ max_age_s`.
pub fn fresh_frame(
    packet: &TactilePacket,
    age_s: f64,
    now_s: f64,
    max_age_s: f64,
) -> Option<TactileFrame> {
    (age_s <= max_age_s).then(|| packet.to_frame(now_s - age_s))
}

fn receive_loop(
    socket: &UdpSocket,
    slot: &Mutex<Option<(TactilePacket, Instant)>>,
    malformed: &AtomicU64,
    received: &AtomicU64,
    stop: &AtomicBool,
) {
    let mut buf = [0u8; RECV_BUF_LEN];
    while !stop.load(Ordering::Relaxed) {
        match socket.recv(&mut buf) {
            Ok(n) => {
                let at = Instant::now();
                match decode_packet(&buf[..n]) {
                    Ok(packet) => {
                        *slot.lock().unwrap_or_else(PoisonError::into_inner) = Some((packet, at));
                        received.fetch_add(1, Ordering::Relaxed);
                    }
                    Err(_) => {
                        malformed.fetch_add(1, Ordering::Relaxed);
                    }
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

/// Sends tactile packets to one UDP address (the emulator, tests and pad bridges use it).
#[derive(Debug)]
pub struct TactileSender {
    socket: UdpSocket,
    target: String,
}

impl TactileSender {
    /// Opens an unbound-port socket of the target's address family and connects it to `target`
    /// (e.g. `"127.0.0.1:9870"`).
    pub fn connect(target: &str) -> Result<Self, TactileError> {
        let connect_err = |cause| TactileError::Connect {
            target: target.to_owned(),
            cause,
        };
        let addr = target
            .to_socket_addrs()
            .map_err(connect_err)?
            .next()
            .ok_or_else(|| {
                connect_err(std::io::Error::new(
                    std::io::ErrorKind::NotFound,
                    "the address resolves to nothing",
                ))
            })?;
        let local = if addr.is_ipv4() {
            "0.0.0.0:0"
        } else {
            "[::]:0"
        };
        let socket = UdpSocket::bind(local).map_err(connect_err)?;
        socket.connect(addr).map_err(connect_err)?;
        Ok(TactileSender {
            socket,
            target: target.to_owned(),
        })
    }

    /// Encodes and sends one packet. With no receiver listening, a later send may report the
    /// refusal (ICMP) as an error; senders that do not care may ignore it.
    pub fn send(&self, packet: &TactilePacket) -> Result<(), TactileError> {
        self.send_bytes(&encode_packet(packet)?)
    }

    /// Sends raw bytes as one datagram (for tests and diagnostics: e.g. a malformed packet).
    pub fn send_bytes(&self, bytes: &[u8]) -> Result<(), TactileError> {
        self.socket
            .send(bytes)
            .map(|_| ())
            .map_err(|cause| TactileError::Send {
                target: self.target.clone(),
                cause,
            })
    }
}

// ---------------------------------------------------------------------------------------------
// Synthetic grip model
// ---------------------------------------------------------------------------------------------

/// Parameters of [`synthetic_grip_wrench`].
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct SyntheticGripConfig {
    /// Width of the object between the jaws: the opening at which the pads touch it, m. Default 0.04.
    pub contact_stroke_m: f64,
    /// Contact stiffness: normal force per metre of squeeze, N/m. Default 400.
    pub stiffness_n_per_m: f64,
}

impl Default for SyntheticGripConfig {
    fn default() -> Self {
        SyntheticGripConfig {
            contact_stroke_m: 0.04,
            stiffness_n_per_m: 400.0,
        }
    }
}

impl SyntheticGripConfig {
    /// [`synthetic_grip_wrench`] with these parameters.
    pub fn wrench(&self, stroke_m: f64) -> [f64; WRENCH_DIM] {
        synthetic_grip_wrench(stroke_m, self.contact_stroke_m, self.stiffness_n_per_m)
    }

    /// A packet (no taxels) for gripper opening `stroke_m`, stamped `stamp_s` on the sender's clock.
    pub fn packet(&self, stamp_s: f64, stroke_m: f64) -> TactilePacket {
        TactilePacket {
            stamp_s,
            wrench: self.wrench(stroke_m),
            taxels_n: None,
        }
    }
}

/// Index of the left pad's normal force (`L fz`) in the wrench.
const LEFT_FZ: usize = 2;
/// Index of the right pad's normal force (`R fz`) in the wrench.
const RIGHT_FZ: usize = 8;

/// The wrench of an object of width `contact_stroke_m` squeezed by a gripper opened `stroke_m`
/// (both m): below contact each pad feels `stiffness_n_per_m × (contact − stroke)` N along +z of its
/// own frame and nothing else; at or above contact (or for NaN input) the wrench is zero.
pub fn synthetic_grip_wrench(
    stroke_m: f64,
    contact_stroke_m: f64,
    stiffness_n_per_m: f64,
) -> [f64; WRENCH_DIM] {
    let mut w = [0.0; WRENCH_DIM];
    if stroke_m < contact_stroke_m {
        let f = stiffness_n_per_m * (contact_stroke_m - stroke_m);
        w[LEFT_FZ] = f;
        w[RIGHT_FZ] = f;
    }
    w
}

#[cfg(test)]
mod tests {
    use super::*;

    fn packet(taxels: bool) -> TactilePacket {
        TactilePacket {
            stamp_s: 1234.5678,
            wrench: std::array::from_fn(|i| i as f64 * 0.25 - 1.0),
            taxels_n: taxels.then(|| {
                (0..TAXEL_COUNT)
                    .map(|i| [i as f64 * 0.5, -(i as f64), 0.125])
                    .collect()
            }),
        }
    }

    #[test]
    fn round_trip_without_taxels() {
        let p = packet(false);
        let bytes = encode_packet(&p).unwrap();
        assert_eq!(bytes.len(), PACKET_LEN);
        assert_eq!(bytes.len(), 64);
        assert_eq!(&bytes[0..4], b"TRLT");
        assert_eq!(&bytes[4..8], &[1, 0, 0, 0]);
        assert_eq!(&bytes[8..16], &1234.5678_f64.to_le_bytes());
        assert_eq!(&bytes[16..20], &(-1.0_f32).to_le_bytes());
        assert_eq!(decode_packet(&bytes).unwrap(), p);
    }

    #[test]
    fn round_trip_with_taxels() {
        let p = packet(true);
        let bytes = encode_packet(&p).unwrap();
        assert_eq!(bytes.len(), PACKET_LEN_WITH_TAXELS);
        assert_eq!(bytes.len(), 1216);
        assert_eq!(bytes[5], FLAG_TAXELS);
        // Taxel 1 starts right after the first taxel: x = 0.5.
        assert_eq!(&bytes[76..80], &0.5_f32.to_le_bytes());
        assert_eq!(decode_packet(&bytes).unwrap(), p);
    }

    #[test]
    fn values_travel_as_f32() {
        let mut p = packet(false);
        p.wrench[3] = 0.1;
        let back = decode_packet(&encode_packet(&p).unwrap()).unwrap();
        assert_eq!(back.wrench[3], f64::from(0.1_f32));
        assert_eq!(back.stamp_s, p.stamp_s, "the stamp stays f64");
    }

    #[test]
    fn wrong_length_names_expected_and_got() {
        let bytes = encode_packet(&packet(false)).unwrap();
        assert_eq!(
            decode_packet(&bytes[..63]),
            Err(PacketError::WrongLength {
                expected: 64,
                got: 63
            })
        );
        assert_eq!(
            decode_packet(&bytes[..3]),
            Err(PacketError::WrongLength {
                expected: 64,
                got: 3
            })
        );
        assert_eq!(
            decode_packet(&[]),
            Err(PacketError::WrongLength {
                expected: 64,
                got: 0
            })
        );
        let mut flagged = bytes.clone();
        flagged[5] = FLAG_TAXELS;
        let err = decode_packet(&flagged).unwrap_err();
        assert_eq!(
            err,
            PacketError::WrongLength {
                expected: 1216,
                got: 64
            }
        );
        assert!(err.to_string().contains("64 bytes, expected 1216"), "{err}");
        let with = encode_packet(&packet(true)).unwrap();
        let mut longer = with.clone();
        longer.push(0);
        assert_eq!(
            decode_packet(&longer),
            Err(PacketError::WrongLength {
                expected: 1216,
                got: 1217
            })
        );
    }

    #[test]
    fn header_errors_name_the_problem() {
        let good = encode_packet(&packet(false)).unwrap();
        let mut b = good.clone();
        b[0..4].copy_from_slice(b"TRLX");
        let err = decode_packet(&b).unwrap_err();
        assert_eq!(err, PacketError::BadMagic { got: *b"TRLX" });
        assert!(err.to_string().contains("TRLX"), "{err}");

        let mut b = good.clone();
        b[4] = 2;
        let err = decode_packet(&b).unwrap_err();
        assert_eq!(err, PacketError::UnsupportedVersion { got: 2 });
        assert!(err.to_string().contains("version 2"), "{err}");

        let mut b = good.clone();
        b[5] = 0x05;
        let err = decode_packet(&b).unwrap_err();
        assert_eq!(err, PacketError::UnknownFlags { flags: 0x05 });
        assert!(err.to_string().contains("0x04"), "{err}");

        let mut b = good;
        b[6] = 0xFF;
        assert!(decode_packet(&b).is_ok(), "reserved bytes are ignored");
    }

    #[test]
    fn non_finite_values_are_named() {
        let good = encode_packet(&packet(true)).unwrap();
        let mut b = good.clone();
        b[8..16].copy_from_slice(&f64::NAN.to_le_bytes());
        assert!(matches!(
            decode_packet(&b),
            Err(PacketError::NonFinite {
                field: PacketField::Stamp,
                ..
            })
        ));

        let mut b = good.clone();
        b[16 + 4 * 7..16 + 4 * 8].copy_from_slice(&f32::INFINITY.to_le_bytes());
        let err = decode_packet(&b).unwrap_err();
        assert!(matches!(
            err,
            PacketError::NonFinite {
                field: PacketField::Wrench(7),
                ..
            }
        ));
        assert!(err.to_string().contains("wrench[7] = inf"), "{err}");

        // taxels_n[5][2]: float index 5 * 3 + 2 after the wrench.
        let at = PACKET_LEN + 4 * (5 * 3 + 2);
        let mut b = good;
        b[at..at + 4].copy_from_slice(&f32::NAN.to_le_bytes());
        let err = decode_packet(&b).unwrap_err();
        assert!(matches!(
            err,
            PacketError::NonFinite {
                field: PacketField::Taxel { taxel: 5, axis: 2 },
                ..
            }
        ));
        assert!(err.to_string().contains("taxels_n[5][2]"), "{err}");
    }

    #[test]
    fn encoding_refuses_what_it_cannot_carry() {
        let mut p = packet(true);
        p.taxels_n = Some(vec![[0.0; 3]; 95]);
        assert_eq!(
            encode_packet(&p),
            Err(PacketError::WrongTaxelCount { got: 95 })
        );
        let mut p = packet(false);
        p.wrench[11] = f64::NAN;
        assert!(matches!(
            encode_packet(&p),
            Err(PacketError::NonFinite {
                field: PacketField::Wrench(11),
                ..
            })
        ));
        let mut p = packet(false);
        p.wrench[0] = 1e300;
        assert!(matches!(
            encode_packet(&p),
            Err(PacketError::NotF32 {
                field: PacketField::Wrench(0),
                ..
            })
        ));
        let mut p = packet(false);
        p.stamp_s = f64::INFINITY;
        assert!(matches!(
            encode_packet(&p),
            Err(PacketError::NonFinite {
                field: PacketField::Stamp,
                ..
            })
        ));
    }

    #[test]
    fn decoding_is_total_on_arbitrary_bytes() {
        use rand::{Rng, SeedableRng};
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(7);
        let good = encode_packet(&packet(true)).unwrap();
        for _ in 0..2000 {
            let len = rng.random_range(0..1300);
            let mut b: Vec<u8> = (0..len).map(|_| rng.random()).collect();
            if rng.random_bool(0.5) {
                b = good.clone();
                let i = rng.random_range(0..b.len());
                b[i] = rng.random();
            }
            let _ = decode_packet(&b);
        }
    }

    #[test]
    fn freshness_rule_and_stamp_on_caller_clock() {
        let p = packet(false);
        let f = fresh_frame(&p, 0.03, 10.0, 0.1).unwrap();
        assert!((f.stamp_s - 9.97).abs() < 1e-12);
        assert_eq!(f.wrench, p.wrench);
        assert!(f.taxels_n.is_empty());
        assert!(fresh_frame(&p, 0.1, 10.0, 0.1).is_some());
        assert!(fresh_frame(&p, 0.1001, 10.0, 0.1).is_none());
        let t = packet(true);
        assert_eq!(
            fresh_frame(&t, 0.0, 1.0, 0.1).unwrap().taxels_n.len(),
            TAXEL_COUNT
        );
    }

    #[test]
    fn synthetic_grip_squeezes_both_pads_along_z() {
        let cfg = SyntheticGripConfig::default();
        assert_eq!(cfg.contact_stroke_m, 0.04);
        assert_eq!(cfg.stiffness_n_per_m, 400.0);
        assert_eq!(cfg.wrench(0.05), [0.0; WRENCH_DIM]);
        assert_eq!(cfg.wrench(0.04), [0.0; WRENCH_DIM]);
        let w = cfg.wrench(0.03);
        let mut expected = [0.0; WRENCH_DIM];
        expected[2] = 4.0;
        expected[8] = 4.0;
        for (a, b) in w.iter().zip(&expected) {
            assert!((a - b).abs() < 1e-12, "{w:?}");
        }
        assert_eq!(synthetic_grip_wrench(f64::NAN, 0.04, 400.0), [0.0; 12]);
        let p = cfg.packet(2.0, 0.03);
        assert_eq!(p.wrench, w);
        assert!(p.taxels_n.is_none());
    }

    #[test]
    fn config_default_and_validation() {
        assert_eq!(TactileUdpConfig::default().max_age_s, 0.1);
        let err =
            UdpTactileSource::bind("127.0.0.1:0", TactileUdpConfig { max_age_s: 0.0 }).unwrap_err();
        assert!(matches!(
            err,
            TactileError::InvalidConfig {
                field: "max_age_s",
                ..
            }
        ));
    }

    #[test]
    fn bind_error_names_the_address() {
        let err =
            UdpTactileSource::bind("not-an-address", TactileUdpConfig::default()).unwrap_err();
        assert!(err.to_string().contains("not-an-address"), "{err}");
    }
}
