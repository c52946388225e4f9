//! `torl run` end to end: the run directory holds config.json and results.json with the promised keys,
//! the trace has one line per control step with the promised fields, and bad input fails cleanly.

use std::path::PathBuf;
use std::process::Command;

fn torl() -> Command {
    Command::new(env!("CARGO_BIN_EXE_torl"))
}

fn temp_dir(name: &str) -> PathBuf {
    let d = std::env::temp_dir().join(format!("torl-cli-{name}-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&d);
    d
}

#[test]
fn run_writes_config_results_and_trace() {
    let out = temp_dir("run");
    let trace = out.with_extension("jsonl");
    let status = torl()
        .args([
            "run",
            "--task",
            "latch",
            "--episodes",
            "1",
            "--seed",
            "3",
            "--out",
        ])
        .arg(&out)
        .arg("--trace")
        .arg(&trace)
        .output()
        .unwrap();
    assert!(
        status.status.success(),
        "{}",
        String::from_utf8_lossy(&status.stderr)
    );
    let stdout = String::from_utf8_lossy(&status.stdout);
    assert!(stdout.contains("episode   1/1"), "{stdout}");
    let config: serde_json::Value =
        serde_json::from_slice(&std::fs::read(out.join("config.json")).unwrap()).unwrap();
    assert_eq!(config["seed"], 3);
    assert!(config["scene"]["latch"]["lock_angle_rad"].is_number());
    let results: serde_json::Value =
        serde_json::from_slice(&std::fs::read(out.join("results.json")).unwrap()).unwrap();
    for key in [
        "task",
        "policy",
        "episodes",
        "successes",
        "outcomes",
        "mean_episode_time_s",
    ] {
        assert!(!results[key].is_null(), "results.json lacks {key}");
    }
    assert_eq!(results["task"], "latch");
    assert_eq!(results["episodes"], 1);
    let total: u64 = results["outcomes"]
        .as_object()
        .unwrap()
        .values()
        .map(|v| v.as_u64().unwrap())
        .sum();
    assert_eq!(total, 1, "outcome counts must add up to the episodes");
    let lines: Vec<serde_json::Value> = std::fs::read_to_string(&trace)
        .unwrap()
        .lines()
        .map(|l| serde_json::from_str(l).unwrap())
        .collect();
    assert!(lines.len() > 20);
    let first = &lines[0];
    for key in [
        "t_s",
        "episode",
        "stage",
        "q_rad",
        "gripper_m",
        "ee_pose",
        "cup",
        "egg",
        "latch_angle_rad",
    ] {
        assert!(!first[key].is_null(), "trace line lacks {key}");
    }
    assert_eq!(first["q_rad"].as_array().unwrap().len(), 6);
    assert_eq!(first["wrench"].as_array().unwrap().len(), 12);
    assert!(
        first["taxels_n"].is_null(),
        "taxels only with --trace-taxels"
    );
    assert!(
        lines
            .windows(2)
            .all(|w| w[1]["t_s"].as_f64() > w[0]["t_s"].as_f64()),
        "time must increase"
    );
    // A finished run directory is never overwritten.
    let again = torl()
        .args(["run", "--task", "latch", "--episodes", "1", "--out"])
        .arg(&out)
        .output()
        .unwrap();
    assert!(!again.status.success());
    assert!(String::from_utf8_lossy(&again.stderr).contains("already holds a finished run"));
}

#[test]
fn trace_taxels_adds_both_pads_taxel_forces() {
    let out = temp_dir("taxels");
    let trace = out.with_extension("jsonl");
    let r = torl()
        .args(["run", "--task", "egg", "--episodes", "1", "--out"])
        .arg(&out)
        .arg("--trace")
        .arg(&trace)
        .arg("--trace-taxels")
        .output()
        .unwrap();
    assert!(r.status.success(), "{}", String::from_utf8_lossy(&r.stderr));
    let text = std::fs::read_to_string(&trace).unwrap();
    let line: serde_json::Value = serde_json::from_str(text.lines().next().unwrap()).unwrap();
    let taxels = line["taxels_n"].as_array().unwrap();
    assert_eq!(taxels.len(), 2 * 48);
    assert_eq!(taxels[0].as_array().unwrap().len(), 3);
}

#[test]
fn missing_scene_file_is_a_clear_error() {
    let out = temp_dir("missing");
    let r = torl()
        .args(["run", "--scene", "/nonexistent/scene.toml", "--out"])
        .arg(&out)
        .output()
        .unwrap();
    assert_eq!(r.status.code(), Some(1));
    let err = String::from_utf8_lossy(&r.stderr);
    assert!(
        err.contains("/nonexistent/scene.toml") && err.starts_with("error:"),
        "{err}"
    );
    assert!(!out.exists(), "nothing is created for a failed start");
}

#[test]
fn unknown_shift_and_perturbation_are_refused() {
    let r = torl()
        .args(["run", "--shift", "no_such_shift"])
        .output()
        .unwrap();
    assert_eq!(r.status.code(), Some(1));
    assert!(
        String::from_utf8_lossy(&r.stderr).contains("low_friction"),
        "lists the available presets"
    );
    let r = torl()
        .args(["run", "--perturb", "wobble"])
        .output()
        .unwrap();
    // A bad value of an option is a usage error: clap's exit code, with the accepted values.
    assert_eq!(r.status.code(), Some(2));
    let e = String::from_utf8_lossy(&r.stderr);
    assert!(e.contains("wobble") && e.contains("over-squeeze"), "{e}");
}

#[test]
fn bench_sim_json_has_the_figures() {
    let r = torl()
        .args(["bench", "sim", "--episodes", "1", "--json"])
        .output()
        .unwrap();
    assert!(r.status.success(), "{}", String::from_utf8_lossy(&r.stderr));
    let v: serde_json::Value = serde_json::from_slice(&r.stdout).unwrap();
    assert!(v["steps_per_s"].as_f64().unwrap() > 0.0);
    assert!(v["real_time_factor"].as_f64().unwrap() > 0.0);
}

#[test]
fn bench_checkpoint_appends_only_the_new_chunks() {
    let dir = temp_dir("bench-checkpoint");
    let r = torl()
        .args([
            "bench",
            "checkpoint",
            "--chunks",
            "40",
            "--new",
            "10",
            "--json",
        ])
        .arg("--dir")
        .arg(&dir)
        .output()
        .unwrap();
    assert!(r.status.success(), "{}", String::from_utf8_lossy(&r.stderr));
    let v: serde_json::Value = serde_json::from_slice(&r.stdout).unwrap();
    let (whole, appended) = (
        v["replay_bytes"].as_f64().unwrap(),
        v["append_bytes"].as_f64().unwrap(),
    );
    // A quarter of the chunks, so about a quarter of the bytes (the lines differ a little).
    assert!(
        appended > 0.2 * whole && appended < 0.3 * whole,
        "{appended} of {whole} bytes"
    );
    let bad = torl()
        .args(["bench", "checkpoint", "--chunks", "4", "--new", "5"])
        .output()
        .unwrap();
    assert!(!bad.status.success());
    assert!(String::from_utf8_lossy(&bad.stderr).contains("--new"));
}

#[test]
fn reference_policy_runs_in_sim_and_is_refused_as_expert_on_the_rig() {
    let out = temp_dir("reference");
    let o = torl()
        .args([
            "run",
            "--task",
            "latch",
            "--policy",
            "reference",
            "--episodes",
            "1",
            "--out",
        ])
        .arg(&out)
        .output()
        .unwrap();
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let results: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(out.join("results.json")).unwrap()).unwrap();
    assert_eq!(results["policy"], "reference");
    assert_eq!(results["episodes"], 1);
    let config: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(out.join("config.json")).unwrap()).unwrap();
    assert_eq!(config["policy"], "reference");

    let o = torl()
        .args([
            "run",
            "--backend",
            "piper",
            "--piper-emulator",
            "--policy",
            "expert",
        ])
        .output()
        .unwrap();
    assert!(!o.status.success());
    assert!(String::from_utf8_lossy(&o.stderr).contains("true state"));
}
