//! `torl ablate`: the online-adaptation variants × seeds as parallel `torl adapt` processes (one
//! learner thread each, up to `--jobs` at once), then the aggregate: mean final success with a 95%
//! t-interval over seeds, the diagnostics, a markdown table and PNG adaptation curves.
//!
//! Each run lives in `<out>/<variant>-s<seed>/` with its own log. Its complete resolved
//! configuration is written there first ([`RUN_CONFIG`]) and the child runs as `torl adapt
//! --config FILE --out DIR [--resume]`, so no setting travels as a re-serialised flag.
//! Re-running the same command skips finished runs and resumes unfinished ones from their
//! checkpoints (the child refuses a resume whose settings differ from its `config.json`).

mod report;

pub use report::{Aggregate, VariantRow, markdown, mean_ci, t95};

use crate::adapt::config::{AdaptConfig, Variant, Window};
use crate::procs;
use crate::rundir::{RunDir, write_atomic};
use anyhow::{Context, Result, bail};
use serde::{Deserialize, Serialize};
use std::path::{Path, PathBuf};

/// The file in each run's directory holding its complete configuration, as `torl adapt
/// --config` reads it.
pub const RUN_CONFIG: &str = "adapt.toml";

/// What to run (`ablate_config.json`; each run's settings are in its [`RUN_CONFIG`]).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct AblateConfig {
    /// The contact window every run refines.
    pub window: Window,
    /// The variants.
    pub variants: Vec<Variant>,
    /// Seeds 1..=seeds.
    pub seeds: u64,
    /// Parallel processes.
    pub jobs: usize,
}

/// One run of the grid.
#[derive(Debug, Clone)]
struct Job {
    variant: Variant,
    seed: u64,
    dir: PathBuf,
}

fn jobs(cfg: &AblateConfig, out: &Path) -> Vec<Job> {
    let mut v = Vec::new();
    for seed in 1..=cfg.seeds {
        for &variant in &cfg.variants {
            v.push(Job {
                variant,
                seed,
                dir: out.join(format!("{}-s{seed}", variant.name())),
            });
        }
    }
    v
}

/// The `torl adapt` step of the run in `dir`: its configuration file ([`RUN_CONFIG`]), one
/// evaluation thread (grids run their children side by side), resumed where the run has started;
/// done when its `results.json` exists.
pub fn adapt_step(dir: &Path) -> procs::Step {
    let args: Vec<String> = vec![
        "adapt".into(),
        "--config".into(),
        dir.join(RUN_CONFIG).display().to_string(),
        "--out".into(),
        dir.display().to_string(),
        "--jobs".into(),
        "1".into(),
    ];
    procs::Step {
        args,
        done: dir.join("results.json"),
        resume_in: Some(dir.to_path_buf()),
    }
}

fn step(job: &Job) -> procs::Job {
    procs::Job {
        name: format!("{}-s{}", job.variant.name(), job.seed),
        log: job.dir.with_extension("log"),
        steps: vec![adapt_step(&job.dir)],
    }
}

/// Writes the configuration of every unfinished run of the grid into its directory: `settings`
/// gives the resolved configuration of a variant and seed (all of them are resolved, so a bad
/// setting fails before any run starts). A finished run keeps the file it ran with.
fn write_run_configs(
    cfg: &AblateConfig,
    all: &[Job],
    settings: &dyn Fn(Variant, u64) -> Result<AdaptConfig>,
) -> Result<()> {
    let mut texts = Vec::new();
    for job in all {
        let c = settings(job.variant, job.seed)?;
        if (c.variant, c.seed, c.stage) != (job.variant, job.seed, cfg.window) {
            bail!(
                "the settings of {} name another run (variant {}, seed {}, stage {}): a --config that sets `variant`, `seed` or `stage` does not belong in an ablation",
                job.dir.display(),
                c.variant.name(),
                c.seed,
                c.stage.name()
            );
        }
        texts.push((job.dir.clone(), c));
    }
    write_unfinished(&texts)
}

/// Writes each run's complete configuration into its directory ([`RUN_CONFIG`]) unless the run
/// has finished (a finished run keeps the file it ran with). A run whose directory already holds
/// other settings (a grid continued with another `--config`) is refused, naming the setting, so
/// one grid never mixes settings. All are checked and serialised before any is written, so a bad
/// setting writes nothing.
pub fn write_unfinished(runs: &[(PathBuf, AdaptConfig)]) -> Result<()> {
    let mut texts = Vec::new();
    for (dir, c) in runs {
        check_same_settings(dir, c)?;
        let text = c
            .to_toml()
            .map_err(|e| anyhow::anyhow!("cannot write the settings of {}: {e}", dir.display()))?;
        texts.push((dir, text));
    }
    for (dir, text) in texts {
        if dir.join("results.json").exists() {
            continue;
        }
        std::fs::create_dir_all(dir).with_context(|| format!("cannot create {}", dir.display()))?;
        write_atomic(&dir.join(RUN_CONFIG), text.as_bytes())?;
    }
    Ok(())
}

/// Refuses `c` for the run in `dir` if `dir` already holds settings that differ from it. The saved
/// file is read over the defaults of its window and variant, so a setting added to torl after the
/// run started takes its default, as it did for that run.
fn check_same_settings(dir: &Path, c: &AdaptConfig) -> Result<()> {
    let path = dir.join(RUN_CONFIG);
    let Ok(text) = std::fs::read_to_string(&path) else {
        return Ok(());
    };
    let saved = AdaptConfig::for_window(c.stage, c.variant, c.scene.clone())
        .with_overrides(&text)
        .and_then(AdaptConfig::resolve)
        .map_err(|e| anyhow::anyhow!("{} is not a run's settings: {e}", path.display()))?;
    if let Some(field) = saved.first_difference(c) {
        bail!(
            "{} was started with other settings (`{field}` differs): repeat the command it was \
             started with (the same --config) or choose another --out",
            dir.display()
        );
    }
    Ok(())
}

/// Writes the grid's settings into `dir` (`ablate_config.json`, and each unfinished run's
/// [`RUN_CONFIG`], resolved by `settings`) and returns its jobs, finished ones included.
pub fn prepare(
    cfg: &AblateConfig,
    dir: &RunDir,
    settings: &dyn Fn(Variant, u64) -> Result<AdaptConfig>,
) -> Result<Vec<procs::Job>> {
    let all = jobs(cfg, dir.path());
    write_run_configs(cfg, &all, settings)?;
    dir.write_json("ablate_config.json", cfg)?;
    Ok(all.iter().map(step).collect())
}

/// Runs the grid with `exec` (skipping finished runs) and, when it ran here, aggregates it into
/// `dir`; `settings` resolves the configuration of each variant and seed.
pub fn ablate(
    cfg: &AblateConfig,
    dir: &RunDir,
    settings: &dyn Fn(Variant, u64) -> Result<AdaptConfig>,
    exec: &dyn procs::Executor,
) -> Result<procs::GridRun<Aggregate>> {
    let steps = prepare(cfg, dir, settings)?;
    match exec.execute(&steps, "runs")? {
        procs::Executed::Submitted(s) => Ok(procs::GridRun::Submitted(s)),
        procs::Executed::Ran { failed } if !failed.is_empty() => {
            bail!("runs failed: {}", failed.join(", "))
        }
        procs::Executed::Ran { .. } => Ok(procs::GridRun::Done(report(dir.path())?)),
    }
}

/// Aggregates whatever has finished in the grid directory `dir` (made by `torl ablate`, run here
/// or on Slurm) into `ablation.json`, `ablation.md` and the grid's figures; unfinished runs are
/// listed as pending.
pub fn report(dir: &Path) -> Result<Aggregate> {
    let path = dir.join("ablate_config.json");
    let text = std::fs::read_to_string(&path).with_context(|| {
        format!(
            "cannot read {} (is {} a `torl ablate` grid?)",
            path.display(),
            dir.display()
        )
    })?;
    let cfg: AblateConfig = serde_json::from_str(&text)
        .with_context(|| format!("{} is not an ablation config", path.display()))?;
    let agg = report::aggregate(&cfg, &jobs(&cfg, dir))?;
    let json = serde_json::to_vec_pretty(&agg)?;
    write_atomic(&dir.join("ablation.json"), &json)?;
    write_atomic(&dir.join("ablation.md"), markdown(&agg).as_bytes())?;
    crate::figures::draw_supported(dir)?;
    Ok(agg)
}

#[cfg(test)]
#[allow(clippy::unwrap_used)]
mod tests {
    use super::*;

    #[test]
    fn each_run_gets_its_settings_file_and_resumes_once_started() {
        let out = std::env::temp_dir().join(format!("torl-ablate-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&out);
        let cfg = AblateConfig {
            window: Window::Latch,
            variants: vec![Variant::Full, Variant::Rlt],
            seeds: 2,
            jobs: 1,
        };
        let settings = |v: Variant, seed: u64| -> Result<AdaptConfig> {
            let mut c = AdaptConfig::new(v, "/scenes/s.toml".into());
            c.seed = seed;
            c.budget_min = 3.5;
            c.resolve().map_err(anyhow::Error::msg)
        };
        let all = jobs(&cfg, &out);
        assert_eq!(all.len(), 4);
        write_run_configs(&cfg, &all, &settings).unwrap();
        let rlt2 = all
            .iter()
            .find(|j| j.variant == Variant::Rlt && j.seed == 2)
            .unwrap();
        let text = std::fs::read_to_string(rlt2.dir.join(RUN_CONFIG)).unwrap();
        let read = AdaptConfig::new(Variant::Full, "x".into())
            .with_overrides(&text)
            .unwrap()
            .resolve()
            .unwrap();
        assert_eq!(read, settings(Variant::Rlt, 2).unwrap());
        let s = step(rlt2);
        assert_eq!(s.name, "rlt-s2");
        assert_eq!(s.steps[0].args[..2], ["adapt", "--config"]);
        assert!(s.steps[0].args[2].ends_with("rlt-s2/adapt.toml"));
        assert!(!s.steps[0].args_now().contains(&"--resume".to_string()));
        std::fs::write(rlt2.dir.join("config.json"), "{}").unwrap();
        assert!(
            step(rlt2).steps[0]
                .args_now()
                .contains(&"--resume".to_string())
        );
        // A setting that renames the run is refused before anything runs.
        let renamed =
            |v: Variant, seed: u64| settings(v, seed).map(|c| AdaptConfig { seed: 9, ..c });
        let e = write_run_configs(&cfg, &all, &renamed).unwrap_err();
        assert!(e.to_string().contains("seed 9"), "{e}");
        let _ = std::fs::remove_dir_all(&out);
    }

    #[test]
    fn a_grid_continued_with_other_settings_is_refused_by_field_and_writes_nothing() {
        let out = std::env::temp_dir().join(format!("torl-ablate-mix-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&out);
        let cfg = AblateConfig {
            window: Window::Cup,
            variants: vec![Variant::Full],
            seeds: 2,
            jobs: 1,
        };
        let settings = |units: &'static str| {
            move |v: Variant, seed: u64| -> Result<AdaptConfig> {
                let mut c = AdaptConfig::for_window(Window::Cup, v, "/scenes/s.toml".into());
                c.seed = seed;
                c.with_overrides(&format!("bc_units = \"{units}\"\n"))
                    .and_then(AdaptConfig::resolve)
                    .map_err(anyhow::Error::msg)
            }
        };
        let all = jobs(&cfg, &out);
        write_run_configs(&cfg, &all, &settings("scale")).unwrap();
        let before = std::fs::read_to_string(all[1].dir.join(RUN_CONFIG)).unwrap();
        // The same settings continue.
        write_run_configs(&cfg, &all, &settings("scale")).unwrap();
        // Other settings are refused, naming the setting, and no file changes.
        std::fs::remove_file(all[0].dir.join(RUN_CONFIG)).unwrap();
        let e = write_run_configs(&cfg, &all, &settings("limits")).unwrap_err();
        assert!(e.to_string().contains("`bc_units` differs"), "{e}");
        assert!(!all[0].dir.join(RUN_CONFIG).exists());
        let after = std::fs::read_to_string(all[1].dir.join(RUN_CONFIG)).unwrap();
        assert_eq!(before, after);
        let _ = std::fs::remove_dir_all(&out);
    }

    #[test]
    fn intervals_use_student_t_over_seeds() {
        let (m, h) = mean_ci(&[0.8, 0.9, 1.0]);
        assert!((m - 0.9).abs() < 1e-12);
        // s = 0.1, n = 3: 4.303 · 0.1 / √3.
        assert!((h - 4.303 * 0.1 / 3f64.sqrt()).abs() < 1e-9, "{h}");
        assert!(mean_ci(&[0.5]).1.is_nan(), "one seed has no interval");
    }
}
