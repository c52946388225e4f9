//! `--jobs N` runs independent episodes side by side; every file `torl run` and `torl collect`
//! write (but `timing.json`, the wall clock) is the same, byte for byte, as with one job.

#![allow(clippy::unwrap_used)]

mod common;
use common::ok;
use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::process::Command;

fn torl() -> Command {
    Command::new(env!("CARGO_BIN_EXE_torl"))
}

fn temp_dir(name: &str) -> PathBuf {
    let d = Path::new(env!("CARGO_TARGET_TMPDIR")).join(format!("cli-jobs-{name}"));
    let _ = std::fs::remove_dir_all(&d);
    std::fs::create_dir_all(&d).unwrap();
    d
}

/// Every file under `dir`, by relative path, `timing.json` (the wall clock) left out.
fn files(dir: &Path) -> BTreeMap<PathBuf, Vec<u8>> {
    let mut out = common::files(dir);
    out.remove(Path::new("timing.json"));
    out
}

#[test]
fn run_on_two_jobs_writes_the_same_run_directory_and_trace_as_on_one() {
    let root = temp_dir("run");
    let run = |jobs: &str| {
        let out = root.join(format!("jobs{jobs}"));
        ok(&torl()
            .args(["run", "--task", "cup", "--episodes", "3", "--seed", "5"])
            .args(["--jobs", jobs, "--out"])
            .arg(&out)
            .arg("--trace")
            .arg(out.with_extension("jsonl"))
            .output()
            .unwrap());
        out
    };
    let (one, two) = (run("1"), run("2"));
    let (a, b) = (files(&one), files(&two));
    assert!(
        a.contains_key(Path::new("episodes.jsonl")),
        "{:?}",
        a.keys()
    );
    assert!(a == b, "the run directories differ");
    let trace = |d: &Path| std::fs::read(d.with_extension("jsonl")).unwrap();
    assert!(trace(&one) == trace(&two), "the traces differ");
    // Three episodes, each with its own lines, in episode order.
    let episodes: Vec<u64> = String::from_utf8(trace(&two))
        .unwrap()
        .lines()
        .map(|l| {
            serde_json::from_str::<serde_json::Value>(l).unwrap()["episode"]
                .as_u64()
                .unwrap()
        })
        .collect();
    assert!(
        episodes.windows(2).all(|w| w[0] <= w[1]),
        "trace out of order"
    );
    assert_eq!(episodes.last(), Some(&2));
}

#[test]
fn collect_on_two_jobs_writes_the_same_dataset_as_on_one() {
    let root = temp_dir("collect");
    let collect = |jobs: &str| {
        let out = root.join(format!("jobs{jobs}"));
        ok(&torl()
            .args(["collect", "--task", "cup", "--episodes", "3", "--seed", "2"])
            .args(["--jobs", jobs, "--out"])
            .arg(&out)
            .output()
            .unwrap());
        out
    };
    let (a, b) = (files(&collect("1")), files(&collect("2")));
    assert_eq!(
        a.len(),
        6,
        "config, manifest, 3 episodes, summary: {:?}",
        a.keys()
    );
    assert!(a == b, "the datasets differ");
}

#[test]
fn a_recording_with_more_than_one_job_is_refused() {
    let root = temp_dir("refused");
    let o = torl()
        .args(["run", "--task", "cup", "--episodes", "1", "--jobs", "2"])
        .arg("--rrd")
        .arg(root.join("r.rrd"))
        .output()
        .unwrap();
    assert!(!o.status.success());
    assert!(
        String::from_utf8_lossy(&o.stderr).contains("--jobs 1"),
        "{}",
        String::from_utf8_lossy(&o.stderr)
    );
    let o = torl()
        .args(["collect", "--episodes", "1", "--jobs", "0", "--out"])
        .arg(root.join("c"))
        .output()
        .unwrap();
    assert!(!o.status.success());
    assert!(String::from_utf8_lossy(&o.stderr).contains("--jobs must be at least 1"));
}
