//! `torl dagger` end to end on a tiny model: round 0 trains on the demonstrations, round 1
//! collects with round 0's model and trains on both, each model is evaluated, the table has a
//! row per round; the same command again runs nothing; other settings in the same directory and
//! bad inputs are refused before anything is written.

#![allow(clippy::unwrap_used)]

mod common;
use common::{TINY_REFERENCE, collect_latch_demos, err, ok, scratch_with_tiny, torl};
use std::path::Path;

fn s(p: &Path) -> &str {
    p.to_str().unwrap()
}

/// `torl dagger` of one round, one seed, tiny sizes; a flag in `extra` replaces the default's.
fn dagger(demos: &Path, cfg: &Path, out: &Path, extra: &[&str]) -> std::process::Output {
    let defaults = [
        ("--task", "latch"),
        ("--dataset", s(demos)),
        ("--rounds", "1"),
        ("--seeds", "1"),
        ("--episodes", "2"),
        ("--epochs", "1"),
        ("--trials", "1"),
        ("--flow-noise-scale", "0"),
        ("--config", s(cfg)),
        ("--jobs", "1"),
        ("--out", s(out)),
    ];
    let mut a = vec!["dagger"];
    for (flag, value) in defaults {
        if !extra.contains(&flag) {
            a.extend([flag, value]);
        }
    }
    a.extend_from_slice(extra);
    torl(&a)
}

#[test]
fn dagger_trains_collects_and_evaluates_each_round_then_resumes_to_nothing() {
    let root = scratch_with_tiny("dagger-grid", TINY_REFERENCE);
    let (demos, cfg, out) = (
        root.join("demos"),
        root.join("tiny.toml"),
        root.join("grid"),
    );
    collect_latch_demos(&demos, 3, 5);
    let first = ok(&dagger(&demos, &cfg, &out, &[]));
    for f in [
        "s1/r0/train/results.json",
        "s1/r0/eval-n0/results.json",
        "s1/r1/data/summary.json",
        "s1/r1/train/results.json",
        "s1/r1/eval-n0/results.json",
    ] {
        assert!(out.join(f).is_file(), "{f} missing");
    }
    // Round 1 trained on the demonstrations and its own collection, driven by round 0's model.
    let train1: serde_json::Value = serde_json::from_str(
        &std::fs::read_to_string(out.join("s1/r1/train/config.json")).unwrap(),
    )
    .unwrap();
    let text = train1.to_string();
    assert!(
        text.contains(s(&demos)) && text.contains("r1/data"),
        "{text}"
    );
    let collect1 = std::fs::read_to_string(out.join("s1/r1/data/config.json")).unwrap();
    assert!(collect1.contains("r0/train/model"), "{collect1}");
    let md = std::fs::read_to_string(out.join("dagger.md")).unwrap();
    assert!(
        first.contains("| round | collected (of 2) | noise 0 |"),
        "{first}"
    );
    let rows: Vec<&str> = md.lines().filter(|l| l.starts_with("| ")).collect();
    assert_eq!(rows.len(), 3, "{md}");
    assert!(
        rows[1].starts_with("| 0 (the paper's recipe) | — | "),
        "{md}"
    );
    assert!(
        !rows[1].ends_with("| — |") && !rows[2].contains("—"),
        "{md}"
    );
    // The same command again runs nothing and reports the same table.
    let log = std::fs::read(out.join("s1.log")).unwrap();
    let again = ok(&dagger(&demos, &cfg, &out, &[]));
    assert_eq!(std::fs::read(out.join("s1.log")).unwrap(), log);
    assert_eq!(std::fs::read_to_string(out.join("dagger.md")).unwrap(), md);
    assert!(again.contains(rows[2]), "{again}");
    // Other settings in the same directory are refused.
    let e = err(&dagger(&demos, &cfg, &out, &["--eval-seed", "7"]));
    assert!(e.contains("other settings"), "{e}");
}

#[test]
fn dagger_refuses_bad_inputs_before_writing_anything() {
    let root = scratch_with_tiny("dagger-refuse", TINY_REFERENCE);
    let (demos, cfg, out) = (
        root.join("demos"),
        root.join("tiny.toml"),
        root.join("grid"),
    );
    collect_latch_demos(&demos, 1, 5);
    let e = err(&dagger(&demos, &cfg, &out, &["--rounds", "0"]));
    assert!(e.contains("--rounds"), "{e}");
    let e = err(&dagger(&root, &cfg, &out, &[]));
    assert!(e.contains(s(&root)), "{e}");
    let e = err(&dagger(&demos, &cfg, &out, &["--shift", "no_such_shift"]));
    assert!(e.contains("no_such_shift"), "{e}");
    let takeover = root.join("takeover.toml");
    std::fs::write(&takeover, "learner_chunks = [3, 1]\n").unwrap();
    let e = err(&dagger(&demos, &cfg, &out, &["--takeover", s(&takeover)]));
    assert!(
        e.contains("takeover.toml") && e.contains("learner_chunks"),
        "{e}"
    );
    assert!(!out.exists(), "nothing may be written for refused input");
}
