//! `torl ablate`: the online-adaptation variants × seeds as parallel `torl adapt` processes (one
//! learner thread each, up to `--jobs` at once), then the aggregate: mean final success with a 95%
//! t-interval over seeds, the diagnostics, a markdown table and PNG adaptation curves.
//!
//! Each run lives in `<out>/<variant>-s<seed>/` with its own log. Its complete resolved
//! configuration is written there first ([`RUN_CONFIG`]) and the child runs as `torl adapt
//! --config FILE --out DIR [--resume]`, so no setting travels as a re-serialised flag.
//! Re-running the same command skips finished runs and resumes unfinished ones from their
//! checkpoints (the child refuses a resume whose settings differ from its `config.json`).

use crate::adapt::config::{AdaptConfig, Variant, Window};
use crate::adapt::{AdaptResults, CurvePoint};
use crate::procs;
use crate::rundir::{RunDir, start_of, write_atomic};
use anyhow::{Context, Result, bail};
use indicatif::{ProgressBar, ProgressStyle};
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
    let mut args: Vec<String> = vec![
        "adapt".into(),
        "--config".into(),
        dir.join(RUN_CONFIG).display().to_string(),
        "--out".into(),
        dir.display().to_string(),
        "--jobs".into(),
        "1".into(),
    ];
    if start_of(dir).is_resume() {
        args.push("--resume".into());
    }
    procs::Step {
        args,
        done: dir.join("results.json"),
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
/// has finished (a finished run keeps the file it ran with). All are serialised before any is
/// written, so a bad setting writes nothing.
pub fn write_unfinished(runs: &[(PathBuf, AdaptConfig)]) -> Result<()> {
    let mut texts = Vec::new();
    for (dir, c) in runs {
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

/// Runs the grid (skipping finished runs) and aggregates it into `dir`; `settings` resolves the
/// configuration of each run (variant, seed).
pub fn ablate(
    cfg: &AblateConfig,
    dir: &RunDir,
    settings: &dyn Fn(Variant, u64) -> Result<AdaptConfig>,
) -> Result<Aggregate> {
    dir.write_json("ablate_config.json", cfg)?;
    let exe = std::env::current_exe().context("cannot find the torl executable")?;
    let all = jobs(cfg, dir.path());
    write_run_configs(cfg, &all, settings)?;
    let bar = ProgressBar::new(all.len() as u64);
    if let Ok(style) = ProgressStyle::with_template("{bar:30} {pos}/{len} runs  {msg}  {elapsed}") {
        bar.set_style(style);
    }
    let steps: Vec<procs::Job> = all.iter().map(step).collect();
    let failed = procs::run_jobs(&exe, &steps, cfg.jobs, &bar)?;
    bar.finish_and_clear();
    if !failed.is_empty() {
        bail!("runs failed: {}", failed.join(", "));
    }
    let agg = aggregate(cfg, &all)?;
    dir.write_json("ablation.json", &agg)?;
    write_atomic(&dir.path().join("ablation.md"), markdown(&agg).as_bytes())?;
    crate::figures::draw_supported(dir.path())?;
    Ok(agg)
}

/// Two-sided 95% Student-t quantile for `df` degrees of freedom.
pub fn t95(df: usize) -> f64 {
    const T: [f64; 10] = [
        12.706, 4.303, 3.182, 2.776, 2.571, 2.447, 2.365, 2.306, 2.262, 2.228,
    ];
    match df {
        0 => f64::NAN,
        1..=10 => T[df - 1],
        11..=30 => 2.1,
        _ => 1.96,
    }
}

/// Mean and 95% t-interval half-width of `v` (half-width NaN for one value).
pub fn mean_ci(v: &[f64]) -> (f64, f64) {
    let n = v.len();
    if n == 0 {
        return (f64::NAN, f64::NAN);
    }
    let m = v.iter().sum::<f64>() / n as f64;
    if n == 1 {
        return (m, f64::NAN);
    }
    let var = v.iter().map(|x| (x - m).powi(2)).sum::<f64>() / (n - 1) as f64;
    (m, t95(n - 1) * (var / n as f64).sqrt())
}

/// One variant over its seeds.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct VariantRow {
    /// Variant name.
    pub variant: String,
    /// Per-seed final success.
    pub final_success: Vec<f64>,
    /// Mean final success.
    pub mean: f64,
    /// 95% t-interval half-width over seeds.
    pub ci95: f64,
    /// Mean AUC(−Q_ic) on logged boundary vs clean chunks.
    pub auc_q_ic: Option<f64>,
    /// Mean AUC(−Q_task).
    pub auc_q_task: Option<f64>,
    /// Mean boundary chunks in the final replay.
    pub boundary_chunks: f64,
    /// Mean clean chunks.
    pub clean_chunks: f64,
    /// Mean interventions per episode over the last 50 episodes.
    pub interventions_per_episode_last_50: f64,
    /// Mean intervention-free fraction over the last 50 episodes.
    pub intervention_free_last_50: f64,
    /// Mean wall time per run, s.
    pub wall_s: f64,
    /// Per-seed curves.
    pub curves: Vec<Vec<CurvePoint>>,
}

/// `ablation.json`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Aggregate {
    /// The window every run adapted.
    #[serde(default = "latch")]
    pub window: Window,
    /// Seeds per variant.
    pub seeds: u64,
    /// One row per variant.
    pub rows: Vec<VariantRow>,
}

fn latch() -> Window {
    Window::Latch
}

fn opt_mean(v: impl Iterator<Item = Option<f64>>) -> Option<f64> {
    let v: Vec<f64> = v.flatten().collect();
    (!v.is_empty()).then(|| v.iter().sum::<f64>() / v.len() as f64)
}

fn aggregate(cfg: &AblateConfig, all: &[Job]) -> Result<Aggregate> {
    let mut rows = Vec::new();
    for &variant in &cfg.variants {
        let mut results = Vec::new();
        for job in all.iter().filter(|j| j.variant == variant) {
            let path = job.dir.join("results.json");
            let text = std::fs::read_to_string(&path)
                .with_context(|| format!("cannot read {}", path.display()))?;
            let r: AdaptResults = serde_json::from_str(&text)
                .with_context(|| format!("{} is not an adapt results file", path.display()))?;
            results.push(r);
        }
        let fs: Vec<f64> = results.iter().map(|r| r.final_success).collect();
        let (mean, ci95) = mean_ci(&fs);
        let avg = |f: &dyn Fn(&AdaptResults) -> f64| {
            results.iter().map(f).sum::<f64>() / results.len().max(1) as f64
        };
        rows.push(VariantRow {
            variant: variant.name().into(),
            mean,
            ci95,
            auc_q_ic: opt_mean(results.iter().map(|r| r.diagnostics.auc_q_ic)),
            auc_q_task: opt_mean(results.iter().map(|r| r.diagnostics.auc_q_task)),
            boundary_chunks: avg(&|r| r.diagnostics.boundary_chunks as f64),
            clean_chunks: avg(&|r| r.diagnostics.clean_chunks as f64),
            interventions_per_episode_last_50: avg(&|r| {
                r.diagnostics.last_50.interventions_per_episode
            }),
            intervention_free_last_50: avg(&|r| r.diagnostics.last_50.intervention_free_fraction),
            wall_s: avg(&|r| r.wall_s),
            curves: results.iter().map(|r| r.curve.clone()).collect(),
            final_success: fs,
        });
    }
    Ok(Aggregate {
        window: cfg.window,
        seeds: cfg.seeds,
        rows,
    })
}

fn pct(v: f64) -> String {
    if v.is_finite() {
        format!("{:.1}", 100.0 * v)
    } else {
        "–".into()
    }
}

fn opt3(v: Option<f64>) -> String {
    v.map(|x| format!("{x:.3}")).unwrap_or_else(|| "–".into())
}

/// The markdown table.
pub fn markdown(a: &Aggregate) -> String {
    let mut s = format!(
        "# {} online adaptation: {} seed(s) per variant\n\n\
         | variant | final success % (mean ± 95% CI) | per seed % | AUC(−Q_ic) | AUC(−Q_task) | boundary / clean chunks | interventions/ep (last 50) | intervention-free (last 50) | wall s/run |\n\
         |---|---|---|---|---|---|---|---|---|\n",
        a.window.name(),
        a.seeds
    );
    for r in &a.rows {
        s.push_str(&format!(
            "| {} | {} ± {} | {} | {} | {} | {:.0} / {:.0} | {:.2} | {}% | {:.0} |\n",
            r.variant,
            pct(r.mean),
            pct(r.ci95),
            r.final_success
                .iter()
                .map(|v| pct(*v))
                .collect::<Vec<_>>()
                .join(", "),
            opt3(r.auc_q_ic),
            opt3(r.auc_q_task),
            r.boundary_chunks,
            r.clean_chunks,
            r.interventions_per_episode_last_50,
            pct(r.intervention_free_last_50),
            r.wall_s
        ));
    }
    s.push_str(
        "\nFinal success: autonomous trials (no operator, no noise, no updates) after the online budget. \
         Curves: `curves_<window>.png` (mean and 95% band over seeds; `torl figures` redraws them).\n",
    );
    s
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
        assert!(!s.steps[0].args.contains(&"--resume".to_string()));
        std::fs::write(rlt2.dir.join("config.json"), "{}").unwrap();
        assert!(step(rlt2).steps[0].args.contains(&"--resume".to_string()));
        // A setting that renames the run is refused before anything runs.
        let renamed =
            |v: Variant, seed: u64| settings(v, seed).map(|c| AdaptConfig { seed: 9, ..c });
        let e = write_run_configs(&cfg, &all, &renamed).unwrap_err();
        assert!(e.to_string().contains("seed 9"), "{e}");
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
