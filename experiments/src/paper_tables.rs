//! `torl paper-tables`: the paper's Table 1 (its rows that run on this testbed's reference) and
//! Table 2 (right) in sim, from one command that survives being killed.
//!
//! # Cells
//! 1. **Adaptation**: every learning variant × window × seed is one `torl adapt` run in
//!    `<out>/adapt/<window>-<variant>-s<seed>/`, its complete settings written there first
//!    (`adapt.toml`, as `torl ablate` does) and the child started with `--resume` once it has
//!    started. `ref-only` ("TORL w/o RL") adapts nothing.
//! 2. **Evaluation**: every variant × seed × task (cup, latch, egg, full) is one `torl evaluate`
//!    in `<out>/eval/<variant>-s<seed>/<task>/`, with that variant's and seed's refiners of the
//!    task's windows, the seed's trial starts (the same for every variant), under the task's shift.
//!
//! Each variant × seed is one chain of processes, its adaptations and then its evaluations (log:
//! `<out>/<variant>-s<seed>.log`), `--jobs` chains at once. A cell is done when its `results.json`
//! exists; the same command again skips done cells, resumes started adaptations and starts the
//! rest, and `status.md` says which cells are done. The tables are written from the done cells at
//! the start and at the end, with the missing ones marked "not run".

use crate::ablate::{adapt_step, mean_ci, write_unfinished};
use crate::adapt::config::{AdaptConfig, Variant, Window};
use crate::adapt::evaluate::{EvaluateResults, task_windows};
use crate::adapt::wilson_interval;
use crate::procs;
use crate::rundir::{RunDir, start_of, write_atomic};
use anyhow::{Context, Result, bail};
use serde::{Deserialize, Serialize};
use std::path::{Path, PathBuf};
use torl_sim::task::Task;

/// The tasks of the tables' columns, in order.
pub const TASKS: [Task; 4] = [Task::Cup, Task::Latch, Task::Egg, Task::Full];

/// What the tables run (`tables_config.json`); a re-run must give the same.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct TablesConfig {
    /// The variants (Table 1: ref-only, rlt, full; Table 2 right: no-wrench, no-ic, full).
    pub variants: Vec<Variant>,
    /// Seeds 1..=seeds.
    pub seeds: u64,
    /// Evaluation trials per cell.
    pub trials: u64,
    /// The learned reference every variant refines (None: the scripted one).
    pub reference_model: Option<PathBuf>,
}

impl TablesConfig {
    /// Whether a directory made with `old` can be continued with these settings: the same, or
    /// more seeds (the cells of seeds 1..=old.seeds are the same runs either way).
    pub fn continues(&self, old: &TablesConfig) -> bool {
        self.seeds >= old.seeds
            && *self
                == (TablesConfig {
                    seeds: self.seeds,
                    ..old.clone()
                })
    }
}

/// One adaptation cell.
#[derive(Debug, Clone)]
struct AdaptCell {
    window: Window,
    variant: Variant,
    seed: u64,
    dir: PathBuf,
}

/// One evaluation cell.
#[derive(Debug, Clone)]
struct EvalCell {
    task: Task,
    variant: Variant,
    seed: u64,
    dir: PathBuf,
}

fn adapt_cells(cfg: &TablesConfig, out: &Path) -> Vec<AdaptCell> {
    let mut v = Vec::new();
    for seed in 1..=cfg.seeds {
        for &variant in cfg.variants.iter().filter(|v| v.learns()) {
            for window in Window::ALL {
                v.push(AdaptCell {
                    window,
                    variant,
                    seed,
                    dir: out.join("adapt").join(format!(
                        "{}-{}-s{seed}",
                        window.name(),
                        variant.name()
                    )),
                });
            }
        }
    }
    v
}

fn eval_cells(cfg: &TablesConfig, out: &Path) -> Vec<EvalCell> {
    let mut v = Vec::new();
    for seed in 1..=cfg.seeds {
        for &variant in &cfg.variants {
            for task in TASKS {
                v.push(EvalCell {
                    task,
                    variant,
                    seed,
                    dir: out
                        .join("eval")
                        .join(format!("{}-s{seed}", variant.name()))
                        .join(task.name()),
                });
            }
        }
    }
    v
}

fn eval_step(cfg: &TablesConfig, c: &EvalCell, adapts: &[AdaptCell]) -> procs::Step {
    let mut args: Vec<String> = vec![
        "evaluate".into(),
        "--task".into(),
        c.task.name().into(),
        "--seed".into(),
        c.seed.to_string(),
        "--trials".into(),
        cfg.trials.to_string(),
        "--jobs".into(),
        "1".into(),
        "--out".into(),
        c.dir.display().to_string(),
    ];
    if let Some(m) = &cfg.reference_model {
        args.extend(["--reference-model".into(), m.display().to_string()]);
    }
    let windows = task_windows(c.task);
    for a in adapts {
        if a.variant == c.variant && a.seed == c.seed && windows.contains(&a.window) {
            args.extend(["--refiner".into(), a.dir.display().to_string()]);
        }
    }
    procs::Step {
        args,
        done: c.dir.join("results.json"),
        resume_in: None,
    }
}

/// One process chain per variant and seed: its adaptations, then its evaluations (so a variant's
/// cells fill in as soon as its own refiners exist).
fn chains(
    cfg: &TablesConfig,
    out: &Path,
    adapts: &[AdaptCell],
    evals: &[EvalCell],
) -> Vec<procs::Job> {
    let mut jobs = Vec::new();
    for seed in 1..=cfg.seeds {
        for &variant in &cfg.variants {
            let mine = |v: Variant, s: u64| v == variant && s == seed;
            let mut steps: Vec<procs::Step> = adapts
                .iter()
                .filter(|c| mine(c.variant, c.seed))
                .map(|c| adapt_step(&c.dir))
                .collect();
            steps.extend(
                evals
                    .iter()
                    .filter(|c| mine(c.variant, c.seed))
                    .map(|c| eval_step(cfg, c, adapts)),
            );
            let name = format!("{}-s{seed}", variant.name());
            jobs.push(procs::Job {
                log: out.join(format!("{name}.log")),
                name,
                steps,
            });
        }
    }
    jobs
}

/// Runs (or continues) the tables in `dir` with `jobs` processes at once; `settings` resolves the
/// configuration of one adaptation (window, variant, seed).
pub fn tables(
    cfg: &TablesConfig,
    dir: &RunDir,
    exec: &dyn procs::Executor,
    settings: &dyn Fn(Window, Variant, u64) -> Result<AdaptConfig>,
) -> Result<procs::GridRun<Tables>> {
    let saved = dir.path().join("tables_config.json");
    if saved.exists() {
        let text = std::fs::read_to_string(&saved)
            .with_context(|| format!("cannot read {}", saved.display()))?;
        let old: TablesConfig = serde_json::from_str(&text)
            .with_context(|| format!("{} is corrupt", saved.display()))?;
        if !cfg.continues(&old) {
            bail!(
                "{} was made with other settings ({}); repeat that command or choose another --out",
                dir.path().display(),
                serde_json::to_string(&old)?
            );
        }
    }
    dir.write_json("tables_config.json", cfg)?;
    let adapts = adapt_cells(cfg, dir.path());
    // Every run's settings, resolved first so a bad setting fails before any run.
    let runs = adapts
        .iter()
        .map(|c| Ok((c.dir.clone(), settings(c.window, c.variant, c.seed)?)))
        .collect::<Result<Vec<_>>>()?;
    write_unfinished(&runs)?;
    let evals = eval_cells(cfg, dir.path());
    for c in &evals {
        if let Some(parent) = c.dir.parent() {
            std::fs::create_dir_all(parent)
                .with_context(|| format!("cannot create {}", parent.display()))?;
        }
    }
    // What is done before this invocation runs anything (after a kill: what survived it).
    write_tables(cfg, dir.path(), &[])?;
    let jobs_list = chains(cfg, dir.path(), &adapts, &evals);
    let failed = match exec.execute(&jobs_list, "variant × seed chains")? {
        procs::Executed::Submitted(s) => return Ok(procs::GridRun::Submitted(s)),
        procs::Executed::Ran { failed } => failed,
    };
    let t = write_tables(cfg, dir.path(), &failed)?;
    if !failed.is_empty() {
        bail!("cells failed: {}", failed.join(", "));
    }
    Ok(procs::GridRun::Done(t))
}

/// Writes the tables of the done cells of the grid in `out` (`tables.json`, `table1.md`,
/// `table2.md`, `status.md` with `failed`, the figures).
fn write_tables(cfg: &TablesConfig, out: &Path, failed: &[String]) -> Result<Tables> {
    let (adapts, evals) = (adapt_cells(cfg, out), eval_cells(cfg, out));
    let t = collect(cfg, &adapts, &evals)?;
    let json = serde_json::to_vec_pretty(&t)?;
    write_atomic(&out.join("tables.json"), &json)?;
    write_atomic(&out.join("table1.md"), table1(&t).as_bytes())?;
    write_atomic(&out.join("table2.md"), table2(&t).as_bytes())?;
    write_atomic(
        &out.join("status.md"),
        status(&adapts, &evals, failed).as_bytes(),
    )?;
    crate::figures::draw_supported(out)?;
    Ok(t)
}

/// Writes the tables of whatever has finished in the grid directory `dir` (made by `torl
/// paper-tables`, run here or on Slurm).
pub fn report(dir: &Path) -> Result<Tables> {
    let path = dir.join("tables_config.json");
    let text = std::fs::read_to_string(&path)
        .with_context(|| format!("cannot read {}", path.display()))?;
    let cfg: TablesConfig = serde_json::from_str(&text)
        .with_context(|| format!("{} is not a tables config", path.display()))?;
    write_tables(&cfg, dir, &[])
}

/// One cell of a table: a variant on a task, over the seeds done.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Cell {
    /// Successes per done seed.
    pub successes: Vec<u64>,
    /// Trials per seed.
    pub trials: u64,
    /// Mean success rate over the done seeds.
    pub mean: f64,
    /// 95% t-interval half-width over seeds (NaN for one seed, written as `null`).
    #[serde(deserialize_with = "nan_if_null")]
    pub ci95: f64,
    /// 95% Wilson interval of the pooled successes.
    pub wilson: [f64; 2],
    /// Mean over seeds of the mean time of a successful trial, s.
    pub mean_success_s: Option<f64>,
    /// Mean successes per hour of robot time.
    pub successes_per_hour: f64,
}

/// Reads a float that JSON holds as `null` when it was NaN.
fn nan_if_null<'de, D: serde::Deserializer<'de>>(d: D) -> std::result::Result<f64, D::Error> {
    Ok(Option::<f64>::deserialize(d)?.unwrap_or(f64::NAN))
}

/// `tables.json`: per variant, one cell per task (None: no seed done).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Tables {
    /// Seeds asked for.
    pub seeds: u64,
    /// Rows: variant name and its cells in [`TASKS`] order.
    pub rows: Vec<(String, Vec<Option<Cell>>)>,
    /// Mean wall time of an adaptation per window, s, over the done runs.
    pub adapt_wall_s: Vec<(String, f64, usize)>,
}

fn collect(cfg: &TablesConfig, adapts: &[AdaptCell], evals: &[EvalCell]) -> Result<Tables> {
    let mut rows = Vec::new();
    for &variant in &cfg.variants {
        let mut cells = Vec::new();
        for task in TASKS {
            let mut results = Vec::new();
            for c in evals
                .iter()
                .filter(|c| c.variant == variant && c.task == task)
            {
                let path = c.dir.join("results.json");
                if !path.exists() {
                    continue;
                }
                let text = std::fs::read_to_string(&path)
                    .with_context(|| format!("cannot read {}", path.display()))?;
                let r: EvaluateResults = serde_json::from_str(&text)
                    .with_context(|| format!("{} is not an evaluation", path.display()))?;
                results.push(r);
            }
            cells.push((!results.is_empty()).then(|| cell(&results, cfg.trials)));
        }
        rows.push((variant.name().to_owned(), cells));
    }
    let mut adapt_wall_s = Vec::new();
    for w in Window::ALL {
        let walls: Vec<f64> = adapts
            .iter()
            .filter(|c| c.window == w)
            .filter_map(|c| {
                let text = std::fs::read_to_string(c.dir.join("results.json")).ok()?;
                let v: serde_json::Value = serde_json::from_str(&text).ok()?;
                v.get("wall_s")?.as_f64()
            })
            .collect();
        let n = walls.len();
        let mean = if n > 0 {
            walls.iter().sum::<f64>() / n as f64
        } else {
            0.0
        };
        adapt_wall_s.push((w.name().to_owned(), mean, n));
    }
    Ok(Tables {
        seeds: cfg.seeds,
        rows,
        adapt_wall_s,
    })
}

fn cell(results: &[EvaluateResults], trials: u64) -> Cell {
    let successes: Vec<u64> = results.iter().map(|r| r.evaluation.successes).collect();
    let rates: Vec<f64> = results.iter().map(|r| r.success).collect();
    let (mean, ci95) = mean_ci(&rates);
    let times: Vec<f64> = results.iter().filter_map(|r| r.mean_success_s).collect();
    let pooled: u64 = successes.iter().sum();
    Cell {
        wilson: wilson_interval(pooled, trials * results.len() as u64),
        trials,
        mean,
        ci95,
        mean_success_s: (!times.is_empty()).then(|| times.iter().sum::<f64>() / times.len() as f64),
        successes_per_hour: results.iter().map(|r| r.successes_per_hour).sum::<f64>()
            / results.len() as f64,
        successes,
    }
}

fn show(c: &Option<Cell>) -> String {
    match c {
        None => "not run".into(),
        Some(c) => {
            let per_seed = c
                .successes
                .iter()
                .map(|k| format!("{k}/{}", c.trials))
                .collect::<Vec<_>>()
                .join(", ");
            let ci = if c.ci95.is_finite() {
                format!(" ± {:.1}", 30.0 * c.ci95)
            } else {
                String::new()
            };
            format!(
                "{:.1}{ci}/30 ({per_seed}; Wilson {:.0}–{:.0}%)",
                30.0 * c.mean,
                100.0 * c.wilson[0],
                100.0 * c.wilson[1]
            )
        }
    }
}

fn row<'a>(t: &'a Tables, variant: &str) -> Option<&'a Vec<Option<Cell>>> {
    t.rows.iter().find(|(v, _)| v == variant).map(|(_, c)| c)
}

/// The paper's Table 1 rows this testbed runs, with the paper's numbers beside them.
pub fn table1(t: &Tables) -> String {
    let mut s = format!(
        "# Table 1 in sim: {} seed(s)\n\n\
         Successes out of 30 scaled from each seed's trials: mean ± 95% t-interval over seeds, per seed, \
         and the pooled Wilson interval. FT time: mean time of a successful full-task trial (simulated s). \
         The paper's numbers are real-robot results, shown for the direction only.\n\n\
         | method | Cup | Latch | Egg | FT success | FT avg time (s) | FT successes/h | paper (Cup, Latch, Egg, FT, time) |\n\
         |---|---|---|---|---|---|---|---|\n",
        t.seeds
    );
    let paper = [
        ("ref-only", "TORL w/o RL", "25, 23, 25, 21, 191.91"),
        ("rlt", "RLT", "26, 25, 25, 23, 175.23"),
        ("full", "TORL", "30, 29, 30, 28, 165.45"),
    ];
    for (v, name, p) in paper {
        let Some(cells) = row(t, v) else { continue };
        let ft = &cells[3];
        s.push_str(&format!(
            "| {name} (`{v}`) | {} | {} | {} | {} | {} | {} | {p} |\n",
            show(&cells[0]),
            show(&cells[1]),
            show(&cells[2]),
            show(ft),
            ft.as_ref()
                .and_then(|c| c.mean_success_s)
                .map_or("–".into(), |x| format!("{x:.1}")),
            ft.as_ref()
                .map_or("–".into(), |c| format!("{:.1}", c.successes_per_hour)),
        ));
    }
    s.push_str(
        "\nThe offline rows (π0.5-, TA-VLA- and ForceVLA-like references) are reference variants, not \
         online ones: `torl ablate-ref` runs them on the learned reference.\n",
    );
    s
}

/// The paper's Table 2 (right): the online ablation on the subtasks.
pub fn table2(t: &Tables) -> String {
    let mut s = format!(
        "# Table 2 (right) in sim: {} seed(s)\n\n\
         | configuration | Cup | Latch | Egg | paper (Cup, Latch, Egg) |\n|---|---|---|---|---|\n",
        t.seeds
    );
    let paper = [
        ("no-wrench", "w/o wrench context", "27, 27, 26"),
        ("no-ic", "w/o IC critic", "27, 26, 28"),
        ("full", "full", "30, 29, 30"),
    ];
    for (v, name, p) in paper {
        let Some(cells) = row(t, v) else { continue };
        s.push_str(&format!(
            "| {name} (`{v}`) | {} | {} | {} | {p} |\n",
            show(&cells[0]),
            show(&cells[1]),
            show(&cells[2])
        ));
    }
    s
}

fn status(adapts: &[AdaptCell], evals: &[EvalCell], failed: &[String]) -> String {
    let done = |d: &Path| d.join("results.json").exists();
    let mut s = format!(
        "# Cells\n\nadaptations done: {} of {}; evaluations done: {} of {}\n\n",
        adapts.iter().filter(|c| done(&c.dir)).count(),
        adapts.len(),
        evals.iter().filter(|c| done(&c.dir)).count(),
        evals.len()
    );
    for c in adapts {
        let state = if done(&c.dir) {
            "done"
        } else if start_of(&c.dir).is_resume() {
            "started (resumes)"
        } else {
            "to do"
        };
        s.push_str(&format!(
            "- adapt {} {} s{}: {state}\n",
            c.window.name(),
            c.variant.name(),
            c.seed
        ));
    }
    for c in evals {
        let state = if done(&c.dir) { "done" } else { "to do" };
        s.push_str(&format!(
            "- evaluate {} {} s{}: {state}\n",
            c.task.name(),
            c.variant.name(),
            c.seed
        ));
    }
    if !failed.is_empty() {
        s.push_str(&format!("\nfailed this time: {}\n", failed.join(", ")));
    }
    s
}

#[cfg(test)]
mod tests {
    use super::*;

    fn cfg(seeds: u64, trials: u64) -> TablesConfig {
        TablesConfig {
            variants: vec![Variant::RefOnly, Variant::Full],
            seeds,
            trials,
            reference_model: None,
        }
    }

    #[test]
    fn a_directory_continues_with_the_same_settings_or_more_seeds_only() {
        assert!(cfg(1, 30).continues(&cfg(1, 30)));
        assert!(
            cfg(3, 30).continues(&cfg(1, 30)),
            "more seeds extend the tables"
        );
        assert!(
            !cfg(1, 30).continues(&cfg(3, 30)),
            "fewer seeds would hide done cells"
        );
        assert!(
            !cfg(3, 10).continues(&cfg(1, 30)),
            "other trials are other cells"
        );
        let mut other = cfg(1, 30);
        other.variants.push(Variant::Rlt);
        assert!(!other.continues(&cfg(1, 30)));
    }
}
