//! The sending end (the emulator's pads, tests and pad bridges): numbers its packets and, with a
//! key, tags them.

use super::{PacketKey, TactileError, TactilePacket, encode_packet};
use std::net::{ToSocketAddrs, UdpSocket};
use std::sync::{Mutex, PoisonError};

/// Sends tactile packets to one UDP address, as version 2: a session drawn at start, sequence
/// numbers from 0, and a tag when it has a key.
#[derive(Debug)]
pub struct TactileSender {
    socket: UdpSocket,
    target: String,
    key: Option<PacketKey>,
    session: u32,
    next_seq: Mutex<u64>,
}

/// A session number for a sender starting now: the wall clock and the process id, mixed
/// (splitmix64). It only has to differ between a sender and its restart; it is not a secret.
fn draw_session() -> u32 {
    let nanos = std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .map_or(0, |d| d.as_nanos() as u64);
    let mut z = nanos ^ (u64::from(std::process::id()) << 32);
    z = z.wrapping_add(0x9E37_79B9_7F4A_7C15);
    z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
    z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
    (z ^ (z >> 31)) as u32
}

impl TactileSender {
    /// Opens a socket on an ephemeral port of the target's address family and connects it to
    /// `target` (e.g. `"127.0.0.1:9870"`).
    pub fn connect(target: &str) -> Result<Self, TactileError> {
        Self::connect_from(target, None, None)
    }

    /// [`connect`](Self::connect) with a key (packets are tagged) and, optionally, a fixed local
    /// address to send from (a bridge that restarts keeps the port a receiver has locked).
    pub fn connect_from(
        target: &str,
        local: Option<&str>,
        key: Option<PacketKey>,
    ) -> Result<Self, TactileError> {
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
        let any = if addr.is_ipv4() {
            "0.0.0.0:0"
        } else {
            "[::]:0"
        };
        let socket = UdpSocket::bind(local.unwrap_or(any)).map_err(connect_err)?;
        socket.connect(addr).map_err(connect_err)?;
        Ok(TactileSender {
            socket,
            target: target.to_owned(),
            key,
            session: draw_session(),
            next_seq: Mutex::new(0),
        })
    }

    /// The session this sender's packets carry.
    pub fn session(&self) -> u32 {
        self.session
    }

    /// The local address packets leave from.
    pub fn local_addr(&self) -> Result<std::net::SocketAddr, TactileError> {
        self.socket
            .local_addr()
            .map_err(|cause| TactileError::Connect {
                target: self.target.clone(),
                cause,
            })
    }

    /// Numbers (this sender's session and next sequence number, whatever `packet` says),
    /// encodes, tags and sends one packet; a packet that does not encode uses no number. With no
    /// receiver listening, a later send may report the refusal (ICMP) as an error; senders that
    /// do not care may ignore it.
    pub fn send(&self, packet: &TactilePacket) -> Result<(), TactileError> {
        let mut next = self.next_seq.lock().unwrap_or_else(PoisonError::into_inner);
        let numbered = TactilePacket {
            seq: Some(*next),
            session: self.session,
            ..packet.clone()
        };
        let bytes = encode_packet(&numbered, self.key.as_ref())?;
        *next += 1;
        drop(next);
        self.send_bytes(&bytes)
    }

    /// Sends raw bytes as one datagram (for tests and diagnostics: e.g. a malformed, replayed or
    /// version-1 packet).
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
