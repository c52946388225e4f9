//! `torl adapt` end to end on a tiny learner: the run directory holds what the issue promises, a
//! run killed with SIGKILL and resumed ends where an uninterrupted run of the same command ends
//! (the same weights, targets, Adam state and actors byte for byte; the same replay, run state and
//! log), and bad input (variant, budget, checkpoint, a changed command on resume) fails cleanly.
//!
//! The uninterrupted run and the killed-and-resumed one are made once and shared by the tests that
//! read them. Both evaluate on one thread; a third run of the same command evaluates on two.

#![allow(clippy::unwrap_used)]

mod common;
use common::{files, ok};
use serde_json::Value;
use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::process::{Command, Output};
use std::sync::OnceLock;
use std::time::{Duration, Instant};

/// A learner small enough for a test: the schedule is the real one, only the sizes shrink.
const TINY: &str = "warmup_chunks = 20\nwarmup_updates = 30\ncheckpoint_every = 20\nsnapshot_every = 10\n\
curve_every_min = 0.25\ncurve_window_min = 0.5\nbatch_size = 16\n[refiner]\nhidden = 32\nactor_layers = 2\ncritic_layers = 2\n";

/// Wall-clock fields: the only ones a resumed run may differ in.
const WALL: [&str; 4] = [
    "wall_s",
    "update_wall_s",
    "updates_per_s",
    "checkpoint_write_s",
];

/// This test binary's scratch directory (under the target directory, cleared at the start), with
/// the tiny config in it.
fn root() -> &'static Path {
    static ROOT: OnceLock<PathBuf> = OnceLock::new();
    ROOT.get_or_init(|| common::scratch_with_tiny("cli-adapt", TINY))
}

fn adapt(out: &Path, extra: &[&str]) -> Command {
    let mut c = Command::new(env!("CARGO_BIN_EXE_torl"));
    c.args(["adapt", "--budget-min", "1", "--eval-trials", "2"])
        .args(["--curve-eval-trials", "1", "--seed", "4"])
        .arg("--config")
        .arg(root().join("tiny.toml"))
        .arg("--out")
        .arg(out)
        .args(extra)
        .env("RAYON_NUM_THREADS", "1");
    if !extra.contains(&"--jobs") {
        c.args(["--jobs", "1"]);
    }
    c
}

/// The uninterrupted run (made on first use).
fn whole() -> &'static Path {
    static WHOLE: OnceLock<PathBuf> = OnceLock::new();
    WHOLE.get_or_init(|| {
        let d = root().join("whole");
        ok(&adapt(&d, &[]).output().unwrap());
        d
    })
}

fn json(path: &Path) -> Value {
    serde_json::from_str(&std::fs::read_to_string(path).unwrap()).unwrap()
}

fn results(dir: &Path) -> Value {
    json(&dir.join("results.json"))
}

fn failure(o: &Output) -> String {
    assert!(!o.status.success(), "expected a failure");
    String::from_utf8_lossy(&o.stderr).into_owned()
}

/// A copy of the finished uninterrupted run without its results: a run that can be resumed.
fn resumable_copy(name: &str) -> PathBuf {
    let to = root().join(name);
    let _ = std::fs::remove_dir_all(&to);
    for (rel, bytes) in files(whole()) {
        let p = to.join(&rel);
        std::fs::create_dir_all(p.parent().unwrap()).unwrap();
        std::fs::write(p, bytes).unwrap();
    }
    std::fs::remove_file(to.join("results.json")).unwrap();
    to
}

#[test]
fn a_run_writes_results_curve_diagnostics_and_its_logs() {
    let whole = whole();
    let r = results(whole);
    assert_eq!(r["trials"], 2);
    assert!(r["final_success"].is_number(), "{}", r["final_success"]);
    assert!(
        r["learner_steps"].as_u64().unwrap() >= 30,
        "warm-up updates ran"
    );
    assert!(r["curve"].as_array().unwrap().len() >= 3);
    let d = &r["diagnostics"];
    for key in ["last_50", "hinge_active"] {
        assert!(d.get(key).is_some(), "diagnostics lack {key}");
    }
    for f in ["config.json", "episodes.jsonl", "curve.csv", "curve.png"] {
        assert!(whole.join(f).is_file(), "missing {f}");
    }
}

/// The AUCs rank boundary chunks above clean ones: numbers in [0, 1]. (They are null only for a
/// replay without one of the two kinds; this seed's run has both, and the test requires it, so
/// that a null cannot pass.)
#[test]
fn the_diagnostics_aucs_are_numbers_in_the_unit_interval() {
    let d = results(whole())["diagnostics"].clone();
    let boundary = d["boundary_chunks"].as_u64().unwrap();
    let clean = d["clean_chunks"].as_u64().unwrap();
    assert!(
        boundary > 0 && clean > 0,
        "the run needs both kinds of chunks for an AUC: {boundary} boundary, {clean} clean (pick a seed that has both)"
    );
    for key in ["auc_q_task", "auc_q_ic"] {
        let a = d[key]
            .as_f64()
            .unwrap_or_else(|| panic!("{key} is {}", d[key]));
        assert!((0.0..=1.0).contains(&a), "{key} = {a}");
    }
}

/// The final trials are probed by the operator's shadow: every trial's routed chunks are held
/// out with their autonomous return, which lies in [0, 1] for the sparse success reward.
#[test]
fn the_final_trials_are_held_out_with_their_autonomous_returns() {
    let h = results(whole())["diagnostics"]["heldout"].clone();
    assert_eq!(h["episodes"], 2, "{h}");
    let chunks = ["boundary", "clean"]
        .iter()
        .map(|g| h[g]["chunks"].as_u64().unwrap())
        .sum::<u64>()
        + h["human_chunks"].as_u64().unwrap();
    assert!(chunks > 0, "no held-out chunk was labelled: {h}");
    assert!(h["shadow_takeovers"].as_u64().unwrap() <= 2, "{h}");
    for group in ["boundary", "clean"] {
        if let Some(g) = h[group]["g_cf"].as_f64() {
            assert!((0.0..=1.0).contains(&g), "{group} G_cf = {g}");
        }
    }
}

/// The same command as [`whole`], killed with SIGKILL once its first checkpoint is on disk, then
/// resumed to the end (made on first use).
fn killed() -> &'static Path {
    static KILLED: OnceLock<PathBuf> = OnceLock::new();
    KILLED.get_or_init(|| {
        whole();
        let killed = root().join("killed");
        let mut child = adapt(&killed, &[]).spawn().unwrap();
        let t0 = Instant::now();
        while !killed.join("checkpoint").join("state.json").is_file() {
            assert!(t0.elapsed() < Duration::from_secs(120), "no checkpoint");
            std::thread::sleep(Duration::from_millis(20));
        }
        std::thread::sleep(Duration::from_millis(300));
        child.kill().unwrap(); // SIGKILL
        child.wait().unwrap();
        assert!(
            !killed.join("results.json").exists(),
            "the run finished before it could be killed"
        );
        ok(&adapt(&killed, &["--resume"]).output().unwrap());
        killed
    })
}

/// The refiner (weights, targets, both Adam states, learner step, config) and the executing
/// snapshot of a run's last checkpoint, and its curve actors, by path.
fn learner_files(run: &Path) -> BTreeMap<PathBuf, Vec<u8>> {
    let mut out: BTreeMap<PathBuf, Vec<u8>> = files(&run.join("checkpoint").join("refiner"))
        .into_iter()
        .map(|(p, b)| (Path::new("refiner").join(p), b))
        .collect();
    out.insert(
        "snapshot.bpk".into(),
        std::fs::read(run.join("checkpoint").join("snapshot.bpk")).unwrap(),
    );
    for (p, b) in files(&run.join("curve_actors")) {
        out.insert(Path::new("curve_actors").join(p), b);
    }
    out
}

#[test]
fn a_run_killed_and_resumed_ends_with_the_uninterrupted_runs_weights_and_adam_state() {
    let (k, w) = (learner_files(killed()), learner_files(whole()));
    assert_eq!(
        k.keys().collect::<Vec<_>>(),
        w.keys().collect::<Vec<_>>(),
        "the checkpoints hold different files"
    );
    for name in [
        "refiner/actor.bpk",
        "refiner/critics.bpk",
        "refiner/actor_target.bpk",
        "refiner/critics_target.bpk",
        "refiner/actor_adam.bpk",
        "refiner/critics_adam.bpk",
        "refiner/learner_state.json",
    ] {
        assert!(
            k.contains_key(Path::new(name)),
            "the checkpoint lacks {name}"
        );
    }
    assert!(k.len() > 10, "curve actors: {:?}", k.keys());
    for (rel, bytes) in &k {
        assert!(
            *bytes == w[rel],
            "{} differs after the resume",
            rel.display()
        );
    }
}

/// `text` with the numbers after the wall-clock keys blanked.
fn mask_wall(text: &str) -> String {
    let mut out = String::new();
    let mut rest = text;
    while let Some((i, key)) = WALL
        .iter()
        .filter_map(|k| rest.find(&format!("\"{k}\":")).map(|i| (i, *k)))
        .min()
    {
        let head = i + key.len() + 3;
        out.push_str(&rest[..head]);
        let after = &rest[head..];
        let value = after.find([',', '}', '\n']).unwrap_or(after.len());
        out.push_str(" WALL");
        rest = &after[value..];
    }
    out.push_str(rest);
    out
}

#[test]
fn a_run_killed_and_resumed_ends_with_the_uninterrupted_runs_replay_state_and_log_bit_for_bit() {
    let (killed, whole) = (killed(), whole());
    let replay = std::fs::read_to_string(killed.join("replay.jsonl")).unwrap();
    assert!(replay.lines().count() > 1, "the replay holds chunks");
    for file in [
        "replay.jsonl",
        "checkpoint/replay_mark.json",
        "checkpoint/state.json",
        "episodes.jsonl",
        "results.json",
    ] {
        let read = |run: &Path| mask_wall(&std::fs::read_to_string(run.join(file)).unwrap());
        assert!(
            read(killed) == read(whole),
            "{file} differs after the resume"
        );
    }
}

#[test]
fn a_resumed_runs_rollouts_are_the_uninterrupted_runs_byte_for_byte() {
    let (k, w) = (
        files(&killed().join("rollouts")),
        files(&whole().join("rollouts")),
    );
    assert!(w.len() > 2, "rollouts: {:?}", w.keys());
    assert_eq!(k.keys().collect::<Vec<_>>(), w.keys().collect::<Vec<_>>());
    assert!(k == w, "the rollouts differ after the resume");
}

#[test]
fn a_run_started_before_rollouts_were_recorded_resumes_without_them() {
    let dir = resumable_copy("pre-rollouts");
    let cfg = dir.join("config.json");
    let mut v = json(&cfg);
    v.as_object_mut()
        .unwrap()
        .remove("record_rollouts")
        .unwrap();
    std::fs::write(&cfg, v.to_string()).unwrap();
    std::fs::remove_dir_all(dir.join("rollouts")).unwrap();
    let out = ok(&adapt(&dir, &["--resume"]).output().unwrap());
    assert!(out.contains("not recording rollouts"), "{out}");
    assert!(dir.join("results.json").is_file());
}

/// `episodes.jsonl` as (steps, human steps, outcome) per episode.
fn logged_episodes(run: &Path) -> Vec<(u64, u64, String)> {
    std::fs::read_to_string(run.join("episodes.jsonl"))
        .unwrap()
        .lines()
        .map(|l| {
            let v: Value = serde_json::from_str(l).unwrap();
            (
                v["steps"].as_u64().unwrap(),
                v["human_steps"].as_u64().unwrap(),
                v["outcome"].as_str().unwrap().to_owned(),
            )
        })
        .collect()
}

#[test]
fn the_rollouts_hold_every_online_step_with_who_drove_it() {
    use torl_policy::dataset::{Dataset, ROW_WIDTH, column};
    let data = Dataset::open(&whole().join("rollouts")).unwrap();
    let source = column("source").unwrap().start;
    let got: Vec<(u64, u64, String)> = data
        .episodes
        .iter()
        .zip(&data.manifest.episodes)
        .map(|(rows, e)| {
            let human = rows
                .chunks_exact(ROW_WIDTH)
                .filter(|r| r[source] == 1.0)
                .count() as u64;
            (e.steps, human, e.outcome.clone())
        })
        .collect();
    assert_eq!(got, logged_episodes(whole()));
}

#[test]
fn the_rollouts_export_to_lerobot_and_back_with_the_control_source_intact() {
    use torl_policy::dataset::Dataset;
    let (out, back) = (
        root().join("rollouts-lerobot"),
        root().join("rollouts-back"),
    );
    let _ = std::fs::remove_dir_all(&out);
    let _ = std::fs::remove_dir_all(&back);
    let torl = |args: &[&std::ffi::OsStr]| {
        ok(&Command::new(env!("CARGO_BIN_EXE_torl"))
            .args(args)
            .output()
            .unwrap())
    };
    torl(&[
        "export".as_ref(),
        "lerobot".as_ref(),
        whole().as_os_str(),
        out.as_os_str(),
    ]);
    torl(&[
        "import".as_ref(),
        "lerobot".as_ref(),
        out.as_os_str(),
        back.as_os_str(),
    ]);
    let (a, b) = (
        Dataset::open(&whole().join("rollouts")).unwrap(),
        Dataset::open(&back).unwrap(),
    );
    // The rollouts are a log that plans no episode count; the import lists what it read.
    assert_eq!(a.manifest.planned_episodes, 0);
    assert_eq!(b.manifest.planned_episodes, a.manifest.episodes.len());
    assert_eq!(a.manifest.episodes, b.manifest.episodes);
    assert_eq!(a.manifest.stages, b.manifest.stages);
    assert!(
        a.episodes == b.episodes,
        "the rollouts differ after the round trip"
    );
}

#[test]
fn evaluating_on_two_threads_gives_the_same_run_as_on_one() {
    let two = root().join("two-jobs");
    ok(&adapt(&two, &["--jobs", "2"]).output().unwrap());
    let whole = whole();
    for file in [
        "results.json",
        "episodes.jsonl",
        "curve.csv",
        "replay.jsonl",
    ] {
        let read = |run: &Path| mask_wall(&std::fs::read_to_string(run.join(file)).unwrap());
        assert!(read(&two) == read(whole), "{file} differs with --jobs 2");
    }
}

#[test]
fn bench_learner_times_the_runs_own_update_on_its_replay() {
    let o = Command::new(env!("CARGO_BIN_EXE_torl"))
        .args([
            "bench",
            "learner",
            "--updates",
            "2",
            "--warmup",
            "0",
            "--json",
            "--run",
        ])
        .arg(whole())
        .env("RAYON_NUM_THREADS", "1")
        .output()
        .unwrap();
    ok(&o);
    let b: Value = serde_json::from_slice(&o.stdout).unwrap();
    assert!(
        b["inputs"].as_str().unwrap().starts_with("replay of "),
        "{b}"
    );
    // The run's own sizes (the tiny config), not the bench's defaults.
    assert_eq!(
        (b["batch"].as_u64(), b["hidden"].as_u64()),
        (Some(16), Some(32))
    );
    assert!(b["last_critic_loss_task"].as_f64().unwrap().is_finite());
}

#[test]
fn an_unknown_variant_and_a_zero_budget_are_refused() {
    let e = failure(
        &adapt(&root().join("v"), &["--variant", "best"])
            .output()
            .unwrap(),
    );
    assert!(e.contains("best"), "{e}");
    let e = failure(
        &adapt(&root().join("b"), &["--budget-min", "0"])
            .output()
            .unwrap(),
    );
    assert!(e.contains("budget_min"), "{e}");
}

#[test]
fn an_unknown_operator_profile_is_refused_and_another_one_is_a_changed_command() {
    let e = failure(
        &adapt(&root().join("op"), &["--operator", "wizard"])
            .output()
            .unwrap(),
    );
    assert!(e.contains("wizard") && e.contains("nudge"), "{e}");
    let dir = resumable_copy("operator");
    let e = failure(
        &adapt(&dir, &["--resume", "--operator", "nudge"])
            .output()
            .unwrap(),
    );
    assert!(
        e.contains("operator"),
        "the profile is part of the run's settings: {e}"
    );
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn a_finished_run_is_neither_overwritten_nor_resumed() {
    let whole = whole();
    let e = failure(&adapt(whole, &[]).output().unwrap());
    assert!(
        e.contains("--resume"),
        "a finished run is not overwritten: {e}"
    );
    let e = failure(&adapt(whole, &["--resume"]).output().unwrap());
    assert!(e.contains("finished"), "nothing to resume: {e}");
}

#[test]
fn a_resume_with_a_changed_command_names_the_field() {
    let dir = resumable_copy("changed");
    let e = failure(
        &adapt(&dir, &["--resume", "--variant", "no-ic"])
            .output()
            .unwrap(),
    );
    assert!(
        e.contains("variant"),
        "a changed command names the field: {e}"
    );
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn a_corrupt_checkpoint_is_named() {
    let dir = resumable_copy("corrupt");
    let state = dir.join("checkpoint").join("state.json");
    std::fs::write(&state, b"{\"episodes_done\": 3,").unwrap();
    let e = failure(&adapt(&dir, &["--resume"]).output().unwrap());
    assert!(
        e.contains("state.json"),
        "a corrupt checkpoint is named: {e}"
    );
    let _ = std::fs::remove_dir_all(&dir);
}
