//! The options every grid command shares ([`GridArgs`]: `--jobs`, `--out`, `--executor
//! local|slurm` and the Slurm options), how a grid starts and reports, and `torl grid-task`, what
//! one Slurm array task runs (`torl_experiments::slurm`).

use super::values::Choice;
use anyhow::{Context, Result, bail};
use std::path::{Path, PathBuf};
use torl_experiments::procs::{self, GridRun};
use torl_experiments::rundir::RunDir;
use torl_experiments::slurm::{self, SlurmConfig};

/// The options of every grid command (`ablate`, `ablate-ref`, `paper-tables`, `dagger`).
#[derive(Debug, clap::Args)]
pub struct GridArgs {
    /// Runs at once on this machine (default: the number of cores); each run uses one thread.
    #[arg(long)]
    pub jobs: Option<usize>,
    /// Output directory (default: a fresh runs/<command>-N). The same command with the same
    /// --out continues it after a kill, skipping the runs that finished.
    #[arg(long)]
    pub out: Option<PathBuf>,
    #[command(flatten)]
    pub executor: ExecutorArgs,
}

impl GridArgs {
    /// Runs at once on this machine.
    pub fn jobs(&self) -> usize {
        super::jobs_or_cores(self.jobs)
    }

    /// Checks the executor options, then makes (or reopens) the grid's directory, named
    /// `name`-N by default, and its executor.
    pub fn start(&self, name: &str) -> Result<(RunDir, Box<dyn procs::Executor>)> {
        self.executor.check()?;
        let dir = RunDir::create(self.out.as_deref(), name)?;
        println!("output: {}", dir.path().display());
        let exec = self.executor.executor(dir.path(), self.jobs())?;
        Ok((dir, exec))
    }
}

/// Prints a grid's outcome: `report` of its aggregate when every run finished here, else what was
/// handed to Slurm.
pub fn finish<A>(dir: &RunDir, run: GridRun<A>, report: impl FnOnce(&A) -> String) -> Result<()> {
    match run {
        GridRun::Done(agg) => print!("{}", report(&agg)),
        GridRun::Submitted(sub) => announce(dir.path(), &sub)?,
    }
    Ok(())
}

/// Where a grid's runs execute.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Executor {
    /// Child processes on this machine, `--jobs` at once.
    Local,
    /// One Slurm job array, one task per run.
    Slurm,
}

impl Choice for Executor {
    const ALL: &'static [Executor] = &[Executor::Local, Executor::Slurm];
    fn name(self) -> &'static str {
        match self {
            Executor::Local => "local",
            Executor::Slurm => "slurm",
        }
    }
    fn help(self) -> Option<&'static str> {
        Some(match self {
            Executor::Local => "Child processes here, --jobs at once, then the report",
            Executor::Slurm => {
                "One sbatch job array (a task per unfinished run); `torl report DIR` merges it"
            }
        })
    }
}

/// The executor options of a grid command.
#[derive(Debug, clap::Args)]
pub struct ExecutorArgs {
    /// Where the runs execute. With slurm the grid directory must be on storage the nodes share;
    /// the command writes and submits the array and returns (see `torl report`).
    #[arg(long, value_parser = super::values::choice::<Executor>(), default_value = "local")]
    pub executor: Executor,
    /// Slurm: a TOML profile of `#SBATCH` settings (partition, account, time, mem, extra);
    /// the flags below override it.
    #[arg(long)]
    pub slurm_profile: Option<PathBuf>,
    /// Slurm partition.
    #[arg(long)]
    pub partition: Option<String>,
    /// Slurm account.
    #[arg(long)]
    pub account: Option<String>,
    /// Slurm wall-time limit of one run, [D-]HH:MM:SS.
    #[arg(long)]
    pub time: Option<String>,
    /// Slurm memory of one run (e.g. 4G).
    #[arg(long)]
    pub mem: Option<String>,
    /// Slurm: write the array script and print it, without submitting.
    #[arg(long)]
    pub dry_run: bool,
}

impl ExecutorArgs {
    /// Refuses Slurm options given to the local executor (they would be silently ignored).
    pub fn check(&self) -> Result<()> {
        let slurm_only = self.slurm_profile.is_some()
            || self.partition.is_some()
            || self.account.is_some()
            || self.time.is_some()
            || self.mem.is_some()
            || self.dry_run;
        if self.executor == Executor::Local && slurm_only {
            bail!(
                "--slurm-profile, --partition, --account, --time, --mem and --dry-run need --executor slurm"
            );
        }
        if self.executor == Executor::Slurm && !self.dry_run && !slurm::sbatch_on_path() {
            bail!(
                "--executor slurm: no `sbatch` on PATH (is Slurm installed here?); --dry-run writes the array without it"
            );
        }
        self.slurm().map(|_| ())
    }

    /// The Slurm settings: the profile, then the flags.
    pub fn slurm(&self) -> Result<SlurmConfig> {
        let mut c = match &self.slurm_profile {
            Some(p) => SlurmConfig::load(p)?,
            None => SlurmConfig::default(),
        };
        for (dst, src) in [
            (&mut c.partition, &self.partition),
            (&mut c.account, &self.account),
            (&mut c.time, &self.time),
            (&mut c.mem, &self.mem),
        ] {
            if src.is_some() {
                dst.clone_from(src);
            }
        }
        c.check().context("Slurm settings")?;
        Ok(c)
    }

    /// The executor of the grid in `grid`: local processes, `parallel` at once, or one Slurm
    /// array.
    pub fn executor(&self, grid: &Path, parallel: usize) -> Result<Box<dyn procs::Executor>> {
        Ok(match self.executor {
            Executor::Local => Box::new(procs::Local::here(parallel)?),
            Executor::Slurm => {
                let grid = std::path::absolute(grid)?;
                Box::new(slurm::Slurm {
                    exe: std::env::current_exe().context("cannot find the torl executable")?,
                    workdir: std::env::current_dir()
                        .context("cannot read the working directory")?,
                    name: grid
                        .file_name()
                        .map_or_else(|| "grid".into(), |n| n.to_string_lossy().into_owned()),
                    grid,
                    config: self.slurm()?,
                    dry_run: self.dry_run,
                })
            }
        })
    }
}

/// Tells what a grid handed to Slurm: the array job, or the script of a dry run.
pub fn announce(grid: &Path, sub: &slurm::Submission) -> Result<()> {
    if sub.tasks.is_empty() {
        println!(
            "every run of {} has finished; nothing to submit",
            grid.display()
        );
        println!("report: torl report {}", grid.display());
        return Ok(());
    }
    match &sub.job_id {
        Some(id) => println!(
            "submitted array job {id}: {} runs ({})",
            sub.tasks.len(),
            sub.script.display()
        ),
        None => {
            let text = std::fs::read_to_string(&sub.script)?;
            print!("{text}");
            println!("# dry run: {} not submitted", sub.script.display());
        }
    }
    println!("when runs finish: torl report {}", grid.display());
    Ok(())
}

/// `torl grid-task` options.
#[derive(Debug, clap::Args)]
pub struct GridTaskArgs {
    /// The run's task file (`<grid>/slurm/tasks/<run>.json`): its steps and log.
    file: PathBuf,
}

/// Runs `torl grid-task`.
pub fn grid_task(a: GridTaskArgs) -> Result<()> {
    let exe = std::env::current_exe().context("cannot find the torl executable")?;
    slurm::grid_task(&exe, &a.file)
}

/// `torl report` options.
#[derive(Debug, clap::Args)]
pub struct ReportArgs {
    /// A grid directory made by `torl ablate`, `torl ablate-ref` or `torl paper-tables` (run here
    /// or on Slurm).
    dir: PathBuf,
}

/// Runs `torl report`: the grid's own aggregate, from whichever grid made the directory.
pub fn report(a: ReportArgs) -> Result<()> {
    let d = &a.dir;
    if d.join("ablate_config.json").is_file() {
        let agg = torl_experiments::ablate::report(d)?;
        print!("{}", torl_experiments::ablate::markdown(&agg));
        if agg.pending.is_empty() {
            println!(
                "every run has finished: {}",
                d.join("ablation.md").display()
            );
        } else {
            println!(
                "{} run(s) pending: {}",
                agg.pending.len(),
                agg.pending.join(", ")
            );
        }
    } else if d.join("tables_config.json").is_file() {
        let t = torl_experiments::paper_tables::report(d)?;
        print!(
            "{}\n{}",
            torl_experiments::paper_tables::table1(&t),
            torl_experiments::paper_tables::table2(&t)
        );
        println!("cells done: {}", d.join("status.md").display());
    } else if d.join("ablate_ref_config.json").is_file() {
        let agg = torl_experiments::ablate_ref::report(d)?;
        print!("{}", torl_experiments::ablate_ref::markdown(&agg, None));
    } else if d
        .join(torl_experiments::dagger_rounds::CONFIG_FILE)
        .is_file()
    {
        let agg = torl_experiments::dagger_rounds::report(d)?;
        print!("{}", torl_experiments::dagger_rounds::markdown(&agg));
    } else {
        bail!(
            "{} holds no grid (ablate_config.json, tables_config.json, ablate_ref_config.json or {})",
            d.display(),
            torl_experiments::dagger_rounds::CONFIG_FILE
        );
    }
    Ok(())
}
