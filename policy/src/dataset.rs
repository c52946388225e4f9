//! Demonstration datasets (`torl collect`), the training data of the learned reference and the
//! stage estimator (paper §3.1, Appendix A.3).
//!
//! # Layout of a dataset directory
//! - `dataset.json`: the [`Manifest`]: format version, the column names of a row, the stage
//!   vocabulary, and one entry per finished episode (steps, outcome, file, bytes). It is rewritten
//!   atomically after every episode, and says `complete` only once every planned episode is in.
//! - `episodes/eNNNNNN.f32`: one episode, `steps × columns` little-endian `f32`, row-major, each
//!   written under a temporary name and renamed into place before the manifest lists it.
//!
//! A row is what the robot saw *after* a control step and what was sent at it ([`COLUMNS`]): the
//! action for the observation of row `t` is the one of row `t + 1`.
//!
//! [`Dataset::open`] refuses a missing or unreadable manifest, another format version or column
//! layout, a dataset that is not `complete` (training never starts on half a dataset), and an
//! episode file whose size is not what the manifest says; each error names the file.

use std::fs;
use std::io::Write;
use std::path::{Path, PathBuf};

use serde::{Deserialize, Serialize};
use thiserror::Error;
use torl_hw::stage::Stage;

/// The format version this code reads and writes.
/// Version 2 added `ee_target`, the commander's TCP target after each step; version 3
/// `wrench_stamp_s`, the time of the tactile sample the row's wrench comes from.
pub const FORMAT_VERSION: u32 = 3;

/// The column groups of a row, in order, with their widths.
pub const COLUMNS: [(&str, usize); 18] = [
    ("step", 1),
    ("t_s", 1),
    ("q_rad", 6),
    ("gripper_m", 1),
    ("wrench", 12),
    ("wrench_valid", 1),
    ("wrench_stamp_s", 1),
    ("ee_pose", 7),
    ("ee_target", 7),
    ("cup_pose", 7),
    ("egg_pose", 7),
    ("latch_angle_rad", 1),
    ("latch_locked", 1),
    ("egg_broken", 1),
    ("action", 7),
    ("label", 7),
    ("stage", 1),
    ("source", 1),
];

/// Values per row.
pub const ROW_WIDTH: usize = {
    let mut w = 0;
    let mut i = 0;
    while i < COLUMNS.len() {
        w += COLUMNS[i].1;
        i += 1;
    }
    w
};

/// Values of the `source` column: who chose a row's action.
pub mod source {
    /// The policy being recorded (the simulator's expert in a demonstration).
    pub const POLICY: f32 = 0.0;
    /// A human operator (the leader arm on the rig, the simulated operator, the expert taking over
    /// in a DAgger collection).
    pub const HUMAN: f32 = 1.0;
    /// The model being trained drove (a DAgger collection): the row's action demonstrates
    /// nothing, and a trainer masks it.
    pub const LEARNER: f32 = 2.0;
}

/// The offset of a column group in a row.
pub fn column(name: &str) -> Option<std::ops::Range<usize>> {
    let mut at = 0;
    for (n, w) in COLUMNS {
        if n == name {
            return Some(at..at + w);
        }
        at += w;
    }
    None
}

/// The first `N` values of the column group `name` of `row`, as f64 (zeros where the layout has
/// no such group).
pub fn values<const N: usize>(row: &[f32], name: &str) -> [f64; N] {
    let mut out = [0.0; N];
    if let Some(c) = column(name) {
        out.iter_mut()
            .zip(&row[c])
            .for_each(|(o, v)| *o = f64::from(*v));
    }
    out
}

/// The flat column names (`q_rad.0`, …), as the manifest records them.
pub fn column_names() -> Vec<String> {
    COLUMNS
        .iter()
        .flat_map(|(n, w)| {
            (0..*w).map(move |i| {
                if *w == 1 {
                    (*n).to_owned()
                } else {
                    format!("{n}.{i}")
                }
            })
        })
        .collect()
}

/// Dataset errors; each names the file.
#[derive(Debug, Error)]
pub enum DatasetError {
    /// A file could not be read or written.
    #[error("{file}: {message}")]
    Io {
        /// The file.
        file: PathBuf,
        /// What went wrong.
        message: String,
    },
    /// The manifest is not valid.
    #[error("{file}: not a dataset manifest: {message}")]
    Manifest {
        /// The manifest.
        file: PathBuf,
        /// Why.
        message: String,
    },
    /// The dataset is from another format or column layout.
    #[error("{file}: {message}")]
    Mismatch {
        /// The manifest.
        file: PathBuf,
        /// What differs.
        message: String,
    },
    /// The dataset is not finished.
    #[error(
        "{file}: incomplete dataset ({done} of {planned} episodes); finish it with `torl collect --resume` before training"
    )]
    Incomplete {
        /// The manifest.
        file: PathBuf,
        /// Episodes in.
        done: usize,
        /// Episodes planned.
        planned: usize,
    },
    /// An episode file is shorter or longer than the manifest says.
    #[error("{file}: {actual} bytes, the manifest says {expected} (truncated or overwritten)")]
    Truncated {
        /// The episode file.
        file: PathBuf,
        /// Bytes the manifest lists.
        expected: u64,
        /// Bytes on disk.
        actual: u64,
    },
    /// A row has the wrong width.
    #[error("row of {0} values, the layout has {ROW_WIDTH}")]
    Row(usize),
}

fn io(file: &Path, e: impl std::fmt::Display) -> DatasetError {
    DatasetError::Io {
        file: file.to_path_buf(),
        message: e.to_string(),
    }
}

/// One finished episode in the manifest.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct EpisodeEntry {
    /// Episode index.
    pub episode: u64,
    /// Rows.
    pub steps: u64,
    /// Outcome label.
    pub outcome: String,
    /// File, relative to the dataset directory.
    pub file: String,
    /// Size of the file, bytes.
    pub bytes: u64,
}

/// `dataset.json`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Manifest {
    /// [`FORMAT_VERSION`] of the writer.
    pub format_version: u32,
    /// Flat column names ([`column_names`]).
    pub columns: Vec<String>,
    /// Stage vocabulary: the `stage` column holds an index into it.
    pub stages: Vec<String>,
    /// Episodes planned.
    pub planned_episodes: usize,
    /// Finished episodes, in order.
    pub episodes: Vec<EpisodeEntry>,
    /// Every planned episode is in.
    pub complete: bool,
}

const MANIFEST: &str = "dataset.json";
const EPISODES: &str = "episodes";

fn write_atomic(path: &Path, bytes: &[u8]) -> Result<(), DatasetError> {
    let tmp = path.with_extension("tmp");
    let mut f = fs::File::create(&tmp).map_err(|e| io(&tmp, e))?;
    f.write_all(bytes)
        .and_then(|_| f.sync_all())
        .map_err(|e| io(&tmp, e))?;
    fs::rename(&tmp, path).map_err(|e| io(path, e))
}

fn read_manifest(dir: &Path) -> Result<Manifest, DatasetError> {
    let file = dir.join(MANIFEST);
    let text = fs::read_to_string(&file).map_err(|e| io(&file, e))?;
    let m: Manifest = serde_json::from_str(&text).map_err(|e| DatasetError::Manifest {
        file: file.clone(),
        message: e.to_string(),
    })?;
    if m.format_version != FORMAT_VERSION {
        return Err(DatasetError::Mismatch {
            file,
            message: format!(
                "format version {}, this build reads {FORMAT_VERSION} (collect the demonstrations again)",
                m.format_version
            ),
        });
    }
    let expected = column_names();
    if m.columns != expected {
        let first = m
            .columns
            .iter()
            .zip(&expected)
            .position(|(a, b)| a != b)
            .unwrap_or(m.columns.len().min(expected.len()));
        return Err(DatasetError::Mismatch {
            file,
            message: format!(
                "column layout differs from this build's at column {first} ({} columns, expected {})",
                m.columns.len(),
                expected.len()
            ),
        });
    }
    Ok(m)
}

/// Writes a dataset episode by episode; resumable.
#[derive(Debug)]
pub struct DatasetWriter {
    dir: PathBuf,
    manifest: Manifest,
}

impl DatasetWriter {
    /// A new dataset of `planned` episodes in `dir` (created; must not hold a manifest yet).
    pub fn create(dir: &Path, planned: usize) -> Result<Self, DatasetError> {
        let file = dir.join(MANIFEST);
        if file.exists() {
            return Err(io(&file, "a dataset is already here (use --resume)"));
        }
        let episodes = dir.join(EPISODES);
        fs::create_dir_all(&episodes).map_err(|e| io(&episodes, e))?;
        let w = DatasetWriter {
            dir: dir.to_path_buf(),
            manifest: Manifest {
                format_version: FORMAT_VERSION,
                columns: column_names(),
                stages: Vec::new(),
                planned_episodes: planned,
                episodes: Vec::new(),
                complete: planned == 0,
            },
        };
        w.save()?;
        Ok(w)
    }

    /// Continues the dataset in `dir`: episode files the manifest does not list (an episode cut
    /// off before its entry) are written again.
    pub fn resume(dir: &Path) -> Result<Self, DatasetError> {
        let manifest = read_manifest(dir)?;
        Ok(DatasetWriter {
            dir: dir.to_path_buf(),
            manifest,
        })
    }

    /// Keeps the first `episodes` listed episodes and forgets the rest (their files are removed):
    /// a resumed run whose checkpoint is older than its last written episodes.
    pub fn truncate(&mut self, episodes: usize) -> Result<(), DatasetError> {
        if self.manifest.episodes.len() <= episodes {
            return Ok(());
        }
        let dropped = self.manifest.episodes.split_off(episodes);
        self.manifest.complete = self.manifest.episodes.len() >= self.manifest.planned_episodes;
        self.save()?;
        for e in dropped {
            let f = self.dir.join(&e.file);
            if f.exists() {
                fs::remove_file(&f).map_err(|err| io(&f, err))?;
            }
        }
        Ok(())
    }

    /// The manifest so far.
    pub fn manifest(&self) -> &Manifest {
        &self.manifest
    }

    /// The vocabulary index of `stage`, added if new.
    pub fn stage_index(&mut self, stage: &str) -> usize {
        match self.manifest.stages.iter().position(|s| s == stage) {
            Some(i) => i,
            None => {
                self.manifest.stages.push(stage.to_owned());
                self.manifest.stages.len() - 1
            }
        }
    }

    /// Writes one finished episode whose rows come with their stage names: each row's `stage`
    /// column is set to the name's vocabulary index ([`Self::stage_index`], first seen first),
    /// then the episode is written as [`Self::push_episode`] writes it.
    pub fn push_labelled_episode(
        &mut self,
        episode: u64,
        outcome: &str,
        rows: Vec<(String, Vec<f32>)>,
    ) -> Result<(), DatasetError> {
        let stage = column("stage").map_or(0, |c| c.start);
        let rows: Vec<Vec<f32>> = rows
            .into_iter()
            .map(|(name, mut row)| {
                if let Some(v) = row.get_mut(stage) {
                    *v = self.stage_index(&name) as f32;
                }
                row
            })
            .collect();
        self.push_episode(episode, outcome, &rows)
    }

    /// Writes one finished episode (`rows`, each [`ROW_WIDTH`] values) and lists it.
    pub fn push_episode(
        &mut self,
        episode: u64,
        outcome: &str,
        rows: &[Vec<f32>],
    ) -> Result<(), DatasetError> {
        if let Some(r) = rows.iter().find(|r| r.len() != ROW_WIDTH) {
            return Err(DatasetError::Row(r.len()));
        }
        let name = format!("{EPISODES}/e{episode:06}.f32");
        let bytes: Vec<u8> = rows
            .iter()
            .flatten()
            .flat_map(|v| v.to_le_bytes())
            .collect();
        write_atomic(&self.dir.join(&name), &bytes)?;
        self.manifest.episodes.push(EpisodeEntry {
            episode,
            steps: rows.len() as u64,
            outcome: outcome.to_owned(),
            file: name,
            bytes: bytes.len() as u64,
        });
        self.manifest.complete = self.manifest.episodes.len() >= self.manifest.planned_episodes;
        self.save()
    }

    fn save(&self) -> Result<(), DatasetError> {
        let file = self.dir.join(MANIFEST);
        let text = serde_json::to_string_pretty(&self.manifest).map_err(|e| io(&file, e))?;
        write_atomic(&file, text.as_bytes())
    }
}

/// A complete dataset, read into memory.
#[derive(Debug, Clone)]
pub struct Dataset {
    /// The manifest.
    pub manifest: Manifest,
    /// Per episode, its rows flattened (`steps × ROW_WIDTH`).
    pub episodes: Vec<Vec<f32>>,
}

impl Manifest {
    /// The stage vocabulary parsed, in its order: the stage each entry names, or `None` for an
    /// outcome label (an episode's last row). The one place a dataset's labels are parsed.
    pub fn stage_labels(&self) -> Vec<Option<Stage>> {
        self.stages.iter().map(|s| Stage::parse(s)).collect()
    }
}

impl Dataset {
    /// Opens the complete dataset in `dir`, checking every file against the manifest.
    pub fn open(dir: &Path) -> Result<Self, DatasetError> {
        let manifest = read_manifest(dir)?;
        if !manifest.complete {
            return Err(DatasetError::Incomplete {
                file: dir.join(MANIFEST),
                done: manifest.episodes.len(),
                planned: manifest.planned_episodes,
            });
        }
        let episodes = manifest
            .episodes
            .iter()
            .map(|e| read_episode(dir, e))
            .collect::<Result<_, _>>()?;
        Ok(Dataset { manifest, episodes })
    }

    /// Opens several complete datasets ([`Dataset::open`] each) as one: the stage vocabularies
    /// are united (each episode's `stage` column re-indexed into the union, first seen first) and
    /// the episodes interleaved by their position within their own dataset, so that the last
    /// fraction of the merged episodes (what trainers hold out) is the last fraction of each.
    /// One directory gives that dataset unchanged.
    pub fn open_all(dirs: &[PathBuf]) -> Result<Self, DatasetError> {
        let parts = dirs
            .iter()
            .map(|d| Dataset::open(d))
            .collect::<Result<Vec<_>, _>>()?;
        Ok(Dataset::merge(parts))
    }

    /// The datasets `parts` as one; see [`Dataset::open_all`].
    pub fn merge(mut parts: Vec<Dataset>) -> Dataset {
        if parts.len() == 1
            && let Some(one) = parts.pop()
        {
            return one;
        }
        let stage = column("stage").map_or(0, |c| c.start);
        let mut stages: Vec<String> = Vec::new();
        // (fractional position within its dataset, dataset, episode entry, rows)
        let mut all = Vec::new();
        for (k, part) in parts.into_iter().enumerate() {
            let remap: Vec<f32> = part
                .manifest
                .stages
                .iter()
                .map(|name| {
                    let i = stages.iter().position(|s| s == name).unwrap_or_else(|| {
                        stages.push(name.clone());
                        stages.len() - 1
                    });
                    i as f32
                })
                .collect();
            let n = part.episodes.len().max(1) as f64;
            for (i, (entry, mut rows)) in part
                .manifest
                .episodes
                .into_iter()
                .zip(part.episodes)
                .enumerate()
            {
                for r in rows.chunks_exact_mut(ROW_WIDTH) {
                    if let Some(v) = remap.get(r[stage] as usize) {
                        r[stage] = *v;
                    }
                }
                all.push(((i + 1) as f64 / n, k, entry, rows));
            }
        }
        all.sort_by(|a, b| a.0.total_cmp(&b.0).then(a.1.cmp(&b.1)));
        let (entries, episodes): (Vec<_>, Vec<_>) =
            all.into_iter().map(|(_, _, e, r)| (e, r)).unzip();
        Dataset {
            manifest: Manifest {
                format_version: FORMAT_VERSION,
                columns: column_names(),
                stages,
                planned_episodes: entries.len(),
                episodes: entries,
                complete: true,
            },
            episodes,
        }
    }

    /// Rows in all episodes.
    pub fn steps(&self) -> usize {
        self.episodes.iter().map(|e| e.len() / ROW_WIDTH).sum()
    }
}

fn read_episode(dir: &Path, e: &EpisodeEntry) -> Result<Vec<f32>, DatasetError> {
    let file = dir.join(&e.file);
    let bytes = fs::read(&file).map_err(|err| io(&file, err))?;
    let expected = e.steps * (ROW_WIDTH * 4) as u64;
    if bytes.len() as u64 != e.bytes || e.bytes != expected {
        return Err(DatasetError::Truncated {
            file,
            expected: e.bytes,
            actual: bytes.len() as u64,
        });
    }
    Ok(bytes
        .chunks_exact(4)
        .map(|b| f32::from_le_bytes([b[0], b[1], b[2], b[3]]))
        .collect())
}

#[cfg(test)]
mod tests {
    use super::*;

    fn temp(name: &str) -> PathBuf {
        let d = std::env::temp_dir().join(format!("torl-dataset-{name}-{}", std::process::id()));
        let _ = fs::remove_dir_all(&d);
        d
    }

    fn row(x: f32) -> Vec<f32> {
        vec![x; ROW_WIDTH]
    }

    #[test]
    fn the_layout_is_consistent() {
        assert_eq!(column_names().len(), ROW_WIDTH);
        assert_eq!(column("q_rad"), Some(2..8));
        assert_eq!(column("source"), Some(ROW_WIDTH - 1..ROW_WIDTH));
        assert_eq!(column("nope"), None);
    }

    #[test]
    fn a_dataset_round_trips_and_is_refused_until_complete() {
        let dir = temp("roundtrip");
        let mut w = DatasetWriter::create(&dir, 2).unwrap();
        assert_eq!(w.stage_index("cup/approach"), 0);
        assert_eq!(w.stage_index("cup/grasp"), 1);
        assert_eq!(w.stage_index("cup/approach"), 0);
        w.push_episode(0, "success", &[row(1.0), row(2.0)]).unwrap();
        let err = Dataset::open(&dir).unwrap_err();
        assert!(
            matches!(
                err,
                DatasetError::Incomplete {
                    done: 1,
                    planned: 2,
                    ..
                }
            ),
            "{err}"
        );
        let mut w = DatasetWriter::resume(&dir).unwrap();
        w.push_episode(1, "slip", &[row(3.0)]).unwrap();
        let d = Dataset::open(&dir).unwrap();
        assert_eq!(d.steps(), 3);
        assert_eq!(d.manifest.stages, ["cup/approach", "cup/grasp"]);
        assert_eq!(d.episodes[1], row(3.0));
        assert!(
            DatasetWriter::create(&dir, 2).is_err(),
            "overwrote a dataset"
        );
        let _ = fs::remove_dir_all(&dir);
    }

    #[test]
    fn truncated_files_and_foreign_layouts_are_named() {
        let dir = temp("bad");
        let mut w = DatasetWriter::create(&dir, 1).unwrap();
        w.push_episode(0, "success", &[row(1.0), row(2.0)]).unwrap();
        let file = dir.join("episodes/e000000.f32");
        let bytes = fs::read(&file).unwrap();
        fs::write(&file, &bytes[..bytes.len() - 7]).unwrap();
        let err = Dataset::open(&dir).unwrap_err().to_string();
        assert!(
            err.contains("e000000.f32") && err.contains("truncated"),
            "{err}"
        );

        let manifest = dir.join(MANIFEST);
        let text = fs::read_to_string(&manifest).unwrap();
        fs::write(&manifest, text.replace("\"q_rad.0\"", "\"q.0\"")).unwrap();
        let err = Dataset::open(&dir).unwrap_err().to_string();
        assert!(
            err.contains("dataset.json") && err.contains("column 2"),
            "{err}"
        );
        assert!(DatasetWriter::resume(&dir).is_err());
        assert!(matches!(
            w.push_episode(1, "x", &[vec![0.0; 3]]),
            Err(DatasetError::Row(3))
        ));
        let _ = fs::remove_dir_all(&dir);
    }

    #[test]
    fn merged_datasets_share_one_stage_vocabulary_and_interleave_their_episodes() {
        let stage = column("stage").unwrap().start;
        let labelled = |x: f32, st: usize| {
            let mut r = row(x);
            r[stage] = st as f32;
            r
        };
        let (a, b) = (temp("merge-a"), temp("merge-b"));
        let mut w = DatasetWriter::create(&a, 2).unwrap();
        let grasp = w.stage_index("cup/grasp");
        w.push_episode(0, "success", &[labelled(1.0, grasp)])
            .unwrap();
        w.push_episode(1, "success", &[labelled(2.0, grasp)])
            .unwrap();
        let mut w = DatasetWriter::create(&b, 4).unwrap();
        let (flip, grasp_b) = (w.stage_index("latch/flip"), w.stage_index("cup/grasp"));
        for e in 0..4 {
            let st = if e % 2 == 0 { flip } else { grasp_b };
            w.push_episode(e, "success", &[labelled(10.0 + e as f32, st)])
                .unwrap();
        }
        let d = Dataset::open_all(&[a.clone(), b.clone()]).unwrap();
        assert_eq!(d.manifest.stages, ["cup/grasp", "latch/flip"]);
        let firsts: Vec<(f32, f32)> = d.episodes.iter().map(|e| (e[0], e[stage])).collect();
        // Positions 1/2, 2/2 in A and 1/4 … 4/4 in B; B's `cup/grasp` (index 1 there) is 0 here.
        assert_eq!(
            firsts,
            [
                (10.0, 1.0),
                (1.0, 0.0),
                (11.0, 0.0),
                (12.0, 1.0),
                (2.0, 0.0),
                (13.0, 0.0)
            ]
        );
        assert!(d.manifest.complete);
        assert_eq!(d.manifest.episodes.len(), 6);
        let one = Dataset::open_all(std::slice::from_ref(&b)).unwrap();
        assert_eq!(one.episodes, Dataset::open(&b).unwrap().episodes);
        let _ = (fs::remove_dir_all(&a), fs::remove_dir_all(&b));
    }
}
