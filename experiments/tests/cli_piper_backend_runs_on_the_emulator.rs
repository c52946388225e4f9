//! `torl run --backend piper --piper-emulator` drives the emulated arm through the same policy path as
//! the simulator and writes a run directory and a candump log; `torl piper check` and the bad-input
//! cases fail clearly with a non-zero exit.

#![allow(clippy::unwrap_used, clippy::expect_used)] // tests may unwrap

use std::path::PathBuf;
use std::process::{Command, Output};

/// The emulated arm runs in real time; one test at a time, so they do not starve each other.
static SERIAL: std::sync::Mutex<()> = std::sync::Mutex::new(());

fn serial() -> std::sync::MutexGuard<'static, ()> {
    SERIAL
        .lock()
        .unwrap_or_else(std::sync::PoisonError::into_inner)
}

fn torl(args: &[&str]) -> Output {
    Command::new(env!("CARGO_BIN_EXE_torl"))
        .args(args)
        .output()
        .expect("cannot start torl")
}

fn scratch(name: &str) -> PathBuf {
    let d = std::env::temp_dir().join(format!("torl-piper-cli-{}-{name}", std::process::id()));
    let _ = std::fs::remove_dir_all(&d);
    std::fs::create_dir_all(&d).unwrap();
    d
}

fn ids_in(log: &str) -> Vec<String> {
    log.lines()
        .map(|l| {
            l.split_whitespace()
                .nth(2)
                .unwrap()
                .split('#')
                .next()
                .unwrap()
                .to_owned()
        })
        .collect()
}

#[test]
fn emulator_episode_writes_results_trace_and_a_candump_log() {
    let _serial = serial();
    let d = scratch("episode");
    let (out, log, trace) = (d.join("run"), d.join("can.log"), d.join("trace.jsonl"));
    // Tolerant feedback and watchdog limits: this test shares two cores with the others.
    let settings = d.join("piper.toml");
    std::fs::write(
        &settings,
        "feedback_timeout_s = 0.25\nwatchdog_stop_s = 1.5\n",
    )
    .unwrap();
    let o = torl(&[
        "run",
        "--backend",
        "piper",
        "--piper-emulator",
        "--task",
        "latch",
        "--episodes",
        "1",
        "--max-episode-s",
        "1.5",
        "--out",
        out.to_str().unwrap(),
        "--can-log",
        log.to_str().unwrap(),
        "--trace",
        trace.to_str().unwrap(),
        "--piper-config",
        settings.to_str().unwrap(),
    ]);
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let results: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(out.join("results.json")).unwrap()).unwrap();
    assert_eq!(results["backend"], "piper-emulator");
    assert_eq!(results["firmware"], "S-V1.6-3");
    assert_eq!(results["per_episode"][0]["end"], "time_limit");
    let steps = results["per_episode"][0]["steps"].as_u64().unwrap();
    assert!(
        (25..=35).contains(&steps),
        "{steps} control steps in 1.5 s at 20 Hz"
    );
    assert_eq!(
        results["steps_with_tactile"].as_u64().unwrap(),
        steps,
        "emulated pads feed every step"
    );
    assert!(results["loop_timing"]["ticks"].as_u64().unwrap() > 200);
    let trace = std::fs::read_to_string(&trace).unwrap();
    assert_eq!(trace.lines().count() as u64, steps);
    assert!(trace.lines().all(|l| l.contains(r#""source":"policy""#)));
    let log = std::fs::read_to_string(&log).unwrap();
    let ids = ids_in(&log);
    for id in [
        "155", "156", "157", "159", "151", "471", "4AF", "2A1", "2A5", "261", "150",
    ] {
        assert!(
            ids.iter().any(|i| i == id),
            "no {id} frame in the candump log"
        );
    }
    // The episode's log replays: `piper check` reads the firmware and state back from it.
    let o = torl(&[
        "piper",
        "check",
        "--replay",
        d.join("can.log").to_str().unwrap(),
        "--json",
    ]);
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let report: serde_json::Value = serde_json::from_slice(&o.stdout).unwrap();
    assert_eq!(report["firmware"], "S-V1.6-3");
}

#[test]
fn dry_run_logs_feedback_but_sends_nothing() {
    let _serial = serial();
    let d = scratch("dry");
    let log = d.join("can.log");
    let o = torl(&[
        "run",
        "--backend",
        "piper",
        "--piper-emulator",
        "--dry-run",
        "--task",
        "cup",
        "--episodes",
        "1",
        "--max-episode-s",
        "0.5",
        "--out",
        d.join("run").to_str().unwrap(),
        "--can-log",
        log.to_str().unwrap(),
    ]);
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let text = std::fs::read_to_string(&log).unwrap();
    let (unsent, wire): (Vec<&str>, Vec<&str>) =
        text.lines().partition(|l| l.contains("-dry-run "));
    let wire_ids = ids_in(&wire.join("\n"));
    assert!(wire_ids.iter().any(|i| i == "2A5"), "feedback was logged");
    for id in ["155", "159", "471", "151", "150", "4AF"] {
        assert!(!wire_ids.iter().any(|i| i == id), "a dry run sent {id}");
    }
    let unsent_ids = ids_in(&unsent.join("\n"));
    for id in ["151", "155", "156", "157", "159"] {
        assert!(
            unsent_ids.iter().any(|i| i == id),
            "the log does not show the unsent {id}"
        );
    }
}

#[test]
fn bad_links_and_logs_fail_clearly() {
    let _serial = serial();
    let o = torl(&["piper", "check", "--can", "nosuch0"]);
    assert!(!o.status.success());
    assert!(String::from_utf8_lossy(&o.stderr).contains("unknown CAN interface `nosuch0`"));

    let d = scratch("bad");
    let bad = d.join("bad.log");
    std::fs::write(
        &bad,
        "(1.000000) can0 2A1#0000000000000000\n(1.1) can0 2A1#00GG\n",
    )
    .unwrap();
    let o = torl(&["piper", "check", "--replay", bad.to_str().unwrap()]);
    assert!(!o.status.success());
    let err = String::from_utf8_lossy(&o.stderr);
    assert!(
        err.contains("bad.log, line 2") && err.contains("not hex"),
        "{err}"
    );

    let out = d.join("never");
    let o = torl(&[
        "run",
        "--backend",
        "piper",
        "--piper-emulator",
        "--episodes",
        "1",
        "--out",
        out.to_str().unwrap(),
        "--can-log",
        "/nonexistent-dir/can.log",
    ]);
    assert!(!o.status.success());
    assert!(String::from_utf8_lossy(&o.stderr).contains("cannot write the CAN log"));
    assert!(
        !out.exists(),
        "a run directory was created for a refused run"
    );

    let settings = d.join("bad.toml");
    std::fs::write(&settings, "watchdog_stop_s = 0.01\n").unwrap();
    let o = torl(&[
        "run",
        "--backend",
        "piper",
        "--piper-emulator",
        "--episodes",
        "1",
        "--piper-config",
        settings.to_str().unwrap(),
        "--out",
        out.to_str().unwrap(),
    ]);
    assert!(!o.status.success());
    let err = String::from_utf8_lossy(&o.stderr);
    assert!(
        err.contains("bad.toml") && err.contains("watchdog_stop_s"),
        "{err}"
    );
    assert!(!out.exists());

    let o = torl(&["run", "--piper-emulator", "--episodes", "1"]);
    assert!(!o.status.success());
    assert!(String::from_utf8_lossy(&o.stderr).contains("--piper-emulator needs --backend piper"));
}

#[test]
fn ctrl_c_quick_stops_the_arm_and_exits_non_zero() {
    let _serial = serial();
    let d = scratch("sigint");
    let log = d.join("can.log");
    let child = Command::new(env!("CARGO_BIN_EXE_torl"))
        .args([
            "run",
            "--backend",
            "piper",
            "--piper-emulator",
            "--task",
            "cup",
            "--episodes",
            "1",
            "--out",
            d.join("run").to_str().unwrap(),
            "--can-log",
            log.to_str().unwrap(),
        ])
        .stderr(std::process::Stdio::piped())
        .stdout(std::process::Stdio::null())
        .spawn()
        .unwrap();
    // Mid-motion: wait until joint targets stream (the arm is moving), then a little more.
    let deadline = std::time::Instant::now() + std::time::Duration::from_secs(30);
    while !std::fs::read_to_string(&log).is_ok_and(|t| t.contains(" 155#")) {
        assert!(
            std::time::Instant::now() < deadline,
            "the arm never started moving"
        );
        std::thread::sleep(std::time::Duration::from_millis(50));
    }
    std::thread::sleep(std::time::Duration::from_millis(500));
    let kill = Command::new("kill")
        .args(["-INT", &child.id().to_string()])
        .status()
        .unwrap();
    assert!(kill.success());
    let out = child.wait_with_output().unwrap();
    assert!(!out.status.success());
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(
        err.contains("interrupted") && err.contains("quick-stopped"),
        "{err}"
    );
    let text = std::fs::read_to_string(&log).unwrap();
    assert!(
        text.lines().any(|l| l.ends_with("150#0100000000000000")),
        "no quick stop frame in the log"
    );
}
