//! `torl ablate-ref`: the reference-model ablation of the paper's left Table 2 and the offline
//! baselines of Table 1. Each variant × training seed is one job of `torl` processes: `train-ref`
//! on the dataset, then `run --policy reference --checkpoint` on each task for the same trials
//! under the same shift (the same start poses for every variant). The aggregate counts successes
//! out of the trials per task, mean and 95% t-interval over seeds, into `ablation.md` and
//! `ablation.json`.
//!
//! Runs live in `<out>/<variant>-s<seed>/{train,cup,latch,egg}/`. Each training run's complete
//! model settings are written into `train/` first ([`TRAIN_CONFIG`]) and the child runs as `torl
//! train-ref --dataset ... --config FILE --out DIR [--resume]`. Re-running the same command skips
//! what is finished and resumes a training run from its checkpoint.

use crate::ablate::mean_ci;
use crate::grid_steps::{Evaluation, run_reference_step, successes, train_ref_step};
use crate::procs;
use crate::rundir::{RunDir, write_atomic};
use crate::train_ref::reference_config;
use anyhow::{Context, Result, bail};
use serde::{Deserialize, Serialize};
use std::path::{Path, PathBuf};
use torl_policy::wrench_ref::config::RefVariant;
use torl_sim::task::Task;

/// What to run (`ablate_ref_config.json`).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct AblateRefConfig {
    /// The dataset directories (merged).
    pub datasets: Vec<PathBuf>,
    /// The variants.
    pub variants: Vec<RefVariant>,
    /// Training seeds 1..=seeds.
    pub seeds: u64,
    /// Variants with another number of seeds than `seeds`.
    #[serde(default)]
    pub seeds_of: Vec<(RefVariant, u64)>,
    /// Actions of each query run before the next (K), for every `run`. Default 10.
    pub steps_per_query: usize,
    /// Scale of the flow's starting noise, for every `run`. Default 1.
    pub flow_noise_scale: f32,
    /// Tasks evaluated.
    pub tasks: Vec<Task>,
    /// Trials per task.
    pub trials: u64,
    /// Seed of the evaluation start poses (the same for every variant).
    pub eval_seed: u64,
    /// Shift preset of the evaluation (None: nominal).
    pub shift: Option<String>,
    /// Parallel processes.
    pub jobs: usize,
    /// Passes over the training episodes (None: the model settings').
    #[serde(default)]
    pub epochs: Option<usize>,
    /// Model settings overriding every variant's defaults (a subset of `WrenchRefConfig`).
    #[serde(default)]
    pub reference_overrides: toml::Table,
}

pub use crate::grid_steps::TRAIN_CONFIG;

impl AblateRefConfig {
    /// Training seeds of `v`.
    pub fn seeds_of(&self, v: RefVariant) -> u64 {
        self.seeds_of
            .iter()
            .find(|(w, _)| *w == v)
            .map_or(self.seeds, |(_, n)| *n)
    }
}

fn run_dir(out: &Path, v: RefVariant, seed: u64) -> PathBuf {
    out.join(format!("{}-s{seed}", v.name()))
}

fn job(cfg: &AblateRefConfig, out: &Path, v: RefVariant, seed: u64) -> procs::Job {
    let dir = run_dir(out, v, seed);
    let train = dir.join("train");
    let mut steps = vec![train_ref_step(&cfg.datasets, &train)];
    for &task in &cfg.tasks {
        let e = Evaluation {
            task,
            trials: cfg.trials,
            eval_seed: cfg.eval_seed,
            steps_per_query: cfg.steps_per_query,
            flow_noise_scale: cfg.flow_noise_scale,
            shift: cfg.shift.as_deref(),
        };
        steps.push(run_reference_step(
            &train.join("model"),
            &e,
            &dir.join(task.name()),
        ));
    }
    procs::Job {
        name: format!("{}-s{seed}", v.name()),
        log: dir.with_extension("log"),
        steps,
    }
}

/// One variant's successes per task.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct RefRow {
    /// The variant.
    pub variant: String,
    /// Per task: successes per seed, their mean and 95% half-width.
    pub tasks: Vec<TaskCell>,
}

/// One table cell.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct TaskCell {
    /// The task.
    pub task: String,
    /// Successes per seed.
    pub successes: Vec<u64>,
    /// Mean successes.
    pub mean: f64,
    /// 95% t-interval half-width over seeds.
    pub ci95: f64,
}

/// `ablation.json`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct RefAggregate {
    /// Trials per task.
    pub trials: u64,
    /// Training seeds.
    pub seeds: u64,
    /// The rows.
    pub rows: Vec<RefRow>,
}

fn aggregate(cfg: &AblateRefConfig, out: &Path) -> Result<RefAggregate> {
    let mut rows = Vec::new();
    for &v in &cfg.variants {
        let mut tasks = Vec::new();
        for task in &cfg.tasks {
            // Cells not run yet (a grid on Slurm, reported while it runs) are left out.
            let s: Vec<u64> = (1..=cfg.seeds_of(v))
                .map(|seed| successes(&run_dir(out, v, seed).join(task.name())))
                .filter_map(Result::transpose)
                .collect::<Result<_>>()?;
            let f: Vec<f64> = s.iter().map(|k| *k as f64).collect();
            let (mean, ci95) = mean_ci(&f);
            tasks.push(TaskCell {
                task: task.name().into(),
                successes: s,
                mean,
                ci95,
            });
        }
        rows.push(RefRow {
            variant: v.name().into(),
            tasks,
        });
    }
    Ok(RefAggregate {
        trials: cfg.trials,
        seeds: cfg.seeds,
        rows,
    })
}

/// The markdown table.
pub fn markdown(a: &RefAggregate, shift: Option<&str>) -> String {
    let Some(first) = a.rows.first() else {
        return String::new();
    };
    let names: Vec<&str> = first.tasks.iter().map(|c| c.task.as_str()).collect();
    let mut s = format!(
        "# Reference ablation: successes out of {} per task, mean ± 95% CI over the training seeds (each seed's in parentheses){}\n\n| variant | {} |\n|---|{}\n",
        a.trials,
        shift.map_or(String::new(), |s| format!(", shift `{s}`")),
        names.join(" | "),
        "---|".repeat(names.len())
    );
    for r in &a.rows {
        let cells: Vec<String> = r
            .tasks
            .iter()
            .map(|c| {
                let per: Vec<String> = c.successes.iter().map(u64::to_string).collect();
                if c.ci95.is_finite() {
                    format!("{:.1} ± {:.1} ({})", c.mean, c.ci95, per.join(", "))
                } else {
                    format!("{:.1} ({})", c.mean, per.join(", "))
                }
            })
            .collect();
        s.push_str(&format!("| {} | {} |\n", r.variant, cells.join(" | ")));
    }
    s
}

/// Runs the grid (skipping what is finished) and aggregates it into `dir`.
pub fn ablate_ref(
    cfg: &AblateRefConfig,
    dir: &RunDir,
    exec: &dyn procs::Executor,
) -> Result<procs::GridRun<RefAggregate>> {
    dir.write_json("ablate_ref_config.json", cfg)?;
    let mut jobs = Vec::new();
    let most = cfg
        .variants
        .iter()
        .map(|v| cfg.seeds_of(*v))
        .max()
        .unwrap_or(0);
    let mut settings = Vec::new();
    for seed in 1..=most {
        for &v in cfg.variants.iter().filter(|v| cfg.seeds_of(**v) >= seed) {
            // Every run's settings are checked before any run starts.
            let reference = reference_config(v, seed, &cfg.reference_overrides, cfg.epochs)
                .with_context(|| format!("the model settings of {}-s{seed}", v.name()))?;
            let text = toml::to_string(&reference).context("cannot write the model settings")?;
            settings.push((run_dir(dir.path(), v, seed).join("train"), text));
            jobs.push(job(cfg, dir.path(), v, seed));
        }
    }
    for (train, text) in &settings {
        std::fs::create_dir_all(train)
            .with_context(|| format!("cannot create {}", train.display()))?;
        if !train.join("results.json").exists() {
            write_atomic(&train.join(TRAIN_CONFIG), text.as_bytes())?;
        }
    }
    match exec.execute(&jobs, "models")? {
        procs::Executed::Submitted(s) => Ok(procs::GridRun::Submitted(s)),
        procs::Executed::Ran { failed } if !failed.is_empty() => {
            bail!("runs failed: {}", failed.join(", "))
        }
        procs::Executed::Ran { .. } => Ok(procs::GridRun::Done(report(dir.path())?)),
    }
}

/// Aggregates whatever has finished in the grid directory `dir` (made by `torl ablate-ref`, run
/// here or on Slurm) into `ablation.json` and `ablation.md`.
pub fn report(dir: &Path) -> Result<RefAggregate> {
    let path = dir.join("ablate_ref_config.json");
    let text = std::fs::read_to_string(&path)
        .with_context(|| format!("cannot read {}", path.display()))?;
    let cfg: AblateRefConfig = serde_json::from_str(&text)
        .with_context(|| format!("{} is not a reference-ablation config", path.display()))?;
    let agg = aggregate(&cfg, dir)?;
    write_atomic(
        &dir.join("ablation.json"),
        &serde_json::to_vec_pretty(&agg)?,
    )?;
    write_atomic(
        &dir.join("ablation.md"),
        markdown(&agg, cfg.shift.as_deref()).as_bytes(),
    )?;
    Ok(agg)
}

#[cfg(test)]
#[allow(clippy::unwrap_used)]
mod tests {
    use super::*;

    fn cfg() -> AblateRefConfig {
        AblateRefConfig {
            datasets: vec!["/data".into()],
            variants: vec![RefVariant::Full, RefVariant::NoMoe],
            seeds: 2,
            seeds_of: Vec::new(),
            steps_per_query: 10,
            flow_noise_scale: 1.0,
            tasks: vec![Task::Latch, Task::Egg],
            trials: 30,
            eval_seed: 1000,
            shift: Some("worn_keeper".into()),
            jobs: 2,
            epochs: Some(4),
            reference_overrides: toml::Table::new(),
        }
    }

    #[test]
    fn a_job_trains_then_runs_every_task_on_the_same_starts_and_resumes_training() {
        let out = std::env::temp_dir().join(format!("torl-ablate-ref-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&out);
        let j = job(&cfg(), &out, RefVariant::NoMoe, 2);
        assert_eq!(j.name, "no-moe-s2");
        assert_eq!(j.steps.len(), 3);
        let train = &j.steps[0].args;
        assert_eq!(train[0], "train-ref");
        assert!(train.windows(2).any(|w| w == ["--dataset", "/data"]));
        let file = out.join("no-moe-s2").join("train").join(TRAIN_CONFIG);
        assert!(
            train
                .windows(2)
                .any(|w| w[0] == "--config" && w[1] == file.display().to_string())
        );
        assert!(!train.contains(&"--resume".to_string()));
        for (step, task) in j.steps[1..].iter().zip(["latch", "egg"]) {
            assert!(step.args.windows(2).any(|w| w == ["--task", task]));
            assert!(step.args.windows(2).any(|w| w == ["--seed", "1000"]));
            assert!(
                step.args
                    .windows(2)
                    .any(|w| w == ["--steps-per-query", "10"])
            );
            assert!(
                step.args
                    .windows(2)
                    .any(|w| w == ["--shift", "worn_keeper"])
            );
            assert!(
                step.done
                    .ends_with(format!("no-moe-s2/{task}/results.json"))
            );
        }
        // A started training run resumes.
        let train_dir = out.join("no-moe-s2").join("train");
        std::fs::create_dir_all(&train_dir).unwrap();
        std::fs::write(train_dir.join("config.json"), "{}").unwrap();
        let j = job(&cfg(), &out, RefVariant::NoMoe, 2);
        assert!(j.steps[0].args_now().contains(&"--resume".to_string()));
    }

    #[test]
    fn every_training_run_gets_its_complete_model_settings() {
        let mut over = toml::Table::new();
        over.insert("d_model".into(), toml::Value::Integer(16));
        let r = reference_config(RefVariant::NoMoe, 2, &over, Some(4)).unwrap();
        assert_eq!(
            (r.variant, r.seed, r.epochs, r.d_model),
            (RefVariant::NoMoe, 2, 4, 16)
        );
        // What train-ref reads back from the file is the same configuration.
        let text = toml::to_string(&r).unwrap();
        let back: toml::Table = toml::from_str(&text).unwrap();
        assert_eq!(
            reference_config(RefVariant::Full, 1, &back, None).unwrap(),
            r
        );
        over.insert("d_modle".into(), toml::Value::Integer(16));
        let e = reference_config(RefVariant::Full, 1, &over, None).unwrap_err();
        assert!(format!("{e:#}").contains("d_modle"), "{e:#}");
    }

    #[test]
    fn a_variant_can_have_its_own_number_of_seeds() {
        let c = AblateRefConfig {
            seeds: 1,
            seeds_of: vec![(RefVariant::NoMoe, 3)],
            ..cfg()
        };
        assert_eq!(c.seeds_of(RefVariant::Full), 1);
        assert_eq!(c.seeds_of(RefVariant::NoMoe), 3);
    }

    #[test]
    fn the_table_has_a_column_per_task_and_a_row_per_variant() {
        let a = RefAggregate {
            trials: 30,
            seeds: 2,
            rows: vec![RefRow {
                variant: "full".into(),
                tasks: vec![TaskCell {
                    task: "latch".into(),
                    successes: vec![20, 22],
                    mean: 21.0,
                    ci95: 12.7,
                }],
            }],
        };
        let md = markdown(&a, Some("worn_keeper"));
        assert!(md.contains("| variant | latch |"), "{md}");
        assert!(md.contains("| full | 21.0 ± 12.7 (20, 22) |"), "{md}");
        assert!(md.contains("out of 30"));
    }
}
