//! Run directories (docs/design.md §7.1): `config.json` first, then metrics and `results.json`, every file written
//! atomically (temp file + rename) so an interrupted run never leaves a half-written artifact.
//! [`RunDir::start`] is the one place a resumable command's [`Start`] becomes "refuse a started
//! run" or "continue it"; [`start_of`] is how a grid command picks it for a child's directory.

use anyhow::{Context, Result, bail};
use serde::Serialize;
use std::io::Write;
use std::path::{Path, PathBuf};
pub use torl_policy::start::Start;

/// The files that say a directory already holds a (possibly unfinished) run.
const RUN_FILES: [&str; 3] = ["config.json", "dataset.json", "results.json"];

/// Whether `--resume` may continue a run that already finished (holds `results.json`).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Finished {
    /// Refuse it: there is nothing left to do (`adapt`).
    Refuse,
    /// Continue it: resuming may extend it (`train-ref` to more epochs; `collect` checks itself).
    Continue,
}

/// How a grid command (`ablate`, `ablate-ref`) starts a child run in `dir`: resumed where the
/// child already wrote its `config.json`, fresh otherwise.
pub fn start_of(dir: &Path) -> Start {
    Start::from_resume_flag(dir.join("config.json").exists())
}

/// An open run directory.
#[derive(Debug)]
pub struct RunDir {
    path: PathBuf,
}

impl RunDir {
    /// Creates `dir` (or, when `None`, a fresh `runs/<stem>-N`). An existing directory that already holds
    /// `results.json` is refused: nothing is overwritten.
    pub fn create(dir: Option<&Path>, stem: &str) -> Result<Self> {
        let path = match dir {
            Some(d) => {
                if d.join("results.json").exists() {
                    bail!(
                        "{} already holds a finished run (results.json); choose another --out",
                        d.display()
                    );
                }
                d.to_path_buf()
            }
            None => fresh(Path::new("runs"), stem),
        };
        std::fs::create_dir_all(&path)
            .with_context(|| format!("cannot create run directory {}", path.display()))?;
        Ok(RunDir { path })
    }

    /// The run directory of a resumable command. [`Start::Fresh`] refuses an `out` that already
    /// holds a run (naming what it found) and otherwise creates `out` or a fresh `runs/<stem>-N`;
    /// [`Start::Resume`] reopens `out` (it must hold the run's `config.json`), refusing a
    /// finished run unless `finished` allows it.
    pub fn start(out: Option<&Path>, stem: &str, start: Start, finished: Finished) -> Result<Self> {
        match (out, start) {
            (Some(d), Start::Fresh) => {
                let found: Vec<&str> = RUN_FILES
                    .into_iter()
                    .filter(|f| d.join(f).exists())
                    .collect();
                if !found.is_empty() {
                    bail!(
                        "{} already holds a run ({}); pass --resume to continue it or choose another --out",
                        d.display(),
                        found.join(", ")
                    );
                }
                Self::create(Some(d), stem)
            }
            (None, Start::Fresh) => Self::create(None, stem),
            (Some(d), Start::Resume) => {
                if finished == Finished::Refuse && d.join("results.json").exists() {
                    bail!(
                        "{} already holds a finished run (results.json): nothing to resume",
                        d.display()
                    );
                }
                Self::reopen(d)
            }
            (None, Start::Resume) => bail!("--resume needs --out: the run directory to continue"),
        }
    }

    /// Reopens the run in `dir` to continue it (`--resume`): it must hold the run's `config.json`;
    /// its files are replaced as the run goes on.
    pub fn reopen(dir: &Path) -> Result<Self> {
        if !dir.join("config.json").is_file() {
            bail!("{} holds no run to resume (no config.json)", dir.display());
        }
        Ok(RunDir {
            path: dir.to_path_buf(),
        })
    }

    /// The directory.
    pub fn path(&self) -> &Path {
        &self.path
    }

    /// Writes `name` as pretty JSON, atomically.
    pub fn write_json(&self, name: &str, value: &impl Serialize) -> Result<()> {
        let text = serde_json::to_string_pretty(value).context("cannot serialise")?;
        write_atomic(&self.path.join(name), text.as_bytes())
    }

    /// Writes `name` with the given bytes, atomically.
    pub fn write(&self, name: &str, bytes: &[u8]) -> Result<()> {
        write_atomic(&self.path.join(name), bytes)
    }
}

fn fresh(root: &Path, stem: &str) -> PathBuf {
    (1..)
        .map(|i| root.join(format!("{stem}-{i}")))
        .find(|p| !p.exists())
        .unwrap_or_else(|| root.join(stem))
}

/// Writes a file by writing a sibling temp file, syncing it and renaming it over the target.
pub fn write_atomic(path: &Path, bytes: &[u8]) -> Result<()> {
    let tmp = path.with_extension("tmp");
    let mut f =
        std::fs::File::create(&tmp).with_context(|| format!("cannot write {}", tmp.display()))?;
    f.write_all(bytes)
        .and_then(|_| f.sync_all())
        .with_context(|| format!("cannot write {}", tmp.display()))?;
    std::fs::rename(&tmp, path)
        .with_context(|| format!("cannot move {} into place", path.display()))
}

#[cfg(test)]
#[allow(clippy::unwrap_used)]
mod tests {
    use super::*;

    fn temp(name: &str) -> PathBuf {
        let d = std::env::temp_dir().join(format!("torl-rundir-{name}-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&d);
        d
    }

    #[test]
    fn a_fresh_start_refuses_a_started_run_and_a_resume_needs_one() {
        let d = temp("start");
        let err = |r: Result<RunDir>| format!("{:#}", r.unwrap_err());
        let e = err(RunDir::start(
            Some(&d),
            "x",
            Start::Resume,
            Finished::Continue,
        ));
        assert!(e.contains("no config.json"), "{e}");
        assert_eq!(start_of(&d), Start::Fresh);
        RunDir::start(Some(&d), "x", Start::Fresh, Finished::Refuse).unwrap();
        std::fs::write(d.join("config.json"), "{}").unwrap();
        assert_eq!(start_of(&d), Start::Resume);
        let e = err(RunDir::start(Some(&d), "x", Start::Fresh, Finished::Refuse));
        assert!(e.contains("--resume") && e.contains("config.json"), "{e}");
        RunDir::start(Some(&d), "x", Start::Resume, Finished::Refuse).unwrap();
        std::fs::write(d.join("results.json"), "{}").unwrap();
        let e = err(RunDir::start(
            Some(&d),
            "x",
            Start::Resume,
            Finished::Refuse,
        ));
        assert!(e.contains("finished"), "{e}");
        RunDir::start(Some(&d), "x", Start::Resume, Finished::Continue).unwrap();
        let _ = std::fs::remove_dir_all(&d);
    }
}
