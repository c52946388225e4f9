//! Small helpers shared by the encoders and decoders: bytes, quantisation, range checks.

use super::*;

/// `bytes` followed by zeros up to [`FRAME_LEN`].
pub(super) fn padded_bytes(bytes: &[u8]) -> [u8; FRAME_LEN] {
    let mut data = [0; FRAME_LEN];
    for (dst, src) in data.iter_mut().zip(bytes) {
        *dst = *src;
    }
    data
}

pub(super) fn padded(id: u16, bytes: &[u8]) -> Frame {
    Frame {
        id,
        data: padded_bytes(bytes),
    }
}

pub(super) fn pack_i32_pair(a: i32, b: i32) -> [u8; FRAME_LEN] {
    let ([a0, a1, a2, a3], [b0, b1, b2, b3]) = (a.to_be_bytes(), b.to_be_bytes());
    [a0, a1, a2, a3, b0, b1, b2, b3]
}

pub(super) fn unpack_i32_pair(d: &[u8; FRAME_LEN]) -> (i32, i32) {
    let [a0, a1, a2, a3, b0, b1, b2, b3] = *d;
    (
        i32::from_be_bytes([a0, a1, a2, a3]),
        i32::from_be_bytes([b0, b1, b2, b3]),
    )
}

pub(super) fn decode_angle_pair(d: &[u8; FRAME_LEN]) -> [f64; 2] {
    let (a, b) = unpack_i32_pair(d);
    [angle_rad(a), angle_rad(b)]
}

pub(super) fn angle_rad(millideg: i32) -> f64 {
    f64::from(millideg) * RAD_PER_MILLIDEG
}

pub(super) fn length_m(micrometre: i32) -> f64 {
    f64::from(micrometre) * M_PER_MICROMETRE
}

/// `id − base` as a small index; callers have matched `id` to a range just above `base`.
pub(super) fn index_from(id: u16, base: u16) -> u8 {
    u8::try_from(id.saturating_sub(base)).unwrap_or(u8::MAX)
}

pub(super) fn flags_from_bits(bits: u8) -> [bool; JOINT_COUNT] {
    std::array::from_fn(|i| bits & (1 << i) != 0)
}

pub(super) fn bits_from_flags(flags: &[bool; JOINT_COUNT]) -> u8 {
    flags
        .iter()
        .enumerate()
        .fold(0, |bits, (i, &set)| bits | (u8::from(set) << i))
}

pub(super) fn with_enabled_bit(status: u8, enabled: bool) -> u8 {
    if enabled {
        status | DRIVER_ENABLED_BIT
    } else {
        status & !DRIVER_ENABLED_BIT
    }
}

/// Rounds `value / scale` to counts and checks them against `lo..=hi` (counts); the error reports
/// the range in the value's unit.
pub(super) fn to_raw<T>(
    field: &'static str,
    value: f64,
    scale: f64,
    lo: T,
    hi: T,
) -> Result<T, CodecError>
where
    T: Copy + Into<i64> + TryFrom<i64>,
{
    let (lo, hi) = (lo.into(), hi.into());
    let fail = || CodecError::OutOfRange {
        field,
        value,
        range: (lo as f64 * scale)..=(hi as f64 * scale),
    };
    let counts = (value / scale).round();
    if !(counts.is_finite() && counts >= lo as f64 && counts <= hi as f64) {
        return Err(fail());
    }
    T::try_from(counts as i64).map_err(|_| fail())
}

/// [`to_raw`] over the whole i32 wire range.
pub(super) fn full_i32(field: &'static str, value: f64, scale: f64) -> Result<i32, CodecError> {
    to_raw(field, value, scale, i32::MIN, i32::MAX)
}

pub(super) fn check_at_most(field: &'static str, value: u8, max: u8) -> Result<u8, CodecError> {
    if value <= max {
        Ok(value)
    } else {
        Err(CodecError::OutOfRange {
            field,
            value: value.into(),
            range: 0.0..=max.into(),
        })
    }
}

pub(super) fn check_below(field: &'static str, value: u8, count: u8) -> Result<u8, CodecError> {
    check_at_most(field, value, count.saturating_sub(1))
}

pub(super) fn check_joint(field: &'static str, joint: u8) -> Result<u8, CodecError> {
    if (FIRST_JOINT..=LAST_JOINT).contains(&joint) {
        Ok(joint)
    } else {
        let range = f64::from(FIRST_JOINT)..=f64::from(LAST_JOINT);
        Err(CodecError::OutOfRange {
            field,
            value: joint.into(),
            range,
        })
    }
}
