//! The run's rollouts: every online episode's steps as a torl dataset in `rollouts/`
//! ([`torl_policy::dataset`]; docs/lerobot.md §1), written episode by episode beside the replay
//! and cut back to the checkpoint's episodes on resume, so a resumed run's rollouts are the
//! uninterrupted run's. `torl export lerobot RUN` reads them.

use super::config::AdaptConfig;
use super::episode::EpisodeLog;
use crate::rundir::RunDir;
use anyhow::{Result, bail};
use torl_policy::dataset::DatasetWriter;
use torl_policy::start::Start;

/// The rollouts' dataset writer (`rollouts/` of the run), cut back to the `episodes` the
/// checkpoint holds when resuming; `None` when the run records none (or began before it did).
pub(super) fn rollout_writer(
    cfg: &AdaptConfig,
    dir: &RunDir,
    start: Start,
    episodes: u64,
) -> Result<Option<DatasetWriter>> {
    if !cfg.record_rollouts {
        return Ok(None);
    }
    let path = dir.path().join(ROLLOUTS);
    Ok(match start {
        Start::Fresh => Some(DatasetWriter::create(&path, 0)?),
        Start::Resume if path.join("dataset.json").is_file() => {
            let mut w = DatasetWriter::resume(&path)?;
            let have = w.manifest().episodes.len();
            if have < episodes as usize {
                bail!(
                    "{}: {have} episodes, the checkpoint has {episodes}; the rollouts lost episodes (set record_rollouts = false to resume without them)",
                    path.display()
                );
            }
            w.truncate(episodes as usize)?;
            Some(w)
        }
        Start::Resume => {
            println!(
                "{}: no rollouts/ (an older run): not recording rollouts",
                dir.path().display()
            );
            None
        }
    })
}

/// The run's rollout dataset directory.
pub const ROLLOUTS: &str = "rollouts";

/// Appends one online episode's rows to the rollouts, numbering stages in first-seen order.
pub(super) fn write_rollout(w: &mut DatasetWriter, log: &EpisodeLog) -> Result<()> {
    w.push_labelled_episode(log.episode, &log.outcome.label(), log.rows.clone())?;
    Ok(())
}
