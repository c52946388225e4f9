//! The Piper arm emulator (work in progress).
