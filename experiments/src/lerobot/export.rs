//! `torl export lerobot`: a torl dataset as a LeRobotDataset v3.0 directory (docs/lerobot.md §1).
//!
//! The source is a dataset directory (`torl collect`: `dataset.json`) or an adaptation run whose
//! rollouts were recorded (`torl adapt`: `rollouts/dataset.json`). Everything is written under
//! `OUT.partial` beside `OUT` and renamed to `OUT` once complete, so `OUT` either holds a whole
//! dataset or does not exist; an existing `OUT` is refused before anything is written.

use std::collections::BTreeMap;
use std::fs;
use std::path::{Path, PathBuf};

use anyhow::{Context, Result, bail};
use serde_json::{Value, json};
use torl_hw::stage::Stage;
use torl_policy::dataset::{Dataset, ROW_WIDTH, column};

use super::table::{self, Column, Table, Values};
use super::{CODEBASE_VERSION, DERIVED, Dtype, FEATURES, ROBOT_TYPE, names, width};

/// Export settings.
#[derive(Debug, Clone, PartialEq)]
pub struct ExportConfig {
    /// Frames per second written into `info.json`; frame `i` of an episode is stamped `i / fps`.
    /// Default 20 (the control rate of the sim and the rig, docs/design.md §1).
    pub fps: u32,
    /// Largest data file, MB of values before compression; an episode never spans two files.
    /// Default 100 (LeRobot's `DEFAULT_DATA_FILE_SIZE_IN_MB`).
    pub data_file_mb: usize,
    /// Data files per `chunk-NNN` directory. Default 1000 (LeRobot's `DEFAULT_CHUNK_SIZE`).
    pub chunk_size: usize,
}

impl Default for ExportConfig {
    fn default() -> Self {
        ExportConfig {
            fps: 20,
            data_file_mb: 100,
            chunk_size: 1000,
        }
    }
}

/// What an export wrote.
#[derive(Debug, Clone, PartialEq, serde::Serialize)]
pub struct ExportSummary {
    /// The dataset directory read.
    pub source: PathBuf,
    /// Episodes written.
    pub episodes: usize,
    /// Frames written.
    pub frames: usize,
    /// Data files written.
    pub data_files: usize,
    /// Bytes of the LeRobot directory.
    pub bytes: u64,
    /// Bytes of the source's episode files.
    pub source_bytes: u64,
}

/// The torl dataset directory inside `src`: `src` itself or its `rollouts/`.
pub fn dataset_dir(src: &Path) -> Result<PathBuf> {
    if src.join("dataset.json").is_file() {
        return Ok(src.to_path_buf());
    }
    let rollouts = src.join("rollouts");
    if rollouts.join("dataset.json").is_file() {
        return Ok(rollouts);
    }
    bail!(
        "{}: neither a dataset (no dataset.json) nor an adaptation run with recorded rollouts (no rollouts/dataset.json)",
        src.display()
    )
}

/// The task string of every row of one episode: the instruction of the subtask its stage belongs
/// to (an outcome row keeps the subtask before it).
fn row_tasks(rows: &[f32], stages: &[Option<Stage>]) -> Vec<&'static str> {
    let stage = column("stage").map_or(0, |c| c.start);
    let subtask = |r: &[f32]| {
        stages
            .get(r[stage] as usize)
            .copied()
            .flatten()
            .map(|s| s.subtask.instruction())
    };
    let first = rows.chunks_exact(ROW_WIDTH).find_map(subtask);
    let mut last = first.unwrap_or(UNLABELLED_TASK);
    rows.chunks_exact(ROW_WIDTH)
        .map(|r| {
            if let Some(t) = subtask(r) {
                last = t;
            }
            last
        })
        .collect()
}

/// The task of an episode none of whose rows names a stage.
pub const UNLABELLED_TASK: &str = "the latch-box task";

/// A data frame with a string index (what pandas writes for `tasks.parquet` and
/// `subtasks.parquet`, which LeRobot reads with `pandas.read_parquet`).
fn indexed(index: Vec<String>, column_name: &str) -> Table {
    let n = index.len() as i64;
    let pandas = json!({
        "index_columns": ["__index_level_0__"],
        "column_indexes": [{"name": null, "field_name": null, "pandas_type": "unicode",
                            "numpy_type": "object", "metadata": {"encoding": "UTF-8"}}],
        "columns": [
            {"name": column_name, "field_name": column_name, "pandas_type": "int64",
             "numpy_type": "int64", "metadata": null},
            {"name": null, "field_name": "__index_level_0__", "pandas_type": "unicode",
             "numpy_type": "object", "metadata": null}
        ],
        "attributes": {},
        "creator": {"library": "torl", "version": env!("CARGO_PKG_VERSION")},
        "pandas_version": "2.2.0"
    });
    Table {
        columns: vec![
            Column::new(
                column_name,
                Values::I64 {
                    width: 1,
                    data: (0..n).collect(),
                },
            ),
            Column::new("__index_level_0__", Values::Str(index)),
        ],
        metadata: vec![("pandas".into(), pandas.to_string())],
        ..Table::default()
    }
}

/// Per-dimension statistics of `rows × width` values: LeRobot's `stats.json` entry.
fn stats(data: &[f64], width: usize) -> Value {
    let rows = data.len() / width.max(1);
    let mut per: BTreeMap<&str, Vec<f64>> = BTreeMap::new();
    for d in 0..width {
        let mut v: Vec<f64> = (0..rows).map(|r| data[r * width + d]).collect();
        v.sort_by(f64::total_cmp);
        let n = v.len().max(1) as f64;
        let mean = v.iter().sum::<f64>() / n;
        let var = v.iter().map(|x| (x - mean).powi(2)).sum::<f64>() / n;
        let q = |p: f64| {
            v.get(((v.len().saturating_sub(1)) as f64 * p).round() as usize)
                .copied()
        };
        let put = |per: &mut BTreeMap<&str, Vec<f64>>, k, x: f64| per.entry(k).or_default().push(x);
        put(&mut per, "min", v.first().copied().unwrap_or(0.0));
        put(&mut per, "max", v.last().copied().unwrap_or(0.0));
        put(&mut per, "mean", mean);
        put(&mut per, "std", var.sqrt());
        for (k, p) in [
            ("q01", 0.01),
            ("q10", 0.10),
            ("q50", 0.5),
            ("q90", 0.9),
            ("q99", 0.99),
        ] {
            put(&mut per, k, q(p).unwrap_or(0.0));
        }
    }
    let mut out = serde_json::Map::new();
    for (k, v) in per {
        out.insert(k.into(), json!(v));
    }
    out.insert("count".into(), json!([rows]));
    Value::Object(out)
}

/// One frame feature's values over `frames` (episode, row) pairs.
fn feature_column(
    f: &super::Feature,
    data: &Dataset,
    frames: &[(usize, usize)],
    last: &[bool],
    success: &[bool],
) -> Column {
    let w = width(f);
    let mut vals: Vec<f32> = Vec::with_capacity(frames.len() * w);
    for (k, &(e, t)) in frames.iter().enumerate() {
        let row = &data.episodes[e][t * ROW_WIDTH..(t + 1) * ROW_WIDTH];
        if f.groups.is_empty() {
            // next.reward: the task's sparse success reward, on the last frame.
            vals.push(f32::from(u8::from(last[k] && success[k])));
        }
        for g in f.groups {
            if let Some(r) = column(g) {
                vals.extend_from_slice(&row[r]);
            }
        }
    }
    let values = match f.dtype {
        Dtype::F32 => Values::F32 {
            width: w,
            data: vals,
        },
        Dtype::I64 => Values::I64 {
            width: 1,
            data: vals.iter().map(|v| *v as i64).collect(),
        },
        Dtype::Bool => Values::Bool(vals.iter().map(|v| *v != 0.0).collect()),
    };
    Column::new(f.key, values)
}

fn values_f64(v: &Values) -> Vec<f64> {
    match v {
        Values::F32 { data, .. } => data.iter().map(|x| f64::from(*x)).collect(),
        Values::I64 { data, .. } => data.iter().map(|x| *x as f64).collect(),
        Values::Bool(b) => b.iter().map(|x| f64::from(u8::from(*x))).collect(),
        Values::Str(_) | Values::StrList(_) => Vec::new(),
    }
}

fn dir_bytes(dir: &Path) -> u64 {
    fs::read_dir(dir)
        .map(|it| {
            it.flatten()
                .map(|e| {
                    let p = e.path();
                    if p.is_dir() {
                        dir_bytes(&p)
                    } else {
                        e.metadata().map_or(0, |m| m.len())
                    }
                })
                .sum()
        })
        .unwrap_or(0)
}

/// Exports the torl dataset in `src` (see [`dataset_dir`]) to the new LeRobot directory `out`.
pub fn export(src: &Path, out: &Path, cfg: &ExportConfig) -> Result<ExportSummary> {
    if cfg.fps == 0 || cfg.data_file_mb == 0 || cfg.chunk_size == 0 {
        bail!("export: fps, data-file size and chunk size must be positive");
    }
    if out.exists() {
        bail!(
            "{}: already exists; export writes a new directory",
            out.display()
        );
    }
    let dir = dataset_dir(src)?;
    let data = Dataset::open(&dir)?;
    let partial = PathBuf::from(format!("{}.partial", out.display()));
    if partial.exists() {
        fs::remove_dir_all(&partial)
            .with_context(|| format!("cannot remove the unfinished {}", partial.display()))?;
    }
    let result = write_all(&data, &dir, &partial, cfg);
    match result {
        Ok(mut summary) => {
            fs::rename(&partial, out).with_context(|| {
                format!("cannot rename {} to {}", partial.display(), out.display())
            })?;
            summary.bytes = dir_bytes(out);
            Ok(summary)
        }
        Err(e) => {
            let _ = fs::remove_dir_all(&partial);
            Err(e)
        }
    }
}

fn write_all(data: &Dataset, dir: &Path, root: &Path, cfg: &ExportConfig) -> Result<ExportSummary> {
    let step = column("step").map_or(0, |c| c.start);
    let stages = data.manifest.stage_labels();
    // Tasks in first-seen order; per episode, its rows' task indices.
    let mut tasks: Vec<&'static str> = Vec::new();
    let mut frame_tasks: Vec<Vec<i64>> = Vec::new();
    for (entry, rows) in data.manifest.episodes.iter().zip(&data.episodes) {
        for (t, r) in rows.chunks_exact(ROW_WIDTH).enumerate() {
            if r[step] as usize != t + 1 {
                bail!(
                    "{}: episode {} row {t} has step {}, expected {} (rows must be consecutive control steps)",
                    dir.display(),
                    entry.episode,
                    r[step],
                    t + 1
                );
            }
        }
        let idx = row_tasks(rows, &stages)
            .into_iter()
            .map(|s| {
                let i = tasks.iter().position(|t| *t == s).unwrap_or_else(|| {
                    tasks.push(s);
                    tasks.len() - 1
                });
                i as i64
            })
            .collect();
        frame_tasks.push(idx);
    }
    // Data files: whole episodes, up to the size limit each.
    let frame_bytes: usize =
        FEATURES.iter().map(|f| width(f) * 4).sum::<usize>() + DERIVED.len() * 8;
    let limit = cfg.data_file_mb * 1024 * 1024;
    let mut files: Vec<Vec<usize>> = vec![Vec::new()];
    let mut size = 0;
    for (e, rows) in data.episodes.iter().enumerate() {
        let b = rows.len() / ROW_WIDTH * frame_bytes;
        if size > 0 && size + b > limit {
            files.push(Vec::new());
            size = 0;
        }
        size += b;
        if let Some(f) = files.last_mut() {
            f.push(e);
        }
    }
    let successes: Vec<bool> = data
        .manifest
        .episodes
        .iter()
        .map(|e| e.outcome == "success")
        .collect();
    let mut stat_values: BTreeMap<&str, (usize, Vec<f64>)> = BTreeMap::new();
    let mut episodes_cols: BTreeMap<&str, Vec<i64>> = BTreeMap::new();
    let mut index = 0i64;
    for (k, eps) in files.iter().enumerate() {
        let (chunk, file) = (k / cfg.chunk_size, k % cfg.chunk_size);
        let mut frames = Vec::new();
        let (mut last, mut success, mut fi, mut ei, mut ti) =
            (vec![], vec![], vec![], vec![], vec![]);
        for &e in eps {
            let n = data.episodes[e].len() / ROW_WIDTH;
            episodes_cols
                .entry("data/chunk_index")
                .or_default()
                .push(chunk as i64);
            episodes_cols
                .entry("data/file_index")
                .or_default()
                .push(file as i64);
            episodes_cols
                .entry("dataset_from_index")
                .or_default()
                .push(index);
            episodes_cols
                .entry("dataset_to_index")
                .or_default()
                .push(index + n as i64);
            episodes_cols.entry("length").or_default().push(n as i64);
            for (t, task) in frame_tasks[e].iter().enumerate() {
                frames.push((e, t));
                last.push(t + 1 == n);
                success.push(successes[e]);
                fi.push(t as i64);
                ei.push(e as i64);
                ti.push(*task);
            }
            index += n as i64;
        }
        let mut columns: Vec<Column> = FEATURES
            .iter()
            .map(|f| feature_column(f, data, &frames, &last, &success))
            .collect();
        let n = frames.len();
        let i64s = |data: Vec<i64>| Values::I64 { width: 1, data };
        columns.push(Column::new("next.done", Values::Bool(last.clone())));
        columns.push(Column::new(
            "next.success",
            Values::Bool(last.iter().zip(&success).map(|(l, s)| *l && *s).collect()),
        ));
        columns.push(Column::new(
            "timestamp",
            Values::F32 {
                width: 1,
                data: fi.iter().map(|t| *t as f32 / cfg.fps as f32).collect(),
            },
        ));
        columns.push(Column::new("frame_index", i64s(fi)));
        columns.push(Column::new("episode_index", i64s(ei)));
        columns.push(Column::new(
            "index",
            i64s((index - n as i64..index).collect()),
        ));
        columns.push(Column::new("task_index", i64s(ti)));
        for c in &columns {
            let w = match &c.values {
                Values::F32 { width, .. } | Values::I64 { width, .. } => *width,
                _ => 1,
            };
            let entry = stat_values
                .entry(leak_key(&c.name))
                .or_insert((w, Vec::new()));
            entry.1.extend(values_f64(&c.values));
        }
        let path = root.join(format!("data/chunk-{chunk:03}/file-{file:03}.parquet"));
        fs::create_dir_all(path.parent().unwrap_or(root))
            .with_context(|| format!("cannot create {}", path.display()))?;
        table::write(
            &path,
            &Table {
                columns,
                ..Table::default()
            },
        )?;
    }
    let n_eps = data.episodes.len();
    // Episode metadata.
    let meta_eps = root.join("meta/episodes/chunk-000/file-000.parquet");
    fs::create_dir_all(meta_eps.parent().unwrap_or(root))
        .with_context(|| format!("cannot create {}", meta_eps.display()))?;
    let ep_tasks: Vec<Vec<String>> = frame_tasks
        .iter()
        .map(|ts| {
            let mut seen: Vec<String> = Vec::new();
            for &t in ts {
                let s = tasks[t as usize].to_owned();
                if !seen.contains(&s) {
                    seen.push(s);
                }
            }
            seen
        })
        .collect();
    let i64s = |data: Vec<i64>| Values::I64 { width: 1, data };
    let mut ep_columns = vec![
        Column::new("episode_index", i64s((0..n_eps as i64).collect())),
        Column::new("tasks", Values::StrList(ep_tasks)),
    ];
    for key in [
        "length",
        "data/chunk_index",
        "data/file_index",
        "dataset_from_index",
        "dataset_to_index",
    ] {
        ep_columns.push(Column::new(
            key,
            i64s(episodes_cols.remove(key).unwrap_or_default()),
        ));
    }
    ep_columns.push(Column::new(
        "meta/episodes/chunk_index",
        i64s(vec![0; n_eps]),
    ));
    ep_columns.push(Column::new(
        "meta/episodes/file_index",
        i64s(vec![0; n_eps]),
    ));
    ep_columns.push(Column::new(
        "outcome",
        Values::Str(
            data.manifest
                .episodes
                .iter()
                .map(|e| e.outcome.clone())
                .collect(),
        ),
    ));
    ep_columns.push(Column::new(
        "torl_episode",
        i64s(
            data.manifest
                .episodes
                .iter()
                .map(|e| e.episode as i64)
                .collect(),
        ),
    ));
    table::write(
        &meta_eps,
        &Table {
            columns: ep_columns,
            ..Table::default()
        },
    )?;
    table::write(
        &root.join("meta/tasks.parquet"),
        &indexed(
            tasks.iter().map(|s| (*s).to_owned()).collect(),
            "task_index",
        ),
    )?;
    table::write(
        &root.join("meta/subtasks.parquet"),
        &indexed(data.manifest.stages.clone(), "subtask_index"),
    )?;
    // stats.json and info.json.
    let stats_json: serde_json::Map<String, Value> = stat_values
        .iter()
        .map(|(k, (w, v))| ((*k).to_owned(), stats(v, *w)))
        .collect();
    write_json(&root.join("meta/stats.json"), &Value::Object(stats_json))?;
    let mut features = serde_json::Map::new();
    for f in &FEATURES {
        features.insert(
            f.key.into(),
            json!({"dtype": f.dtype.name(), "shape": [width(f)], "names": names(f)}),
        );
    }
    for (key, dtype) in DERIVED {
        let names = if key.starts_with("next.") {
            json!([key])
        } else {
            Value::Null
        };
        features.insert(
            key.into(),
            json!({"dtype": dtype.name(), "shape": [1], "names": names}),
        );
    }
    let frames = index as usize;
    let info = json!({
        "codebase_version": CODEBASE_VERSION,
        "robot_type": ROBOT_TYPE,
        "total_episodes": n_eps,
        "total_frames": frames,
        "total_tasks": tasks.len(),
        "chunks_size": cfg.chunk_size,
        "data_files_size_in_mb": cfg.data_file_mb,
        "video_files_size_in_mb": 200,
        "fps": cfg.fps,
        "splits": {"train": format!("0:{n_eps}")},
        "data_path": "data/chunk-{chunk_index:03d}/file-{file_index:03d}.parquet",
        "video_path": null,
        "features": features,
    });
    write_json(&root.join("meta/info.json"), &info)?;
    Ok(ExportSummary {
        source: dir.to_path_buf(),
        episodes: n_eps,
        frames,
        data_files: files.len(),
        bytes: 0,
        source_bytes: data.manifest.episodes.iter().map(|e| e.bytes).sum(),
    })
}

/// Column names are `'static` in [`FEATURES`] and [`DERIVED`]; this finds the static copy.
fn leak_key(name: &str) -> &'static str {
    FEATURES
        .iter()
        .map(|f| f.key)
        .chain(DERIVED.iter().map(|(k, _)| *k))
        .find(|k| *k == name)
        .unwrap_or("unknown")
}

fn write_json(path: &Path, v: &Value) -> Result<()> {
    let text = serde_json::to_string_pretty(v).context("cannot serialise JSON")?;
    fs::write(path, text).with_context(|| format!("cannot write {}", path.display()))
}
