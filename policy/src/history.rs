//! The one wrench-history rule (docs/design.md §5): which past fingertip wrenches a query sees.
//!
//! A history of `len` samples at `stride_steps` holds, at control step `t`, the wrenches of steps
//! `t − k·stride_steps` for `k = len, …, 1`, **oldest first**; a step before the episode's first
//! repeats the first. Training rows (a recorded episode, [`HistorySpec::of_recorded`]) and live
//! queries ([`WrenchHistory::push`] after every step, then [`WrenchHistory::samples`]) go through
//! this one rule, so the stage estimator, the learned reference and the refiners see at run time
//! exactly what they were trained on.

use serde::{Deserialize, Serialize};
use std::collections::VecDeque;
use torl_hw::types::WRENCH_DIM;

/// How many past wrenches a history holds, and how far apart.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct HistorySpec {
    /// Samples J. Default 10.
    pub len: usize,
    /// Control steps between samples. Default 4 (0.2 s at 20 Hz: J = 10 spans 2 s, paper §3.1).
    pub stride_steps: usize,
}

impl Default for HistorySpec {
    fn default() -> Self {
        HistorySpec {
            len: 10,
            stride_steps: 4,
        }
    }
}

impl HistorySpec {
    /// Steps the oldest sample lies back, `len · stride_steps`.
    pub fn span_steps(&self) -> usize {
        self.len * self.stride_steps
    }

    /// The history at step `t` of a recorded episode whose step `i` measured `wrench(i)`.
    pub fn of_recorded(
        &self,
        t: usize,
        wrench: impl Fn(usize) -> [f64; WRENCH_DIM],
    ) -> Vec<[f64; WRENCH_DIM]> {
        (1..=self.len)
            .rev()
            .map(|k| wrench(t.saturating_sub(k * self.stride_steps)))
            .collect()
    }
}

/// The wrench input of a query: the current wrench, then every history sample minus it, in f32
/// (the dataset's precision), so a recorded row and a live query of the same states give the
/// same bytes.
pub fn centred(current: &[f64; WRENCH_DIM], history: &[[f64; WRENCH_DIM]]) -> Vec<f32> {
    let now: Vec<f32> = current.iter().map(|v| *v as f32).collect();
    let mut out = Vec::with_capacity(WRENCH_DIM * (1 + history.len()));
    out.extend_from_slice(&now);
    for past in history {
        out.extend(past.iter().zip(&now).map(|(p, c)| *p as f32 - c));
    }
    out
}

/// A live wrench history: push the measured wrench after every control step (and the first).
#[derive(Debug, Clone, PartialEq)]
pub struct WrenchHistory {
    spec: HistorySpec,
    /// The last `span_steps + 1` wrenches, oldest first.
    recent: VecDeque<[f64; WRENCH_DIM]>,
    /// The episode's first wrench (what steps before it repeat).
    first: Option<[f64; WRENCH_DIM]>,
    /// Wrenches pushed.
    pushed: usize,
}

impl WrenchHistory {
    /// An empty history of `spec`.
    pub fn new(spec: HistorySpec) -> Self {
        WrenchHistory {
            spec,
            recent: VecDeque::with_capacity(spec.span_steps() + 1),
            first: None,
            pushed: 0,
        }
    }

    /// The spec.
    pub fn spec(&self) -> &HistorySpec {
        &self.spec
    }

    /// Folds in the wrench measured at the next step.
    pub fn push(&mut self, w: [f64; WRENCH_DIM]) {
        self.first.get_or_insert(w);
        self.recent.push_back(w);
        while self.recent.len() > self.spec.span_steps() + 1 {
            self.recent.pop_front();
        }
        self.pushed += 1;
    }

    /// The history at the newest step, oldest first (zeros before anything was pushed).
    pub fn samples(&self) -> Vec<[f64; WRENCH_DIM]> {
        let Some(t) = self.pushed.checked_sub(1) else {
            return vec![[0.0; WRENCH_DIM]; self.spec.len];
        };
        let kept_from = self.pushed - self.recent.len();
        let first = self.first.unwrap_or([0.0; WRENCH_DIM]);
        self.spec.of_recorded(t, |i| {
            i.checked_sub(kept_from)
                .and_then(|j| self.recent.get(j).copied())
                .unwrap_or(first)
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn w(v: f64) -> [f64; WRENCH_DIM] {
        [v; WRENCH_DIM]
    }

    #[test]
    fn the_history_is_oldest_first_at_the_stride_and_repeats_the_first_step() {
        let spec = HistorySpec {
            len: 3,
            stride_steps: 2,
        };
        let mut h = WrenchHistory::new(spec);
        for t in 0..5 {
            h.push(w(t as f64));
        }
        // Newest is 4: steps 4 − 6, 4 − 4, 4 − 2 → clamped 0, 0, 2.
        let s: Vec<f64> = h.samples().iter().map(|x| x[0]).collect();
        assert_eq!(s, vec![0.0, 0.0, 2.0]);
        for t in 5..20 {
            h.push(w(t as f64));
        }
        let s: Vec<f64> = h.samples().iter().map(|x| x[0]).collect();
        assert_eq!(s, vec![13.0, 15.0, 17.0]);
    }

    #[test]
    fn a_live_history_equals_the_recorded_rule_at_every_step() {
        let spec = HistorySpec::default();
        let episode: Vec<[f64; WRENCH_DIM]> = (0..120)
            .map(|i| {
                let mut x = [0.0; WRENCH_DIM];
                x.iter_mut()
                    .enumerate()
                    .for_each(|(j, v)| *v = (i * 13 + j) as f64 * 0.1);
                x
            })
            .collect();
        let mut live = WrenchHistory::new(spec);
        for (t, x) in episode.iter().enumerate() {
            live.push(*x);
            assert_eq!(
                live.samples(),
                spec.of_recorded(t, |i| episode[i]),
                "step {t}"
            );
        }
    }
}
