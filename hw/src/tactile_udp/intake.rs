//! Which datagrams the rig accepts: one sender, sequence numbers that move forward, valid tags.
//!
//! A pure state machine (no socket, no clock): the receiver thread offers it each datagram with
//! its sender's address, and keeps what it accepts. The rules, in order:
//!
//! 1. **One sender.** With a configured peer only that address (IP and port) is heard. Without
//!    one, the first sender of a *valid* packet is locked in (so junk cannot take the lock) and
//!    announced ([`Notice::Locked`]). Datagrams from anyone else are counted as `foreign` and
//!    dropped; the first other sender is announced once ([`Notice::SecondSender`]). A bridge that
//!    restarts on another source port is therefore refused until torl restarts: its samples go
//!    stale, and the driver refuses to move on stale feedback. Bridges that must restart under a
//!    running torl bind a fixed source port.
//! 2. **Valid and, with a key, authentic** ([`decode_packet`]): anything else is counted
//!    (`malformed`, or `unauthenticated` for a missing or wrong tag) and dropped.
//! 3. **One session** (version 2): the first packet's `session` is the sender's. A packet of
//!    another session is a restarted sender only once the current session has been silent for
//!    [`IntakeConfig::restart_silence`] (longer than the freshness limit, so a live stream is
//!    never replaced): then the window starts over ([`Notice::Restarted`]). Before that it is
//!    refused as `replayed`: a recording of an old session, or a second stream from the peer's
//!    address.
//! 4. **Fresh** (version 2): a sequence number above the newest accepted one is taken (the gap
//!    counts as `lost`); one already taken is `replayed`; one below the newest that was never
//!    seen arrived late and is `reordered` (refused: the sample it carries is older than the one
//!    in use; it no longer counts as lost). The memory of seen numbers is the last
//!    [`SEQ_WINDOW`]; a number further back, or below the session's first, is refused as
//!    replayed. Version-1 packets carry no number: taken as `unsequenced`.
//!
//! What this does not stop: with no `--tactile-peer`, a recording of an old authentic session
//! sent before the real bridge speaks takes the lock (the key proves who made a packet, not
//! when); and during a bridge outage longer than the restart silence, such a recording can take
//! over the session. A challenge from the receiver would close both; until then, lock the peer
//! and keep the bridge on a trusted link.

use super::packet::{PacketError, PacketKey, TactilePacket, decode_packet};
use serde::{Deserialize, Serialize};
use std::fmt;
use std::net::SocketAddr;
use std::time::Duration;

/// Sequence numbers remembered below the newest one.
pub const SEQ_WINDOW: u64 = 64;

/// Who may send, and the key tags are checked with.
#[derive(Debug, Clone, PartialEq)]
pub struct IntakeConfig {
    /// The one sender heard; `None`: the first sender of a valid packet.
    pub peer: Option<SocketAddr>,
    /// Tags are required and checked under this key; `None`: no authentication.
    pub key: Option<PacketKey>,
    /// A new session replaces the current one only after this long without an accepted packet
    /// of it. Default 0.5 s.
    pub restart_silence: Duration,
}

impl Default for IntakeConfig {
    fn default() -> Self {
        IntakeConfig {
            peer: None,
            key: None,
            restart_silence: Duration::from_millis(500),
        }
    }
}

/// What the intake did with the datagrams so far.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, Serialize, Deserialize)]
pub struct IntakeCounters {
    /// Packets taken.
    pub accepted: u64,
    /// Datagrams that did not decode (length, magic, version, flags, values).
    pub malformed: u64,
    /// Packets without a tag, or with a wrong one, under a key.
    pub unauthenticated: u64,
    /// Datagrams from a sender other than the locked peer.
    pub foreign: u64,
    /// Packets whose sequence number was already taken (or is older than the window, or of
    /// another session while the current one is live).
    pub replayed: u64,
    /// Packets that arrived after a newer one (refused).
    pub reordered: u64,
    /// Sequence numbers skipped and never seen since.
    pub lost: u64,
    /// Version-1 packets taken (no sequence number to check).
    pub unsequenced: u64,
    /// Times a new session replaced a silent one (a restarted sender).
    pub restarts: u64,
}

/// Something the operator should be told once.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum Notice {
    /// The first valid sender is now the only one heard.
    Locked(SocketAddr),
    /// A second sender appeared (reported once; its datagrams are dropped).
    SecondSender {
        /// The new sender.
        sender: SocketAddr,
        /// The locked peer.
        peer: SocketAddr,
    },
    /// A new session replaced a silent one.
    Restarted {
        /// The session before.
        from: u32,
        /// The new session.
        to: u32,
    },
}

impl fmt::Display for Notice {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            Notice::Locked(a) => write!(
                f,
                "tactile input: locked to the first sender, {a}; packets from anyone else are dropped"
            ),
            Notice::SecondSender { sender, peer } => write!(
                f,
                "tactile input: a second sender, {sender}, is sending to this port (an emulator or \
                 an old bridge left running?); its packets are dropped, only {peer} is heard"
            ),
            Notice::Restarted { from, to } => write!(
                f,
                "tactile input: the sender restarted (session {from:08x} fell silent, {to:08x} took over)"
            ),
        }
    }
}

/// Why a datagram was dropped.
#[derive(Debug, Clone, PartialEq)]
pub enum Refusal {
    /// It did not decode.
    Malformed(PacketError),
    /// Missing or wrong tag under a key.
    Unauthenticated(PacketError),
    /// From a sender other than the peer.
    Foreign(SocketAddr),
    /// Its sequence number was taken already (or is out of the window or the session).
    Replayed(u64),
    /// A newer packet was taken first.
    Reordered(u64),
}

/// The intake's state.
#[derive(Debug, Clone)]
pub struct Intake {
    key: Option<PacketKey>,
    peer: Option<SocketAddr>,
    restart_silence: Duration,
    session: Option<u32>,
    /// The session's first accepted sequence number.
    floor: u64,
    last_taken_at: Option<Duration>,
    newest: Option<u64>,
    /// Bit `i`: sequence number `newest − i` was seen.
    seen: u64,
    second_reported: bool,
    counters: IntakeCounters,
}

impl Intake {
    /// An intake with nothing received.
    pub fn new(config: IntakeConfig) -> Intake {
        Intake {
            key: config.key,
            peer: config.peer,
            restart_silence: config.restart_silence,
            session: None,
            floor: 0,
            last_taken_at: None,
            newest: None,
            seen: 0,
            second_reported: false,
            counters: IntakeCounters::default(),
        }
    }

    /// The sender heard (configured or locked), if any yet.
    pub fn peer(&self) -> Option<SocketAddr> {
        self.peer
    }

    /// The counters so far.
    pub fn counters(&self) -> IntakeCounters {
        self.counters
    }

    /// Offers one datagram from `from`, arrived at `at` on the caller's clock: the packet if
    /// taken, else why not; and a notice if this datagram is one the operator should hear
    /// about.
    pub fn offer(
        &mut self,
        from: SocketAddr,
        bytes: &[u8],
        at: Duration,
    ) -> (Result<TactilePacket, Refusal>, Option<Notice>) {
        let c = &mut self.counters;
        if let Some(peer) = self.peer
            && peer != from
        {
            c.foreign = c.foreign.saturating_add(1);
            let notice =
                (!self.second_reported).then_some(Notice::SecondSender { sender: from, peer });
            self.second_reported = true;
            return (Err(Refusal::Foreign(from)), notice);
        }
        let packet = match decode_packet(bytes, self.key.as_ref()) {
            Ok(p) => p,
            Err(e @ (PacketError::Unauthenticated { .. } | PacketError::BadTag)) => {
                c.unauthenticated = c.unauthenticated.saturating_add(1);
                return (Err(Refusal::Unauthenticated(e)), None);
            }
            Err(e) => {
                c.malformed = c.malformed.saturating_add(1);
                return (Err(Refusal::Malformed(e)), None);
            }
        };
        let mut notice = None;
        match packet.seq {
            None => {
                self.counters.unsequenced = self.counters.unsequenced.saturating_add(1);
            }
            Some(seq) => {
                if let Err(r) = self.session(packet.session, at, &mut notice) {
                    return (Err(r), notice);
                }
                if let Err(r) = self.sequence(seq) {
                    return (Err(r), notice);
                }
            }
        }
        if self.peer.is_none() {
            self.peer = Some(from);
            notice = Some(Notice::Locked(from));
        }
        self.last_taken_at = Some(at);
        self.counters.accepted = self.counters.accepted.saturating_add(1);
        (Ok(packet), notice)
    }

    /// The session rule (module docs, 3).
    fn session(
        &mut self,
        session: u32,
        at: Duration,
        notice: &mut Option<Notice>,
    ) -> Result<(), Refusal> {
        match self.session {
            None => self.session = Some(session),
            Some(current) if current == session => {}
            Some(current) => {
                let silent = self
                    .last_taken_at
                    .is_none_or(|t| at.saturating_sub(t) > self.restart_silence);
                if !silent {
                    self.counters.replayed = self.counters.replayed.saturating_add(1);
                    return Err(Refusal::Replayed(u64::from(session)));
                }
                self.counters.restarts = self.counters.restarts.saturating_add(1);
                *notice = Some(Notice::Restarted {
                    from: current,
                    to: session,
                });
                self.session = Some(session);
                self.newest = None;
            }
        }
        Ok(())
    }

    /// The sequence rule (module docs, 4).
    fn sequence(&mut self, seq: u64) -> Result<(), Refusal> {
        let Some(newest) = self.newest else {
            self.newest = Some(seq);
            self.floor = seq;
            self.seen = 1;
            return Ok(());
        };
        if seq > newest {
            let ahead = seq - newest;
            self.counters.lost = self.counters.lost.saturating_add(ahead - 1);
            self.seen = if ahead >= SEQ_WINDOW {
                1
            } else {
                (self.seen << ahead) | 1
            };
            self.newest = Some(seq);
            return Ok(());
        }
        let behind = newest - seq;
        if behind < SEQ_WINDOW && seq >= self.floor {
            let bit = 1u64 << behind;
            if self.seen & bit == 0 {
                self.seen |= bit;
                self.counters.reordered = self.counters.reordered.saturating_add(1);
                self.counters.lost = self.counters.lost.saturating_sub(1);
                return Err(Refusal::Reordered(seq));
            }
        }
        self.counters.replayed = self.counters.replayed.saturating_add(1);
        Err(Refusal::Replayed(seq))
    }
}

#[cfg(test)]
#[allow(clippy::unwrap_used)]
mod tests {
    use super::super::packet::encode_packet;
    use super::*;

    fn addr(port: u16) -> SocketAddr {
        SocketAddr::from(([127, 0, 0, 1], port))
    }

    fn packet(seq: Option<u64>, session: u32, key: Option<&PacketKey>) -> Vec<u8> {
        let p = TactilePacket {
            stamp_s: 1.0,
            seq,
            session,
            wrench: [0.5; 12],
            taxels_n: None,
        };
        encode_packet(&p, key).unwrap()
    }

    fn bytes(seq: Option<u64>, key: Option<&PacketKey>) -> Vec<u8> {
        packet(seq, 7, key)
    }

    const T: Duration = Duration::from_millis(10);

    fn taken(i: &mut Intake, from: u16, seq: u64) -> bool {
        i.offer(addr(from), &bytes(Some(seq), None), T).0.is_ok()
    }

    #[test]
    fn the_first_valid_sender_is_locked_and_a_second_is_announced_once() {
        let mut i = Intake::new(IntakeConfig::default());
        let (r, n) = i.offer(addr(2), b"junk", T);
        assert!(r.is_err() && n.is_none(), "junk does not take the lock");
        assert_eq!(i.peer(), None);
        let (r, n) = i.offer(addr(1), &bytes(Some(0), None), T);
        assert!(r.is_ok());
        assert_eq!(n, Some(Notice::Locked(addr(1))));
        let (r, n) = i.offer(addr(2), &bytes(Some(1), None), T);
        assert_eq!(r, Err(Refusal::Foreign(addr(2))));
        assert_eq!(
            n,
            Some(Notice::SecondSender {
                sender: addr(2),
                peer: addr(1)
            })
        );
        let (_, n) = i.offer(addr(2), &bytes(Some(2), None), T);
        assert_eq!(n, None, "reported once");
        assert!(taken(&mut i, 1, 1), "the peer's stream is untouched");
        let c = i.counters();
        assert_eq!((c.accepted, c.foreign, c.malformed), (2, 2, 1));
    }

    #[test]
    fn a_configured_peer_is_the_only_one_heard() {
        let mut i = Intake::new(IntakeConfig {
            peer: Some(addr(7)),
            ..IntakeConfig::default()
        });
        assert!(!taken(&mut i, 8, 0));
        assert!(taken(&mut i, 7, 0));
        assert_eq!(i.counters().foreign, 1);
    }

    #[test]
    fn loss_reordering_and_replay_are_counted_and_old_packets_refused() {
        let mut i = Intake::new(IntakeConfig::default());
        for s in [0, 1, 2, 5] {
            assert!(taken(&mut i, 1, s));
        }
        assert_eq!(i.counters().lost, 2, "3 and 4 missing");
        assert!(!taken(&mut i, 1, 3), "late: refused");
        assert!(!taken(&mut i, 1, 3), "and again: a replay now");
        assert!(!taken(&mut i, 1, 5), "replay of the newest");
        assert!(!taken(&mut i, 1, 1), "replay of an old one");
        let c = i.counters();
        assert_eq!((c.lost, c.reordered, c.replayed), (1, 1, 3));
        assert!(taken(&mut i, 1, 6));
        // Far behind the window, or before the session's first number: a replay.
        assert!(taken(&mut i, 1, 200));
        assert!(!taken(&mut i, 1, 100));
        assert!(!taken(&mut i, 1, 0));
        let c = i.counters();
        assert_eq!((c.replayed, c.lost), (5, 1 + 193));
    }

    #[test]
    fn a_late_number_below_the_first_is_stale_not_reordered() {
        let mut i = Intake::new(IntakeConfig::default());
        assert!(taken(&mut i, 1, 10));
        assert!(!taken(&mut i, 1, 9));
        let c = i.counters();
        assert_eq!((c.reordered, c.replayed, c.lost), (0, 1, 0));
    }

    #[test]
    fn a_new_session_takes_over_only_after_the_old_one_fell_silent() {
        let mut i = Intake::new(IntakeConfig::default());
        let at = |ms: u64| Duration::from_millis(ms);
        assert!(
            i.offer(addr(1), &packet(Some(500), 1, None), at(0))
                .0
                .is_ok()
        );
        // A recording of another session (seq 0 included) while the stream is live: refused.
        let (r, n) = i.offer(addr(1), &packet(Some(0), 2, None), at(100));
        assert_eq!((r.map(|_| ()), n), (Err(Refusal::Replayed(2)), None));
        assert!(
            i.offer(addr(1), &packet(Some(501), 1, None), at(200))
                .0
                .is_ok()
        );
        // Silent for longer than the restart silence: the new session is a restarted sender.
        let (r, n) = i.offer(addr(1), &packet(Some(0), 2, None), at(800));
        assert!(r.is_ok());
        assert_eq!(n, Some(Notice::Restarted { from: 1, to: 2 }));
        assert!(
            i.offer(addr(1), &packet(Some(1), 2, None), at(810))
                .0
                .is_ok()
        );
        assert!(
            i.offer(addr(1), &packet(Some(502), 1, None), at(820))
                .0
                .is_err(),
            "the old session is over"
        );
        let c = i.counters();
        assert_eq!((c.restarts, c.replayed, c.lost), (1, 2, 0));
    }

    #[test]
    fn extreme_sequence_numbers_saturate_the_counters() {
        let mut i = Intake::new(IntakeConfig::default());
        for s in [0, u64::MAX, 0, u64::MAX] {
            let _ = taken(&mut i, 1, s);
        }
        assert_eq!(i.counters().lost, u64::MAX - 1);
    }

    #[test]
    fn under_a_key_untagged_and_wrongly_tagged_packets_are_refused() {
        let key = PacketKey::new(&[7; 32]).unwrap();
        let other = PacketKey::new(&[8; 32]).unwrap();
        let mut i = Intake::new(IntakeConfig {
            key: Some(key.clone()),
            ..IntakeConfig::default()
        });
        for b in [
            bytes(Some(0), None),
            bytes(None, None),
            bytes(Some(0), Some(&other)),
        ] {
            let (r, _) = i.offer(addr(1), &b, T);
            assert!(matches!(r, Err(Refusal::Unauthenticated(_))), "{r:?}");
        }
        assert_eq!(
            i.peer(),
            None,
            "an unauthenticated sender does not take the lock"
        );
        assert!(i.offer(addr(1), &bytes(Some(0), Some(&key)), T).0.is_ok());
        assert_eq!(i.counters().unauthenticated, 3);
    }

    #[test]
    fn version_1_packets_are_taken_unsequenced() {
        let mut i = Intake::new(IntakeConfig::default());
        for _ in 0..3 {
            assert!(i.offer(addr(1), &bytes(None, None), T).0.is_ok());
        }
        assert_eq!(i.counters().unsequenced, 3);
    }
}
