//! Helpers shared by the codec's test files.

#![allow(dead_code)] // each test file uses its own subset

use rand::Rng;
use rand_chacha::ChaCha8Rng;
use torl_hw::piper::codec::{Frame, RAD_PER_MILLIDEG};

pub type TestResult = Result<(), Box<dyn std::error::Error>>;

pub const ROUND_TRIPS: usize = 10_000;
pub const FUZZ_FRAMES: usize = 100_000;
/// Relative slack on top of half a quantum, for floating-point error in `value / scale`.
pub const SLACK: f64 = 1e-9;

/// `"00 00 27 10 FF FF D8 F0"` → bytes.
pub fn bytes(hex: &str) -> Result<[u8; 8], Box<dyn std::error::Error>> {
    let v = hex
        .split_whitespace()
        .map(|b| u8::from_str_radix(b, 16))
        .collect::<Result<Vec<u8>, _>>()?;
    Ok(v.as_slice().try_into()?)
}

pub fn frame(id: u16, hex: &str) -> Result<Frame, Box<dyn std::error::Error>> {
    Ok(Frame {
        id,
        data: bytes(hex)?,
    })
}

pub fn from_millideg(raw: [i32; 6]) -> [f64; 6] {
    raw.map(|r| f64::from(r) * RAD_PER_MILLIDEG)
}

pub fn assert_within_quantum(what: &str, got: f64, want: f64, quantum: f64) {
    let tolerance = quantum / 2.0 + (quantum + want.abs()) * SLACK;
    assert!(
        (got - want).abs() <= tolerance,
        "{what}: got {got}, want {want} ± {tolerance}"
    );
}

pub fn counts(value: f64, scale: f64) -> i64 {
    (value / scale).round() as i64
}

/// One of `options`, drawn from `rng`.
pub fn pick<T: Copy>(rng: &mut ChaCha8Rng, options: &[T]) -> T {
    options[rng.random_range(0..options.len())]
}
