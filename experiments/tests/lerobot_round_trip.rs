//! `torl export lerobot` and `torl import lerobot` on a short collection: the export imports back
//! value for value, `train-stage` reads the LeRobot directory in place as it reads the original,
//! and bad input fails with one clear error and leaves nothing behind.

#![allow(clippy::unwrap_used)]

mod common;
use common::{collect_latch_demos, ok, torl};
use std::path::{Path, PathBuf};
use std::process::Output;
use std::sync::OnceLock;
use torl_policy::dataset::Dataset;

fn root() -> &'static Path {
    static ROOT: OnceLock<PathBuf> = OnceLock::new();
    ROOT.get_or_init(|| {
        let d = std::env::temp_dir().join(format!("torl-lerobot-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&d);
        std::fs::create_dir_all(&d).unwrap();
        d
    })
}

fn s(p: &Path) -> &str {
    p.to_str().unwrap()
}

/// Three latch demonstrations with coverage bursts (made on first use).
fn demos() -> &'static Path {
    static DEMOS: OnceLock<PathBuf> = OnceLock::new();
    DEMOS.get_or_init(|| {
        let d = root().join("demos");
        collect_latch_demos(&d, 3, 3);
        d
    })
}

/// The demonstrations exported (made on first use).
fn exported() -> &'static Path {
    static OUT: OnceLock<PathBuf> = OnceLock::new();
    OUT.get_or_init(|| {
        let out = root().join("demos-lerobot");
        ok(&torl(&["export", "lerobot", s(demos()), s(&out)]));
        out
    })
}

fn failure(o: &Output) -> String {
    assert!(!o.status.success(), "expected a failure");
    String::from_utf8_lossy(&o.stderr).into_owned()
}

fn bits(d: &Dataset) -> Vec<Vec<u32>> {
    d.episodes
        .iter()
        .map(|e| e.iter().map(|v| v.to_bits()).collect())
        .collect()
}

#[test]
fn an_exported_dataset_imports_back_value_for_value() {
    let back = root().join("back");
    ok(&torl(&["import", "lerobot", s(exported()), s(&back)]));
    let (a, b) = (
        Dataset::open(demos()).unwrap(),
        Dataset::open(&back).unwrap(),
    );
    assert_eq!(a.manifest, b.manifest);
    assert!(bits(&a) == bits(&b), "the rows differ after the round trip");
    assert!(a.episodes.iter().map(Vec::len).sum::<usize>() > 1000);
}

#[test]
fn the_export_has_the_layout_and_frame_counts_lerobot_reads() {
    let info: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(exported().join("meta/info.json")).unwrap())
            .unwrap();
    let demos = Dataset::open(demos()).unwrap();
    let frames: u64 = demos.manifest.episodes.iter().map(|e| e.steps).sum();
    assert_eq!(info["codebase_version"], "v3.0");
    assert_eq!(info["total_episodes"], 3);
    assert_eq!(info["total_frames"].as_u64().unwrap(), frames);
    assert_eq!(info["fps"], 20);
    assert_eq!(
        info["features"]["observation.wrench"]["shape"],
        serde_json::json!([12])
    );
    assert_eq!(
        info["features"]["observation.wrench"]["names"][0],
        "left.fx_n"
    );
    for f in [
        "meta/stats.json",
        "meta/tasks.parquet",
        "meta/subtasks.parquet",
        "meta/episodes/chunk-000/file-000.parquet",
        "data/chunk-000/file-000.parquet",
    ] {
        assert!(exported().join(f).is_file(), "{f} missing");
    }
    let stats: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(exported().join("meta/stats.json")).unwrap())
            .unwrap();
    assert_eq!(stats["action"]["mean"].as_array().unwrap().len(), 7);
    assert_eq!(stats["index"]["count"][0].as_u64().unwrap(), frames);
}

#[test]
fn train_stage_reads_the_lerobot_directory_as_it_reads_the_original() {
    let cfg = root().join("stage.toml");
    std::fs::write(&cfg, "epochs = 2\nholdout_fraction = 0.34\n").unwrap();
    let run = |data: &Path, out: &Path| {
        ok(&torl(&[
            "train-stage",
            "--dataset",
            s(data),
            "--config",
            s(&cfg),
            "--out",
            s(out),
        ]))
    };
    let (a, b) = (root().join("stage-torl"), root().join("stage-lerobot"));
    run(demos(), &a);
    run(exported(), &b);
    let read = |d: &Path| -> serde_json::Value {
        serde_json::from_str(&std::fs::read_to_string(d.join("results.json")).unwrap()).unwrap()
    };
    let (ra, rb) = (read(&a), read(&b));
    assert!(ra["heldout_accuracy"].is_number(), "{ra}");
    assert_eq!(ra["heldout_accuracy"], rb["heldout_accuracy"]);
    assert_eq!(ra["accuracy_by_stage"], rb["accuracy_by_stage"]);
}

#[test]
fn an_existing_output_is_refused_and_left_as_it_was() {
    let out = root().join("taken");
    std::fs::create_dir_all(&out).unwrap();
    std::fs::write(out.join("keep"), b"mine").unwrap();
    let e = failure(&torl(&["export", "lerobot", s(demos()), s(&out)]));
    assert!(e.contains("already exists"), "{e}");
    assert_eq!(std::fs::read(out.join("keep")).unwrap(), b"mine");
    assert_eq!(std::fs::read_dir(&out).unwrap().count(), 1);
    assert!(!root().join("taken.partial").exists());
}

/// A copy of the export with `info.json` edited by `edit`.
fn edited(name: &str, edit: impl Fn(&mut serde_json::Value)) -> PathBuf {
    let to = root().join(name);
    let _ = std::fs::remove_dir_all(&to);
    for (rel, bytes) in common::files(exported()) {
        let p = to.join(&rel);
        std::fs::create_dir_all(p.parent().unwrap()).unwrap();
        std::fs::write(p, bytes).unwrap();
    }
    let info = to.join("meta/info.json");
    let mut v: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(&info).unwrap()).unwrap();
    edit(&mut v);
    std::fs::write(&info, v.to_string()).unwrap();
    to
}

#[test]
fn another_lerobot_version_is_refused_naming_it() {
    let old = edited("v21", |v| v["codebase_version"] = "v2.1".into());
    let out = root().join("v21-back");
    let e = failure(&torl(&["import", "lerobot", s(&old), s(&out)]));
    assert!(e.contains("v2.1") && e.contains("info.json"), "{e}");
    assert!(!out.exists() && !root().join("v21-back.partial").exists());
}

#[test]
fn a_dataset_without_the_wrench_is_refused_naming_the_feature() {
    let other = edited("no-wrench", |v| {
        v["features"]
            .as_object_mut()
            .unwrap()
            .remove("observation.wrench");
    });
    let out = root().join("no-wrench-back");
    let e = failure(&torl(&["import", "lerobot", s(&other), s(&out)]));
    assert!(e.contains("observation.wrench"), "{e}");
    assert!(!out.exists());
}

#[test]
fn a_directory_that_is_no_dataset_is_refused() {
    let empty = root().join("empty");
    std::fs::create_dir_all(&empty).unwrap();
    let e = failure(&torl(&[
        "export",
        "lerobot",
        s(&empty),
        s(&root().join("x")),
    ]));
    assert!(e.contains("dataset.json"), "{e}");
    assert!(!root().join("x").exists());
}
