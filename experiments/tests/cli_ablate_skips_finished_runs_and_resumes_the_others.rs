//! `torl ablate` end to end on the cheapest variant: each run's complete settings are written into
//! its directory and its `torl adapt` child reads them from there; re-running the same command
//! leaves finished runs alone and resumes an unfinished one to the same result; an unknown
//! `--stage` is refused with the accepted ones.

#![allow(clippy::unwrap_used)]

mod common;
use common::ok;
use std::path::{Path, PathBuf};
use std::process::{Command, Output};

/// Curve points (and so checkpoints) every quarter of a simulated minute.
const TINY: &str = "curve_every_min = 0.25\ncurve_window_min = 0.5\n";

fn temp_dir(name: &str) -> PathBuf {
    let d = std::env::temp_dir().join(format!("torl-ablate-{name}-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&d);
    std::fs::create_dir_all(&d).unwrap();
    d
}

fn ablate(out: &Path, config: &Path, extra: &[&str]) -> Output {
    Command::new(env!("CARGO_BIN_EXE_torl"))
        .args([
            "ablate",
            "--variants",
            "ref-only",
            "--seeds",
            "2",
            "--jobs",
            "2",
        ])
        .args([
            "--budget-min",
            "0.5",
            "--eval-trials",
            "1",
            "--curve-eval-trials",
            "0",
        ])
        .arg("--config")
        .arg(config)
        .arg("--out")
        .arg(out)
        .args(extra)
        .output()
        .unwrap()
}

fn json(p: &Path) -> serde_json::Value {
    serde_json::from_str(&std::fs::read_to_string(p).unwrap()).unwrap()
}

#[test]
fn ablate_writes_each_run_s_settings_skips_finished_runs_and_resumes_the_others() {
    let root = temp_dir("main");
    let config = root.join("tiny.toml");
    std::fs::write(&config, TINY).unwrap();
    let out = root.join("grid");

    let o = ablate(&out, &config, &["--stage", "soup"]);
    assert!(!o.status.success(), "an unknown stage ran");
    let e = String::from_utf8_lossy(&o.stderr);
    assert!(e.contains("soup") && e.contains("latch"), "{e}");
    assert!(!out.exists(), "a refused command left its output directory");

    ok(&ablate(&out, &config, &[]));
    for f in [
        "ablation.md",
        "ablation.json",
        "curves_latch.png",
        "curves_latch.svg",
        "ablate_config.json",
    ] {
        assert!(out.join(f).is_file(), "missing {f}");
    }
    let (s1, s2) = (out.join("ref-only-s1"), out.join("ref-only-s2"));
    // The child ran with exactly the settings file the grid wrote for it.
    let settings = std::fs::read_to_string(s2.join("adapt.toml")).unwrap();
    assert!(settings.contains("budget_min = 0.5"), "{settings}");
    assert!(settings.contains("curve_every_min = 0.25"), "{settings}");
    let c = json(&s2.join("config.json"));
    assert_eq!(c["seed"], 2);
    assert_eq!(c["variant"], "ref-only");
    assert_eq!(c["stage"], "latch");
    assert_eq!(c["eval_trials"], 1);
    assert_eq!(json(&s1.join("config.json"))["seed"], 1);

    // The same command again: both runs are finished and stay untouched.
    let done = std::fs::read(s1.join("results.json")).unwrap();
    let log = std::fs::read(out.join("ref-only-s1.log")).unwrap();
    ok(&ablate(&out, &config, &[]));
    assert_eq!(std::fs::read(s1.join("results.json")).unwrap(), done);
    assert_eq!(std::fs::read(out.join("ref-only-s1.log")).unwrap(), log);

    // An unfinished run resumes from its checkpoint to the same result.
    let before = json(&s2.join("results.json"));
    std::fs::remove_file(s2.join("results.json")).unwrap();
    ok(&ablate(&out, &config, &[]));
    let after = json(&s2.join("results.json"));
    for key in ["final_success", "trials", "curve", "online_episodes"] {
        assert_eq!(before[key], after[key], "{key} differs after the resume");
    }
    assert_eq!(std::fs::read(s1.join("results.json")).unwrap(), done);
    let _ = std::fs::remove_dir_all(&root);
}

#[test]
fn slurm_options_need_the_slurm_executor_and_a_dry_run_submits_nothing() {
    let root = temp_dir("slurm-dry");
    let config = root.join("tiny.toml");
    std::fs::write(&config, TINY).unwrap();
    let out = root.join("grid");
    let o = ablate(&out, &config, &["--partition", "gpu"]);
    assert!(!o.status.success(), "a Slurm option ran locally");
    let e = String::from_utf8_lossy(&o.stderr);
    assert!(e.contains("--executor slurm"), "{e}");

    let o = ablate(
        &out,
        &config,
        &["--executor", "slurm", "--dry-run", "--time", "01:30:00"],
    );
    let text = ok(&o);
    assert!(text.contains("#SBATCH --array=0-1"), "{text}");
    assert!(text.contains("#SBATCH --time=01:30:00"), "{text}");
    assert!(text.contains("dry run"), "{text}");
    for run in ["ref-only-s1", "ref-only-s2"] {
        let task = out.join("slurm/tasks").join(format!("{run}.json"));
        let task = json(&task);
        assert_eq!(task["job"]["name"], run);
        assert!(
            Path::new(task["workdir"].as_str().unwrap()).is_absolute(),
            "{task}"
        );
        assert!(!out.join(run).join("results.json").exists(), "{run} ran");
    }
    assert!(
        !out.join("slurm/submissions.jsonl").exists(),
        "a dry run recorded a submission"
    );
    let o = Command::new(env!("CARGO_BIN_EXE_torl"))
        .arg("report")
        .arg(&out)
        .output()
        .unwrap();
    let text = ok(&o);
    assert!(text.contains("2 run(s) pending"), "{text}");
    let o = Command::new(env!("CARGO_BIN_EXE_torl"))
        .arg("report")
        .arg(&root)
        .output()
        .unwrap();
    assert!(
        !o.status.success(),
        "a directory without a grid was reported"
    );
    let _ = std::fs::remove_dir_all(&root);
}

#[test]
fn a_missing_or_refusing_sbatch_is_one_clear_error_and_queues_nothing() {
    let root = temp_dir("slurm-refused");
    let config = root.join("tiny.toml");
    std::fs::write(&config, TINY).unwrap();
    let bin = root.join("bin");
    std::fs::create_dir_all(&bin).unwrap();
    let run = |out: &Path| {
        Command::new(env!("CARGO_BIN_EXE_torl"))
            .args(["ablate", "--variants", "ref-only", "--seeds", "1"])
            .args(["--budget-min", "0.5", "--executor", "slurm"])
            .arg("--config")
            .arg(&config)
            .arg("--out")
            .arg(out)
            .env("PATH", &bin)
            .output()
            .unwrap()
    };
    let o = run(&root.join("no-sbatch"));
    assert!(!o.status.success(), "ran without sbatch");
    let e = String::from_utf8_lossy(&o.stderr);
    assert!(e.contains("no `sbatch` on PATH"), "{e}");
    assert!(
        !root.join("no-sbatch").exists(),
        "a refused command left its grid"
    );

    // An sbatch that refuses the array (a bad partition, say).
    let fake = bin.join("sbatch");
    std::fs::write(
        &fake,
        "#!/bin/sh\necho 'sbatch: error: invalid partition specified: gpu' >&2\nexit 1\n",
    )
    .unwrap();
    use std::os::unix::fs::PermissionsExt;
    std::fs::set_permissions(&fake, std::fs::Permissions::from_mode(0o755)).unwrap();
    let out = root.join("refused");
    let o = run(&out);
    assert!(!o.status.success(), "a refused submission passed");
    let e = String::from_utf8_lossy(&o.stderr);
    assert!(
        e.contains("sbatch did not take") && e.contains("invalid partition"),
        "{e}"
    );
    assert!(
        !out.join("slurm/array-0.sbatch").exists(),
        "the refused script stayed"
    );
    assert!(
        !out.join("slurm/submissions.jsonl").exists(),
        "a refused array was recorded"
    );
    let _ = std::fs::remove_dir_all(&root);
}
