//! `torl run --rrd` writes a rerun recording that the official rerun CLI of the SDK's version loads, with
//! the contract's entity paths holding one row per control step; an unwritable path fails before any
//! episode runs. The CLI comes from `.ci/setup-rerun-cli` (found through `RERUN_CLI`, else `rerun` on PATH).

use std::collections::BTreeMap;
use std::path::PathBuf;
use std::process::Command;

fn torl() -> Command {
    Command::new(env!("CARGO_BIN_EXE_torl"))
}

fn rerun_cli() -> PathBuf {
    std::env::var_os("RERUN_CLI")
        .map(PathBuf::from)
        .unwrap_or_else(|| PathBuf::from("rerun"))
}

fn temp(name: &str) -> PathBuf {
    std::env::temp_dir().join(format!("torl-rrd-{name}-{}", std::process::id()))
}

/// Rows per entity path, summed over the chunks that `rerun rrd print` lists.
fn rows_per_entity(rrd: &PathBuf) -> BTreeMap<String, u64> {
    let out = Command::new(rerun_cli()).args(["rrd", "print"]).arg(rrd).output().unwrap_or_else(|e| {
        panic!("cannot run the rerun CLI {:?} ({e}); run `bash .ci/setup-rerun-cli` and set RERUN_CLI", rerun_cli())
    });
    assert!(
        out.status.success(),
        "rerun rrd print failed: {}",
        String::from_utf8_lossy(&out.stderr)
    );
    parse_rows(&String::from_utf8_lossy(&out.stdout))
}

fn parse_rows(text: &str) -> BTreeMap<String, u64> {
    let mut rows = BTreeMap::new();
    for line in text.lines() {
        let (Some(path), Some(n)) = (entity_of(line), rows_of(line)) else {
            continue;
        };
        *rows.entry(path).or_insert(0) += n;
    }
    rows
}

fn entity_of(line: &str) -> Option<String> {
    line.split_whitespace()
        .find(|w| w.starts_with('/'))
        .map(|w| w.trim_end_matches(',').to_string())
}

fn rows_of(line: &str) -> Option<u64> {
    let words: Vec<&str> = line.split_whitespace().collect();
    words
        .windows(2)
        .find(|w| w[1].starts_with("row"))
        .and_then(|w| w[0].parse().ok())
}

#[test]
fn recording_loads_and_holds_every_stream() {
    let rrd = temp("episode").with_extension("rrd");
    let trace = temp("episode").with_extension("jsonl");
    let out = temp("episode-run");
    let _ = std::fs::remove_dir_all(&out);
    let r = torl()
        .args(["run", "--task", "latch", "--episodes", "1", "--out"])
        .arg(&out)
        .arg("--rrd")
        .arg(&rrd)
        .arg("--trace")
        .arg(&trace)
        .output()
        .unwrap();
    assert!(r.status.success(), "{}", String::from_utf8_lossy(&r.stderr));
    let steps = std::fs::read_to_string(&trace).unwrap().lines().count() as u64;
    let verify = Command::new(rerun_cli())
        .args(["rrd", "verify"])
        .arg(&rrd)
        .output()
        .unwrap();
    assert!(
        verify.status.success(),
        "rerun rrd verify: {}",
        String::from_utf8_lossy(&verify.stderr)
    );
    let rows = rows_per_entity(&rrd);
    for path in [
        "/world/arm/link6",
        "/world/arm/finger_left",
        "/world/cup",
        "/world/egg",
        "/world/latch/arm",
        "/tactile/left/taxels",
        "/tactile/right/taxels",
        "/tactile/left/forces",
        "/tactile/left/wrench/fz",
        "/tactile/right/wrench/tz",
        "/stage/true",
        "/control/source",
    ] {
        assert_eq!(
            rows.get(path).copied(),
            Some(steps),
            "{path}: rows {:?} for {steps} steps",
            rows.get(path)
        );
    }
    assert_eq!(rows.get("/episode/outcome").copied(), Some(1));
    assert!(
        rows.keys().any(|k| k.starts_with("/world/table/shape")),
        "static scene geometry missing"
    );
}

#[test]
fn unwritable_recording_path_fails_before_the_episode() {
    let out = temp("unwritable-run");
    let r = torl()
        .args([
            "run",
            "--task",
            "cup",
            "--episodes",
            "1",
            "--rrd",
            "/nonexistent-dir/x.rrd",
            "--out",
        ])
        .arg(&out)
        .output()
        .unwrap();
    assert_eq!(r.status.code(), Some(1));
    let err = String::from_utf8_lossy(&r.stderr);
    assert!(err.contains("/nonexistent-dir/x.rrd"), "{err}");
    assert!(
        !String::from_utf8_lossy(&r.stdout).contains("episode "),
        "an episode ran"
    );
    assert!(!out.exists(), "a run directory was created");
}

#[test]
fn adapt_recording_shows_routes_and_critic_values() {
    let rrd = temp("adapt").with_extension("rrd");
    let out = temp("adapt-run");
    let config = temp("adapt").with_extension("toml");
    let _ = std::fs::remove_dir_all(&out);
    // A tiny learner that is warmed up after the first few episodes.
    std::fs::write(
        &config,
        "warmup_chunks = 10\nwarmup_updates = 5\nbatch_size = 8\ncurve_every_min = 0.2\n\
         [refiner]\nhidden = 16\nactor_layers = 1\ncritic_layers = 1\n",
    )
    .unwrap();
    let r = torl()
        .args(["adapt", "--budget-min", "0.3", "--eval-trials", "1"])
        .args(["--curve-eval-trials", "0", "--config"])
        .arg(&config)
        .arg("--out")
        .arg(&out)
        .arg("--rrd")
        .arg(&rrd)
        .env("RAYON_NUM_THREADS", "1")
        .output()
        .unwrap();
    assert!(r.status.success(), "{}", String::from_utf8_lossy(&r.stderr));
    let rows = rows_per_entity(&rrd);
    let route = rows.get("/critic/route").copied().unwrap_or(0);
    let q_task = rows.get("/critic/q_task").copied().unwrap_or(0);
    let q_ic = rows.get("/critic/q_ic").copied().unwrap_or(0);
    assert!(route > 0, "no route rows: {rows:?}");
    assert!(
        q_task > 0 && q_task < route,
        "critic values only on routed chunks: {q_task} of {route}"
    );
    assert_eq!(q_ic, q_task, "the full variant shows both critics");
    assert!(rows.get("/control/source").copied().unwrap_or(0) > route);
    let _ = std::fs::remove_dir_all(&out);
}

#[test]
fn full_task_recording_names_the_window_of_every_chunk() {
    let rrd = temp("evaluate").with_extension("rrd");
    let out = temp("evaluate-run");
    let _ = std::fs::remove_dir_all(&out);
    let r = torl()
        .args(["evaluate", "--task", "full", "--trials", "1", "--out"])
        .arg(&out)
        .arg("--rrd")
        .arg(&rrd)
        .output()
        .unwrap();
    assert!(r.status.success(), "{}", String::from_utf8_lossy(&r.stderr));
    let rows = rows_per_entity(&rrd);
    let route = rows.get("/critic/route").copied().unwrap_or(0);
    assert!(route > 0, "no route rows: {rows:?}");
    assert_eq!(rows.get("/critic/window").copied(), Some(route));
    let _ = std::fs::remove_dir_all(&out);
}
