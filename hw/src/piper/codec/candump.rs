//! The `candump -L` log line: [`to_candump`] and [`parse_candump`].

use super::*;

/// Formats a frame as a `candump -L` line, e.g. `(1700000000.123456) can0 155#00002710FFFFD8F0`.
/// `t_s` is written with microsecond precision; a negative or non-finite time, an ID above 0x7FF or
/// an interface name with whitespace gives a line that [`parse_candump`] rejects.
pub fn to_candump(frame: &Frame, t_s: f64, iface: &str) -> String {
    let mut line = format!("({t_s:.6}) {iface} {:03X}#", frame.id);
    for byte in frame.data {
        // Writing into a String cannot fail.
        let _ = write!(line, "{byte:02X}");
    }
    line
}

/// Reads a `candump -L` line into (time s, interface, frame). Only standard-ID data frames with 8
/// data bytes are Piper frames; anything else (extended ID, remote or CAN FD frame, other DLC,
/// malformed text) is a [`CodecError::Candump`].
pub fn parse_candump(line: &str) -> Result<(f64, String, Frame), CodecError> {
    let fail = |detail: String| CodecError::Candump {
        line: line.to_owned(),
        detail,
    };
    let mut tokens = line.split_whitespace();
    let (Some(time), Some(iface), Some(body), None) =
        (tokens.next(), tokens.next(), tokens.next(), tokens.next())
    else {
        return Err(fail(
            "expected `(seconds.fraction) iface ID#DATA`".to_owned(),
        ));
    };
    let t_s = parse_timestamp(time).map_err(fail)?;
    let frame = parse_frame_body(body).map_err(fail)?;
    Ok((t_s, iface.to_owned(), frame))
}

fn parse_timestamp(token: &str) -> Result<f64, String> {
    let inner = token
        .strip_prefix('(')
        .and_then(|t| t.strip_suffix(')'))
        .ok_or_else(|| format!("timestamp {token:?} is not in parentheses"))?;
    let digits_only = |s: &str| !s.is_empty() && s.bytes().all(|b| b.is_ascii_digit());
    match inner.split_once('.') {
        Some((secs, frac)) if digits_only(secs) && digits_only(frac) => inner
            .parse()
            .map_err(|e| format!("timestamp {inner:?}: {e}")),
        _ => Err(format!("timestamp {inner:?} is not seconds.fraction")),
    }
}

fn parse_frame_body(body: &str) -> Result<Frame, String> {
    let (id_hex, data_hex) = body
        .split_once('#')
        .ok_or_else(|| format!("{body:?} has no `#` between ID and data"))?;
    Ok(Frame {
        id: parse_id(id_hex)?,
        data: parse_data(data_hex)?,
    })
}

/// Hex digits of an 11-bit ID as candump writes it; 8 digits would be a 29-bit extended ID.
const STANDARD_ID_DIGITS: usize = 3;

fn parse_id(hex: &str) -> Result<u16, String> {
    if hex.len() != STANDARD_ID_DIGITS || !hex.bytes().all(|b| b.is_ascii_hexdigit()) {
        return Err(format!(
            "ID {hex:?} is not 3 hex digits (a standard 11-bit ID)"
        ));
    }
    let id = u16::from_str_radix(hex, 16).map_err(|e| format!("ID {hex:?}: {e}"))?;
    if id > MAX_STANDARD_ID {
        return Err(format!("ID {id:#X} is above {MAX_STANDARD_ID:#X}"));
    }
    Ok(id)
}

fn parse_data(hex: &str) -> Result<[u8; FRAME_LEN], String> {
    if hex.starts_with('#') {
        return Err("CAN FD frame (`##`), the Piper uses classic CAN".to_owned());
    }
    if !hex.bytes().all(|b| b.is_ascii_hexdigit()) {
        return Err(format!(
            "data {hex:?} is not hex (remote frames are not Piper frames)"
        ));
    }
    if !hex.len().is_multiple_of(2) {
        return Err(format!("data {hex:?} has an odd number of hex digits"));
    }
    let len = hex.len() / 2;
    if len != FRAME_LEN {
        return Err(format!(
            "{len} data bytes; Piper frames have exactly {FRAME_LEN}"
        ));
    }
    let mut data = [0; FRAME_LEN];
    for (byte, pair) in data.iter_mut().zip(hex.as_bytes().chunks_exact(2)) {
        let digits = std::str::from_utf8(pair).map_err(|e| e.to_string())?;
        *byte = u8::from_str_radix(digits, 16).map_err(|e| format!("data {digits:?}: {e}"))?;
    }
    Ok(data)
}
