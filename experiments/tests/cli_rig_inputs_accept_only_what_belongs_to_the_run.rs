//! The rig's inputs from the command line: a malformed tactile peer, a short key file and a
//! leader arm on the follower's interface are refused before anything is opened; a run on the
//! emulator with a key reports who it heard and that no other master was on the bus; a short soak
//! writes its samples and plot.

#![allow(clippy::unwrap_used)]

mod common;
use common::ok;
use std::path::{Path, PathBuf};
use std::process::{Command, Output};

fn torl(args: &[&str]) -> Output {
    Command::new(env!("CARGO_BIN_EXE_torl"))
        .args(args)
        .output()
        .unwrap()
}

fn refused(o: &Output, needle: &str, out: &Path) {
    assert!(
        !o.status.success(),
        "ran: {}",
        String::from_utf8_lossy(&o.stdout)
    );
    let e = String::from_utf8_lossy(&o.stderr);
    assert!(e.contains(needle), "{e}");
    assert!(!out.exists(), "a refused command created {}", out.display());
}

fn root(name: &str) -> PathBuf {
    common::scratch_with_tiny(name, "")
}

#[test]
fn a_bad_peer_key_or_shared_interface_is_refused_before_anything_opens() {
    let d = root("cli-rig-inputs-bad");
    let out = d.join("run");
    let o = out.to_str().unwrap();
    let base = [
        "run",
        "--backend",
        "piper",
        "--can",
        "vcan7",
        "--task",
        "latch",
    ];
    let with = |extra: &[&str]| {
        let mut a: Vec<&str> = base.to_vec();
        a.extend_from_slice(extra);
        a.extend_from_slice(&["--out", o]);
        torl(&a)
    };
    refused(
        &with(&["--tactile-udp", "--tactile-peer", "bridge.local:9871"]),
        "`bridge.local:9871`",
        &out,
    );
    let short = d.join("short.key");
    std::fs::write(&short, "a1b2c3d4").unwrap();
    refused(
        &with(&["--tactile-udp", "--tactile-key", short.to_str().unwrap()]),
        "short.key: the key is 4 bytes",
        &out,
    );
    refused(
        &with(&["--tactile-key", short.to_str().unwrap()]),
        "short.key",
        &out,
    );
    refused(
        &with(&["--leader-can", "vcan7"]),
        "follower's interface",
        &out,
    );
}

#[test]
fn an_emulator_run_with_a_key_reports_its_sender_and_no_other_master() {
    let d = root("cli-rig-inputs-run");
    let key = d.join("pads.key");
    std::fs::write(&key, "5e3c0ffee0ddba11fa11c0de0123456789abcdef\n").unwrap();
    let settings = d.join("piper.toml");
    // Tolerant limits: this test shares two cores with the others.
    std::fs::write(
        &settings,
        "feedback_timeout_s = 0.25\nwatchdog_stop_s = 1.5\n",
    )
    .unwrap();
    let out = d.join("run");
    ok(&torl(&[
        "run",
        "--backend",
        "piper",
        "--piper-emulator",
        "--task",
        "latch",
        "--episodes",
        "1",
        "--max-episode-s",
        "1.0",
        "--tactile-key",
        key.to_str().unwrap(),
        "--piper-config",
        settings.to_str().unwrap(),
        "--out",
        out.to_str().unwrap(),
    ]));
    let r: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(out.join("results.json")).unwrap()).unwrap();
    let t = &r["tactile"];
    assert!(t["peer"].as_str().unwrap().starts_with("127.0.0.1:"), "{t}");
    let c = &t["counters"];
    assert!(c["accepted"].as_u64().unwrap() > 20, "{c}");
    for refused in [
        "unauthenticated",
        "foreign",
        "replayed",
        "reordered",
        "malformed",
    ] {
        assert_eq!(c[refused], 0, "{refused}: {c}");
    }
    assert_eq!(r["bus_masters"]["foreign_command_frames"], 0, "{r}");
    let config = std::fs::read_to_string(out.join("config.json")).unwrap();
    assert!(
        !config.contains("shared secret"),
        "the key leaked into config.json"
    );
}

#[test]
fn a_short_soak_writes_a_sample_per_interval_and_its_plot() {
    let d = root("cli-rig-soak");
    let out = d.join("soak");
    ok(&torl(&[
        "piper",
        "soak",
        "--minutes",
        "0.1",
        "--sample-s",
        "2",
        "--warmup-min",
        "0",
        "--out",
        out.to_str().unwrap(),
    ]));
    let csv = std::fs::read_to_string(out.join("soak.csv")).unwrap();
    let mut lines = csv.lines();
    let header: Vec<&str> = lines.next().unwrap().split(',').collect();
    for col in [
        "minute",
        "rss_mib",
        "lateness_p99_ms",
        "tactile_age_max_ms",
        "learner_updates_per_s",
    ] {
        assert!(header.contains(&col), "{header:?}");
    }
    let rows: Vec<Vec<f64>> = lines
        .map(|l| l.split(',').map(|v| v.parse().unwrap()).collect())
        .collect();
    assert!(rows.len() >= 2, "{csv}");
    let rss = header.iter().position(|c| *c == "rss_mib").unwrap();
    assert!(rows.iter().all(|r| r[rss] > 1.0), "{csv}");
    let img = torl_experiments::plot::Image::read(&out.join("soak.png")).unwrap();
    assert_eq!((img.width, img.height), (4 * 640, 420));
    let r: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(out.join("results.json")).unwrap()).unwrap();
    assert!(
        r["tactile"]["counters"]["accepted"].as_u64().unwrap() > 100,
        "{r}"
    );
}
