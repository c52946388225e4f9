//! `torl adapt --backend piper --piper-emulator --emulator-world SCENE`: a rig adaptation
//! rehearsed with physics needs no one at the console. The world's task monitor judges every
//! episode (its outcome label kept beside the verdict), and the rollouts carry the world's
//! ground-truth stages and the objects as the reference's belief holds them; a learned router is
//! audited, step by step, against the world's stages; and an estimator trained on the
//! simulator's true object state, which the rig does not have, is refused.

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

/// Writes the tiny learner (`tiny.toml`) and a rig config with short timeouts (`piper.toml`) into
/// `root`.
fn write_configs(root: &Path) {
    std::fs::write(root.join("tiny.toml"), TINY).unwrap();
    std::fs::write(
        root.join("piper.toml"),
        "feedback_timeout_s = 0.25\nwatchdog_stop_s = 1.5\n",
    )
    .unwrap();
}

/// The rows of a rig run's `rig_episodes.jsonl`.
fn rig_episodes(run: &Path) -> Vec<serde_json::Value> {
    std::fs::read_to_string(run.join("rig_episodes.jsonl"))
        .unwrap()
        .lines()
        .map(|l| serde_json::from_str(l).unwrap())
        .collect()
}

#[test]
fn the_world_judges_every_episode_and_labels_the_rollouts_with_its_stages() {
    let root = temp_dir("main");
    write_configs(&root);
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
    let rows = rig_episodes(&out);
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

fn torl(args: &[&std::ffi::OsStr]) {
    let o = Command::new(env!("CARGO_BIN_EXE_torl"))
        .args(args)
        .env("RAYON_NUM_THREADS", "1")
        .stdin(Stdio::null())
        .output()
        .expect("cannot start torl");
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
}

/// A stage estimator trained by `train-stage` (with `train_args`) on `episodes` simulated Latch
/// demonstrations, in `root`; returns its model directory.
fn latch_estimator(root: &Path, episodes: &str, train_args: &[&str]) -> PathBuf {
    use std::ffi::OsStr;
    let (demos, stage) = (root.join("demos"), root.join("stage"));
    let collect = [
        "collect",
        "--task",
        "latch",
        "--episodes",
        episodes,
        "--jobs",
        "1",
    ];
    let mut args: Vec<&OsStr> = collect.iter().map(OsStr::new).collect();
    args.extend([OsStr::new("--out"), demos.as_os_str()]);
    torl(&args);
    let mut args: Vec<&OsStr> = vec![OsStr::new("train-stage"), OsStr::new("--dataset")];
    args.push(demos.as_os_str());
    args.extend(train_args.iter().map(OsStr::new));
    args.extend([OsStr::new("--out"), stage.as_os_str()]);
    torl(&args);
    stage.join("model")
}

/// `torl adapt` on the emulator with the default scene's world behind it, routed by the
/// estimator in `model`.
fn learned_rehearsal(model: &Path) -> Vec<std::ffi::OsString> {
    let scene = Path::new(env!("CARGO_MANIFEST_DIR")).join("../scenes/latch_box.toml");
    let mut args: Vec<std::ffi::OsString> = ["adapt", "--backend", "piper", "--piper-emulator"]
        .iter()
        .map(Into::into)
        .collect();
    args.extend(["--emulator-world".into(), scene.into_os_string()]);
    args.extend(["--router".into(), "learned".into(), "--stage-model".into()]);
    args.push(model.as_os_str().to_owned());
    args
}

#[test]
fn a_learned_router_is_audited_against_the_worlds_stages_until_it_decides() {
    use std::ffi::OsStr;
    let root = temp_dir("audit");
    write_configs(&root);
    let model = latch_estimator(&root, "3", &[]);
    let out = root.join("run");
    let s = |x: &'static str| OsStr::new(x);
    let (piper, tiny) = (root.join("piper.toml"), root.join("tiny.toml"));
    let rehearsal = learned_rehearsal(&model);
    let mut args: Vec<&OsStr> = rehearsal.iter().map(|a| a.as_os_str()).collect();
    args.extend([
        s("--budget-min"),
        s("0.2"),
        s("--eval-trials"),
        s("1"),
        s("--piper-config"),
        piper.as_os_str(),
        s("--config"),
        tiny.as_os_str(),
        s("--out"),
        out.as_os_str(),
    ]);
    torl(&args);
    let rows = rig_episodes(&out);
    assert!(!rows.is_empty());
    let mut audited = 0;
    for r in &rows {
        let audit = &r["stage_audit"];
        // Every step until the world's monitor decides (the sim's episode would end there).
        let steps = audit["steps"].as_u64().expect("each episode audited");
        assert!(steps > 0 && steps <= r["steps"].as_u64().unwrap(), "{r}");
        let confused: u64 = audit["confusion"]
            .as_object()
            .unwrap()
            .values()
            .flat_map(|row| row.as_object().unwrap().values())
            .map(|n| n.as_u64().unwrap())
            .sum();
        assert_eq!(confused, steps, "{audit}");
        let by_stage = audit["by_stage"].as_object().unwrap();
        assert!(by_stage.contains_key("latch/approach"), "{audit}");
        let (mut seen, mut right) = (0, 0);
        for (stage, counts) in by_stage {
            assert!(stage.starts_with("latch/"), "a world stage: {stage}");
            let (n, ok) = (counts[0].as_u64().unwrap(), counts[1].as_u64().unwrap());
            assert!(ok <= n, "{stage}: {ok} right of {n}");
            (seen, right) = (seen + n, right + ok);
        }
        assert_eq!(seen, steps, "{audit}");
        assert_eq!(right, audit["correct"].as_u64().unwrap(), "{audit}");
        audited += steps;
    }
    // The run's audit covers its online episodes and its evaluation trials.
    let results: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(out.join("results.json")).unwrap()).unwrap();
    let run = &results["stage_audit"];
    let total = run["steps"].as_u64().unwrap();
    assert!(total > audited, "online {audited} steps, run {total}");
    let per_stage: u64 = run["by_stage"]
        .as_object()
        .unwrap()
        .values()
        .map(|c| c[0].as_u64().unwrap())
        .sum();
    assert_eq!(per_stage, total, "{run}");
}

#[test]
fn an_estimator_trained_on_true_objects_is_refused_on_the_rig() {
    let root = temp_dir("true-objects");
    write_configs(&root);
    let small = root.join("stage.toml");
    std::fs::write(&small, "epochs = 2\nholdout_fraction = 0.5\n").unwrap();
    let config = small.to_str().unwrap();
    let model = latch_estimator(&root, "2", &["--objects", "true", "--config", config]);
    let out = root.join("run");
    let o = Command::new(env!("CARGO_BIN_EXE_torl"))
        .args(learned_rehearsal(&model))
        .arg("--out")
        .arg(&out)
        .stdin(Stdio::null())
        .output()
        .expect("cannot start torl");
    let err = String::from_utf8_lossy(&o.stderr);
    assert!(!o.status.success(), "accepted: {err}");
    assert!(err.contains("true object state"), "{err}");
    assert!(err.contains("--objects belief"), "{err}");
}
