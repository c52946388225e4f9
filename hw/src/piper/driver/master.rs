//! One master on the follower's bus: command frames that torl did not send.
//!
//! The follower obeys every command frame on its bus. If the vendor's own tool, a second torl, or
//! a leader arm wired to the same bus sends joint, gripper, mode or enable commands, the arm gets
//! two command streams. A raw SocketCAN socket does not receive what it sent itself, so any frame
//! in the host's command ranges (0x150–0x15F, 0x470–0x471) that arrives is another master's,
//! unless it repeats, byte for byte, a frame this driver sent within [`ECHO_WINDOW`] (a bus or
//! tool that loops frames back). The guard is pure: the loop tells it what it sent and what it
//! received, with clock times; the tick turns the first foreign frame into a quick stop.

use super::super::codec::Frame;
use serde::{Deserialize, Serialize};
use std::collections::VecDeque;
use std::time::Duration;

/// How long a sent frame can come back as an echo of this driver's own.
pub const ECHO_WINDOW: Duration = Duration::from_millis(250);

/// Whether `id` is in a host→arm command range: 0x150–0x15F (motion, mode, joint, gripper) or
/// 0x470–0x471 (configuration, motor enable).
pub fn is_command_id(id: u16) -> bool {
    (0x150..=0x15F).contains(&id) || (0x470..=0x471).contains(&id)
}

/// Who most likely sent a foreign command frame `id`.
pub fn likely_cause(id: u16) -> &'static str {
    match id {
        0x155..=0x157 | 0x151 | 0x159 => {
            "joint, mode or gripper commands: a leader arm in teach mode wired to this bus, the \
             vendor's tool (piper_sdk, piper_ros) or a second torl driving this arm"
        }
        0x150 => "motion control (stop, resume, teach): the vendor's tool or a second torl",
        0x470 | 0x471 => {
            "configuration or motor enable: the vendor's configuration tool or a second torl"
        }
        _ => "a command this driver never sends: another master on this bus",
    }
}

/// A command frame this driver did not send.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
pub struct ForeignCommand {
    /// Its identifier.
    pub id: u16,
    /// Its data bytes.
    pub data: [u8; 8],
    /// Clock time it arrived.
    pub at: Duration,
}

/// What the guard saw.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, Serialize, Deserialize)]
pub struct MasterCounters {
    /// Command frames received that this driver did not send.
    pub foreign_command_frames: u64,
    /// Command frames received that repeat one this driver sent (echoes).
    pub echoed_command_frames: u64,
}

/// The guard's state.
#[derive(Debug, Clone, Default)]
pub struct MasterGuard {
    sent: VecDeque<(Duration, Frame)>,
    counters: MasterCounters,
    first: Option<ForeignCommand>,
    unhandled: bool,
}

impl MasterGuard {
    /// Records a frame this driver put on the bus at clock time `now`.
    pub fn sent(&mut self, frame: &Frame, now: Duration) {
        if is_command_id(frame.id) {
            self.forget_before(now);
            self.sent.push_back((now, *frame));
        }
    }

    fn forget_before(&mut self, now: Duration) {
        while self
            .sent
            .front()
            .is_some_and(|(t, _)| now.saturating_sub(*t) > ECHO_WINDOW)
        {
            self.sent.pop_front();
        }
    }

    /// Looks at a received frame; true when it is another master's command.
    pub fn received(&mut self, frame: &Frame, at: Duration) -> bool {
        if !is_command_id(frame.id) {
            return false;
        }
        self.forget_before(at);
        if let Some(i) = self.sent.iter().position(|(_, f)| f == frame) {
            self.sent.remove(i);
            self.counters.echoed_command_frames += 1;
            return false;
        }
        self.counters.foreign_command_frames += 1;
        if self.first.is_none() {
            self.first = Some(ForeignCommand {
                id: frame.id,
                data: frame.data,
                at,
            });
            self.unhandled = true;
        }
        true
    }

    /// The counters so far.
    pub fn counters(&self) -> MasterCounters {
        self.counters
    }

    /// The first foreign command seen, if any.
    pub fn first(&self) -> Option<ForeignCommand> {
        self.first
    }

    /// The first foreign command, once: what the tick stops on.
    pub fn take_unhandled(&mut self) -> Option<ForeignCommand> {
        std::mem::take(&mut self.unhandled)
            .then_some(self.first)
            .flatten()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn frame(id: u16, b0: u8) -> Frame {
        Frame {
            id,
            data: [b0, 0, 0, 0, 0, 0, 0, 0],
        }
    }

    const MS: Duration = Duration::from_millis(1);

    #[test]
    fn feedback_is_ignored_and_a_foreign_command_is_caught_once() {
        let mut g = MasterGuard::default();
        assert!(!g.received(&frame(0x2A5, 1), MS));
        assert!(g.received(&frame(0x155, 1), 2 * MS));
        assert!(g.received(&frame(0x471, 7), 3 * MS));
        let first = g.take_unhandled();
        assert_eq!(first.map(|f| (f.id, f.at)), Some((0x155, 2 * MS)));
        assert_eq!(g.take_unhandled(), None, "handed out once");
        assert_eq!(g.counters().foreign_command_frames, 2);
    }

    #[test]
    fn an_echo_of_a_sent_frame_is_not_foreign_but_a_changed_one_is() {
        let mut g = MasterGuard::default();
        g.sent(&frame(0x155, 4), MS);
        assert!(!g.received(&frame(0x155, 4), 2 * MS), "byte-for-byte echo");
        assert!(
            g.received(&frame(0x155, 4), 3 * MS),
            "one echo per frame sent"
        );
        g.sent(&frame(0x156, 4), 10 * MS);
        assert!(
            g.received(&frame(0x156, 5), 11 * MS),
            "same ID, other content"
        );
        g.sent(&frame(0x157, 4), 20 * MS);
        assert!(
            g.received(&frame(0x157, 4), 20 * MS + ECHO_WINDOW + MS),
            "too late to be an echo"
        );
        assert_eq!(g.counters().echoed_command_frames, 1);
    }

    #[test]
    fn command_ranges_are_the_hosts() {
        for id in [0x150, 0x151, 0x155, 0x159, 0x15F, 0x470, 0x471] {
            assert!(is_command_id(id), "{id:#x}");
        }
        for id in [0x14F, 0x160, 0x2A1, 0x46F, 0x472, 0x4AF] {
            assert!(!is_command_id(id), "{id:#x}");
        }
        assert!(likely_cause(0x155).contains("leader arm"));
        assert!(likely_cause(0x471).contains("enable"));
    }
}
