//! A LeRobotDataset v3.0 directory read back as a torl [`Dataset`] (docs/lerobot.md §3): what
//! `torl import lerobot` writes to disk, and what `train-stage` / `train-ref` read in place when a
//! `--dataset` directory holds `meta/info.json`.
//!
//! The frame features are the ones [`super::FEATURES`] maps to torl columns. A required feature
//! that is missing, or any mapped feature of another dtype or shape, is refused naming the file and
//! the feature; an optional one that is missing reads as zeros. Stage names come from
//! `meta/subtasks.parquet`, outcomes from the episodes' `outcome` column (else `success` where the
//! last frame says `next.success`, `failure` otherwise).

use std::fs;
use std::path::{Path, PathBuf};

use anyhow::{Context, Result, anyhow, bail};
use serde_json::Value;
use torl_policy::dataset::{
    Dataset, DatasetWriter, EpisodeEntry, FORMAT_VERSION, Manifest, ROW_WIDTH, column, column_names,
};

use super::table::{self, Table, Values};
use super::{CODEBASE_VERSION, Dtype, FEATURES, width};

/// Whether `dir` is a LeRobot dataset (it has `meta/info.json`).
pub fn is_lerobot(dir: &Path) -> bool {
    dir.join("meta/info.json").is_file()
}

/// Reads the `meta/info.json` of `root` and checks its version and the mapped features.
fn read_info(root: &Path) -> Result<Value> {
    let file = root.join("meta/info.json");
    let text =
        fs::read_to_string(&file).with_context(|| format!("cannot read {}", file.display()))?;
    let info: Value = serde_json::from_str(&text)
        .with_context(|| format!("{}: not a LeRobot info.json", file.display()))?;
    let version = info["codebase_version"].as_str().unwrap_or("(none)");
    if version != CODEBASE_VERSION {
        bail!(
            "{}: LeRobot dataset version {version}; torl reads {CODEBASE_VERSION} (convert it with LeRobot's own converter first)",
            file.display()
        );
    }
    let features = info["features"]
        .as_object()
        .ok_or_else(|| anyhow!("{}: no `features`", file.display()))?;
    for f in &FEATURES {
        if f.groups.is_empty() {
            continue;
        }
        match features.get(f.key) {
            None if f.required => bail!(
                "{}: no feature `{}`, which torl needs (its layout: docs/lerobot.md §1)",
                file.display(),
                f.key
            ),
            None => {}
            Some(spec) => {
                let dtype = spec["dtype"].as_str().unwrap_or("");
                let shape: Vec<u64> = spec["shape"]
                    .as_array()
                    .map(|a| a.iter().filter_map(Value::as_u64).collect())
                    .unwrap_or_default();
                if dtype != f.dtype.name() || shape != [width(f) as u64] {
                    bail!(
                        "{}: feature `{}` is {dtype} of shape {shape:?}; torl reads {} of shape [{}]",
                        file.display(),
                        f.key,
                        f.dtype.name(),
                        width(f)
                    );
                }
            }
        }
    }
    Ok(info)
}

/// The parquet files under `dir` (`chunk-*/file-*.parquet`), in name order.
fn parquet_files(dir: &Path) -> Result<Vec<PathBuf>> {
    let mut out = Vec::new();
    let chunks = fs::read_dir(dir).with_context(|| format!("cannot read {}", dir.display()))?;
    for c in chunks.flatten() {
        if c.path().is_dir() {
            for f in fs::read_dir(c.path())?.flatten() {
                if f.path().extension().is_some_and(|e| e == "parquet") {
                    out.push(f.path());
                }
            }
        }
    }
    out.sort();
    if out.is_empty() {
        bail!("{}: no parquet files", dir.display());
    }
    Ok(out)
}

fn i64s<'a>(t: &'a Table, name: &str, file: &Path) -> Result<&'a [i64]> {
    match t.column(name, file)? {
        Values::I64 { width: 1, data } => Ok(data),
        _ => bail!("{}: column `{name}` is not int64", file.display()),
    }
}

/// The string index of a pandas data frame written by LeRobot (`tasks.parquet`, `subtasks.parquet`),
/// ordered by its `index_column`.
fn string_index(file: &Path, index_column: &str) -> Result<Vec<String>> {
    let t = table::read(file)?;
    let idx = i64s(&t, index_column, file)?;
    let names = t
        .columns
        .iter()
        .find_map(|c| match &c.values {
            Values::Str(s) => Some(s),
            _ => None,
        })
        .ok_or_else(|| anyhow!("{}: no string index column", file.display()))?;
    let mut out = vec![String::new(); idx.len()];
    for (i, name) in idx.iter().zip(names) {
        let slot = out
            .get_mut(*i as usize)
            .ok_or_else(|| anyhow!("{}: `{index_column}` {i} out of range", file.display()))?;
        slot.clone_from(name);
    }
    Ok(out)
}

/// Reads the LeRobot v3.0 dataset in `root` as a torl dataset (in memory).
pub fn import(root: &Path) -> Result<Dataset> {
    read_info(root)?;
    let stages_file = root.join("meta/subtasks.parquet");
    let stages = if stages_file.is_file() {
        string_index(&stages_file, "subtask_index")?
    } else {
        bail!(
            "{}: missing; torl needs the stage names its `subtask_index` refers to",
            stages_file.display()
        )
    };
    // Episode metadata, file by file, each column looked up by name.
    let meta_file = root.join("meta/episodes");
    let (mut ep_index, mut from, mut to) = (Vec::new(), Vec::new(), Vec::new());
    let (mut outcomes, mut torl_episode): (Option<Vec<String>>, Option<Vec<i64>>) =
        (Some(Vec::new()), Some(Vec::new()));
    for f in parquet_files(&meta_file)? {
        let t = table::read(&f)?;
        ep_index.extend_from_slice(i64s(&t, "episode_index", &f)?);
        from.extend_from_slice(i64s(&t, "dataset_from_index", &f)?);
        to.extend_from_slice(i64s(&t, "dataset_to_index", &f)?);
        outcomes = match (outcomes, t.column("outcome", &f)) {
            (Some(mut o), Ok(Values::Str(s))) => {
                o.extend_from_slice(s);
                Some(o)
            }
            _ => None,
        };
        torl_episode = match (torl_episode, t.column("torl_episode", &f)) {
            (Some(mut o), Ok(Values::I64 { width: 1, data })) => {
                o.extend_from_slice(data);
                Some(o)
            }
            _ => None,
        };
    }
    let episode_numbers: Vec<i64> = torl_episode.clone().unwrap_or_else(|| ep_index.clone());
    let mut seen = std::collections::BTreeSet::new();
    if let Some(d) = episode_numbers
        .iter()
        .find(|e| !seen.insert(**e) || **e < 0)
    {
        bail!(
            "{}: episode {d} is listed twice (or is negative)",
            meta_file.display()
        );
    }
    // Frames, all files, in global index order.
    let mut rows: Vec<f32> = Vec::new();
    let mut global: Vec<i64> = Vec::new();
    let mut frame_episode: Vec<i64> = Vec::new();
    let mut success: Vec<bool> = Vec::new();
    for f in parquet_files(&root.join("data"))? {
        let t = table::read(&f)?;
        let n = t.rows();
        let base = rows.len();
        rows.resize(base + n * ROW_WIDTH, 0.0);
        let frame = i64s(&t, "frame_index", &f)?;
        let step = column("step").map_or(0, |c| c.start);
        for (i, fi) in frame.iter().enumerate() {
            rows[base + i * ROW_WIDTH + step] = (*fi + 1) as f32;
        }
        for feat in FEATURES.iter().filter(|f| !f.groups.is_empty()) {
            let Ok(values) = t.column(feat.key, &f) else {
                if feat.required {
                    bail!("{}: no column `{}`", f.display(), feat.key);
                }
                continue;
            };
            let w = width(feat);
            let as_f32: Vec<f32> = match (feat.dtype, values) {
                (Dtype::F32, Values::F32 { width, data }) if *width == w => data.clone(),
                (Dtype::I64, Values::I64 { width: 1, data }) => {
                    data.iter().map(|v| *v as f32).collect()
                }
                (Dtype::Bool, Values::Bool(b)) => {
                    b.iter().map(|v| f32::from(u8::from(*v))).collect()
                }
                _ => bail!(
                    "{}: column `{}` is not {} of width {w}",
                    f.display(),
                    feat.key,
                    feat.dtype.name()
                ),
            };
            for i in 0..n {
                let src = &as_f32[i * w..(i + 1) * w];
                let mut k = 0;
                for g in feat.groups {
                    if let Some(r) = column(g) {
                        let (at, len) = (base + i * ROW_WIDTH + r.start, r.len());
                        rows[at..at + len].copy_from_slice(&src[k..k + len]);
                        k += len;
                    }
                }
            }
        }
        global.extend_from_slice(i64s(&t, "index", &f)?);
        frame_episode.extend_from_slice(i64s(&t, "episode_index", &f)?);
        match t.column("next.success", &f) {
            Ok(Values::Bool(b)) => success.extend_from_slice(b),
            _ => success.extend(std::iter::repeat_n(false, n)),
        }
    }
    // Rows by global index (files may hold episodes in any order).
    let mut order: Vec<usize> = (0..global.len()).collect();
    order.sort_by_key(|&i| global[i]);
    if order
        .iter()
        .enumerate()
        .any(|(k, &i)| global[i] != k as i64)
    {
        bail!(
            "{}: frame `index` is not 0..{} without gaps",
            root.join("data").display(),
            global.len()
        );
    }
    let mut entries = Vec::new();
    let mut episodes = Vec::new();
    let mut next = 0i64;
    for (k, (&e, (&a, &b))) in ep_index.iter().zip(from.iter().zip(&to)).enumerate() {
        if a != next || b < a || b as usize > order.len() {
            bail!(
                "{}: episode {e} spans frames {a}..{b} of {}; episodes must cover the frames in order, each after the last",
                meta_file.display(),
                order.len()
            );
        }
        next = b;
        if let Some(&i) = order[a as usize..b as usize]
            .iter()
            .find(|&&i| frame_episode[i] != e)
        {
            bail!(
                "{}: frame {} says episode {}, the episode metadata says {e}",
                root.join("data").display(),
                global[i],
                frame_episode[i]
            );
        }
        let mut ep_rows = Vec::with_capacity((b - a) as usize * ROW_WIDTH);
        for &i in &order[a as usize..b as usize] {
            ep_rows.extend_from_slice(&rows[i * ROW_WIDTH..(i + 1) * ROW_WIDTH]);
        }
        let steps = (b - a) as u64;
        let episode = episode_numbers[k] as u64;
        let outcome = outcomes
            .as_ref()
            .and_then(|o| o.get(k).cloned())
            .unwrap_or_else(|| {
                let last_ok = b > a && success[order[b as usize - 1]];
                if last_ok { "success" } else { "failure" }.into()
            });
        entries.push(EpisodeEntry {
            episode,
            steps,
            outcome,
            file: format!("episodes/e{episode:06}.f32"),
            bytes: steps * (ROW_WIDTH * 4) as u64,
        });
        episodes.push(ep_rows);
    }
    if next as usize != order.len() {
        bail!(
            "{}: the episodes cover {next} of {} frames",
            meta_file.display(),
            order.len()
        );
    }
    Ok(Dataset {
        manifest: Manifest {
            format_version: FORMAT_VERSION,
            columns: column_names(),
            stages,
            planned_episodes: entries.len(),
            complete: true,
            episodes: entries,
        },
        episodes,
    })
}

/// Opens each of `dirs` as a torl dataset or, where it holds `meta/info.json`, a LeRobot one
/// ([`import`]), merged as [`Dataset::open_all`] merges torl datasets.
pub fn open_any(dirs: &[PathBuf]) -> Result<Dataset> {
    let parts = dirs
        .iter()
        .map(|d| {
            if is_lerobot(d) {
                import(d)
                    .with_context(|| format!("cannot read the LeRobot dataset {}", d.display()))
            } else {
                Dataset::open(d).map_err(anyhow::Error::from)
            }
        })
        .collect::<Result<Vec<_>>>()?;
    Ok(Dataset::merge(parts))
}

/// `torl import lerobot`: writes the LeRobot dataset `src` as the new torl dataset `out`, under
/// `out.partial` renamed into place when complete.
pub fn import_to(src: &Path, out: &Path) -> Result<usize> {
    if out.exists() {
        bail!(
            "{}: already exists; import writes a new directory",
            out.display()
        );
    }
    let data = import(src)?;
    let partial = PathBuf::from(format!("{}.partial", out.display()));
    if partial.exists() {
        fs::remove_dir_all(&partial)
            .with_context(|| format!("cannot remove the unfinished {}", partial.display()))?;
    }
    let write = || -> Result<()> {
        let mut w = DatasetWriter::create(&partial, data.episodes.len())?;
        for s in &data.manifest.stages {
            w.stage_index(s);
        }
        for (e, rows) in data.manifest.episodes.iter().zip(&data.episodes) {
            let rows: Vec<Vec<f32>> = rows.chunks_exact(ROW_WIDTH).map(<[f32]>::to_vec).collect();
            w.push_episode(e.episode, &e.outcome, &rows)?;
        }
        Ok(())
    };
    match write() {
        Ok(()) => {
            fs::rename(&partial, out).with_context(|| {
                format!("cannot rename {} to {}", partial.display(), out.display())
            })?;
            Ok(data.episodes.len())
        }
        Err(e) => {
            let _ = fs::remove_dir_all(&partial);
            Err(e)
        }
    }
}
