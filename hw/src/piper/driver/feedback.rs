//! What the arm reports, as the driver keeps it: received frames folded into one state, with the
//! clock time each part last arrived, and the pure readers of the arm's status and firmware reply.

use super::super::codec::{self, Feedback, Frame};
use crate::types::ARM_DOF;
use std::time::Duration;

/// 0x2A1 B1 code for "normal".
pub(crate) const STATUS_NORMAL: u8 = 0x00;
/// 0x2A1 B1 code for "emergency stop" (quick stop).
pub(crate) const STATUS_ESTOP: u8 = 0x01;
/// 0x2A1 B0 code for CAN command mode.
pub(crate) const CTRL_MODE_CAN: u8 = 0x01;
/// 0x2A1 B0 code for teach mode, in which the arm ignores motion commands.
pub(crate) const CTRL_MODE_TEACH: u8 = 0x02;

/// The latest feedback, as the loop decoded it.
#[derive(Debug, Clone, Default)]
pub(crate) struct ArmFeedback {
    /// Joint angles J1..J6, rad (0x2A5–0x2A7).
    pub(crate) q_rad: [f64; ARM_DOF],
    /// Joint speeds, rad/s (0x251–0x256).
    pub(crate) qd_rad_s: [f64; ARM_DOF],
    /// Clock time each joint pair (J1/J2, J3/J4, J5/J6) last arrived.
    pub(crate) pair_stamps: [Option<Duration>; 3],
    /// Gripper opening, m (0x2A8).
    pub(crate) gripper_m: f64,
    /// 0x2A1 B0 control mode code.
    pub(crate) ctrl_mode: u8,
    /// 0x2A1 B1 status code.
    pub(crate) arm_status: u8,
    /// 0x2A1 B2 move mode code.
    pub(crate) mode_feed: u8,
    /// 0x2A1 angle-limit bits per joint.
    pub(crate) limit_errors: [bool; ARM_DOF],
    /// 0x2A1 communication-error bits per joint.
    pub(crate) comm_errors: [bool; ARM_DOF],
    /// Clock time the last 0x2A1 status arrived.
    pub(crate) status_stamp: Option<Duration>,
    /// Driver-enabled bits per joint (0x261–0x266).
    pub(crate) enabled: [bool; ARM_DOF],
    /// The firmware reply's bytes so far (0x4AF).
    pub(crate) firmware_bytes: Vec<u8>,
    /// Frames received.
    pub(crate) frames: u64,
}

impl ArmFeedback {
    /// Folds one received frame into the state.
    pub(crate) fn apply(&mut self, frame: &Frame, now: Duration) {
        self.frames += 1;
        match codec::decode(frame) {
            Feedback::JointPair { pair, q_rad } => {
                let i = usize::from(pair);
                if i < 3 {
                    self.q_rad[2 * i..2 * i + 2].copy_from_slice(&q_rad);
                    self.pair_stamps[i] = Some(now);
                }
            }
            Feedback::HighSpeed {
                joint, speed_rad_s, ..
            } => {
                if let Some(qd) = self.qd_rad_s.get_mut(usize::from(joint).wrapping_sub(1)) {
                    *qd = speed_rad_s;
                }
            }
            Feedback::LowSpeed { joint, enabled, .. } => {
                let i = usize::from(joint).wrapping_sub(1);
                if i < ARM_DOF {
                    self.enabled[i] = enabled;
                }
            }
            Feedback::Gripper { stroke_m, .. } => {
                self.gripper_m = stroke_m;
            }
            Feedback::ArmStatus {
                ctrl_mode,
                arm_status,
                mode_feed,
                limit_errors,
                comm_errors,
                ..
            } => {
                self.ctrl_mode = ctrl_mode;
                self.arm_status = arm_status;
                self.mode_feed = mode_feed;
                self.limit_errors = limit_errors;
                self.comm_errors = comm_errors;
                self.status_stamp = Some(now);
            }
            Feedback::FirmwarePart { bytes } => {
                // The host's own query (01 00 …) is not part of the reply.
                if bytes != [codec::FIRMWARE_QUERY, 0, 0, 0, 0, 0, 0, 0] {
                    self.firmware_bytes.extend_from_slice(&bytes);
                }
            }
            Feedback::EndPose12 { .. }
            | Feedback::EndPose34 { .. }
            | Feedback::EndPose56 { .. }
            | Feedback::Unknown { .. } => {}
        }
    }

    /// Time of the oldest of the three joint pairs, i.e. when the joint vector was last complete.
    pub(crate) fn joint_stamp(&self) -> Option<Duration> {
        let [a, b, c] = self.pair_stamps;
        Some(a?.min(b?).min(c?))
    }

    /// Age of the joint vector at `now`, s; infinite before the first complete one.
    pub(crate) fn joint_age_s(&self, now: Duration) -> f64 {
        self.joint_stamp()
            .map_or(f64::INFINITY, |t| now.saturating_sub(t).as_secs_f64())
    }

    /// Whether all six enable bits read back.
    pub(crate) fn all_enabled(&self) -> bool {
        self.enabled.iter().all(|e| *e)
    }
}

/// The 0x2A1 B1 status code's meaning (docs/piper.md §2.2).
pub fn arm_status_name(code: u8) -> String {
    let name = match code {
        0x00 => "normal",
        0x01 => "emergency stop",
        0x02 => "no IK solution",
        0x03 => "singularity",
        0x04 => "target beyond limit",
        0x05 => "joint communication error",
        0x06 => "brake not released",
        0x07 => "collision",
        0x08 => "overspeed in drag-teach",
        0x09 => "joint state error",
        0x0A => "other error",
        0x0B => "teach record",
        0x0C => "teach replay",
        0x0D => "teach pause",
        0x0E => "main-board NTC overtemperature",
        0x0F => "brake-resistor NTC overtemperature",
        _ => "unknown status",
    };
    format!("{name} (0x{code:02X})")
}

/// Reads the firmware version out of the concatenated 0x4AF reply bytes: the first `S-V…` run of
/// printable characters. Pure, for tests.
pub fn parse_firmware(bytes: &[u8]) -> Result<String, String> {
    let text: String = bytes
        .iter()
        .map(|b| {
            if b.is_ascii_graphic() {
                char::from(*b)
            } else {
                ' '
            }
        })
        .collect();
    let Some(start) = text.find("S-V") else {
        return Err(format!(
            "firmware reply {bytes:02X?} holds no `S-V` version string"
        ));
    };
    let version: String = text[start..].chars().take_while(|c| *c != ' ').collect();
    let numbers = &version[3..];
    let ok = numbers
        .split(['.', '-'])
        .all(|p| !p.is_empty() && p.bytes().all(|b| b.is_ascii_digit()))
        && numbers.matches('.').count() == 1
        && numbers.matches('-').count() == 1;
    if ok {
        Ok(version)
    } else {
        Err(format!(
            "firmware version {version:?} is not of the form S-V<major>.<minor>-<patch>"
        ))
    }
}

#[cfg(test)]
#[allow(clippy::unwrap_used, clippy::expect_used)]
mod tests {
    use super::*;
    use crate::piper::codec::Command;

    #[test]
    fn firmware_reply_is_parsed_or_refused() {
        let mut bytes = b"xxS-V1.6-3".to_vec();
        bytes.extend_from_slice(&[0; 6]);
        assert_eq!(parse_firmware(&bytes).unwrap(), "S-V1.6-3");
        assert!(
            parse_firmware(b"\0\0\0\0")
                .unwrap_err()
                .contains("no `S-V`")
        );
        assert!(
            parse_firmware(b"S-V1.x")
                .unwrap_err()
                .contains("not of the form")
        );
    }

    #[test]
    fn feedback_frames_fold_into_the_state_with_their_arrival_times() {
        let mut fb = ArmFeedback::default();
        for pair in 0..3u8 {
            let f = codec::encode_feedback(&Feedback::JointPair {
                pair,
                q_rad: [0.1 * f64::from(pair), -0.2],
            })
            .unwrap();
            fb.apply(&f, Duration::from_millis(10 + u64::from(pair)));
        }
        assert_eq!(
            fb.joint_stamp(),
            Some(Duration::from_millis(10)),
            "the oldest pair"
        );
        assert!((fb.joint_age_s(Duration::from_millis(30)) - 0.02).abs() < 1e-12);
        assert!((fb.q_rad[2] - 0.1).abs() < 1e-5 && (fb.q_rad[5] + 0.2).abs() < 1e-5);
        let q = codec::encode(&Command::FirmwareQuery).unwrap();
        fb.apply(&q[0], Duration::ZERO);
        assert!(
            fb.firmware_bytes.is_empty(),
            "the host's query is not a reply"
        );
        assert_eq!(
            ArmFeedback::default().joint_age_s(Duration::ZERO),
            f64::INFINITY
        );
    }
}
