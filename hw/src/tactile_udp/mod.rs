//! Tactile input for the rig over UDP: a small fixed packet, a receiver that hears one sender and
//! keeps its newest fresh sample, a sender, and the synthetic grip model the emulator uses.
//!
//! The Piper has no fingertip sensors. The rig's tactile pads come with their own vendor SDK, so a
//! separate bridge process reads the pads and sends one UDP datagram per sample to torl; torl never
//! links the vendor SDK. The emulator sends the same packets (from [`synthetic_grip_wrench`]), so
//! the receive path is exercised without pads.
//!
//! # Packet layout
//!
//! One datagram per sample, all multi-byte fields little-endian. Version 2 (what this build
//! sends):
//!
//! | Bytes        | Type          | Field                                                          |
//! |--------------|---------------|----------------------------------------------------------------|
//! | 0–3          | `[u8; 4]`     | magic `b"TRLT"`                                                |
//! | 4            | `u8`          | version, `2`                                                   |
//! | 5            | `u8`          | flags: bit 0 = taxels present, bit 1 = tag present; all other bits must be 0 |
//! | 6–7          | `[u8; 2]`     | reserved, sent as 0, ignored on receipt                        |
//! | 8–15         | `f64`         | `stamp_s`: sample time on the sender's clock, s                |
//! | 16–23        | `u64`         | `seq`: the sender's sequence number, 0 for its first packet, +1 per packet |
//! | 24–27        | `u32`         | `session`: drawn by the sender when it starts (tells a restarted sender from a replay) |
//! | 28–75        | `12 × f32`    | wrench `[L fx fy fz τx τy τz, R fx fy fz τx τy τz]`, N and N·m, each pad's frame |
//! | 76–1227      | `96 × 3 × f32`| only when flag bit 0 is set: taxel forces `[fx fy fz]`, N; left pad's 48 row-major, then the right pad's |
//! | last 32      | `[u8; 32]`    | only when flag bit 1 is set: HMAC-SHA256 under the shared key of every byte before it |
//!
//! A version-2 packet is 76 bytes, +1152 with taxels, +32 with a tag. Version 1 (still read) has
//! no `seq` or `session` (the wrench starts at byte 16: 64 bytes, 1216 with taxels) and no tag
//! bit. The key is shared as hexadecimal text ([`PacketKey::from_file`]).
//! [`decode_packet`] is total: any bytes give a packet or a [`PacketError`] naming the problem
//! (length, magic, version, flags, tag, or the first non-finite value). [`encode_packet`] never
//! clamps: a non-finite value, one that does not fit an `f32`, or a taxel list that is not
//! exactly 96 long is an error.
//!
//! # Who is heard
//!
//! The receiver binds loopback unless told otherwise, hears one sender (configured, or the first
//! one, announced), refuses old and replayed sequence numbers, and with a key refuses packets
//! without a valid tag; everything refused is counted ([`intake`] has the rules).
//!
//! # Clocks
//!
//! The sender's `stamp_s` travels in the packet but the host decides freshness: the receiver
//! records the [`Instant`](std::time::Instant) each accepted packet arrived, and
//! [`UdpTactileSource::latest`] expresses that arrival on the caller's clock as
//! `now_s − (time since arrival)`, returning nothing once the sample is older than
//! [`TactileUdpConfig::max_age_s`]. The two clocks never need to agree.

mod grip;
pub mod intake;
mod packet;
mod receive;
mod send;

pub use grip::{SyntheticGripConfig, synthetic_grip_wrench};
pub use intake::{Intake, IntakeConfig, IntakeCounters, Notice, Refusal};
pub use packet::{
    FLAG_TAG, FLAG_TAXELS, KeyError, MAGIC, MIN_KEY_LEN, PACKET_LEN, PACKET_LEN_V1, PacketError,
    PacketField, PacketKey, TAG_LEN, TAXEL_COUNT, TAXELS_LEN, TactilePacket, VERSION, VERSION_1,
    decode_packet, encode_packet,
};
pub use receive::{TactileMonitor, UdpTactileSource};
pub use send::TactileSender;

use crate::types::TactileFrame;
use serde::{Deserialize, Serialize};
use thiserror::Error;

/// The address the tactile input binds when none is given: loopback, so only a bridge on this
/// machine can reach it.
pub const DEFAULT_BIND: &str = "127.0.0.1:9870";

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
    /// A peer address does not parse.
    #[error("tactile peer `{given}` is not an IP:port address (e.g. 192.168.1.20:9871): {cause}")]
    BadPeer {
        /// The text given.
        given: String,
        /// Why it does not parse.
        cause: std::net::AddrParseError,
    },
}

/// Parses a `--tactile-peer` value (an `IP:port`; no name lookup, so what is locked is exact).
pub fn parse_peer(given: &str) -> Result<std::net::SocketAddr, TactileError> {
    given.parse().map_err(|cause| TactileError::BadPeer {
        given: given.to_owned(),
        cause,
    })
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

#[cfg(test)]
mod tests;
