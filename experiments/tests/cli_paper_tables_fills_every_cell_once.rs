//! `torl paper-tables` on a tiny grid (ref-only and full, one seed, one trial per cell, a learner
//! small enough for a test): every window is adapted once, every task is evaluated with that
//! variant's refiners of its windows, the tables and the cell status are written, the same command
//! again runs nothing, and a directory made with other settings is refused.

#![allow(clippy::unwrap_used)]

mod common;
use common::ok;
use serde_json::Value;
use std::path::{Path, PathBuf};
use std::process::Command;
use std::sync::OnceLock;

const TINY: &str = "budget_min = 0.3\nwarmup_chunks = 4\nwarmup_updates = 10\ncheckpoint_every = 20\n\
snapshot_every = 10\ncurve_every_min = 5\ncurve_eval_trials = 0\nbatch_size = 8\n\
[refiner]\nhidden = 32\nactor_layers = 2\ncritic_layers = 2\n";

fn root() -> &'static Path {
    static ROOT: OnceLock<PathBuf> = OnceLock::new();
    ROOT.get_or_init(|| common::scratch_with_tiny("cli-paper-tables", TINY))
}

fn tables(trials: &str) -> Command {
    let mut c = Command::new(env!("CARGO_BIN_EXE_torl"));
    c.args([
        "paper-tables",
        "--variants",
        "ref-only,full",
        "--seeds",
        "1",
    ])
    .args(["--trials", trials, "--jobs", "1", "--config"])
    .arg(root().join("tiny.toml"))
    .arg("--out")
    .arg(root().join("grid"))
    .env("RAYON_NUM_THREADS", "1");
    c
}

/// The grid, made once.
fn grid() -> &'static Path {
    static GRID: OnceLock<PathBuf> = OnceLock::new();
    GRID.get_or_init(|| {
        ok(&tables("1").output().unwrap());
        root().join("grid")
    })
}

fn json(path: &Path) -> Value {
    serde_json::from_str(&std::fs::read_to_string(path).unwrap()).unwrap()
}

#[test]
fn every_cell_is_filled_with_the_variants_own_refiners() {
    let g = grid();
    let status = std::fs::read_to_string(g.join("status.md")).unwrap();
    assert!(
        status.contains("adaptations done: 4 of 4; evaluations done: 8 of 8"),
        "{status}"
    );
    let t1 = std::fs::read_to_string(g.join("table1.md")).unwrap();
    assert!(
        t1.contains("`ref-only`") && t1.contains("`full`") && !t1.contains("not run"),
        "{t1}"
    );
    let refiners = |cell: &str| {
        let c = json(&g.join("eval").join(cell).join("config.json"));
        let mut w: Vec<String> = c["refiners"]
            .as_array()
            .unwrap()
            .iter()
            .map(|r| r["window"].as_str().unwrap().to_owned())
            .collect();
        w.sort();
        w
    };
    assert_eq!(
        refiners("full-s1/full"),
        ["cup", "egg-grasp", "egg-place", "latch"]
    );
    assert_eq!(refiners("full-s1/egg"), ["egg-grasp", "egg-place"]);
    assert!(refiners("ref-only-s1/full").is_empty());
    let t = json(&g.join("tables.json"));
    assert_eq!(t["rows"].as_array().unwrap().len(), 2);
    let png = std::fs::read(g.join("ft_success_vs_throughput.png")).unwrap();
    assert!(png.starts_with(b"\x89PNG"), "not a PNG");
}

#[test]
fn the_same_command_again_runs_nothing() {
    let g = grid();
    let stamp = |p: PathBuf| std::fs::metadata(p).unwrap().modified().unwrap();
    let cells = [
        g.join("adapt/latch-full-s1/results.json"),
        g.join("eval/full-s1/full/results.json"),
    ];
    let before: Vec<_> = cells.iter().cloned().map(stamp).collect();
    ok(&tables("1").output().unwrap());
    let after: Vec<_> = cells.iter().cloned().map(stamp).collect();
    assert_eq!(before, after);
}

#[test]
fn a_grid_made_with_other_settings_is_refused() {
    grid();
    let o = tables("2").output().unwrap();
    assert!(!o.status.success());
    let e = String::from_utf8_lossy(&o.stderr);
    assert!(e.contains("made with other settings"), "{e}");
}
