//! `torl adapt` end to end on a tiny learner: the run directory holds what the issue promises, a
//! run killed with SIGKILL and resumed ends exactly where an uninterrupted run of the same command
//! ends, and bad input (variant, budget, checkpoint, a changed command on resume) fails cleanly.

#![allow(clippy::unwrap_used)]

use std::path::{Path, PathBuf};
use std::process::{Command, Output};
use std::time::{Duration, Instant};

/// A learner small enough for a test: the schedule is the real one, only the sizes shrink.
const TINY: &str = "warmup_chunks = 20\nwarmup_updates = 30\ncheckpoint_every = 20\nsnapshot_every = 10\n\
curve_every_min = 0.25\ncurve_window_min = 0.5\nbatch_size = 16\n[refiner]\nhidden = 32\nactor_layers = 2\ncritic_layers = 2\n";

fn temp_dir(name: &str) -> PathBuf {
    let d = std::env::temp_dir().join(format!("torl-adapt-{name}-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&d);
    std::fs::create_dir_all(&d).unwrap();
    d
}

fn adapt(out: &Path, config: &Path, extra: &[&str]) -> Command {
    let mut c = Command::new(env!("CARGO_BIN_EXE_torl"));
    c.args(["adapt", "--budget-min", "1", "--eval-trials", "2"])
        .args(["--curve-eval-trials", "1", "--seed", "4"])
        .arg("--config")
        .arg(config)
        .arg("--out")
        .arg(out)
        .args(extra)
        .env("RAYON_NUM_THREADS", "1");
    c
}

fn ok(o: &Output) {
    assert!(
        o.status.success(),
        "stdout: {}\nstderr: {}",
        String::from_utf8_lossy(&o.stdout),
        String::from_utf8_lossy(&o.stderr)
    );
}

fn results(dir: &Path) -> serde_json::Value {
    serde_json::from_str(&std::fs::read_to_string(dir.join("results.json")).unwrap()).unwrap()
}

fn failure(o: &Output) -> String {
    assert!(!o.status.success(), "expected a failure");
    String::from_utf8_lossy(&o.stderr).into_owned()
}

#[test]
fn adapt_runs_resumes_after_sigkill_and_refuses_bad_input() {
    let root = temp_dir("main");
    let config = root.join("tiny.toml");
    std::fs::write(&config, TINY).unwrap();

    // An uninterrupted run.
    let whole = root.join("whole");
    ok(&adapt(&whole, &config, &[]).output().unwrap());
    let r = results(&whole);
    for key in ["final_success", "trials", "curve", "diagnostics"] {
        assert!(r.get(key).is_some(), "results.json lacks {key}");
    }
    assert_eq!(r["trials"], 2);
    assert!(
        r["learner_steps"].as_u64().unwrap() >= 30,
        "warm-up updates ran"
    );
    assert!(r["curve"].as_array().unwrap().len() >= 3);
    let d = &r["diagnostics"];
    for key in [
        "boundary_chunks",
        "clean_chunks",
        "auc_q_task",
        "last_50",
        "hinge_active",
    ] {
        assert!(d.get(key).is_some(), "diagnostics lack {key}");
    }
    for f in ["config.json", "episodes.jsonl", "curve.csv", "curve.png"] {
        assert!(whole.join(f).is_file(), "missing {f}");
    }

    // The same command, killed once its first checkpoint is on disk, then resumed.
    let killed = root.join("killed");
    let mut child = adapt(&killed, &config, &[]).spawn().unwrap();
    let t0 = Instant::now();
    while !killed.join("checkpoint").join("state.json").is_file() {
        assert!(t0.elapsed() < Duration::from_secs(120), "no checkpoint");
        std::thread::sleep(Duration::from_millis(20));
    }
    std::thread::sleep(Duration::from_millis(300));
    child.kill().unwrap(); // SIGKILL
    child.wait().unwrap();
    assert!(
        !killed.join("results.json").exists(),
        "the run finished before it could be killed"
    );
    ok(&adapt(&killed, &config, &["--resume"]).output().unwrap());
    let k = results(&killed);
    for key in [
        "online_episodes",
        "learner_steps",
        "replay_chunks",
        "final_success",
    ] {
        assert_eq!(k[key], r[key], "{key} differs after the resume");
    }
    assert_eq!(k["curve"], r["curve"], "the curve differs after the resume");

    // Bad input.
    let e = failure(
        &adapt(&root.join("v"), &config, &["--variant", "best"])
            .output()
            .unwrap(),
    );
    assert!(e.contains("best"), "{e}");
    let e = failure(
        &adapt(&root.join("b"), &config, &["--budget-min", "0"])
            .output()
            .unwrap(),
    );
    assert!(e.contains("budget_min"), "{e}");
    let e = failure(&adapt(&whole, &config, &[]).output().unwrap());
    assert!(
        e.contains("--resume"),
        "a finished run is not overwritten: {e}"
    );
    let e = failure(&adapt(&killed, &config, &["--resume"]).output().unwrap());
    assert!(e.contains("finished"), "nothing to resume: {e}");
    std::fs::remove_file(killed.join("results.json")).unwrap();
    let e = failure(
        &adapt(&killed, &config, &["--resume", "--variant", "no-ic"])
            .output()
            .unwrap(),
    );
    assert!(
        e.contains("variant"),
        "a changed command names the field: {e}"
    );
    let state = killed.join("checkpoint").join("state.json");
    std::fs::write(&state, b"{\"episodes_done\": 3,").unwrap();
    let e = failure(&adapt(&killed, &config, &["--resume"]).output().unwrap());
    assert!(
        e.contains("state.json"),
        "a corrupt checkpoint is named: {e}"
    );
    let _ = std::fs::remove_dir_all(&root);
}
