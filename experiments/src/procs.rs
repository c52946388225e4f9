//! A pool of `torl` child processes for the grid commands (`ablate`, `ablate-ref`,
//! `paper-tables`): jobs of one or more steps, up to `parallel` jobs at once, each step skipped when
//! its output already exists, so re-running a grid command picks up where it stopped. A job is also
//! what one Slurm array task runs ([`run_job`], `torl grid-task`), from its JSON file.

use anyhow::{Context, Result, bail};
use indicatif::ProgressBar;
use serde::{Deserialize, Serialize};
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};

/// One `torl` invocation of a job.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Step {
    /// The arguments.
    pub args: Vec<String>,
    /// The file whose existence means the step is done.
    pub done: PathBuf,
    /// A run directory: when it holds a started run (`config.json`) as the step starts, the step
    /// continues it (`--resume` is added), so a killed or requeued step resumes.
    #[serde(default)]
    pub resume_in: Option<PathBuf>,
}

impl Step {
    /// The arguments as the step starts now.
    pub fn args_now(&self) -> Vec<String> {
        let mut a = self.args.clone();
        if self
            .resume_in
            .as_ref()
            .is_some_and(|d| crate::rundir::start_of(d).is_resume())
        {
            a.push("--resume".into());
        }
        a
    }
}

/// A sequence of steps with one log.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Job {
    /// The name shown in the progress bar and in failures.
    pub name: String,
    /// Stdout and stderr of every step, appended.
    pub log: PathBuf,
    /// The steps, run in order.
    pub steps: Vec<Step>,
}

impl Job {
    fn next_step(&self, from: usize) -> Option<usize> {
        (from..self.steps.len()).find(|&i| !self.steps[i].done.exists())
    }
}

fn spawn(exe: &Path, job: &Job, step: usize) -> Result<Child> {
    let log = std::fs::OpenOptions::new()
        .create(true)
        .append(true)
        .open(&job.log)
        .with_context(|| format!("cannot open the log {}", job.log.display()))?;
    Command::new(exe)
        .args(job.steps[step].args_now())
        .env("RAYON_NUM_THREADS", "1")
        .stdin(Stdio::null())
        .stdout(log.try_clone()?)
        .stderr(log)
        .spawn()
        .with_context(|| format!("cannot start {}", exe.display()))
}

/// Runs `jobs` with `exe`, `parallel` at once; the bar counts finished jobs. Returns the jobs that
/// failed, each with its exit status and log.
pub fn run_jobs(
    exe: &Path,
    jobs: &[Job],
    parallel: usize,
    bar: &ProgressBar,
) -> Result<Vec<String>> {
    let mut todo: Vec<&Job> = jobs.iter().rev().collect();
    let mut running: Vec<(&Job, usize, Child)> = Vec::new();
    let mut failed = Vec::new();
    while !todo.is_empty() || !running.is_empty() {
        while running.len() < parallel.max(1) {
            let Some(job) = todo.pop() else { break };
            match job.next_step(0) {
                Some(step) => running.push((job, step, spawn(exe, job, step)?)),
                None => bar.inc(1),
            }
        }
        bar.set_message(
            running
                .iter()
                .map(|(j, _, _)| j.name.as_str())
                .collect::<Vec<_>>()
                .join(", "),
        );
        std::thread::sleep(std::time::Duration::from_millis(500));
        let mut still = Vec::new();
        for (job, step, mut child) in running {
            match child.try_wait()? {
                None => still.push((job, step, child)),
                Some(status) if !status.success() => {
                    failed.push(format!(
                        "{} ({status}; see {})",
                        job.name,
                        job.log.display()
                    ));
                    bar.inc(1);
                }
                Some(_) => match job.next_step(step + 1) {
                    Some(next) => still.push((job, next, spawn(exe, job, next)?)),
                    None => bar.inc(1),
                },
            }
        }
        running = still;
    }
    Ok(failed)
}

/// Runs `job`'s unfinished steps with `exe`, one after the other, in this process's turn (what a
/// Slurm array task does); an error names the step that failed and the log.
pub fn run_job(exe: &Path, job: &Job) -> Result<()> {
    let mut from = 0;
    while let Some(step) = job.next_step(from) {
        let status = spawn(exe, job, step)?
            .wait()
            .with_context(|| format!("waiting for step {} of {}", step + 1, job.name))?;
        if !status.success() {
            bail!(
                "{} step {} failed ({status}; see {})",
                job.name,
                step + 1,
                job.log.display()
            );
        }
        from = step + 1;
    }
    Ok(())
}

/// What executing a grid's jobs did.
#[derive(Debug, Clone, PartialEq)]
pub enum Executed {
    /// They ran here; these failed (each with its status and log).
    Ran {
        /// The failed jobs.
        failed: Vec<String>,
    },
    /// They were handed to a scheduler that runs them later (`crate::slurm`).
    Submitted(crate::slurm::Submission),
}

/// What a grid command did.
#[derive(Debug, Clone, PartialEq)]
pub enum GridRun<T> {
    /// Its jobs ran here; their aggregate.
    Done(T),
    /// Its jobs were handed to a scheduler (`torl report` aggregates them once they finish).
    Submitted(crate::slurm::Submission),
}

/// Where a grid's jobs execute: here ([`Local`]) or on a cluster (`crate::slurm::Slurm`).
pub trait Executor {
    /// Executes `jobs` (finished ones are skipped); `what` names the jobs in progress output.
    fn execute(&self, jobs: &[Job], what: &str) -> Result<Executed>;
}

/// Child processes of `exe` on this machine, `parallel` jobs at once, with a progress bar.
#[derive(Debug, Clone)]
pub struct Local {
    /// The `torl` executable.
    pub exe: PathBuf,
    /// Jobs at once.
    pub parallel: usize,
}

impl Local {
    /// This executable, `parallel` jobs at once.
    pub fn here(parallel: usize) -> Result<Self> {
        Ok(Local {
            exe: std::env::current_exe().context("cannot find the torl executable")?,
            parallel,
        })
    }
}

impl Executor for Local {
    fn execute(&self, jobs: &[Job], what: &str) -> Result<Executed> {
        let bar = ProgressBar::new(jobs.len() as u64);
        let template = format!("{{bar:30}} {{pos}}/{{len}} {what}  {{msg}}  {{elapsed}}");
        if let Ok(style) = indicatif::ProgressStyle::with_template(&template) {
            bar.set_style(style);
        }
        let failed = run_jobs(&self.exe, jobs, self.parallel, &bar)?;
        bar.finish_and_clear();
        Ok(Executed::Ran { failed })
    }
}
