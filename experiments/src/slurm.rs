//! The Slurm executor of the grid commands (docs/design.md §7.3): a grid's unfinished jobs become
//! one `sbatch` job array, one array task per job, each task running `torl grid-task FILE` with
//! the job's JSON file (its steps, resolved settings files and log) as its only argument.
//!
//! The grid directory must be on storage the cluster's nodes share. A task that is requeued or
//! preempted starts its job again, and every step either is done (its output exists) or resumes
//! its run from the checkpoint, so nothing is lost and nothing runs twice to the end. Submitting
//! the same grid again skips finished jobs. `torl report DIR` merges what has finished into the
//! same `ablation.md` and JSON a local run writes.
//!
//! Layout under the grid directory: `slurm/tasks/<job>.json`, `slurm/array-<n>.sbatch` (the
//! script of submission `n`), `slurm/submissions.jsonl` (one line per submission: job id, tasks)
//! and `slurm/logs/<array job>_<task>.out` (Slurm's own output; each job's log stays beside it).

use crate::procs::Job;
use crate::rundir::write_atomic;
use anyhow::{Context, Result, bail};
use serde::{Deserialize, Serialize};
use std::io::Write;
use std::path::{Path, PathBuf};
use std::process::Command;

/// Where and how the array runs: `#SBATCH` options, from flags or a TOML profile.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct SlurmConfig {
    /// Partition (`--partition`). Default: the cluster's default.
    pub partition: Option<String>,
    /// Account (`--account`). Default: the user's default.
    pub account: Option<String>,
    /// Wall-time limit of one task, `[D-]HH:MM:SS` (`--time`). Default: the partition's.
    pub time: Option<String>,
    /// Memory of one task, e.g. `4G` (`--mem`). Default: the partition's.
    pub mem: Option<String>,
    /// Further `#SBATCH` lines, verbatim options such as `--qos=low`. Default none.
    pub extra: Vec<String>,
}

impl SlurmConfig {
    /// Reads a TOML profile (`--slurm-profile`); unknown fields are refused, naming the file.
    pub fn load(path: &Path) -> Result<Self> {
        let text = std::fs::read_to_string(path)
            .with_context(|| format!("cannot read the Slurm profile {}", path.display()))?;
        let c: SlurmConfig = toml::from_str(&text)
            .with_context(|| format!("{} is not a Slurm profile", path.display()))?;
        c.check().with_context(|| path.display().to_string())?;
        Ok(c)
    }

    /// Refuses values that would break the script (a newline, an empty name) or that Slurm
    /// would reject late (a malformed time).
    pub fn check(&self) -> Result<()> {
        for (field, v) in [
            ("partition", &self.partition),
            ("account", &self.account),
            ("time", &self.time),
            ("mem", &self.mem),
        ] {
            if let Some(v) = v
                && (v.is_empty() || v.contains(char::is_whitespace))
            {
                bail!("`{field}` must be one word, got {v:?}");
            }
        }
        if let Some(t) = &self.time {
            let clock = t.rsplit('-').next().unwrap_or(t);
            let parts: Vec<&str> = clock.split(':').collect();
            let digits = |p: &&str| !p.is_empty() && p.chars().all(|c| c.is_ascii_digit());
            if !(1..=3).contains(&parts.len()) || !parts.iter().all(digits) {
                bail!("`time` must be [D-]HH:MM:SS (or MM, MM:SS), got {t:?}");
            }
        }
        if let Some(e) = self
            .extra
            .iter()
            .find(|e| !e.starts_with("--") || e.contains('\n'))
        {
            bail!("`extra` options must each be one `--name=value`, got {e:?}");
        }
        Ok(())
    }
}

/// Where an array runs: the `torl` executable, the directory relative paths are taken from, and
/// the grid directory.
#[derive(Debug, Clone, Copy)]
pub struct Place<'a> {
    /// The `torl` executable every task runs.
    pub exe: &'a Path,
    /// The working directory of every task (the one the grid command ran in).
    pub workdir: &'a Path,
    /// The grid directory.
    pub grid: &'a Path,
}

/// The `sbatch` script of one array over `tasks` (job files) (pure).
pub fn array_script(at: Place<'_>, name: &str, tasks: &[PathBuf], c: &SlurmConfig) -> String {
    let mut s = String::from("#!/bin/bash\n");
    let line = |s: &mut String, opt: String| s.push_str(&format!("#SBATCH {opt}\n"));
    line(&mut s, format!("--job-name=torl-{name}"));
    line(&mut s, format!("--chdir={}", at.workdir.display()));
    line(
        &mut s,
        format!("--array=0-{}", tasks.len().saturating_sub(1)),
    );
    line(&mut s, "--cpus-per-task=1".into());
    line(&mut s, "--ntasks=1".into());
    line(&mut s, "--requeue".into());
    line(&mut s, "--open-mode=append".into());
    line(
        &mut s,
        format!(
            "--output={}",
            at.grid.join("slurm/logs/%A_%a.out").display()
        ),
    );
    for (opt, v) in [
        ("partition", &c.partition),
        ("account", &c.account),
        ("time", &c.time),
        ("mem", &c.mem),
    ] {
        if let Some(v) = v {
            line(&mut s, format!("--{opt}={v}"));
        }
    }
    for e in &c.extra {
        line(&mut s, e.clone());
    }
    s.push_str("set -euo pipefail\n");
    s.push_str(
        "# One job of the grid per array task; each resumes from its checkpoint when requeued.\n",
    );
    s.push_str("tasks=(\n");
    for t in tasks {
        s.push_str(&format!("  {}\n", shell_quote(&t.display().to_string())));
    }
    s.push_str(")\n");
    s.push_str(&format!(
        "exec {} grid-task \"${{tasks[$SLURM_ARRAY_TASK_ID]}}\"\n",
        shell_quote(&at.exe.display().to_string())
    ));
    s
}

/// `s` in single quotes for bash.
fn shell_quote(s: &str) -> String {
    format!("'{}'", s.replace('\'', r"'\''"))
}

/// What one array task runs: the job, and the directory its relative paths are taken from.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct TaskFile {
    /// The working directory of the command that made the grid.
    pub workdir: PathBuf,
    /// The job.
    pub job: Job,
}

/// One submission, as `slurm/submissions.jsonl` records it.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Submission {
    /// Slurm's array job id (None for a dry run).
    pub job_id: Option<String>,
    /// The script.
    pub script: PathBuf,
    /// The job files, in array-task order.
    pub tasks: Vec<PathBuf>,
}

/// Writes the job files of `jobs` that have not finished and their array script under the grid
/// directory; submits it unless `dry_run`. Returns the submission (no tasks: nothing left to run).
pub fn submit(
    at: Place<'_>,
    name: &str,
    jobs: &[Job],
    c: &SlurmConfig,
    dry_run: bool,
) -> Result<Submission> {
    c.check()?;
    for (what, p) in [
        ("working directory", at.workdir),
        ("grid directory", at.grid),
    ] {
        let text = p.display().to_string();
        if text.contains(char::is_whitespace) || text.contains('%') {
            bail!("the {what} {text} holds whitespace or `%`, which #SBATCH lines cannot carry");
        }
    }
    let dir = at.grid.join("slurm");
    for d in [dir.join("tasks"), dir.join("logs")] {
        std::fs::create_dir_all(&d).with_context(|| format!("cannot create {}", d.display()))?;
    }
    let mut tasks = Vec::new();
    for job in jobs
        .iter()
        .filter(|j| j.steps.iter().any(|s| !s.done.exists()))
    {
        let file = dir.join("tasks").join(format!("{}.json", job.name));
        let task = TaskFile {
            workdir: at.workdir.to_path_buf(),
            job: job.clone(),
        };
        write_atomic(&file, &serde_json::to_vec_pretty(&task)?)?;
        tasks.push(file);
    }
    let n = (0..)
        .find(|n| !dir.join(format!("array-{n}.sbatch")).exists())
        .unwrap_or(0);
    let script = dir.join(format!("array-{n}.sbatch"));
    let mut sub = Submission {
        job_id: None,
        script: script.clone(),
        tasks,
    };
    if sub.tasks.is_empty() {
        return Ok(sub);
    }
    write_atomic(&script, array_script(at, name, &sub.tasks, c).as_bytes())?;
    if !dry_run {
        let refused = |detail: String| {
            // Nothing was queued: the script goes, so no file claims a submission.
            let _ = std::fs::remove_file(&script);
            anyhow::anyhow!("sbatch did not take {}: {detail}", script.display())
        };
        let out = Command::new("sbatch")
            .arg("--parsable")
            .arg(&script)
            .output()
            .map_err(|e| refused(format!("cannot run sbatch ({e}; is Slurm on PATH?)")))?;
        if !out.status.success() {
            return Err(refused(
                String::from_utf8_lossy(&out.stderr).trim().to_string(),
            ));
        }
        let id = String::from_utf8_lossy(&out.stdout).trim().to_string();
        sub.job_id = Some(id.split(';').next().unwrap_or(&id).to_string());
        let record = dir.join("submissions.jsonl");
        let written = (|| -> std::io::Result<()> {
            let mut log = std::fs::OpenOptions::new()
                .create(true)
                .append(true)
                .open(&record)?;
            writeln!(log, "{}", serde_json::to_string(&sub)?)?;
            log.sync_all()
        })();
        if let Err(e) = written {
            // The array is queued: say so rather than fail, so nobody submits it twice.
            eprintln!(
                "warning: array job {} was submitted but {} could not record it: {e}",
                sub.job_id.as_deref().unwrap_or("?"),
                record.display()
            );
        }
    }
    Ok(sub)
}

/// The Slurm executor: a grid's unfinished jobs as one array (see the module docs).
#[derive(Debug, Clone)]
pub struct Slurm {
    /// The `torl` executable every task runs.
    pub exe: PathBuf,
    /// The working directory of every task.
    pub workdir: PathBuf,
    /// The grid directory.
    pub grid: PathBuf,
    /// The array's name.
    pub name: String,
    /// `#SBATCH` settings.
    pub config: SlurmConfig,
    /// Write the script without submitting it.
    pub dry_run: bool,
}

impl crate::procs::Executor for Slurm {
    fn execute(&self, jobs: &[Job], _what: &str) -> Result<crate::procs::Executed> {
        let at = Place {
            exe: &self.exe,
            workdir: &self.workdir,
            grid: &self.grid,
        };
        let sub = submit(at, &self.name, jobs, &self.config, self.dry_run)?;
        Ok(crate::procs::Executed::Submitted(sub))
    }
}

/// Runs the job in `file` (what one array task does): its unfinished steps, in order, from the
/// working directory the grid was made in. A second task on the same job (a grid submitted twice
/// while the first array still runs) finds the job's lock taken and stops without touching it.
pub fn grid_task(exe: &Path, file: &Path) -> Result<()> {
    let text = std::fs::read_to_string(file)
        .with_context(|| format!("cannot read the grid task {}", file.display()))?;
    let task: TaskFile = serde_json::from_str(&text)
        .with_context(|| format!("{} is not a grid task file", file.display()))?;
    let lock_path = std::path::absolute(file)?.with_extension("lock");
    std::env::set_current_dir(&task.workdir).with_context(|| {
        format!(
            "cannot enter {}, the directory the grid was made in (is it on storage this node shares?)",
            task.workdir.display()
        )
    })?;
    let lock = std::fs::File::create(&lock_path)
        .with_context(|| format!("cannot create the lock {}", lock_path.display()))?;
    match lock.try_lock() {
        Ok(()) => {}
        Err(std::fs::TryLockError::WouldBlock) => bail!(
            "{} is already running in another task (lock {}); this one leaves it alone",
            task.job.name,
            lock_path.display()
        ),
        Err(std::fs::TryLockError::Error(e)) => {
            return Err(e).with_context(|| format!("cannot lock {}", lock_path.display()));
        }
    }
    crate::procs::run_job(exe, &task.job)
}

/// True when an `sbatch` executable is on `PATH`.
pub fn sbatch_on_path() -> bool {
    std::env::var_os("PATH")
        .is_some_and(|paths| std::env::split_paths(&paths).any(|d| d.join("sbatch").is_file()))
}

#[cfg(test)]
#[allow(clippy::unwrap_used)]
mod tests {
    use super::*;

    #[test]
    fn the_script_runs_one_task_per_job_on_one_cpu_with_the_profile() {
        let c = SlurmConfig {
            partition: Some("gpu".into()),
            time: Some("02:00:00".into()),
            extra: vec!["--qos=low".into()],
            ..SlurmConfig::default()
        };
        let tasks = vec![
            PathBuf::from("/g/slurm/tasks/a.json"),
            PathBuf::from("/g/it's.json"),
        ];
        let at = Place {
            exe: Path::new("/bin/torl"),
            workdir: Path::new("/home/u"),
            grid: Path::new("/g"),
        };
        let s = array_script(at, "grid", &tasks, &c);
        for want in [
            "#SBATCH --array=0-1\n",
            "#SBATCH --chdir=/home/u\n",
            "#SBATCH --cpus-per-task=1\n",
            "#SBATCH --partition=gpu\n",
            "#SBATCH --time=02:00:00\n",
            "#SBATCH --qos=low\n",
            "#SBATCH --requeue\n",
            "'/g/it'\\''s.json'",
            "exec '/bin/torl' grid-task \"${tasks[$SLURM_ARRAY_TASK_ID]}\"",
        ] {
            assert!(s.contains(want), "missing {want:?} in\n{s}");
        }
        assert!(!s.contains("--account"), "unset options are left out");
    }

    #[test]
    fn a_bad_profile_value_is_refused_naming_the_field() {
        let bad = |c: SlurmConfig| c.check().unwrap_err().to_string();
        let e = bad(SlurmConfig {
            time: Some("two hours".into()),
            ..SlurmConfig::default()
        });
        assert!(e.contains("time"), "{e}");
        let e = bad(SlurmConfig {
            time: Some("2h".into()),
            ..SlurmConfig::default()
        });
        assert!(e.contains("time"), "{e}");
        let e = bad(SlurmConfig {
            partition: Some(String::new()),
            ..SlurmConfig::default()
        });
        assert!(e.contains("partition"), "{e}");
        let e = bad(SlurmConfig {
            extra: vec!["qos=low".into()],
            ..SlurmConfig::default()
        });
        assert!(e.contains("extra"), "{e}");
        assert!(
            SlurmConfig {
                time: Some("1-12:00:00".into()),
                ..SlurmConfig::default()
            }
            .check()
            .is_ok()
        );
    }
}
