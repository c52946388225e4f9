//! The tactile packet: versions 1 and 2 of the layout (module docs of [`super`]), encoded and
//! decoded totally, with the optional HMAC-SHA256 tag of version 2.

use crate::types::{TAXELS_PER_PAD, TactileFrame, WRENCH_DIM};
use hmac::{Hmac, Mac};
use sha2::Sha256;
use std::fmt;
use std::path::{Path, PathBuf};
use thiserror::Error;

/// Packet magic, bytes 0–3.
pub const MAGIC: [u8; 4] = *b"TRLT";
/// The packet version this build writes: sequence-numbered, optionally tagged.
pub const VERSION: u8 = 2;
/// The first version, still read (no sequence number, no tag).
pub const VERSION_1: u8 = 1;
/// Flag bit (byte 5): the packet carries taxel forces.
pub const FLAG_TAXELS: u8 = 1 << 0;
/// Flag bit (byte 5, version 2): an HMAC-SHA256 tag ends the packet.
pub const FLAG_TAG: u8 = 1 << 1;
/// Taxels in a packet that carries them: both pads.
pub const TAXEL_COUNT: usize = 2 * TAXELS_PER_PAD;
/// Length of a version-1 packet without taxels, bytes.
pub const PACKET_LEN_V1: usize = STAMP_END + WRENCH_LEN;
/// Length of a version-2 packet without taxels or tag, bytes.
pub const PACKET_LEN: usize = SESSION_END + WRENCH_LEN;
/// Bytes the taxels add.
pub const TAXELS_LEN: usize = TAXEL_COUNT * 3 * F32_LEN;
/// Bytes the tag adds (HMAC-SHA256).
pub const TAG_LEN: usize = 32;
/// Shortest key accepted, bytes.
pub const MIN_KEY_LEN: usize = 16;

const F32_LEN: usize = 4;
const WRENCH_LEN: usize = WRENCH_DIM * F32_LEN;
const VERSION_AT: usize = 4;
const FLAGS_AT: usize = 5;
const STAMP_AT: usize = 8;
const STAMP_END: usize = STAMP_AT + 8;
const SEQ_END: usize = STAMP_END + 8;
const SESSION_END: usize = SEQ_END + 4;

/// One tactile sample as it travels in a packet.
#[derive(Debug, Clone, PartialEq)]
pub struct TactilePacket {
    /// Sample time on the sender's clock, s (kept for logs; the host clock decides freshness).
    pub stamp_s: f64,
    /// The sender's sequence number (version 2: from 0, one more per packet); `None` for a
    /// version-1 packet.
    pub seq: Option<u64>,
    /// The sender's session: a number it draws when it starts, so a restarted sender is told
    /// from a replay of an old one (version 2; 0 in version 1).
    pub session: u32,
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
    /// The datagram length does not match its version and flags (or is shorter than a header).
    #[error("tactile packet is {got} bytes, expected {expected}")]
    WrongLength {
        /// The length the version and flags call for (64 when the header itself is cut short).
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
    #[error(
        "tactile packet version {got} is not supported (this build reads versions {VERSION_1} and {VERSION})"
    )]
    UnsupportedVersion {
        /// The version received.
        got: u8,
    },
    /// Byte 5 has bits set that the version does not define.
    #[error("tactile packet version {version} flags {flags:#04x} set unknown bits {unknown:#04x}")]
    UnknownFlags {
        /// The packet's version.
        version: u8,
        /// The flags byte received.
        flags: u8,
        /// The bits that are not defined.
        unknown: u8,
    },
    /// A value is NaN or infinite.
    #[error("tactile packet {field} = {value} is not finite")]
    NonFinite {
        /// Where the value is.
        field: PacketField,
        /// The value.
        value: f64,
    },
    /// A key is configured and the packet carries no tag (or is version 1, which cannot).
    #[error("tactile packet version {version} carries no tag, and a key is configured")]
    Unauthenticated {
        /// The packet's version.
        version: u8,
    },
    /// The tag does not match the packet under the configured key.
    #[error("tactile packet tag does not match (wrong key, or the packet was altered)")]
    BadTag,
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
    /// Encoding only: a version-1 packet (no sequence number) cannot carry a tag.
    #[error("a version-1 tactile packet (no sequence number) cannot be signed")]
    UnsignableVersion1,
}

/// The shared secret of a pad bridge and torl (HMAC-SHA256 key). Its bytes never print.
#[derive(Clone, PartialEq, Eq)]
pub struct PacketKey(Vec<u8>);

impl fmt::Debug for PacketKey {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(f, "PacketKey({} bytes)", self.0.len())
    }
}

/// Why a key file cannot be used.
#[derive(Debug, Error)]
pub enum KeyError {
    /// The file could not be read.
    #[error("cannot read the tactile key file {}: {cause}", .path.display())]
    Read {
        /// The file.
        path: PathBuf,
        /// The I/O error.
        cause: std::io::Error,
    },
    /// The file is not hexadecimal text.
    #[error(
        "tactile key file {}: not a hexadecimal key (write one with `openssl rand -hex 32 > KEY`)",
        .path.display()
    )]
    NotHex {
        /// The file.
        path: PathBuf,
    },
    /// The key is too short.
    #[error(
        "tactile key file {}: the key is {got} bytes, at least {MIN_KEY_LEN} are needed (write one with `openssl rand -hex 32 > KEY`)",
        .path.display()
    )]
    TooShort {
        /// The file.
        path: PathBuf,
        /// Its key length.
        got: usize,
    },
}

impl PacketKey {
    /// A key of at least [`MIN_KEY_LEN`] bytes (`None` when shorter).
    pub fn new(bytes: &[u8]) -> Option<PacketKey> {
        (bytes.len() >= MIN_KEY_LEN).then(|| PacketKey(bytes.to_vec()))
    }

    /// The key in `path`: hexadecimal text (e.g. from `openssl rand -hex 32`), surrounding
    /// whitespace ignored, at least [`MIN_KEY_LEN`] bytes once decoded. Hex keeps the key
    /// unambiguous for bridges written in any language: no trailing-newline question.
    pub fn from_file(path: &Path) -> Result<PacketKey, KeyError> {
        let text = std::fs::read_to_string(path).map_err(|cause| KeyError::Read {
            path: path.to_owned(),
            cause,
        })?;
        let hex = text.trim();
        let bad = || KeyError::NotHex {
            path: path.to_owned(),
        };
        if hex.len() % 2 != 0 {
            return Err(bad());
        }
        let bytes = (0..hex.len())
            .step_by(2)
            .map(|i| {
                hex.get(i..i + 2)
                    .and_then(|h| u8::from_str_radix(h, 16).ok())
            })
            .collect::<Option<Vec<u8>>>()
            .ok_or_else(bad)?;
        PacketKey::new(&bytes).ok_or(KeyError::TooShort {
            path: path.to_owned(),
            got: bytes.len(),
        })
    }

    fn mac(&self) -> Hmac<Sha256> {
        // HMAC takes keys of any length; this cannot fail.
        match Hmac::<Sha256>::new_from_slice(&self.0) {
            Ok(m) => m,
            Err(_) => unreachable!("HMAC accepts every key length"),
        }
    }

    fn tag(&self, bytes: &[u8]) -> [u8; TAG_LEN] {
        let mut m = self.mac();
        m.update(bytes);
        m.finalize().into_bytes().into()
    }

    fn verify(&self, bytes: &[u8], tag: &[u8]) -> bool {
        let mut m = self.mac();
        m.update(bytes);
        m.verify_slice(tag).is_ok()
    }
}

/// Encodes a packet: version 2 when it has a sequence number (tagged under `key` when given),
/// version 1 otherwise.
///
/// Errors for a non-finite value, a value that does not fit an `f32`, a taxel list that is not
/// exactly [`TAXEL_COUNT`] long, or a key with a version-1 packet; nothing is clamped.
pub fn encode_packet(
    packet: &TactilePacket,
    key: Option<&PacketKey>,
) -> Result<Vec<u8>, PacketError> {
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
    if packet.seq.is_none() && key.is_some() {
        return Err(PacketError::UnsignableVersion1);
    }
    let mut flags = if taxels.is_some() { FLAG_TAXELS } else { 0 };
    if key.is_some() {
        flags |= FLAG_TAG;
    }
    let version = if packet.seq.is_some() {
        VERSION
    } else {
        VERSION_1
    };
    let mut out = Vec::with_capacity(PACKET_LEN + TAXELS_LEN + TAG_LEN);
    out.extend_from_slice(&MAGIC);
    out.extend_from_slice(&[version, flags, 0, 0]);
    out.extend_from_slice(&packet.stamp_s.to_le_bytes());
    if let Some(seq) = packet.seq {
        out.extend_from_slice(&seq.to_le_bytes());
        out.extend_from_slice(&packet.session.to_le_bytes());
    }
    for (i, &v) in packet.wrench.iter().enumerate() {
        out.extend_from_slice(&to_f32(v, PacketField::Wrench(i))?.to_le_bytes());
    }
    for (taxel, force) in taxels.unwrap_or_default().iter().enumerate() {
        for (axis, &v) in force.iter().enumerate() {
            let field = PacketField::Taxel { taxel, axis };
            out.extend_from_slice(&to_f32(v, field)?.to_le_bytes());
        }
    }
    if let Some(k) = key {
        let tag = k.tag(&out);
        out.extend_from_slice(&tag);
    }
    Ok(out)
}

/// The length a packet of `version` with `flags` must have.
fn expected_len(version: u8, flags: u8) -> usize {
    let base = if version == VERSION_1 {
        PACKET_LEN_V1
    } else {
        PACKET_LEN
    };
    base + if flags & FLAG_TAXELS != 0 {
        TAXELS_LEN
    } else {
        0
    } + if flags & FLAG_TAG != 0 { TAG_LEN } else { 0 }
}

/// Decodes one datagram; total (any bytes give a packet or an error, never a panic).
///
/// Checks, in order: at least a header, magic, version, flags, the exact length for those, the
/// tag (when `key` is given: a packet without one is refused), then that every value is finite
/// (the first offender is named). Reserved bytes 6–7 are ignored. Without a key, a tag is not
/// checked.
pub fn decode_packet(bytes: &[u8], key: Option<&PacketKey>) -> Result<TactilePacket, PacketError> {
    let wrong_length = |expected| PacketError::WrongLength {
        expected,
        got: bytes.len(),
    };
    if bytes.len() < STAMP_AT {
        // Too short to read the flags: report the shortest valid length.
        return Err(wrong_length(PACKET_LEN_V1));
    }
    let magic = [bytes[0], bytes[1], bytes[2], bytes[3]];
    if magic != MAGIC {
        return Err(PacketError::BadMagic { got: magic });
    }
    let version = bytes[VERSION_AT];
    let known = match version {
        VERSION_1 => FLAG_TAXELS,
        VERSION => FLAG_TAXELS | FLAG_TAG,
        got => return Err(PacketError::UnsupportedVersion { got }),
    };
    let flags = bytes[FLAGS_AT];
    if flags & !known != 0 {
        return Err(PacketError::UnknownFlags {
            version,
            flags,
            unknown: flags & !known,
        });
    }
    let expected = expected_len(version, flags);
    if bytes.len() != expected {
        return Err(wrong_length(expected));
    }
    let tagged = flags & FLAG_TAG != 0;
    let body_end = if tagged { expected - TAG_LEN } else { expected };
    if let Some(k) = key {
        if !tagged {
            return Err(PacketError::Unauthenticated { version });
        }
        if !k.verify(&bytes[..body_end], &bytes[body_end..]) {
            return Err(PacketError::BadTag);
        }
    }
    let mut eight = [0u8; 8];
    eight.copy_from_slice(&bytes[STAMP_AT..STAMP_END]);
    let stamp_s = f64::from_le_bytes(eight);
    if !stamp_s.is_finite() {
        return Err(PacketError::NonFinite {
            field: PacketField::Stamp,
            value: stamp_s,
        });
    }
    let (seq, session, values_at) = if version == VERSION_1 {
        (None, 0, STAMP_END)
    } else {
        eight.copy_from_slice(&bytes[STAMP_END..SEQ_END]);
        let mut four = [0u8; 4];
        four.copy_from_slice(&bytes[SEQ_END..SESSION_END]);
        (
            Some(u64::from_le_bytes(eight)),
            u32::from_le_bytes(four),
            SESSION_END,
        )
    };
    let mut values = bytes[values_at..body_end].chunks_exact(F32_LEN).map(|c| {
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
    let taxels_n = if flags & FLAG_TAXELS != 0 {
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
        seq,
        session,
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
