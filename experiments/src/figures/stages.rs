//! The stage estimator's figure: predicted against true stage along held-out episodes, the
//! mismatches shaded (the data `torl train-stage` writes, `heldout_stages.json`).

use crate::plot::{Axis, Chart, Figure, Line, Span, color};
use serde::{Deserialize, Serialize};
use torl_policy::stage::HeldoutEpisode;

/// File name of the held-out stage data.
pub const HELDOUT_STAGES: &str = "heldout_stages.json";

/// `heldout_stages.json`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct HeldoutStages {
    /// Stage names, indexed by class.
    pub classes: Vec<String>,
    /// Time per row, s.
    pub dt_s: f64,
    /// Held-out episodes (the longest ones: full-task episodes where there are any).
    pub episodes: Vec<HeldoutEpisode>,
}

/// Contiguous runs `[from, to)` of rows where the prediction differs from the truth.
pub fn mismatch_runs(e: &HeldoutEpisode) -> Vec<(usize, usize)> {
    let mut out = Vec::new();
    let mut start = None;
    let n = e.truth.len().min(e.predicted.len());
    for i in 0..=n {
        let bad = i < n && e.truth[i] != e.predicted[i];
        match (bad, start) {
            (true, None) => start = Some(i),
            (false, Some(s)) => {
                out.push((s, i));
                start = None;
            }
            _ => {}
        }
    }
    out
}

impl HeldoutStages {
    /// One panel per episode; `None` without episodes.
    pub fn figure(&self) -> Option<Figure> {
        let ticks: Vec<(f64, String)> = self
            .classes
            .iter()
            .enumerate()
            .map(|(i, s)| (i as f64, s.clone()))
            .collect();
        let t = |i: usize| i as f64 * self.dt_s;
        let panels: Vec<Chart> = self
            .episodes
            .iter()
            .enumerate()
            .map(|(k, e)| {
                let n = e.truth.len().min(e.predicted.len());
                let wrong = mismatch_runs(e);
                let share =
                    wrong.iter().map(|(a, b)| b - a).sum::<usize>() as f64 / n.max(1) as f64;
                let mut c = Chart::new(
                    format!(
                        "held-out episode {}: {:.1}% of steps mismatched",
                        k + 1,
                        100.0 * share
                    ),
                    Axis::from_zero("time (s)"),
                    Axis::fixed("stage", -0.5, self.classes.len() as f64 - 0.5)
                        .with_ticks(ticks.clone()),
                );
                for (a, b) in wrong {
                    c.spans.push(Span {
                        label: "mismatch".into(),
                        x: (t(a), t(b)),
                        color: color(3),
                    });
                }
                let line = |v: &[usize]| -> Vec<(f64, f64)> {
                    v.iter()
                        .take(n)
                        .enumerate()
                        .map(|(i, s)| (t(i), *s as f64))
                        .collect()
                };
                c.lines
                    .push(Line::new("true stage", color(0), line(&e.truth)).width(3));
                c.lines
                    .push(Line::new("predicted", color(1), line(&e.predicted)).dashed());
                c
            })
            .collect();
        (!panels.is_empty()).then_some(Figure {
            panels,
            panel_px: (760, 480),
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn mismatch_runs_cover_exactly_the_wrong_rows() {
        let e = HeldoutEpisode {
            predicted: vec![0, 1, 1, 2, 2, 0],
            confidence: vec![1.0; 6],
            truth: vec![0, 0, 1, 2, 1, 1],
        };
        assert_eq!(mismatch_runs(&e), vec![(1, 2), (4, 6)]);
    }
}
