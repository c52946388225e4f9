//! Every figure torl draws, made from the files a run or a grid leaves behind, so
//! `torl figures DIR` redraws them without re-running anything and the commands that write
//! them at the end of a run call the same code ([`regenerate`]).
//!
//! What a directory supports is read from what it holds:
//!
//! | file | written by | figures |
//! |---|---|---|
//! | `results.json` of an adaptation | `torl adapt` | `curve`, `ic_diagnostics` |
//! | adaptation runs in sub-directories (`*/results.json`, `adapt/*/results.json`) | `torl ablate`, `torl paper-tables` | `curves_<window>`, `ic_diagnostics_<window>` |
//! | `tables.json` | `torl paper-tables` | `ft_success_vs_throughput` |
//! | `training_curve.json` | `torl train-ref`, `torl train-stage` | `curve` |
//! | `reference_wrench.json` | `torl train-ref` | `wrench`, `wrench_segments`, `wrench_latch_left` |
//! | `heldout_stages.json` | `torl train-stage` | `stages` |
//! | a per-step trace (`torl run --trace FILE`) | `torl run` | `<trace>.cup_insertion` |
//!
//! Each figure is a PNG and an SVG (`crate::plot`).

pub mod adaptation;
pub mod stages;
pub mod wrench;

use crate::adapt::AdaptResults;
use crate::adapt::config::Window;
use crate::paper_tables::{Cell, Tables};
use crate::plot::{Axis, Chart, Figure, Line, Marker, Rendered, color};
use anyhow::{Context, Result, bail};
use serde::{Deserialize, Serialize};
use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

/// File name of a training curve's data.
pub const TRAINING_CURVE: &str = "training_curve.json";

/// `training_curve.json`: per-epoch series, one panel each group, as the training command
/// measured them.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct TrainingCurve {
    /// Panels, left to right.
    pub panels: Vec<CurvePanel>,
}

/// One panel of a training curve: series over epochs 1..=n.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct CurvePanel {
    /// Title.
    pub title: String,
    /// Vertical-axis label, with the unit.
    pub y_label: String,
    /// Fixed vertical range (e.g. `[0, 1]` for an accuracy); else from zero.
    pub y_range: Option<(f64, f64)>,
    /// `(label, value per epoch)`.
    pub series: Vec<(String, Vec<f64>)>,
}

impl TrainingCurve {
    /// The figure.
    pub fn figure(&self) -> Figure {
        let panels = self
            .panels
            .iter()
            .map(|p| {
                let y = match p.y_range {
                    Some((lo, hi)) => Axis::fixed(p.y_label.clone(), lo, hi),
                    None => Axis::from_zero(p.y_label.clone()),
                };
                let mut c = Chart::new(p.title.clone(), Axis::from_zero("epoch"), y);
                for (i, (label, v)) in p.series.iter().enumerate() {
                    let pts = v
                        .iter()
                        .enumerate()
                        .map(|(e, y)| ((e + 1) as f64, *y))
                        .collect();
                    c.lines
                        .push(Line::new(label.clone(), color(i), pts).marked());
                }
                c
            })
            .collect();
        Figure::new(panels)
    }
}

/// The paper's full-task reliability figure: full-task success (its pooled 95% Wilson interval
/// as the vertical bar) against successes per hour of robot time, one marker per method. `None`
/// when no full-task cell is done.
pub fn reliability(t: &Tables) -> Option<Figure> {
    let points: Vec<(&str, &Cell)> = t
        .rows
        .iter()
        .filter_map(|(v, cells)| cells.get(3)?.as_ref().map(|c| (v.as_str(), c)))
        .collect();
    if points.is_empty() {
        return None;
    }
    let mut c = Chart::new(
        format!(
            "Full task: success against throughput ({} seed{})",
            t.seeds,
            if t.seeds == 1 { "" } else { "s" }
        ),
        Axis::from_zero("successes per hour of robot time"),
        Axis::fixed("full-task success rate", 0.0, 1.0),
    );
    for (i, (v, cell)) in points.iter().enumerate() {
        c.markers.push(Marker {
            label: (*v).to_owned(),
            at: (cell.successes_per_hour, cell.mean),
            x_interval: None,
            y_interval: Some((cell.wilson[0], cell.wilson[1])),
            color: color(i),
        });
    }
    Some(Figure::new(vec![c]))
}

fn read_json<T: serde::de::DeserializeOwned>(path: &Path) -> Result<Option<T>> {
    if !path.is_file() {
        return Ok(None);
    }
    let text =
        std::fs::read_to_string(path).with_context(|| format!("cannot read {}", path.display()))?;
    Ok(serde_json::from_str(&text).ok())
}

/// The `stage` (window) a run's `config.json` names.
fn window_of(config: &Path) -> Result<Option<Window>> {
    let v: Option<serde_json::Value> = read_json(config)?;
    Ok(v.and_then(|v| serde_json::from_value(v.get("stage")?.clone()).ok()))
}

/// The adaptation runs directly under `dir` and under `dir/adapt`, in path order.
fn adaptation_runs(dir: &Path) -> Result<Vec<(PathBuf, AdaptResults)>> {
    let mut runs = Vec::new();
    for base in [dir.to_path_buf(), dir.join("adapt")] {
        let Ok(entries) = std::fs::read_dir(&base) else {
            continue;
        };
        let mut paths: Vec<PathBuf> = entries.filter_map(|e| Some(e.ok()?.path())).collect();
        paths.sort();
        for p in paths.into_iter().filter(|p| p.is_dir()) {
            if let Some(mut r) = read_json::<AdaptResults>(&p.join("results.json"))? {
                // The run's settings name its window; results written before they carried the
                // window read as Latch.
                if let Some(w) = window_of(&p.join("config.json"))? {
                    r.window = w;
                }
                runs.push((p, r));
            }
        }
    }
    Ok(runs)
}

/// Groups runs by window, then variant (in first-seen order within a window).
fn by_window(runs: &[(PathBuf, AdaptResults)]) -> BTreeMap<String, Vec<adaptation::Group<'_>>> {
    let mut out: BTreeMap<String, Vec<adaptation::Group>> = BTreeMap::new();
    for (_, r) in runs {
        let groups = out.entry(r.window.name().to_owned()).or_default();
        match groups.iter_mut().find(|g| g.variant == r.variant) {
            Some(g) => g.runs.push(r),
            None => groups.push(adaptation::Group {
                variant: r.variant.clone(),
                runs: vec![r],
            }),
        }
    }
    out
}

/// The figures of one adaptation run.
pub fn adaptation_run(dir: &Path, r: &AdaptResults) -> Result<Vec<Rendered>> {
    let title = format!("{} {} seed {}", r.window.name(), r.variant, r.seed);
    let groups = [adaptation::Group {
        variant: r.variant.clone(),
        runs: vec![r],
    }];
    let mut out = Vec::new();
    let curves = adaptation::curves(&title, &groups);
    if !curves.panels.is_empty() {
        out.push(curves.save(&dir.join("curve"))?);
    }
    if let Some(f) = adaptation::ic_diagnostics(&title, &groups) {
        out.push(f.save(&dir.join("ic_diagnostics"))?);
    }
    Ok(out)
}

/// Redraws every figure `path` supports (a run or grid directory, or a trace file), writing
/// each beside the files it comes from. Fails when `path` supports none.
pub fn regenerate(path: &Path) -> Result<Vec<Rendered>> {
    let out = draw_supported(path)?;
    if out.is_empty() {
        bail!(
            "{} holds nothing torl can plot: no adaptation results, training curve, reference \
             wrench, held-out stages, finished table cells or adaptation runs beneath it",
            path.display()
        );
    }
    Ok(out)
}

/// [`regenerate`], but nothing to draw is not an error (what a command calls on its own
/// directory, which may not have any finished part yet).
pub fn draw_supported(path: &Path) -> Result<Vec<Rendered>> {
    if path.is_file() {
        return Ok(vec![wrench::cup_insertion_from_trace(path)?]);
    }
    if !path.is_dir() {
        bail!(
            "{} is neither a run directory nor a trace file",
            path.display()
        );
    }
    let mut out = Vec::new();
    if let Some(r) = read_json::<AdaptResults>(&path.join("results.json"))? {
        out.extend(adaptation_run(path, &r)?);
    }
    if let Some(c) = read_json::<TrainingCurve>(&path.join(TRAINING_CURVE))? {
        out.push(c.figure().save(&path.join("curve"))?);
    }
    if let Some(w) = read_json::<wrench::ReferenceWrench>(&path.join(wrench::REFERENCE_WRENCH))? {
        out.extend(w.save(path)?);
    }
    let stages = read_json::<stages::HeldoutStages>(&path.join(stages::HELDOUT_STAGES))?;
    if let Some(f) = stages.and_then(|s| s.figure()) {
        out.push(f.save(&path.join("stages"))?);
    }
    let tables = read_json::<Tables>(&path.join("tables.json"))?;
    if let Some(f) = tables.as_ref().and_then(reliability) {
        out.push(f.save(&path.join("ft_success_vs_throughput"))?);
    }
    let runs = adaptation_runs(path)?;
    for (window, groups) in by_window(&runs) {
        let curves = adaptation::curves(&window, &groups);
        if !curves.panels.is_empty() {
            out.push(curves.save(&path.join(format!("curves_{window}")))?);
        }
        if let Some(f) = adaptation::ic_diagnostics(&window, &groups) {
            out.push(f.save(&path.join(format!("ic_diagnostics_{window}")))?);
        }
    }
    Ok(out)
}

#[cfg(test)]
mod tests;
