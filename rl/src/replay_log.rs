//! The replay on disk as an append-only log, so that a checkpoint costs what was added since the
//! last one, not the whole buffer.
//!
//! The log is one JSON line per chunk, in the order the chunks were stored. A checkpoint does not
//! copy it: it appends the chunks added since the previous checkpoint, flushes them to disk, and
//! records a [`LogMark`] (chunks and bytes) in its own, atomically swapped directory. The mark is
//! what makes this crash-safe: bytes past the mark of the checkpoint being loaded (a partial line,
//! or chunks of a checkpoint that never committed) are cut off before reading or appending.

use crate::replay::{ChunkTransition, Replay, ReplayError};
use serde::{Deserialize, Serialize};
use std::fs::OpenOptions;
use std::io::{BufRead, BufReader, Read, Write};
use std::path::Path;

/// How much of a log a checkpoint covers: its first `chunks` lines, `bytes` long.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, Serialize, Deserialize)]
pub struct LogMark {
    /// Chunks covered.
    pub chunks: usize,
    /// Length of those lines in bytes.
    pub bytes: u64,
}

fn write_err(path: &Path) -> impl FnOnce(std::io::Error) -> ReplayError + '_ {
    move |cause| ReplayError::Write {
        path: path.to_owned(),
        cause,
    }
}

fn corrupt(path: &Path, detail: impl Into<String>) -> ReplayError {
    ReplayError::Corrupt {
        path: path.to_owned(),
        detail: detail.into(),
    }
}

/// Appends the chunks of `replay` past `from` to the log at `path` (created if missing), after
/// cutting the file back to `from.bytes`, and flushes them to disk. Returns the mark covering the
/// whole of `replay`: record it only once it is safely stored, and pass it as `from` next time.
pub fn append(path: &Path, replay: &Replay, from: LogMark) -> Result<LogMark, ReplayError> {
    let chunks = replay.chunks();
    if from.chunks > chunks.len() {
        return Err(corrupt(
            path,
            format!(
                "the checkpoint covers {} chunks but the run holds {}",
                from.chunks,
                chunks.len()
            ),
        ));
    }
    let mut file = OpenOptions::new()
        .create(true)
        .write(true)
        .truncate(false)
        .open(path)
        .map_err(write_err(path))?;
    let len = file.metadata().map_err(write_err(path))?.len();
    if len < from.bytes {
        return Err(corrupt(
            path,
            format!(
                "{len} bytes, shorter than the {} the checkpoint covers",
                from.bytes
            ),
        ));
    }
    file.set_len(from.bytes).map_err(write_err(path))?;
    let mut lines = Vec::new();
    for chunk in &chunks[from.chunks..] {
        serde_json::to_writer(&mut lines, chunk)
            .map_err(|e| write_err(path)(std::io::Error::other(e)))?;
        lines.push(b'\n');
    }
    // After set_len the cursor is still at 0: write at the end explicitly.
    use std::io::Seek;
    file.seek(std::io::SeekFrom::Start(from.bytes))
        .map_err(write_err(path))?;
    file.write_all(&lines).map_err(write_err(path))?;
    file.sync_data().map_err(write_err(path))?;
    Ok(LogMark {
        chunks: chunks.len(),
        bytes: from.bytes + lines.len() as u64,
    })
}

/// Reads the first `mark.chunks` chunks of the log at `path` (its first `mark.bytes` bytes).
/// A log shorter than the mark, or lines that are not chunks, are errors naming the file.
pub fn read(path: &Path, mark: LogMark) -> Result<Replay, ReplayError> {
    let file = std::fs::File::open(path).map_err(|cause| ReplayError::Read {
        path: path.to_owned(),
        cause,
    })?;
    let mut replay = Replay::new();
    let mut covered = BufReader::new(file.take(mark.bytes));
    let mut line = String::new();
    let mut bytes = 0u64;
    loop {
        line.clear();
        let n = covered
            .read_line(&mut line)
            .map_err(|cause| ReplayError::Read {
                path: path.to_owned(),
                cause,
            })?;
        if n == 0 {
            break;
        }
        bytes += n as u64;
        let index = replay.len();
        let chunk: ChunkTransition = serde_json::from_str(&line)
            .map_err(|e| corrupt(path, format!("line {}: {e}", index + 1)))?;
        replay.push(chunk)?;
    }
    if bytes != mark.bytes || replay.len() != mark.chunks {
        return Err(corrupt(
            path,
            format!(
                "{} chunks in {bytes} bytes where the checkpoint recorded {} in {}",
                replay.len(),
                mark.chunks,
                mark.bytes
            ),
        ));
    }
    Ok(replay)
}

#[cfg(test)]
#[allow(clippy::unwrap_used)]
mod tests {
    use super::*;
    use torl_hw::types::ControlSource;

    fn chunk(episode: u64, chunk: u64) -> ChunkTransition {
        ChunkTransition {
            episode,
            chunk,
            context: vec![0.1 + chunk as f32; 4],
            reference: vec![[0.0; 7]; 3],
            executed: vec![[1.0 / 3.0; 7]; 3],
            proprio: vec![0.0; 7],
            wrench: [0.0; 12],
            wrench_history: vec![[0.0; 12]; 2],
            predicted_wrench: vec![[0.0; 12]; 3],
            rewards: vec![0.0; 3],
            terminated: false,
            truncated: false,
            next_context: vec![0.2; 4],
            sources: vec![ControlSource::Policy; 3],
        }
    }

    fn replay(n: u64) -> Replay {
        let mut r = Replay::new();
        for i in 0..n {
            r.push(chunk(i / 4, i % 4)).unwrap();
        }
        r
    }

    fn temp(name: &str) -> std::path::PathBuf {
        let dir = std::env::temp_dir().join(format!("torl-replay-log-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let path = dir.join(name);
        let _ = std::fs::remove_file(&path);
        path
    }

    #[test]
    fn appending_twice_reads_back_the_whole_replay_bit_for_bit() {
        let path = temp("twice.jsonl");
        let first = append(&path, &replay(5), LogMark::default()).unwrap();
        assert_eq!(first.chunks, 5);
        let before = std::fs::read(&path).unwrap();
        let second = append(&path, &replay(9), first).unwrap();
        // The first five lines were not rewritten.
        assert_eq!(std::fs::read(&path).unwrap()[..before.len()], before[..]);
        assert_eq!(read(&path, second).unwrap(), replay(9));
        assert_eq!(read(&path, first).unwrap(), replay(5));
    }

    #[test]
    fn bytes_past_the_mark_are_cut_off_before_appending() {
        let path = temp("torn.jsonl");
        let first = append(&path, &replay(3), LogMark::default()).unwrap();
        // A checkpoint that appended but never committed, then a torn line.
        append(&path, &replay(6), first).unwrap();
        let mut f = OpenOptions::new().append(true).open(&path).unwrap();
        f.write_all(b"{\"episode\": 9, \"chu").unwrap();
        let again = append(&path, &replay(4), first).unwrap();
        assert_eq!(read(&path, again).unwrap(), replay(4));
        assert_eq!(std::fs::metadata(&path).unwrap().len(), again.bytes);
    }

    #[test]
    fn a_log_shorter_than_its_mark_is_named_as_corrupt() {
        let path = temp("short.jsonl");
        let mark = append(&path, &replay(4), LogMark::default()).unwrap();
        let bytes = std::fs::read(&path).unwrap();
        std::fs::write(&path, &bytes[..bytes.len() - 10]).unwrap();
        let err = read(&path, mark).unwrap_err().to_string();
        assert!(
            err.contains("truncated or corrupt") && err.contains("short.jsonl"),
            "{err}"
        );
        assert!(append(&path, &replay(5), mark).is_err());
    }
}
