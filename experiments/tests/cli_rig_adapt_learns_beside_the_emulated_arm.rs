//! `torl adapt --backend piper --piper-emulator`: online refinement on the rig path. The learner
//! runs on its own thread beside the 20 Hz loop, window chunks are stored with the operator's
//! verdicts (typed on stdin, taken in order), a run whose console closes before a verdict stops
//! with a clear error and resumes from its last judged episode, and the rig refuses the oracle
//! router. The emulated arm runs in real time, so the budget is two short episodes.

#![allow(clippy::unwrap_used, clippy::expect_used)]

use std::io::Write;
use std::path::{Path, PathBuf};
use std::process::{Command, Output, Stdio};

/// A learner small enough for a test: the schedule is the real one, only the sizes shrink.
const TINY: &str = "warmup_chunks = 3\nwarmup_updates = 10\nsnapshot_every = 5\nbatch_size = 8\n\
[refiner]\nhidden = 16\nactor_layers = 2\ncritic_layers = 2\n";

/// Tolerant feedback and watchdog limits: this test shares two cores with the others.
const DRIVER: &str = "feedback_timeout_s = 0.25\nwatchdog_stop_s = 1.5\n";

fn temp_dir(name: &str) -> PathBuf {
    let d = std::env::temp_dir().join(format!("torl-rig-adapt-{name}-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&d);
    std::fs::create_dir_all(&d).unwrap();
    d
}

/// Runs a rig `adapt` with `verdicts` typed on its stdin.
fn rig_adapt(root: &Path, out: &Path, extra: &[&str], verdicts: &str) -> Output {
    let mut child = Command::new(env!("CARGO_BIN_EXE_torl"))
        .args(["adapt", "--backend", "piper", "--piper-emulator"])
        .args(["--budget-min", "0.2", "--eval-trials", "1"])
        .arg("--piper-config")
        .arg(root.join("piper.toml"))
        .arg("--config")
        .arg(root.join("tiny.toml"))
        .arg("--out")
        .arg(out)
        .args(extra)
        .env("RAYON_NUM_THREADS", "1")
        .stdin(Stdio::piped())
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .expect("cannot start torl");
    child
        .stdin
        .take()
        .unwrap()
        .write_all(verdicts.as_bytes())
        .unwrap();
    child.wait_with_output().unwrap()
}

fn rows(out: &Path) -> Vec<serde_json::Value> {
    std::fs::read_to_string(out.join("rig_episodes.jsonl"))
        .unwrap()
        .lines()
        .map(|l| serde_json::from_str(l).unwrap())
        .collect()
}

fn stderr(o: &Output) -> String {
    String::from_utf8_lossy(&o.stderr).into_owned()
}

#[test]
fn rig_adapt_stores_judged_chunks_learns_in_the_background_and_resumes() {
    let root = temp_dir("main");
    std::fs::write(root.join("tiny.toml"), TINY).unwrap();
    std::fs::write(root.join("piper.toml"), DRIVER).unwrap();

    // No ground truth on the rig: the oracle is refused before the arm is touched.
    let o = rig_adapt(&root, &root.join("oracle"), &[], "");
    assert!(!o.status.success());
    assert!(stderr(&o).contains("--router belief"), "{}", stderr(&o));

    // The console closes after the first verdict: the run stops at the second episode, with the
    // first one checkpointed.
    let out = root.join("run");
    let o = rig_adapt(&root, &out, &["--router", "belief"], "f\n");
    assert!(!o.status.success(), "the second verdict never came");
    let e = stderr(&o);
    assert!(e.contains("no verdict for online episode 1"), "{e}");
    let first = rows(&out);
    assert_eq!(first.len(), 1);
    assert_eq!(first[0]["outcome"], "failure");
    assert!(
        first[0]["chunks"].as_u64().unwrap() > 0,
        "the window was routed: {first:?}"
    );
    let state: serde_json::Value = serde_json::from_str(
        &std::fs::read_to_string(out.join("checkpoint").join("state.json")).unwrap(),
    )
    .unwrap();
    assert_eq!(state["episodes_done"], 1);
    assert_eq!(
        state["episodes"].as_array().unwrap().len(),
        1,
        "the checkpoint holds the judged episode's summary"
    );
    assert_eq!(state["episodes"][0]["outcome"], "failure");

    // Resumed with the rest of the verdicts: the episodes go on from episode 1 and the run ends
    // with the evaluation.
    let o = rig_adapt(
        &root,
        &out,
        &["--router", "belief", "--resume"],
        "s\ns\ns\ns\n",
    );
    assert!(o.status.success(), "{}", stderr(&o));
    let all = rows(&out);
    assert!(all.len() >= 2, "{all:?}");
    let episodes: Vec<u64> = all.iter().map(|r| r["episode"].as_u64().unwrap()).collect();
    assert_eq!(episodes, (0..all.len() as u64).collect::<Vec<_>>());
    assert_eq!(all[0], first[0], "the judged episode is kept as it was");
    assert!(all[1..].iter().all(|r| r["outcome"] == "success"));
    let r: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(out.join("results.json")).unwrap()).unwrap();
    let stored: u64 = all.iter().map(|r| r["chunks"].as_u64().unwrap()).sum();
    assert_eq!(r["replay_chunks"].as_u64().unwrap(), stored);
    assert!(stored >= 3, "past the warm-up of 3 chunks: {stored}");
    // The final learner has its whole schedule: 10 warm-up steps, then 5 per chunk after it.
    assert_eq!(r["learner_steps"].as_u64().unwrap(), 10 + 5 * (stored - 3));
    assert_eq!(r["evaluation"], serde_json::json!(["success"]));
    assert!(r["slowest_boundary_ms"].as_f64().unwrap() > 0.0);
    // The actor drove once warm-up was done: a later episode names the snapshot it ran.
    assert!(
        all.iter().any(|r| r["actor_step"].as_u64().is_some()),
        "{all:?}"
    );
    // The rollouts hold every judged episode once, with its steps and verdict, across the resume.
    let data = torl_policy::dataset::Dataset::open(&out.join("rollouts")).unwrap();
    let got: Vec<(u64, String)> = data
        .manifest
        .episodes
        .iter()
        .map(|e| (e.steps, e.outcome.clone()))
        .collect();
    let want: Vec<(u64, String)> = all
        .iter()
        .map(|r| {
            (
                r["steps"].as_u64().unwrap(),
                r["outcome"].as_str().unwrap().to_owned(),
            )
        })
        .collect();
    assert_eq!(got, want);
}
