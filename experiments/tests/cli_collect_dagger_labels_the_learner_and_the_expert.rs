//! `torl collect --dagger MODEL`: a learned reference drives and the expert takes over on the
//! schedule of `--takeover`; the learner's rows carry `source` = learner (masked in training), the
//! expert's human, in whole chunks; the dataset is the same for any `--jobs`; coverage noise, a
//! directory that holds no model and the rig are refused, naming what is wrong.

#![allow(clippy::unwrap_used)]

mod common;
use common::{TINY_REFERENCE, collect_latch_demos, err, files, ok, scratch_with_tiny, torl};
use std::path::{Path, PathBuf};
use torl_policy::dataset::{Dataset, ROW_WIDTH, column, source};

fn s(p: &Path) -> &str {
    p.to_str().unwrap()
}

/// A tiny learned reference trained on three latch demonstrations, in `root/run/model`.
fn tiny_model(root: &Path) -> PathBuf {
    let (data, run, cfg) = (root.join("data"), root.join("run"), root.join("tiny.toml"));
    collect_latch_demos(&data, 3, 5);
    ok(&torl(&[
        "train-ref",
        "--dataset",
        s(&data),
        "--config",
        s(&cfg),
        "--epochs",
        "1",
        "--out",
        s(&run),
    ]));
    run.join("model")
}

/// Runs of equal `source` in each episode of the dataset in `dir`: (value, length).
fn source_runs(dir: &Path) -> Vec<Vec<(f32, usize)>> {
    let d = Dataset::open(dir).unwrap();
    let c = column("source").unwrap().start;
    d.episodes
        .iter()
        .map(|rows| {
            let mut runs: Vec<(f32, usize)> = Vec::new();
            for r in rows.chunks_exact(ROW_WIDTH) {
                match runs.last_mut() {
                    Some((v, n)) if *v == r[c] => *n += 1,
                    _ => runs.push((r[c], 1)),
                }
            }
            runs
        })
        .collect()
}

#[test]
fn dagger_collection_labels_learner_and_expert_in_whole_chunks_for_any_jobs() {
    let root = scratch_with_tiny("dagger-main", TINY_REFERENCE);
    let model = tiny_model(&root);
    let takeover = root.join("takeover.toml");
    std::fs::write(&takeover, "learner_chunks = [1, 2]\nexpert_chunks = 2\n").unwrap();
    let collect = |out: &Path, jobs: &str| {
        torl(&[
            "collect",
            "--task",
            "latch",
            "--episodes",
            "3",
            "--seed",
            "7",
            "--dagger",
            s(&model),
            "--takeover",
            s(&takeover),
            "--jobs",
            jobs,
            "--out",
            s(out),
        ])
    };
    let (one, two) = (root.join("one"), root.join("two"));
    ok(&collect(&one, "1"));
    ok(&collect(&two, "2"));
    assert_eq!(files(&one), files(&two), "the same dataset for any --jobs");

    let cfg: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(one.join("config.json")).unwrap()).unwrap();
    assert_eq!(cfg["dagger"]["takeover"]["expert_chunks"], 2);
    assert_eq!(cfg["dagger"]["steps_per_query"], 10, "the model's own K");
    for runs in source_runs(&one) {
        assert_eq!(runs[0].0, source::LEARNER, "the learner starts: {runs:?}");
        assert!(
            runs.iter().any(|(v, _)| *v == source::HUMAN),
            "the expert took over: {runs:?}"
        );
        assert!(runs.iter().all(|(v, _)| *v != source::POLICY), "{runs:?}");
        for (v, n) in &runs[..runs.len() - 1] {
            match *v {
                v if v == source::HUMAN => assert_eq!(*n, 20, "{runs:?}"),
                _ => assert!(*n == 10 || *n == 20, "{runs:?}"),
            }
        }
    }
}

#[test]
fn dagger_collection_refuses_coverage_a_non_model_and_the_rig() {
    let root = scratch_with_tiny("dagger-refuse", TINY_REFERENCE);
    let cov = root.join("cov.toml");
    std::fs::write(&cov, "burst_probability = 0.1\n").unwrap();
    let e = err(&torl(&[
        "collect",
        "--dagger",
        s(&root),
        "--coverage",
        s(&cov),
        "--out",
        s(&root.join("a")),
    ]));
    assert!(e.contains("--coverage"), "{e}");
    let e = err(&torl(&[
        "collect",
        "--dagger",
        s(&root),
        "--episodes",
        "1",
        "--out",
        s(&root.join("b")),
    ]));
    assert!(e.contains(s(&root)) && e.contains("model directory"), "{e}");
    assert!(
        !root.join("b").join("dataset.json").exists(),
        "nothing written"
    );
    let e = err(&torl(&[
        "collect",
        "--backend",
        "piper",
        "--piper-emulator",
        "--dagger",
        s(&root),
        "--out",
        s(&root.join("c")),
    ]));
    assert!(e.contains("--dagger"), "{e}");
}
