//! `torl collect` end to end on a short task: the dataset opens, its rows carry the expert's
//! labels beside the perturbed actions and ground-truth stages; a collection killed with SIGKILL
//! reads as incomplete, and `--resume` finishes it byte for byte like an uninterrupted one; bad
//! input fails cleanly.

#![allow(clippy::unwrap_used)]

mod common;
use common::ok;
use std::path::{Path, PathBuf};
use std::process::Command;
use std::time::{Duration, Instant};
use torl_policy::dataset::{Dataset, DatasetError, ROW_WIDTH, column};

fn temp_dir(name: &str) -> PathBuf {
    let d = std::env::temp_dir().join(format!("torl-collect-{name}-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&d);
    std::fs::create_dir_all(&d).unwrap();
    d
}

/// Frequent bursts, so a few cup episodes hold perturbed steps.
const COVERAGE: &str = "burst_probability = 0.1\n";

fn collect(out: &Path, coverage: &Path, extra: &[&str]) -> Command {
    let mut c = Command::new(env!("CARGO_BIN_EXE_torl"));
    c.args(["collect", "--task", "cup", "--episodes", "3", "--seed", "2"])
        .arg("--coverage")
        .arg(coverage)
        .arg("--out")
        .arg(out)
        .args(extra);
    c
}

fn files(dir: &Path) -> Vec<(String, Vec<u8>)> {
    let mut v: Vec<(String, Vec<u8>)> = std::fs::read_dir(dir.join("episodes"))
        .unwrap()
        .map(|e| {
            let p = e.unwrap().path();
            (
                p.file_name().unwrap().to_string_lossy().into_owned(),
                std::fs::read(&p).unwrap(),
            )
        })
        .collect();
    v.sort();
    v.push((
        "dataset.json".into(),
        std::fs::read(dir.join("dataset.json")).unwrap(),
    ));
    v
}

#[test]
fn collect_resumes_after_sigkill_to_the_same_dataset() {
    let root = temp_dir("main");
    let coverage = root.join("coverage.toml");
    std::fs::write(&coverage, COVERAGE).unwrap();

    let whole = root.join("whole");
    ok(&collect(&whole, &coverage, &[]).output().unwrap());
    let d = Dataset::open(&whole).unwrap();
    assert_eq!(d.manifest.episodes.len(), 3);
    assert!(d.steps() > 100);
    let (action, label, stage) = (
        column("action").unwrap(),
        column("label").unwrap(),
        column("stage").unwrap(),
    );
    let rows: Vec<&[f32]> = d
        .episodes
        .iter()
        .flat_map(|e| e.chunks_exact(ROW_WIDTH))
        .collect();
    let perturbed = rows
        .iter()
        .filter(|r| r[action.clone()] != r[label.clone()])
        .count();
    assert!(perturbed > 0, "no step was perturbed");
    assert!(
        perturbed < rows.len() / 2,
        "{perturbed} of {} perturbed",
        rows.len()
    );
    let stages = &d.manifest.stages;
    assert!(stages.iter().any(|s| s == "cup/insert"), "{stages:?}");
    assert!(
        rows.iter()
            .all(|r| (r[stage.start] as usize) < stages.len())
    );

    // Killed once the first episode is listed, then resumed.
    let killed = root.join("killed");
    let mut child = collect(&killed, &coverage, &[]).spawn().unwrap();
    let t0 = Instant::now();
    while !killed.join("episodes").join("e000000.f32").is_file() {
        assert!(
            t0.elapsed() < Duration::from_secs(120),
            "no episode written"
        );
        std::thread::sleep(Duration::from_millis(10));
    }
    child.kill().unwrap(); // SIGKILL
    child.wait().unwrap();
    match Dataset::open(&killed) {
        Err(DatasetError::Incomplete { planned: 3, .. }) => {}
        other => panic!("a killed collection opened as {other:?}"),
    }
    ok(&collect(&killed, &coverage, &["--resume"]).output().unwrap());
    assert_eq!(files(&killed), files(&whole), "the resumed dataset differs");

    // Bad input.
    let o = collect(&whole, &coverage, &[]).output().unwrap();
    assert!(!o.status.success(), "overwrote a dataset");
    assert!(String::from_utf8_lossy(&o.stderr).contains("dataset.json"));
    let other = root.join("other.toml");
    std::fs::write(&other, "burst_probability = 0.2\n").unwrap();
    let o = collect(&whole, &other, &["--resume"]).output().unwrap();
    assert!(!o.status.success(), "resumed with other settings");
    assert!(String::from_utf8_lossy(&o.stderr).contains("config.json"));
    let bad = root.join("bad.toml");
    std::fs::write(&bad, "burst_probability = 2.0\n").unwrap();
    let o = collect(&root.join("b"), &bad, &[]).output().unwrap();
    assert!(!o.status.success());
    assert!(String::from_utf8_lossy(&o.stderr).contains("burst_probability"));
    let _ = std::fs::remove_dir_all(&root);
}
