//! Wrench figures: the measured fingertip wrench through a cup insertion (from a `torl run`
//! trace), and the learned reference's predicted future wrench against the measured one (from
//! the data `torl train-ref` writes, `reference_wrench.json`).

use crate::plot::{Axis, Chart, Figure, GREY, Line, Rendered, Span, color};
use anyhow::{Context, Result, bail};
use serde::{Deserialize, Serialize};
use std::io::BufRead;
use std::path::Path;
use torl_sim::episode::StepRecord;

/// File name of the reference's wrench data.
pub const REFERENCE_WRENCH: &str = "reference_wrench.json";

/// One held-out query of a contact segment: 50 (the horizon) steps of predicted and measured
/// wrench after it.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct WrenchSegment {
    /// Subtask (`cup`, `latch`, `egg`).
    pub subtask: String,
    /// Ground-truth stage at the query (e.g. `latch/flip`).
    pub stage: String,
    /// Held-out episode index in the dataset.
    pub episode: usize,
    /// Query row in the episode.
    pub query_step: usize,
    /// Predicted ‖w‖ per step ahead, N.
    pub predicted_norm_n: Vec<f64>,
    /// Measured ‖w‖ per step ahead, N.
    pub measured_norm_n: Vec<f64>,
    /// Predicted left-fingertip wrench `[fx fy fz τx τy τz]` per step ahead (N, N·m).
    pub predicted_left: Vec<[f64; 6]>,
    /// Measured left-fingertip wrench per step ahead.
    pub measured_left: Vec<[f64; 6]>,
}

/// `reference_wrench.json`: what the wrench figures of a trained reference show.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ReferenceWrench {
    /// Time per dataset row, s.
    pub dt_s: f64,
    /// A held-out episode: its index, measured ‖w‖ per row, and every query's predicted ‖w‖
    /// (query row, values for the rows after it).
    pub episode: usize,
    /// Measured ‖w‖ per row of that episode, N.
    pub measured_norm_n: Vec<f64>,
    /// `(query row, predicted ‖w‖ for the rows after it)`.
    pub predictions: Vec<(usize, Vec<f64>)>,
    /// Mean absolute error of the predicted ‖w‖ per step ahead `(step, N)`.
    pub mae_by_step_n: Vec<(usize, f64)>,
    /// The same for holding the current wrench, over all steps, N.
    pub hold_mae_n: f64,
    /// One segment per subtask with a contact stage in the held-out episodes.
    pub segments: Vec<WrenchSegment>,
}

impl ReferenceWrench {
    /// The held-out episode and the error over the horizon.
    pub fn overview(&self) -> Figure {
        let t = |i: usize| i as f64 * self.dt_s;
        let mut ep = Chart::new(
            format!("held-out episode {}: wrench norm", self.episode),
            Axis::from_zero("time (s)"),
            Axis::from_zero("‖w‖ (N)"),
        );
        ep.lines.push(Line::new(
            "measured",
            color(0),
            self.measured_norm_n
                .iter()
                .enumerate()
                .map(|(i, v)| (t(i), *v))
                .collect(),
        ));
        for (k, (q, pred)) in self.predictions.iter().enumerate() {
            let label = if k == 0 {
                "predicted at each query"
            } else {
                ""
            };
            let pts = pred
                .iter()
                .enumerate()
                .map(|(j, v)| (t(q + 1 + j), *v))
                .collect();
            ep.lines.push(Line::new(label, color(3), pts).width(1));
        }
        let mut mae = Chart::new(
            "error of the predicted norm over the horizon",
            Axis::from_zero("steps ahead"),
            Axis::from_zero("MAE of ‖w‖ (N)"),
        );
        let steps: Vec<(f64, f64)> = self
            .mae_by_step_n
            .iter()
            .map(|(k, v)| (*k as f64, *v))
            .collect();
        let last = steps.last().map_or(1.0, |p| p.0);
        mae.lines.push(Line::new("model", color(3), steps));
        mae.lines.push(
            Line::new(
                "hold current (all steps)",
                GREY,
                vec![(1.0, self.hold_mae_n), (last, self.hold_mae_n)],
            )
            .dashed(),
        );
        Figure::new(vec![ep, mae])
    }

    /// Predicted against measured ‖w‖ over the horizon, one panel per contact segment.
    pub fn segments_figure(&self) -> Option<Figure> {
        let panels: Vec<Chart> = self
            .segments
            .iter()
            .map(|s| {
                let mut c = Chart::new(
                    format!("{} (episode {}, row {})", s.stage, s.episode, s.query_step),
                    Axis::from_zero("steps ahead"),
                    Axis::from_zero("‖w‖ (N)"),
                );
                let pts = |v: &[f64]| -> Vec<(f64, f64)> {
                    v.iter()
                        .enumerate()
                        .map(|(k, y)| ((k + 1) as f64, *y))
                        .collect()
                };
                c.lines
                    .push(Line::new("measured", color(0), pts(&s.measured_norm_n)));
                c.lines
                    .push(Line::new("predicted", color(3), pts(&s.predicted_norm_n)).dashed());
                c
            })
            .collect();
        (!panels.is_empty()).then(|| Figure::new(panels))
    }

    /// The 6-D left-fingertip wrench on the latch segment: forces and torques, measured solid,
    /// predicted dashed.
    pub fn latch_left_figure(&self) -> Option<Figure> {
        let s = self.segments.iter().find(|s| s.subtask == "latch")?;
        let names = ["fx", "fy", "fz", "τx", "τy", "τz"];
        let panel = |title: &str, unit: &str, dims: std::ops::Range<usize>| {
            let mut c = Chart::new(
                format!("{}: left fingertip {title}", s.stage),
                Axis::from_zero("steps ahead"),
                Axis::data(unit),
            );
            for (i, d) in dims.enumerate() {
                let pts = |v: &[[f64; 6]]| -> Vec<(f64, f64)> {
                    v.iter()
                        .enumerate()
                        .map(|(k, w)| ((k + 1) as f64, w[d]))
                        .collect()
                };
                let name = names[d];
                c.lines.push(Line::new(
                    format!("{name} measured"),
                    color(i),
                    pts(&s.measured_left),
                ));
                c.lines.push(
                    Line::new(
                        format!("{name} predicted"),
                        color(i),
                        pts(&s.predicted_left),
                    )
                    .dashed(),
                );
            }
            c
        };
        Some(Figure::new(vec![
            panel("forces", "force (N)", 0..3),
            panel("torques", "torque (N·m)", 3..6),
        ]))
    }

    /// Writes `wrench`, `wrench_segments` and `wrench_latch_left` into `dir`.
    pub fn save(&self, dir: &Path) -> Result<Vec<Rendered>> {
        let mut out = vec![self.overview().save(&dir.join("wrench"))?];
        if let Some(f) = self.segments_figure() {
            out.push(f.save(&dir.join("wrench_segments"))?);
        }
        if let Some(f) = self.latch_left_figure() {
            out.push(f.save(&dir.join("wrench_latch_left"))?);
        }
        Ok(out)
    }
}

/// The steps of the first episode of `trace` that has a `cup/insert` step, from its
/// `cup/transport` to the end of `cup/release` (or the episode's end).
pub fn cup_insertion_steps(trace: &Path) -> Result<Vec<StepRecord>> {
    let f = std::fs::File::open(trace)
        .with_context(|| format!("cannot open the trace {}", trace.display()))?;
    let mut episode: Vec<StepRecord> = Vec::new();
    let mut found = false;
    for (i, line) in std::io::BufReader::new(f).lines().enumerate() {
        let line = line.with_context(|| format!("cannot read {}", trace.display()))?;
        let rec: StepRecord = serde_json::from_str(&line).with_context(|| {
            format!("{} line {}: not a torl trace line", trace.display(), i + 1)
        })?;
        if episode.last().is_some_and(|l| l.episode != rec.episode) {
            if found {
                break;
            }
            episode.clear();
        }
        found |= rec.stage == "cup/insert";
        episode.push(rec);
    }
    if !found {
        bail!(
            "{} has no `cup/insert` step: trace a cup or full-task run (`torl run --task cup --trace FILE`)",
            trace.display()
        );
    }
    let first = episode
        .iter()
        .position(|r| r.stage == "cup/transport" || r.stage == "cup/insert")
        .unwrap_or(0);
    let last = episode
        .iter()
        .rposition(|r| r.stage.starts_with("cup/"))
        .unwrap_or(episode.len() - 1);
    Ok(episode[first..=last].to_vec())
}

/// The measured fingertip forces through a cup insertion (the paper's appendix figure), the
/// insert stage shaded. Written beside the trace as `<trace>.cup_insertion.png/.svg`.
pub fn cup_insertion_from_trace(trace: &Path) -> Result<Rendered> {
    let steps = cup_insertion_steps(trace)?;
    let mut panels = Vec::new();
    for (pad, offset) in [("left", 0), ("right", 6)] {
        let mut c = Chart::new(
            format!(
                "cup insertion, episode {}: {pad} fingertip",
                steps[0].episode
            ),
            Axis::data("time in episode (s)"),
            Axis::data("force, pad frame (N)"),
        );
        let insert: Vec<f64> = steps
            .iter()
            .filter(|r| r.stage == "cup/insert")
            .map(|r| r.t_s)
            .collect();
        if let (Some(a), Some(b)) = (insert.first(), insert.last()) {
            c.spans.push(Span {
                label: "cup/insert".into(),
                x: (*a, *b),
                color: GREY,
            });
        }
        for (i, axis) in ["fx", "fy", "fz"].iter().enumerate() {
            let pts = steps
                .iter()
                .filter_map(|r| r.wrench.map(|w| (r.t_s, w[offset + i])))
                .collect();
            c.lines.push(Line::new(*axis, color(i), pts));
        }
        panels.push(c);
    }
    let name = trace
        .file_name()
        .map(|n| n.to_string_lossy().into_owned())
        .unwrap_or_else(|| "trace".into());
    Figure::new(panels).save(&trace.with_file_name(format!("{name}.cup_insertion")))
}
