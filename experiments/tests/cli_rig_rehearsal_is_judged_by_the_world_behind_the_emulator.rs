//! `torl run --backend piper --piper-emulator --emulator-world SCENE`: the rapier world follows
//! the emulated arm in real time, its pads' samples reach the driver over the rig's UDP tactile
//! input, and its task monitor judges each episode (marked as a stand-in for the operator) — a
//! success for the scripted reference on the nominal world, a failure where the world's holder is
//! not where the plan believes it is. Bad world options are refused before the arm is touched.

#![allow(clippy::unwrap_used, clippy::expect_used)]

use std::path::{Path, PathBuf};
use std::process::{Command, Output};

/// The emulated arm and its world run in real time; one rehearsal at a time.
static SERIAL: std::sync::Mutex<()> = std::sync::Mutex::new(());

fn serial() -> std::sync::MutexGuard<'static, ()> {
    SERIAL
        .lock()
        .unwrap_or_else(std::sync::PoisonError::into_inner)
}

fn scratch(name: &str) -> PathBuf {
    let d = std::env::temp_dir().join(format!("torl-rehearsal-{}-{name}", std::process::id()));
    let _ = std::fs::remove_dir_all(&d);
    std::fs::create_dir_all(&d).unwrap();
    d
}

fn scene() -> String {
    Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("../scenes/latch_box.toml")
        .display()
        .to_string()
}

/// A rehearsal of one `task` episode in `d`, with `extra` flags.
fn rehearse(d: &Path, task: &str, extra: &[&str]) -> Output {
    // Tolerant feedback and watchdog limits: this test shares two cores with the others.
    let settings = d.join("piper.toml");
    std::fs::write(
        &settings,
        "feedback_timeout_s = 0.25\nwatchdog_stop_s = 1.5\n",
    )
    .unwrap();
    Command::new(env!("CARGO_BIN_EXE_torl"))
        .args(["run", "--backend", "piper", "--piper-emulator"])
        .args([
            "--emulator-world",
            &scene(),
            "--task",
            task,
            "--episodes",
            "1",
        ])
        .arg("--piper-config")
        .arg(&settings)
        .arg("--out")
        .arg(d.join("run"))
        .arg("--trace")
        .arg(d.join("trace.jsonl"))
        .args(extra)
        .output()
        .expect("cannot start torl")
}

fn results(d: &Path) -> serde_json::Value {
    serde_json::from_str(&std::fs::read_to_string(d.join("run/results.json")).unwrap()).unwrap()
}

fn stages(d: &Path) -> Vec<String> {
    let mut seen: Vec<String> = Vec::new();
    for l in std::fs::read_to_string(d.join("trace.jsonl"))
        .unwrap()
        .lines()
    {
        let v: serde_json::Value = serde_json::from_str(l).unwrap();
        let s = v["stage"].as_str().unwrap().to_owned();
        if seen.last() != Some(&s) {
            seen.push(s);
        }
    }
    seen
}

#[test]
fn the_scripted_latch_on_the_nominal_world_is_judged_a_success_by_the_task_monitor() {
    let _serial = serial();
    let d = scratch("latch");
    let o = rehearse(&d, "latch", &[]);
    let stderr = String::from_utf8_lossy(&o.stderr);
    assert!(o.status.success(), "{stderr}");
    let r = results(&d);
    assert_eq!(r["per_episode"][0]["task_monitor"], "success", "{r:#}");
    assert_eq!(r["task_monitor"]["successes"], 1);
    assert!(
        r["task_monitor"]["judged_by"]
            .as_str()
            .unwrap()
            .contains("stand-in for the operator"),
        "{r:#}"
    );
    // The pads' samples came over UDP from the world, one to each step.
    let steps = r["per_episode"][0]["steps"].as_u64().unwrap();
    assert_eq!(r["steps_with_tactile"].as_u64().unwrap(), steps);
    assert_eq!(r["tactile_age"]["samples"].as_u64().unwrap(), steps);
    assert!(r["world"]["packets_sent"].as_u64().unwrap() > steps);
    assert_eq!(r["world"]["packets_dropped"], 0);
    assert!(r["control_timing"]["ticks"].as_u64().unwrap() >= steps);
    // The trace carries the world's ground-truth stages, in the task's order.
    let seen = stages(&d);
    let at = |s: &str| seen.iter().position(|x| x == s);
    let (flip, lock) = (at("latch/flip"), at("latch/lock"));
    assert!(
        flip.is_some() && lock.is_some() && flip < lock,
        "stages seen: {seen:?}"
    );
}

#[test]
fn a_cup_holder_moved_from_where_the_plan_believes_it_is_judged_a_failure() {
    let _serial = serial();
    let d = scratch("holder");
    let o = rehearse(&d, "cup", &["--emulator-shift", "holder_offset"]);
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let r = results(&d);
    let verdict = r["per_episode"][0]["task_monitor"].as_str().unwrap();
    assert_ne!(verdict, "success", "{r:#}");
    assert!(verdict.starts_with("cup_"), "a cup outcome: {verdict}");
    assert_eq!(r["task_monitor"]["successes"], 0);
}

#[test]
fn bad_world_options_are_refused_before_the_arm_is_touched() {
    let d = scratch("bad");
    let run = |args: &[&str]| {
        Command::new(env!("CARGO_BIN_EXE_torl"))
            .args(["run", "--backend", "piper", "--task", "latch"])
            .args(args)
            .arg("--out")
            .arg(d.join("run"))
            .output()
            .unwrap()
    };
    let refused = |o: &Output, want: &str| {
        let e = String::from_utf8_lossy(&o.stderr).into_owned();
        assert!(!o.status.success(), "{e}");
        assert!(e.contains(want), "wanted {want:?} in: {e}");
        assert!(!d.join("run").exists(), "nothing was written");
    };
    let scene = scene();
    // A world needs the emulated arm: a real arm is in a real world.
    refused(&run(&["--emulator-world", &scene]), "--piper-emulator");
    let missing = d.join("nowhere.toml").display().to_string();
    refused(
        &run(&["--piper-emulator", "--emulator-world", &missing]),
        "nowhere.toml",
    );
    refused(
        &run(&[
            "--piper-emulator",
            "--emulator-world",
            &scene,
            "--emulator-shift",
            "no_such_shift",
        ]),
        "no_such_shift",
    );
    refused(
        &run(&[
            "--piper-emulator",
            "--emulator-world",
            &scene,
            "--emulator-packet-loss",
            "1.5",
        ]),
        "--emulator-packet-loss",
    );
}
