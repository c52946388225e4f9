//! `torl train-ref` end to end on a tiny model: trains on collected demonstrations, writes its
//! run directory, resumes to a longer schedule, and the trained model drives `torl run --policy
//! reference --checkpoint`; a missing dataset, a damaged model and a fresh run over an old one
//! fail clearly.

#![allow(clippy::unwrap_used)]

mod common;
use common::{TINY_REFERENCE as TINY, collect_latch_demos, err, ok, torl};
use std::path::{Path, PathBuf};

fn temp_dir(name: &str) -> PathBuf {
    let d = std::env::temp_dir().join(format!("torl-train-ref-{name}-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&d);
    std::fs::create_dir_all(&d).unwrap();
    d
}

fn json(p: &Path) -> serde_json::Value {
    serde_json::from_str(&std::fs::read_to_string(p).unwrap()).unwrap()
}

fn s(p: &Path) -> &str {
    p.to_str().unwrap()
}

#[test]
fn train_ref_trains_resumes_and_its_model_runs() {
    let root = temp_dir("main");
    let (data, run, cfg) = (root.join("data"), root.join("run"), root.join("tiny.toml"));
    std::fs::write(&cfg, TINY).unwrap();
    collect_latch_demos(&data, 3, 5);
    let train = |extra: &[&str]| {
        let mut a = vec![
            "train-ref",
            "--dataset",
            s(&data),
            "--config",
            s(&cfg),
            "--out",
            s(&run),
        ];
        a.extend_from_slice(extra);
        torl(&a)
    };
    let out = ok(&train(&["--epochs", "2"]));
    assert!(out.contains("query latency"), "{out}");
    for f in ["config.json", "results.json", "curve.png", "wrench.png"] {
        assert!(run.join(f).is_file(), "{f}");
    }
    assert!(run.join("model").join("reference.bpk").is_file());
    let r = json(&run.join("results.json"));
    assert_eq!(r["variant"], "full");
    assert_eq!(r["heldout_episodes"], 2);
    assert_eq!(r["final_epoch"]["epoch"], 1);
    assert!(r["latency"]["p50_ms"].as_f64().unwrap() > 0.0);
    let w = &r["future_wrench"];
    assert!(w["mae_n"].as_f64().unwrap().is_finite() && w["queries"].as_u64().unwrap() > 0);
    let a = &r["actions"];
    assert!(a["translation_mae_mm"].as_f64().unwrap().is_finite());
    assert!(
        a["zero_motion_mae_mm"].as_f64().unwrap() > 0.0,
        "the expert moves"
    );
    assert_eq!(a["executed_steps"], 10);
    assert!(a["zero_motion_endpoint_mae_mm"].as_f64().unwrap() > 0.0);
    assert!(a["endpoint_mae_mm"].as_f64().unwrap().is_finite());
    assert!(
        a["endpoint_by_stage"]
            .as_object()
            .unwrap()
            .keys()
            .any(|k| k.starts_with("latch/")),
        "{a}"
    );

    // A fresh run over it is refused; --resume goes on to a longer schedule.
    assert!(err(&train(&["--epochs", "2"])).contains("--resume"));
    ok(&train(&["--epochs", "3", "--resume"]));
    let r = json(&run.join("results.json"));
    assert_eq!(r["final_epoch"]["epoch"], 2);
    // Another architecture is refused on resume, naming the field.
    let e = err(&train(&[
        "--epochs",
        "3",
        "--resume",
        "--variant",
        "no-moe",
    ]));
    assert!(e.contains("switches.moe") || e.contains("variant"), "{e}");

    // The model drives the arm in sim.
    let model = run.join("model");
    let episodes = root.join("episodes");
    // One Latch episode of the learned reference in `model`, into `out`.
    let run_model = |out: &Path| {
        torl(&[
            "run",
            "--task",
            "latch",
            "--policy",
            "reference",
            "--checkpoint",
            s(&model),
            "--episodes",
            "1",
            "--out",
            s(out),
        ])
    };
    ok(&run_model(&episodes));
    let r = json(&episodes.join("results.json"));
    assert_eq!(r["policy"], "learned-reference");
    assert_eq!(r["episodes"], 1);

    // It plugs into online refinement: its compact token joins the refiner's context.
    let adapt_cfg = root.join("adapt.toml");
    std::fs::write(
        &adapt_cfg,
        "warmup_chunks = 3\nwarmup_updates = 5\nbatch_size = 8\n[refiner]\nhidden = 16\nactor_layers = 2\ncritic_layers = 2\n",
    )
    .unwrap();
    let adapted = root.join("adapt");
    ok(&torl(&[
        "adapt",
        "--reference-model",
        s(&model),
        "--config",
        s(&adapt_cfg),
        "--budget-min",
        "0.3",
        "--eval-trials",
        "1",
        "--curve-eval-trials",
        "0",
        "--out",
        s(&adapted),
    ]));
    let c = json(&adapted.join("config.json"));
    assert_eq!(c["layout"]["z_dim"], 16, "the token is d_model wide");
    assert!(json(&adapted.join("results.json"))["trials"].as_u64() == Some(1));

    // Bad input.
    let missing = root.join("nothing");
    let e = err(&torl(&["train-ref", "--dataset", s(&missing)]));
    assert!(e.contains("nothing"), "{e}");
    assert!(err(&torl(&["run", "--checkpoint", s(&model)])).contains("--policy reference"));
    let w = model.join("reference.bpk");
    let bytes = std::fs::read(&w).unwrap();
    std::fs::write(&w, &bytes[..bytes.len() / 3]).unwrap();
    let e = err(&run_model(&root.join("damaged")));
    assert!(e.contains("reference.bpk"), "{e}");
    std::fs::remove_file(model.join("reference_config.json")).unwrap();
    let e = err(&run_model(&root.join("noconfig")));
    assert!(e.contains("reference_config.json"), "{e}");
}
