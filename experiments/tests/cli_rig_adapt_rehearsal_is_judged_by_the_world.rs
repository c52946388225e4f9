//! `torl adapt --backend piper --piper-emulator --emulator-world SCENE`: a rig adaptation
//! rehearsed with physics needs no one at the console. The world's task monitor judges every
//! episode (its outcome label kept beside the verdict), and the rollouts carry the world's
//! ground-truth stages and the objects as the reference's belief holds them.

#![allow(clippy::unwrap_used, clippy::expect_used)]

use std::path::{Path, PathBuf};
use std::process::{Command, Stdio};

/// A learner small enough for a test: the schedule is the real one, only the sizes shrink.
const TINY: &str = "warmup_chunks = 3\nwarmup_updates = 10\nsnapshot_every = 5\nbatch_size = 8\n\
[refiner]\nhidden = 16\nactor_layers = 2\ncritic_layers = 2\n";

fn temp_dir(name: &str) -> PathBuf {
    let d = std::env::temp_dir().join(format!("torl-rehearse-adapt-{name}-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&d);
    std::fs::create_dir_all(&d).unwrap();
    d
}

#[test]
fn the_world_judges_every_episode_and_labels_the_rollouts_with_its_stages() {
    let root = temp_dir("main");
    std::fs::write(root.join("tiny.toml"), TINY).unwrap();
    std::fs::write(
        root.join("piper.toml"),
        "feedback_timeout_s = 0.25\nwatchdog_stop_s = 1.5\n",
    )
    .unwrap();
    let scene = Path::new(env!("CARGO_MANIFEST_DIR")).join("../scenes/latch_box.toml");
    let out = root.join("run");
    let o = Command::new(env!("CARGO_BIN_EXE_torl"))
        .args(["adapt", "--backend", "piper", "--piper-emulator"])
        .arg("--emulator-world")
        .arg(&scene)
        .args([
            "--router",
            "belief",
            "--budget-min",
            "0.2",
            "--eval-trials",
            "1",
        ])
        .arg("--piper-config")
        .arg(root.join("piper.toml"))
        .arg("--config")
        .arg(root.join("tiny.toml"))
        .arg("--out")
        .arg(&out)
        .env("RAYON_NUM_THREADS", "1")
        // Nobody types a verdict.
        .stdin(Stdio::null())
        .output()
        .expect("cannot start torl");
    let stderr = String::from_utf8_lossy(&o.stderr);
    assert!(o.status.success(), "{stderr}");
    let rows: Vec<serde_json::Value> = std::fs::read_to_string(out.join("rig_episodes.jsonl"))
        .unwrap()
        .lines()
        .map(|l| serde_json::from_str(l).unwrap())
        .collect();
    assert!(!rows.is_empty());
    for r in &rows {
        let monitor = r["task_monitor"].as_str().expect("every episode judged");
        let verdict = if monitor == "success" {
            "success"
        } else {
            "failure"
        };
        assert_eq!(r["outcome"], verdict, "{r}");
    }
    let results: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(out.join("results.json")).unwrap()).unwrap();
    assert!(
        results["judged_by"]
            .as_str()
            .unwrap()
            .contains("task monitor"),
        "{results:#}"
    );
    assert_eq!(results["evaluation"].as_array().unwrap().len(), 1);
    // The rollouts name the world's stages, and the belief's latch moves with the gripper.
    let data = torl_policy::dataset::Dataset::open(&out.join("rollouts")).unwrap();
    let stages = &data.manifest.stages;
    assert!(
        stages.iter().any(|s| s == "latch/flip"),
        "ground-truth stages: {stages:?}"
    );
    let col = torl_policy::dataset::column("latch_angle_rad")
        .expect("a latch angle column")
        .start;
    let width = torl_policy::dataset::ROW_WIDTH;
    let max_angle = data.episodes[0]
        .chunks(width)
        .map(|r| r[col])
        .fold(0.0_f32, f32::max);
    assert!(max_angle > 0.5, "the belief's latch angle: {max_angle}");
}
