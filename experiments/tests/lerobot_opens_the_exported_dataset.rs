//! The official `lerobot` package (0.4.4, from `.ci/setup-lerobot`, found through
//! `LEROBOT_PYTHON`) opens a `torl export lerobot` directory from its local root, offline, and
//! iterates every frame; its frame count, episode lengths, feature names and shapes, and the
//! values of sampled frames are torl's own. Then LeRobot writes the same frames again with its
//! own recorder, and `torl import lerobot` reads that back value for value (opt-in: `.ci/run`
//! runs it by name).

#![allow(clippy::unwrap_used)]

mod common;
use common::ok;
use serde_json::Value;
use std::path::{Path, PathBuf};
use std::process::Command;
use torl_experiments::lerobot::{FEATURES, width};
use torl_policy::dataset::{Dataset, ROW_WIDTH, column};

fn python() -> String {
    std::env::var("LEROBOT_PYTHON")
        .unwrap_or_else(|_| panic!("set LEROBOT_PYTHON to the python of `bash .ci/setup-lerobot`"))
}

fn s(p: &Path) -> &str {
    p.to_str().unwrap()
}

#[test]
#[ignore = "needs the lerobot package: LEROBOT_PYTHON=$(bash .ci/setup-lerobot) cargo test -p torl-experiments --test lerobot_opens_the_exported_dataset -- --ignored"]
fn lerobot_opens_the_exported_dataset_and_reads_torls_values() {
    let root: PathBuf =
        std::env::temp_dir().join(format!("torl-lerobot-py-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&root);
    std::fs::create_dir_all(&root).unwrap();
    let torl = |args: &[&str]| {
        ok(&Command::new(env!("CARGO_BIN_EXE_torl"))
            .args(args)
            .output()
            .unwrap())
    };
    let (demos, out) = (root.join("demos"), root.join("lerobot"));
    torl(&[
        "collect",
        "--task",
        "latch",
        "--episodes",
        "2",
        "--seed",
        "5",
        "--out",
        s(&demos),
    ]);
    torl(&["export", "lerobot", s(&demos), s(&out)]);
    let data = Dataset::open(&demos).unwrap();
    let frames: usize = data.episodes.iter().map(|e| e.len() / ROW_WIDTH).sum();
    let (first_len, mid, last) = (data.episodes[0].len() / ROW_WIDTH, frames / 2, frames - 1);
    let script = Path::new(env!("CARGO_MANIFEST_DIR")).join("../scripts/lerobot_check.py");
    let rewritten = root.join("rewritten");
    let o = Command::new(python())
        .arg(&script)
        .arg(&out)
        .args(["--samples", &format!("0,{mid},{last}")])
        .arg("--write")
        .arg(&rewritten)
        .env("HF_HUB_OFFLINE", "1")
        .env("HF_HOME", root.join("hf"))
        .output()
        .unwrap();
    let text = ok(&o);
    let got: Value = serde_json::from_str(text.lines().last().unwrap()).unwrap();
    assert_eq!(got["frames"].as_u64().unwrap() as usize, frames);
    assert_eq!(got["iterated"].as_u64().unwrap() as usize, frames);
    assert_eq!(got["episodes"], 2);
    assert_eq!(got["fps"], 20);
    let lengths: Vec<usize> = data.episodes.iter().map(|e| e.len() / ROW_WIDTH).collect();
    let read: Vec<usize> = got["episode_lengths"]
        .as_array()
        .unwrap()
        .iter()
        .map(|v| v.as_u64().unwrap() as usize)
        .collect();
    assert_eq!(read, lengths);
    for f in &FEATURES {
        assert_eq!(
            got["features"][f.key],
            serde_json::json!([width(f)]),
            "shape of {}",
            f.key
        );
    }
    // Sampled frames: torl's values, through lerobot's tensors.
    let row = |i: usize| -> &[f32] {
        let (e, t) = if i < first_len {
            (0, i)
        } else {
            (1, i - first_len)
        };
        &data.episodes[e][t * ROW_WIDTH..(t + 1) * ROW_WIDTH]
    };
    let stages = data.manifest.stage_labels();
    for i in [0, mid, last] {
        let sample = &got["samples"][i.to_string()];
        let r = row(i);
        let floats = |key: &str| -> Vec<f32> {
            sample[key]
                .as_array()
                .unwrap_or_else(|| panic!("frame {i} lacks {key}: {sample}"))
                .iter()
                .map(|v| v.as_f64().unwrap() as f32)
                .collect()
        };
        let col = |g: &str| r[column(g).unwrap()].to_vec();
        assert_eq!(
            floats("observation.state"),
            [col("q_rad"), col("gripper_m")].concat()
        );
        assert_eq!(floats("observation.wrench"), col("wrench"), "frame {i}");
        assert_eq!(floats("action"), col("action"));
        assert_eq!(floats("reference.action"), col("label"));
        let stage = r[column("stage").unwrap().start] as usize;
        assert_eq!(sample["subtask"], data.manifest.stages[stage].as_str());
        let task = stages
            .iter()
            .flatten()
            .next()
            .map(|s| s.subtask.instruction())
            .unwrap();
        assert_eq!(sample["task"], task, "frame {i}");
        assert_eq!(
            sample["next.done"][0].as_bool().unwrap(),
            i == first_len - 1 || i == last
        );
    }
    // What LeRobot's own writer made of the same frames reads back as the original rows.
    let back = root.join("rewritten-back");
    torl(&["import", "lerobot", s(&rewritten), s(&back)]);
    let b = Dataset::open(&back).unwrap();
    assert_eq!(b.manifest.stages, data.manifest.stages);
    assert_eq!(b.episodes.len(), data.episodes.len());
    for (x, y) in b.episodes.iter().zip(&data.episodes) {
        let bits = |v: &[f32]| v.iter().map(|f| f.to_bits()).collect::<Vec<_>>();
        assert!(
            bits(x) == bits(y),
            "LeRobot's rewrite reads back differently"
        );
    }
    let _ = std::fs::remove_dir_all(&root);
}
