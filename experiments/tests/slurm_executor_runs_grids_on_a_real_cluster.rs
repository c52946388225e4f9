//! The Slurm executor against a real Slurm. `.ci/slurm-test` starts a one-node cluster from
//! Debian's packages (`.ci/local-slurm`), runs these tests by name with `SLURM_CONF` set, and stops
//! it again; without a cluster they are ignored.
//!
//! A tiny grid (two variants × two seeds, half a simulated minute each) submitted as a job array
//! reports the same table as the local executor gives on the same grid, and an array task
//! requeued mid-run resumes its run from the checkpoint to the result an uninterrupted run gives.

#![allow(clippy::unwrap_used, clippy::expect_used)]

mod common;
use common::{ok, scratch_with_tiny};
use serde_json::Value;
use std::path::{Path, PathBuf};
use std::process::{Command, Output};
use std::time::{Duration, Instant};

/// Small networks and early checkpoints, so the learning variant learns within the budget.
const TINY: &str = "warmup_chunks = 20\nwarmup_updates = 30\ncheckpoint_every = 20\nsnapshot_every = 10\n\
curve_every_min = 0.25\ncurve_window_min = 0.5\nbatch_size = 16\n[refiner]\nhidden = 32\nactor_layers = 2\ncritic_layers = 2\n";

/// The longest a tiny grid may take on the cluster.
const PATIENCE: Duration = Duration::from_secs(900);

fn slurm_conf() -> String {
    std::env::var("SLURM_CONF")
        .expect("SLURM_CONF is not set: start a cluster with `.ci/slurm-test` (or .ci/local-slurm)")
}

/// `torl ablate` of `grid` (variants, seeds, budget in simulated minutes) into `out`.
fn ablate(out: &Path, config: &Path, grid: [&str; 3], extra: &[&str]) -> Output {
    let [variants, seeds, budget] = grid;
    Command::new(env!("CARGO_BIN_EXE_torl"))
        .args([
            "ablate",
            "--variants",
            variants,
            "--seeds",
            seeds,
            "--jobs",
            "2",
        ])
        .args([
            "--budget-min",
            budget,
            "--eval-trials",
            "2",
            "--curve-eval-trials",
            "0",
        ])
        .arg("--config")
        .arg(config)
        .arg("--out")
        .arg(out)
        .args(extra)
        .env("SLURM_CONF", slurm_conf())
        .output()
        .unwrap()
}

fn json(p: &Path) -> Value {
    serde_json::from_str(&std::fs::read_to_string(p).unwrap()).unwrap()
}

/// Waits until every file in `files` exists; on time-out fails with the queue and the logs.
fn wait_for(files: &[PathBuf], grid: &Path) {
    let start = Instant::now();
    while !files.iter().all(|f| f.exists()) {
        if start.elapsed() > PATIENCE {
            let q = Command::new("squeue").output().unwrap();
            let logs: Vec<String> = std::fs::read_dir(grid.join("slurm/logs"))
                .map(|d| {
                    d.filter_map(|e| std::fs::read_to_string(e.ok()?.path()).ok())
                        .collect()
                })
                .unwrap_or_default();
            panic!(
                "the grid did not finish in {PATIENCE:?}:\n{}\n{}",
                String::from_utf8_lossy(&q.stdout),
                logs.join("\n")
            );
        }
        std::thread::sleep(Duration::from_millis(200));
    }
}

/// The array job id of the grid's last submission.
fn last_job_id(grid: &Path) -> String {
    let text = std::fs::read_to_string(grid.join("slurm/submissions.jsonl")).unwrap();
    let last: Value = serde_json::from_str(text.lines().last().unwrap()).unwrap();
    last["job_id"].as_str().unwrap().to_string()
}

/// `ablation.json` without the wall-clock fields.
fn table(grid: &Path) -> Value {
    let mut t = json(&grid.join("ablation.json"));
    for row in t["rows"].as_array_mut().unwrap() {
        row.as_object_mut().unwrap().remove("wall_s");
    }
    t
}

/// `results.json` without the wall-clock fields.
fn results(run: &Path) -> Value {
    let mut r = json(&run.join("results.json"));
    for k in ["wall_s", "updates_per_s", "checkpoint_write_s"] {
        r.as_object_mut().unwrap().remove(k);
    }
    r
}

#[test]
#[ignore = "needs a Slurm cluster: run .ci/slurm-test"]
fn a_slurm_grid_reports_the_same_table_as_the_local_executor() {
    let root = scratch_with_tiny("slurm-table", TINY);
    let config = root.join("tiny.toml");
    let (local, slurm) = (root.join("local"), root.join("slurm"));
    ok(&ablate(&local, &config, ["ref-only,full", "2", "0.5"], &[]));
    let out = ok(&ablate(
        &slurm,
        &config,
        ["ref-only,full", "2", "0.5"],
        &["--executor", "slurm"],
    ));
    assert!(out.contains("submitted array job"), "{out}");
    let runs = ["ref-only-s1", "ref-only-s2", "full-s1", "full-s2"];
    let done: Vec<PathBuf> = runs
        .iter()
        .map(|r| slurm.join(r).join("results.json"))
        .collect();
    wait_for(&done, &slurm);
    let report = Command::new(env!("CARGO_BIN_EXE_torl"))
        .arg("report")
        .arg(&slurm)
        .output()
        .unwrap();
    let text = ok(&report);
    assert!(text.contains("every run has finished"), "{text}");
    assert_eq!(
        table(&slurm),
        table(&local),
        "Slurm and local tables differ"
    );
    // Submitting the finished grid again runs nothing.
    let again = ok(&ablate(
        &slurm,
        &config,
        ["ref-only,full", "2", "0.5"],
        &["--executor", "slurm"],
    ));
    assert!(again.contains("nothing to submit"), "{again}");
    let _ = std::fs::remove_dir_all(&root);
}

#[test]
#[ignore = "needs a Slurm cluster: run .ci/slurm-test"]
fn a_requeued_array_task_resumes_its_run_from_the_checkpoint() {
    let root = scratch_with_tiny("slurm-requeue", TINY);
    let config = root.join("tiny.toml");
    let (local, slurm) = (root.join("local"), root.join("slurm"));
    let grid = ["full", "1", "1.5"];
    let out = ok(&ablate(&slurm, &config, grid, &["--executor", "slurm"]));
    assert!(out.contains("submitted array job"), "{out}");
    let run = slurm.join("full-s1");
    // Requeue the task as soon as its first checkpoint is on disk: Slurm kills it and starts it
    // again, and the second start must resume.
    wait_for(&[run.join("checkpoint/state.json")], &slurm);
    let id = last_job_id(&slurm);
    let rq = Command::new("scontrol")
        .args(["requeue", &format!("{id}_0")])
        .env("SLURM_CONF", slurm_conf())
        .output()
        .unwrap();
    ok(&rq);
    wait_for(&[run.join("results.json")], &slurm);
    let log = std::fs::read_to_string(slurm.join("full-s1.log")).unwrap();
    assert!(
        log.contains("resuming "),
        "the requeued task did not resume:\n{log}"
    );
    ok(&ablate(&local, &config, grid, &[]));
    assert_eq!(
        results(&run),
        results(&local.join("full-s1")),
        "the requeued run ended differently from an uninterrupted one"
    );
    let _ = std::fs::remove_dir_all(&root);
}
