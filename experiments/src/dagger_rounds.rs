//! `torl dagger`: the DAgger-style relabelling protocol of docs/design.md §6.1.2 as one
//! resumable grid. Per training seed it is a chain of `torl` children: round 0 trains the learned
//! reference on the demonstrations (the paper's recipe); round r collects episodes in which the
//! model of round r − 1 drives and the privileged expert takes over (`collect --dagger`), then
//! trains from scratch on the demonstrations and every round's collection so far; every round's
//! model is evaluated in closed loop at each flow-noise scale, on the nominal scene and, when set,
//! under a shift, on the same start poses. Seeds are independent chains (one job each, local or
//! on Slurm); re-running the command skips what is finished and resumes what was started.
//!
//! Runs live in `<out>/s<seed>/r<round>/{train,data,eval-n<noise>[-<shift>]}/`; the aggregate,
//! successes per round and evaluation with mean and 95% t-interval over seeds, is written to
//! `dagger.json` and `dagger.md`, from whatever has finished (`torl report` redraws it).

use crate::ablate::mean_ci;
use crate::collect::{CollectSummary, SUMMARY};
use crate::grid_steps::{Evaluation, TRAIN_CONFIG, run_reference_step, successes, train_ref_step};
use crate::procs::{self, Job, Step};
use crate::rundir::{RunDir, write_atomic};
use crate::train_ref::reference_config;
use anyhow::{Context, Result, bail};
use serde::{Deserialize, Serialize};
use std::path::{Path, PathBuf};
use torl_policy::wrench_ref::config::RefVariant;
use torl_sim::task::Task;

/// The grid's settings (`dagger_config.json`).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct DaggerConfig {
    /// The task demonstrated, collected and evaluated.
    pub task: Task,
    /// The demonstration datasets every round trains on (absolute paths).
    pub demos: Vec<PathBuf>,
    /// Relabelling rounds after the recipe's round 0 (≥ 1).
    pub rounds: u32,
    /// Training seeds 1..=seeds, one chain each.
    pub seeds: u64,
    /// Episodes collected per round.
    pub episodes: u64,
    /// Actions of each query run before the next (K), in collection and evaluation.
    pub steps_per_query: usize,
    /// Flow-noise scales each model is evaluated at (the collections sample at the first).
    pub flow_noise_scales: Vec<f32>,
    /// Trials per evaluation.
    pub trials: u64,
    /// Seed of the evaluation start poses (the same for every model).
    pub eval_seed: u64,
    /// A shift preset each model is also evaluated under (None: nominal only).
    pub shift: Option<String>,
    /// Passes over the training episodes (None: the model settings').
    pub epochs: Option<usize>,
    /// Model settings overriding the defaults (a subset of `WrenchRefConfig`).
    pub reference_overrides: toml::Table,
    /// `collect --takeover` TOML (None: the defaults).
    pub takeover: Option<PathBuf>,
    /// Parallel processes (chains at once).
    pub jobs: usize,
}

/// Round `round` of seed `seed`'s chain.
fn round_dir(out: &Path, seed: u64, round: u32) -> PathBuf {
    out.join(format!("s{seed}")).join(format!("r{round}"))
}

/// The run seed of seed `seed`'s round-`round` collection, `1000 (seed − 1) + 3 + round`:
/// distinct for every (seed, round) below 997 rounds, so no two collections share start poses or
/// take-over schedules, and clear of the run seeds 1 and 2 that the documented demonstration
/// commands use (seed 1's rounds collect with 4, 5, ..., as docs/design.md §6.1.2 did).
pub fn collection_seed(seed: u64, round: u32) -> u64 {
    1000 * seed.saturating_sub(1) + 3 + u64::from(round)
}

/// One evaluation column: a flow-noise scale, with or without the shift.
#[derive(Debug, Clone, PartialEq)]
struct Column<'a> {
    noise: f32,
    shift: Option<&'a str>,
}

impl Column<'_> {
    fn dir_name(&self) -> String {
        match self.shift {
            Some(s) => format!("eval-n{}-{s}", self.noise),
            None => format!("eval-n{}", self.noise),
        }
    }

    fn title(&self) -> String {
        match self.shift {
            Some(s) => format!("noise {}, {s}", self.noise),
            None => format!("noise {}", self.noise),
        }
    }
}

fn columns(cfg: &DaggerConfig) -> Vec<Column<'_>> {
    let shifts = std::iter::once(None).chain(cfg.shift.as_deref().map(Some));
    shifts
        .flat_map(|shift| {
            cfg.flow_noise_scales
                .iter()
                .map(move |&noise| Column { noise, shift })
        })
        .collect()
}

/// `torl collect --dagger` of round `round`, driven by the model of `learner`.
fn collect_step(cfg: &DaggerConfig, seed: u64, round: u32, learner: &Path, data: &Path) -> Step {
    let mut args: Vec<String> = [
        "collect",
        "--task",
        cfg.task.name(),
        "--episodes",
        &cfg.episodes.to_string(),
        "--seed",
        &collection_seed(seed, round).to_string(),
        "--dagger",
        &learner.display().to_string(),
        "--steps-per-query",
        &cfg.steps_per_query.to_string(),
        "--flow-noise-scale",
        &cfg.flow_noise_scales[0].to_string(),
        "--jobs",
        "1",
        "--out",
        &data.display().to_string(),
    ]
    .map(String::from)
    .to_vec();
    if let Some(t) = &cfg.takeover {
        args.extend(["--takeover".into(), t.display().to_string()]);
    }
    Step {
        args,
        done: data.join(SUMMARY),
        resume_in: Some(data.to_path_buf()),
    }
}

/// Seed `seed`'s chain: round 0 trained and evaluated, then each round collected, trained and
/// evaluated, in order.
fn job(cfg: &DaggerConfig, out: &Path, seed: u64) -> Job {
    let mut steps = Vec::new();
    let mut datasets = cfg.demos.clone();
    for round in 0..=cfg.rounds {
        let dir = round_dir(out, seed, round);
        if round > 0 {
            let learner = round_dir(out, seed, round - 1).join("train").join("model");
            let data = dir.join("data");
            steps.push(collect_step(cfg, seed, round, &learner, &data));
            datasets.push(data);
        }
        let train = dir.join("train");
        steps.push(train_ref_step(&datasets, &train));
        for c in columns(cfg) {
            let e = Evaluation {
                task: cfg.task,
                trials: cfg.trials,
                eval_seed: cfg.eval_seed,
                steps_per_query: cfg.steps_per_query,
                flow_noise_scale: c.noise,
                shift: c.shift,
            };
            steps.push(run_reference_step(
                &train.join("model"),
                &e,
                &dir.join(c.dir_name()),
            ));
        }
    }
    Job {
        name: format!("s{seed}"),
        log: out.join(format!("s{seed}.log")),
        steps,
    }
}

/// One round over the seeds.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct RoundRow {
    /// 0: the paper's recipe; r ≥ 1: after r relabelling rounds.
    pub round: u32,
    /// Successes of the round's collection, per seed that finished it (none for round 0).
    pub collected_successes: Vec<u64>,
    /// One cell per evaluation column.
    pub cells: Vec<Cell>,
}

/// One evaluation over the seeds.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Cell {
    /// The column: `noise N` or `noise N, SHIFT`.
    pub column: String,
    /// Successes per seed that finished it.
    pub successes: Vec<u64>,
    /// Mean successes.
    pub mean: f64,
    /// 95% t-interval half-width over seeds (NaN, written as null, below two seeds).
    pub ci95: f64,
}

/// `dagger.json`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct DaggerAggregate {
    /// The task.
    pub task: String,
    /// Trials per evaluation.
    pub trials: u64,
    /// Episodes per collection.
    pub episodes: u64,
    /// Seeds asked for.
    pub seeds: u64,
    /// Round 0, then each relabelling round.
    pub rows: Vec<RoundRow>,
}

fn collected(data: &Path) -> Result<Option<u64>> {
    let path = data.join(SUMMARY);
    if !path.exists() {
        return Ok(None);
    }
    let text = std::fs::read_to_string(&path)
        .with_context(|| format!("cannot read {}", path.display()))?;
    let s: CollectSummary = serde_json::from_str(&text)
        .with_context(|| format!("{} is not a collection's summary", path.display()))?;
    Ok(Some(s.successes as u64))
}

fn aggregate(cfg: &DaggerConfig, out: &Path) -> Result<DaggerAggregate> {
    let seeds = || 1..=cfg.seeds;
    let mut rows = Vec::new();
    for round in 0..=cfg.rounds {
        let collected_successes = match round {
            0 => Vec::new(),
            _ => seeds()
                .map(|s| collected(&round_dir(out, s, round).join("data")))
                .filter_map(Result::transpose)
                .collect::<Result<_>>()?,
        };
        let mut cells = Vec::new();
        for c in columns(cfg) {
            let per: Vec<u64> = seeds()
                .map(|s| successes(&round_dir(out, s, round).join(c.dir_name())))
                .filter_map(Result::transpose)
                .collect::<Result<_>>()?;
            let f: Vec<f64> = per.iter().map(|k| *k as f64).collect();
            let (mean, ci95) = mean_ci(&f);
            cells.push(Cell {
                column: c.title(),
                successes: per,
                mean,
                ci95,
            });
        }
        rows.push(RoundRow {
            round,
            collected_successes,
            cells,
        });
    }
    Ok(DaggerAggregate {
        task: cfg.task.name().into(),
        trials: cfg.trials,
        episodes: cfg.episodes,
        seeds: cfg.seeds,
        rows,
    })
}

fn cell_text(successes: &[u64], mean: f64, ci95: f64) -> String {
    let per: Vec<String> = successes.iter().map(u64::to_string).collect();
    match (successes.len(), ci95.is_finite()) {
        (0, _) => "—".into(),
        (_, true) => format!("{mean:.1} ± {ci95:.1} ({})", per.join(", ")),
        (_, false) => format!("{mean:.1} ({})", per.join(", ")),
    }
}

/// The markdown table: a row per round, the collection's successes, then a column per
/// evaluation; each cell the mean ± 95% CI over the seeds that finished it, each seed's in
/// parentheses, "—" where none has.
pub fn markdown(a: &DaggerAggregate) -> String {
    let Some(first) = a.rows.first() else {
        return String::new();
    };
    let titles: Vec<&str> = first.cells.iter().map(|c| c.column.as_str()).collect();
    let mut s = format!(
        "# DAgger-style relabelling, {}: successes out of {} trials, mean ± 95% CI over the training seeds (each seed's in parentheses)\n\n| round | collected (of {}) | {} |\n|---|---|{}\n",
        a.task,
        a.trials,
        a.episodes,
        titles.join(" | "),
        "---|".repeat(titles.len())
    );
    for r in &a.rows {
        let name = match r.round {
            0 => "0 (the paper's recipe)".to_string(),
            n => n.to_string(),
        };
        let collected = match r.round {
            0 => "—".to_string(),
            _ => {
                let f: Vec<f64> = r.collected_successes.iter().map(|k| *k as f64).collect();
                let (m, ci) = mean_ci(&f);
                cell_text(&r.collected_successes, m, ci)
            }
        };
        let cells: Vec<String> = r
            .cells
            .iter()
            .map(|c| cell_text(&c.successes, c.mean, c.ci95))
            .collect();
        s.push_str(&format!(
            "| {name} | {collected} | {} |\n",
            cells.join(" | ")
        ));
    }
    s
}

/// The file holding the grid's settings in its directory.
pub const CONFIG_FILE: &str = "dagger_config.json";

/// Runs the grid in `dir` (skipping what is finished) and aggregates it.
pub fn dagger(
    cfg: &DaggerConfig,
    dir: &RunDir,
    exec: &dyn procs::Executor,
) -> Result<procs::GridRun<DaggerAggregate>> {
    if cfg.rounds == 0 || cfg.seeds == 0 || cfg.flow_noise_scales.is_empty() {
        bail!("a DAgger grid needs at least one round, one seed and one flow-noise scale");
    }
    let saved = dir.path().join(CONFIG_FILE);
    if saved.exists() {
        let text = std::fs::read_to_string(&saved)
            .with_context(|| format!("cannot read {}", saved.display()))?;
        let before: DaggerConfig = serde_json::from_str(&text)
            .with_context(|| format!("{} is not a DAgger grid's settings", saved.display()))?;
        // The number of processes may change between runs of the same grid.
        if (DaggerConfig {
            jobs: cfg.jobs,
            ..before
        }) != *cfg
        {
            bail!(
                "{} holds a DAgger grid with other settings; repeat its command or choose another --out",
                dir.path().display()
            );
        }
    }
    dir.write_json(CONFIG_FILE, cfg)?;
    // Every training run's settings are resolved (and refused) before any run starts.
    let mut settings = Vec::new();
    for seed in 1..=cfg.seeds {
        let reference =
            reference_config(RefVariant::Full, seed, &cfg.reference_overrides, cfg.epochs)
                .with_context(|| format!("the model settings of seed {seed}"))?;
        let text = toml::to_string(&reference).context("cannot write the model settings")?;
        for round in 0..=cfg.rounds {
            settings.push((
                round_dir(dir.path(), seed, round).join("train"),
                text.clone(),
            ));
        }
    }
    for (train, text) in &settings {
        std::fs::create_dir_all(train)
            .with_context(|| format!("cannot create {}", train.display()))?;
        if !train.join("results.json").exists() {
            write_atomic(&train.join(TRAIN_CONFIG), text.as_bytes())?;
        }
    }
    let jobs: Vec<Job> = (1..=cfg.seeds).map(|s| job(cfg, dir.path(), s)).collect();
    match exec.execute(&jobs, "chains")? {
        procs::Executed::Submitted(s) => Ok(procs::GridRun::Submitted(s)),
        procs::Executed::Ran { failed } if !failed.is_empty() => {
            bail!("chains failed: {}", failed.join(", "))
        }
        procs::Executed::Ran { .. } => Ok(procs::GridRun::Done(report(dir.path())?)),
    }
}

/// Aggregates whatever has finished in the grid directory `dir` (made by `torl dagger`, run here
/// or on Slurm) into `dagger.json` and `dagger.md`.
pub fn report(dir: &Path) -> Result<DaggerAggregate> {
    let path = dir.join(CONFIG_FILE);
    let text = std::fs::read_to_string(&path)
        .with_context(|| format!("cannot read {}", path.display()))?;
    let cfg: DaggerConfig = serde_json::from_str(&text)
        .with_context(|| format!("{} is not a DAgger grid's settings", path.display()))?;
    let agg = aggregate(&cfg, dir)?;
    write_atomic(&dir.join("dagger.json"), &serde_json::to_vec_pretty(&agg)?)?;
    write_atomic(&dir.join("dagger.md"), markdown(&agg).as_bytes())?;
    Ok(agg)
}

#[cfg(test)]
#[allow(clippy::unwrap_used)]
mod tests {
    use super::*;

    fn cfg() -> DaggerConfig {
        DaggerConfig {
            task: Task::Egg,
            demos: vec!["/demos".into()],
            rounds: 2,
            seeds: 3,
            episodes: 150,
            steps_per_query: 10,
            flow_noise_scales: vec![1.0, 0.0],
            trials: 30,
            eval_seed: 1000,
            shift: Some("egg_windows".into()),
            epochs: Some(80),
            reference_overrides: toml::Table::new(),
            takeover: None,
            jobs: 2,
        }
    }

    fn arg<'a>(step: &'a Step, flag: &str) -> Option<&'a str> {
        step.args
            .windows(2)
            .find(|w| w[0] == flag)
            .map(|w| w[1].as_str())
    }

    #[test]
    fn each_round_trains_on_the_demos_and_every_collection_so_far_driven_by_the_last_model() {
        let out = Path::new("/grid");
        let j = job(&cfg(), out, 2);
        let kinds: Vec<&str> = j.steps.iter().map(|s| s.args[0].as_str()).collect();
        let round = ["train-ref", "run", "run", "run", "run"];
        let collect_round: Vec<&str> = std::iter::once("collect").chain(round).collect();
        assert_eq!(kinds, [&round[..], &collect_round, &collect_round].concat());
        let trains: Vec<&Step> = j
            .steps
            .iter()
            .filter(|s| s.args[0] == "train-ref")
            .collect();
        for (r, t) in trains.iter().enumerate() {
            let datasets: Vec<&str> = t
                .args
                .windows(2)
                .filter(|w| w[0] == "--dataset")
                .map(|w| w[1].as_str())
                .collect();
            let mut want = vec!["/demos".to_string()];
            want.extend((1..=r).map(|k| format!("/grid/s2/r{k}/data")));
            assert_eq!(datasets, want, "round {r}");
        }
        let collects: Vec<&Step> = j.steps.iter().filter(|s| s.args[0] == "collect").collect();
        for (i, c) in collects.iter().enumerate() {
            let r = i + 1;
            let learner = format!("/grid/s2/r{}/train/model", r - 1);
            assert_eq!(arg(c, "--dagger"), Some(learner.as_str()));
            assert_eq!(
                arg(c, "--seed"),
                Some(collection_seed(2, r as u32).to_string().as_str())
            );
            assert!(c.done.ends_with(format!("s2/r{r}/data/{SUMMARY}")));
        }
    }

    #[test]
    fn every_model_is_evaluated_at_each_noise_nominal_and_shifted_on_the_same_starts() {
        let j = job(&cfg(), Path::new("/grid"), 1);
        let runs: Vec<&Step> = j.steps.iter().filter(|s| s.args[0] == "run").collect();
        assert_eq!(runs.len(), 3 * 4);
        for r in &runs {
            assert_eq!(arg(r, "--seed"), Some("1000"));
            assert_eq!(arg(r, "--steps-per-query"), Some("10"));
        }
        let first: Vec<(Option<&str>, Option<&str>)> = runs[..4]
            .iter()
            .map(|r| (arg(r, "--flow-noise-scale"), arg(r, "--shift")))
            .collect();
        assert_eq!(
            first,
            [
                (Some("1"), None),
                (Some("0"), None),
                (Some("1"), Some("egg_windows")),
                (Some("0"), Some("egg_windows"))
            ]
        );
    }

    #[test]
    fn collection_seeds_differ_across_seeds_and_rounds_and_from_the_demos() {
        let mut all: Vec<u64> = (1..=5)
            .flat_map(|s| (1..=9).map(move |r| collection_seed(s, r)))
            .collect();
        let n = all.len();
        all.sort_unstable();
        all.dedup();
        assert_eq!(all.len(), n);
        assert!(all.iter().all(|s| *s > 2));
        assert_eq!((collection_seed(1, 1), collection_seed(1, 2)), (4, 5));
    }

    #[test]
    fn the_table_has_a_row_per_round_and_marks_cells_not_run_yet() {
        let a = DaggerAggregate {
            task: "egg".into(),
            trials: 30,
            episodes: 150,
            seeds: 2,
            rows: vec![
                RoundRow {
                    round: 0,
                    collected_successes: vec![],
                    cells: vec![Cell {
                        column: "noise 1".into(),
                        successes: vec![0, 2],
                        mean: 1.0,
                        ci95: 12.7,
                    }],
                },
                RoundRow {
                    round: 1,
                    collected_successes: vec![45],
                    cells: vec![Cell {
                        column: "noise 1".into(),
                        successes: vec![],
                        mean: f64::NAN,
                        ci95: f64::NAN,
                    }],
                },
            ],
        };
        let md = markdown(&a);
        assert!(
            md.contains("| round | collected (of 150) | noise 1 |"),
            "{md}"
        );
        assert!(
            md.contains("| 0 (the paper's recipe) | — | 1.0 ± 12.7 (0, 2) |"),
            "{md}"
        );
        assert!(md.contains("| 1 | 45.0 (45) | — |"), "{md}");
    }
}
