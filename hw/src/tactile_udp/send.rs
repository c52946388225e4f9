//! The sending end (the emulator's pads, tests and pad bridges): numbers its packets and, with a
//! key, tags them.

use super::{PacketKey, TactileError, TactilePacket, encode_packet};
use std::net::{ToSocketAddrs, UdpSocket};
use std::sync::atomic::{AtomicU64, Ordering};

/// Sends tactile packets to one UDP address, as version 2: sequence numbers from 0, and a tag
/// when it has a key.
#[derive(Debug)]
pub struct TactileSender {
    socket: UdpSocket,
    target: String,
    key: Option<PacketKey>,
    next_seq: AtomicU64,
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
            next_seq: AtomicU64::new(0),
        })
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

    /// Numbers (the sender's next sequence number, whatever `packet.seq` says), encodes, tags
    /// and sends one packet. With no receiver listening, a later send may report the refusal
    /// (ICMP) as an error; senders that do not care may ignore it.
    pub fn send(&self, packet: &TactilePacket) -> Result<(), TactileError> {
        let numbered = TactilePacket {
            seq: Some(self.next_seq.fetch_add(1, Ordering::Relaxed)),
            ..packet.clone()
        };
        self.send_bytes(&encode_packet(&numbered, self.key.as_ref())?)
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
