//! Run directories (docs/design.md §7.1): `config.json` first, then metrics and `results.json`, every file written
//! atomically (temp file + rename) so an interrupted run never leaves a half-written artifact.

use anyhow::{Context, Result, bail};
use serde::Serialize;
use std::io::Write;
use std::path::{Path, PathBuf};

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
