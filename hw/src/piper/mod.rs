//! The AgileX Piper arm's CAN protocol, kept apart from any socket or clock.
//!
//! The Piper driver, the arm emulator and the candump log tools all need the same byte layouts;
//! [`codec`] is that one pure translation (typed commands and feedback in SI units ↔ 8-byte frames),
//! pinned by tests to the vendor SDK's bytes (shared/piper-facts.md §2).

pub mod bus;
pub mod codec;
pub mod driver;
pub mod emulator;
