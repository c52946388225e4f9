//! `torl collect` then `torl train-stage` on ten cup demonstrations: the estimator recognises
//! the held-out episode's stages from proprioception, wrench and object poses, and the run
//! directory holds the model, the curve and the figures. Half a dataset is refused.

#![allow(clippy::unwrap_used)]

mod common;
use common::ok;
use std::path::{Path, PathBuf};
use std::process::Output;
use torl_policy::dataset::DatasetWriter;
use torl_policy::stage::StageEstimator;

fn temp_dir(name: &str) -> PathBuf {
    let d = std::env::temp_dir().join(format!("torl-stage-{name}-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&d);
    std::fs::create_dir_all(&d).unwrap();
    d
}

fn torl(args: &[&str], paths: &[(&str, &Path)]) -> Output {
    let mut c = std::process::Command::new(env!("CARGO_BIN_EXE_torl"));
    c.args(args);
    for (flag, p) in paths {
        c.arg(flag).arg(p);
    }
    c.output().unwrap()
}

#[test]
fn train_stage_learns_the_stages_of_collected_demos() {
    let root = temp_dir("main");
    let data = root.join("data");
    ok(&torl(
        &[
            "collect",
            "--task",
            "cup",
            "--episodes",
            "10",
            "--seed",
            "3",
        ],
        &[("--out", &data)],
    ));
    let config = root.join("stage.toml");
    // Two held-out episodes of ten: with one of five, the figure swung between 0.78 and 0.98
    // with which episode was held out.
    std::fs::write(&config, "holdout_fraction = 0.2\nepochs = 40\n").unwrap();
    let out = root.join("stage");
    ok(&torl(
        &["train-stage"],
        &[("--dataset", &data), ("--out", &out), ("--config", &config)],
    ));
    let r: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(out.join("results.json")).unwrap()).unwrap();
    assert_eq!(r["heldout_episodes"], 2);
    let acc = r["heldout_accuracy"].as_f64().unwrap();
    assert!(acc > 0.8, "held-out accuracy {acc}");
    assert!(r["accuracy_by_stage"].get("cup/insert").is_some(), "{r}");
    // The expert never rolls the wrist: joint 4 is named as nearly constant in its data.
    let constant = r["near_constant_features"].as_array().unwrap();
    assert!(constant.iter().any(|n| n == "q_rad[3]"), "{r}");
    let switches = &r["route_switches_per_episode"];
    assert!(switches["gated"].as_f64().unwrap() <= switches["raw"].as_f64().unwrap());
    assert!(out.join("curve.png").is_file());
    let est = StageEstimator::load(&out.join("model"), &torl_rl::Device::flex()).unwrap();
    assert!(est.classes().iter().any(|c| c.to_string() == "cup/insert"));

    // An estimator of cup stages cannot route the latch window.
    let adapt_tiny = root.join("tiny.toml");
    std::fs::write(
        &adapt_tiny,
        "warmup_chunks = 10\nwarmup_updates = 5\nbatch_size = 8\ncurve_every_min = 0.5\n\
         [refiner]\nhidden = 16\nactor_layers = 1\ncritic_layers = 1\n",
    )
    .unwrap();
    let adapt = |model: &Path, out: &Path| {
        torl(
            &[
                "adapt",
                "--budget-min",
                "0.5",
                "--eval-trials",
                "1",
                "--curve-eval-trials",
                "0",
                "--router",
                "learned",
            ],
            &[
                ("--stage-model", model),
                ("--config", &adapt_tiny),
                ("--out", out),
            ],
        )
    };
    let o = adapt(&out.join("model"), &root.join("a-cup"));
    assert!(!o.status.success());
    assert!(String::from_utf8_lossy(&o.stderr).contains("latch window"));

    // One of latch stages routes the online episodes.
    let latch = root.join("latch");
    ok(&torl(
        &[
            "collect",
            "--task",
            "latch",
            "--episodes",
            "5",
            "--seed",
            "3",
        ],
        &[("--out", &latch)],
    ));
    let latch_stage = root.join("latch-stage");
    ok(&torl(
        &["train-stage"],
        &[
            ("--dataset", &latch),
            ("--out", &latch_stage),
            ("--config", &config),
        ],
    ));
    let run = root.join("a-latch");
    ok(&adapt(&latch_stage.join("model"), &run));
    let r: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(run.join("results.json")).unwrap()).unwrap();
    let routing = &r["routing"];
    assert_eq!(routing["router"], "learned");
    let queries = routing["queries"].as_u64().unwrap();
    assert!(queries > 10, "{routing}");
    assert!(
        routing["mismatches"].as_u64().unwrap() < queries,
        "{routing}"
    );
    let o = torl(
        &["adapt", "--router", "learned"],
        &[("--out", &root.join("x"))],
    );
    assert!(!o.status.success());
    assert!(String::from_utf8_lossy(&o.stderr).contains("--stage-model"));

    // Half a dataset: training never starts.
    let half = root.join("half");
    DatasetWriter::create(&half, 3).unwrap();
    let o = torl(
        &["train-stage"],
        &[("--dataset", &half), ("--out", &root.join("h"))],
    );
    assert!(!o.status.success());
    let e = String::from_utf8_lossy(&o.stderr);
    assert!(
        e.contains("dataset.json") && e.contains("incomplete"),
        "{e}"
    );
    let o = torl(
        &["train-stage"],
        &[
            ("--dataset", &root.join("nope")),
            ("--out", &root.join("n")),
        ],
    );
    assert!(!o.status.success());
    assert!(String::from_utf8_lossy(&o.stderr).contains("nope"));
    let _ = std::fs::remove_dir_all(&root);
}
