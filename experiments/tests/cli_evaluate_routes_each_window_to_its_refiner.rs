//! `torl evaluate` end to end: the reference alone on the full task (every subtask counted), a
//! refiner made by `torl adapt --stage egg-place` driving its window in Egg episodes (its final
//! refiner, checkpointed at the run's end), and bad refiner input refused with the reason.

#![allow(clippy::unwrap_used)]

mod common;
use common::ok;
use serde_json::Value;
use std::path::{Path, PathBuf};
use std::process::{Command, Output};
use std::sync::OnceLock;

/// A learner small enough for a test (the schedule is the real one, only the sizes shrink).
const TINY: &str = "warmup_chunks = 4\nwarmup_updates = 20\ncheckpoint_every = 20\nsnapshot_every = 10\n\
curve_every_min = 5\nbatch_size = 8\n[refiner]\nhidden = 32\nactor_layers = 2\ncritic_layers = 2\n";

fn root() -> &'static Path {
    static ROOT: OnceLock<PathBuf> = OnceLock::new();
    ROOT.get_or_init(|| common::scratch_with_tiny("cli-evaluate", TINY))
}

fn torl(args: &[&str]) -> Command {
    let mut c = Command::new(env!("CARGO_BIN_EXE_torl"));
    c.args(args).env("RAYON_NUM_THREADS", "1");
    c
}

fn json(path: &Path) -> Value {
    serde_json::from_str(&std::fs::read_to_string(path).unwrap()).unwrap()
}

/// A finished tiny egg-place adaptation run (made on first use).
fn egg_place_run() -> &'static Path {
    static RUN: OnceLock<PathBuf> = OnceLock::new();
    RUN.get_or_init(|| {
        let d = root().join("adapt-egg-place");
        let tiny = root().join("tiny.toml");
        let o = torl(&["adapt", "--stage", "egg-place", "--budget-min", "0.5"])
            .args([
                "--eval-trials",
                "1",
                "--curve-eval-trials",
                "0",
                "--jobs",
                "1",
            ])
            .arg("--config")
            .arg(&tiny)
            .arg("--out")
            .arg(&d)
            .output()
            .unwrap();
        ok(&o);
        d
    })
}

fn evaluate(out: &Path, args: &[&str], refiners: &[&Path]) -> Output {
    let mut c = torl(&["evaluate", "--jobs", "1"]);
    c.args(args).arg("--out").arg(out);
    for r in refiners {
        c.arg("--refiner").arg(r);
    }
    c.output().unwrap()
}

fn failure(o: &Output) -> String {
    assert!(!o.status.success(), "expected a failure");
    String::from_utf8_lossy(&o.stderr).into_owned()
}

#[test]
fn the_reference_alone_is_scored_per_subtask_on_the_full_task() {
    let out = root().join("full-reference");
    ok(&evaluate(&out, &["--task", "full", "--trials", "2"], &[]));
    let r = json(&out.join("results.json"));
    assert_eq!(r["shift"], "all_windows");
    let subtasks = r["subtasks"].as_array().unwrap();
    let names: Vec<&str> = subtasks.iter().map(|s| s[0].as_str().unwrap()).collect();
    assert_eq!(names, ["cup", "latch", "egg"]);
    let done: Vec<u64> = subtasks.iter().map(|s| s[1].as_u64().unwrap()).collect();
    assert!(done[0] >= done[1] && done[1] >= done[2], "{done:?}");
    let e = &r["evaluation"];
    assert_eq!(e["trials"], 2);
    assert_eq!(e["successes"].as_u64().unwrap(), done[2]);
    let times = e["success_durations_s"].as_array().unwrap();
    assert_eq!(times.len() as u64, done[2]);
    assert!(e["queries"].as_u64().unwrap() > 0);
}

#[test]
fn an_adapted_refiner_drives_its_window_at_the_step_the_run_ended() {
    let run = egg_place_run();
    let out = root().join("egg-with-place-refiner");
    ok(&evaluate(&out, &["--task", "egg", "--trials", "1"], &[run]));
    let c = json(&out.join("config.json"));
    let refiner = &c["refiners"][0];
    assert_eq!(refiner["window"], "egg-place");
    let ended = json(&run.join("results.json"))["learner_steps"]
        .as_u64()
        .unwrap();
    assert!(ended > 0, "the tiny run learned nothing");
    assert_eq!(refiner["learner_step"].as_u64().unwrap(), ended);
    assert_eq!(refiner["warmed_up"], true);
    assert_eq!(c["episodes"]["stage"], "egg-place");
    assert_eq!(json(&out.join("results.json"))["evaluation"]["trials"], 1);
}

#[test]
fn a_refiner_of_a_window_the_task_lacks_is_refused() {
    let e = failure(&evaluate(
        &root().join("bad-task"),
        &["--task", "cup"],
        &[egg_place_run()],
    ));
    assert!(e.contains("egg-place") && e.contains("cup task"), "{e}");
}

#[test]
fn two_refiners_for_one_window_are_refused() {
    let run = egg_place_run();
    let e = failure(&evaluate(
        &root().join("bad-twice"),
        &["--task", "egg"],
        &[run, run],
    ));
    assert!(e.contains("two refiners for the egg-place window"), "{e}");
}

#[test]
fn a_directory_that_is_no_adapt_run_is_refused() {
    let e = failure(&evaluate(
        &root().join("bad-dir"),
        &["--task", "egg"],
        &[&root().join("nothing-here")],
    ));
    assert!(e.contains("config.json") && e.contains("torl adapt"), "{e}");
}

#[test]
fn a_refiner_checkpoint_of_another_size_is_refused() {
    let run = egg_place_run();
    let copy = root().join("resized");
    let _ = std::fs::remove_dir_all(&copy);
    copy_dir(run, &copy);
    let mut cfg = json(&copy.join("config.json"));
    cfg["refiner"]["hidden"] = 64.into();
    std::fs::write(copy.join("config.json"), cfg.to_string()).unwrap();
    let e = failure(&evaluate(
        &root().join("bad-size"),
        &["--task", "egg"],
        &[&copy],
    ));
    assert!(e.contains("does not match") && e.contains("hidden"), "{e}");
}

fn copy_dir(from: &Path, to: &Path) {
    std::fs::create_dir_all(to).unwrap();
    for e in std::fs::read_dir(from).unwrap() {
        let p = e.unwrap().path();
        let target = to.join(p.file_name().unwrap());
        if p.is_dir() {
            copy_dir(&p, &target);
        } else {
            std::fs::copy(&p, &target).unwrap();
        }
    }
}
