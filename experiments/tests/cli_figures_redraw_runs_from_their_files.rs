//! `torl figures` on real runs: a short adaptation run's curve has its zero-minute point (the
//! reference alone) and its final evaluation inside the axes, redrawn from the run's files; a
//! cup trace gives the insertion-wrench figure; bad paths fail naming the path.

#![allow(clippy::unwrap_used)]

mod common;
use common::ok;
use std::path::Path;
use std::process::Command;
use torl_experiments::adapt::AdaptResults;
use torl_experiments::plot::{Image, PALETTE};

/// A small learner; the curve keeps its default 5-minute spacing, so a 1-minute run has no
/// curve point but the one at zero.
const TINY: &str = "warmup_chunks = 20\nwarmup_updates = 30\ncheckpoint_every = 20\nsnapshot_every = 10\n\
batch_size = 16\n[refiner]\nhidden = 32\nactor_layers = 2\ncritic_layers = 2\n";

fn torl() -> Command {
    let mut c = Command::new(env!("CARGO_BIN_EXE_torl"));
    c.env("RAYON_NUM_THREADS", "1");
    c
}

#[test]
fn a_short_adaptation_run_draws_its_zero_minute_point_and_final_evaluation() {
    let root = common::scratch_with_tiny("cli-figures-adapt", TINY);
    let run = root.join("run");
    ok(&torl()
        .args(["adapt", "--budget-min", "1", "--eval-trials", "2"])
        .args(["--curve-eval-trials", "2", "--seed", "3", "--jobs", "1"])
        .arg("--config")
        .arg(root.join("tiny.toml"))
        .arg("--out")
        .arg(&run)
        .output()
        .unwrap());
    let r: AdaptResults =
        serde_json::from_str(&std::fs::read_to_string(run.join("results.json")).unwrap()).unwrap();
    let zero = &r.curve[0];
    assert_eq!((zero.online_min, zero.window_episodes), (0.0, 0));
    assert_eq!(zero.eval_trials, 2);
    // Redrawn from the files alone.
    for f in ["curve.png", "curve.svg"] {
        std::fs::remove_file(run.join(f)).unwrap();
    }
    let printed = ok(&torl().arg("figures").arg(&run).output().unwrap());
    assert!(printed.contains("curve.png"), "{printed}");
    let drawn = torl_experiments::figures::regenerate(&run).unwrap();
    let curve = drawn.iter().find(|d| d.png.ends_with("curve.png")).unwrap();
    let img = Image::read(&curve.png).unwrap();
    assert_eq!((img.width, img.height), curve.size_px);
    let s0 = zero.eval_successes.unwrap() as f64 / 2.0;
    for (at, what) in [
        ((0.0, s0), "zero-minute"),
        ((r.online_min, r.final_success), "final"),
    ] {
        let px = curve.pixel_of(0, at);
        let area = &curve.plot_areas[0];
        assert!(
            area.x.contains(&px.0) && area.y.contains(&px.1),
            "{what} point off the axes"
        );
        assert!(img.near(px, 4, PALETTE[0]), "no {what} point at {at:?}");
    }
    // The time axis runs from zero and covers the run, not a 0–1 default.
    let (x0, x1) = curve.ranges[0].0;
    assert!(x0 == 0.0 && x1 >= r.online_min, "{x0}..{x1}");
    // The tiny learner warmed up, so its critics have values: the IC figure shows the clean
    // chunks' Q_task bar (palette colour 0) inside its axes.
    let ic = drawn
        .iter()
        .find(|d| d.png.ends_with("ic_diagnostics.png"))
        .expect("no IC diagnostics figure");
    let img = Image::read(&ic.png).unwrap();
    assert!(r.diagnostics.clean.q_task_logged.is_some());
    assert!(
        img.count(&ic.plot_areas[0], PALETTE[0]) > 50,
        "no Q_task bar"
    );
}

#[test]
fn a_cup_trace_draws_the_fingertip_forces_through_the_insertion() {
    let root = common::scratch_with_tiny("cli-figures-trace", "");
    let trace = root.join("cup.jsonl");
    ok(&torl()
        .args([
            "run",
            "--task",
            "cup",
            "--episodes",
            "1",
            "--seed",
            "2",
            "--jobs",
            "1",
        ])
        .arg("--out")
        .arg(root.join("run"))
        .arg("--trace")
        .arg(&trace)
        .output()
        .unwrap());
    ok(&torl().arg("figures").arg(&trace).output().unwrap());
    let png = root.join("cup.jsonl.cup_insertion.png");
    let img = Image::read(&png).unwrap();
    assert_eq!((img.width, img.height), (1280, 420));
    let drawn = torl_experiments::figures::regenerate(&trace).unwrap();
    for panel in 0..2 {
        let area = &drawn[0].plot_areas[panel];
        for (axis, c) in ["fx", "fy", "fz"].iter().zip(&PALETTE[..3]) {
            assert!(img.count(area, *c) > 30, "panel {panel}: no {axis} line");
        }
    }
}

#[test]
fn paths_without_figures_fail_naming_the_path() {
    let root = common::scratch_with_tiny("cli-figures-bad", "");
    let missing = root.join("nowhere");
    let o = torl().arg("figures").arg(&missing).output().unwrap();
    assert!(!o.status.success());
    let e = String::from_utf8_lossy(&o.stderr);
    assert!(e.contains(&missing.display().to_string()), "{e}");
    let junk = root.join("junk.jsonl");
    std::fs::write(&junk, "not json\n").unwrap();
    let o = torl().arg("figures").arg(&junk).output().unwrap();
    assert!(!o.status.success());
    let e = String::from_utf8_lossy(&o.stderr);
    assert!(e.contains("junk.jsonl line 1"), "{e}");
    assert!(!Path::new(&format!("{}.cup_insertion.png", junk.display())).exists());
}
