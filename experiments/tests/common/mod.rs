//! Helpers shared by the CLI tests (a module, not a test target of its own).

use std::process::Output;

/// Asserts that a `torl` command succeeded, showing its output if it did not; returns its stdout.
pub fn ok(o: &Output) -> String {
    assert!(
        o.status.success(),
        "stdout: {}\nstderr: {}",
        String::from_utf8_lossy(&o.stdout),
        String::from_utf8_lossy(&o.stderr)
    );
    String::from_utf8_lossy(&o.stdout).into_owned()
}
