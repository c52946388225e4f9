//! Helpers shared by the CLI tests (a module, not a test target of its own).

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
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

/// Every file under `dir` by its path relative to `dir`, with its bytes.
// Each test target compiles this module; not every one walks a directory.
#[allow(dead_code)]
pub fn files(dir: &Path) -> BTreeMap<PathBuf, Vec<u8>> {
    fn walk(base: &Path, dir: &Path, out: &mut BTreeMap<PathBuf, Vec<u8>>) {
        for e in std::fs::read_dir(dir).unwrap() {
            let p = e.unwrap().path();
            if p.is_dir() {
                walk(base, &p, out);
            } else {
                let rel = p.strip_prefix(base).unwrap().to_path_buf();
                out.insert(rel, std::fs::read(&p).unwrap());
            }
        }
    }
    let mut out = BTreeMap::new();
    walk(dir, dir, &mut out);
    out
}

/// A fresh scratch directory `name` under the target directory (cleared first), holding the
/// learner settings `tiny` as `tiny.toml`.
// Each test target compiles this module; not every one needs a scratch directory.
#[allow(dead_code)]
pub fn scratch_with_tiny(name: &str, tiny: &str) -> PathBuf {
    let d = Path::new(env!("CARGO_TARGET_TMPDIR")).join(name);
    let _ = std::fs::remove_dir_all(&d);
    std::fs::create_dir_all(&d).unwrap();
    std::fs::write(d.join("tiny.toml"), tiny).unwrap();
    d
}

/// A learned reference small enough to train in seconds (a `train-ref --config` TOML).
#[allow(dead_code)]
pub const TINY_REFERENCE: &str = "d_model = 16\nd_action = 16\nexperts = 2\nexpert_blocks = 1\nbatch_size = 32\nholdout_fraction = 0.34\n";

/// Runs the `torl` binary with `args` on one thread.
#[allow(dead_code)]
pub fn torl(args: &[&str]) -> Output {
    std::process::Command::new(env!("CARGO_BIN_EXE_torl"))
        .args(args)
        .env("RAYON_NUM_THREADS", "1")
        .output()
        .unwrap()
}

/// Asserts that a `torl` command failed; returns its stderr.
#[allow(dead_code)]
pub fn err(o: &Output) -> String {
    assert!(!o.status.success(), "expected a failure");
    String::from_utf8_lossy(&o.stderr).into_owned()
}

/// Records `episodes` latch demonstrations of the scripted expert with run seed `seed` into
/// `out` (`torl collect`, default coverage), failing the test if the command fails.
#[allow(dead_code)]
pub fn collect_latch_demos(out: &Path, episodes: u64, seed: u64) {
    let (episodes, seed) = (episodes.to_string(), seed.to_string());
    let out = out.to_str().unwrap();
    ok(&torl(&[
        "collect",
        "--task",
        "latch",
        "--episodes",
        &episodes,
        "--seed",
        &seed,
        "--out",
        out,
    ]));
}
