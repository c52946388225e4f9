//! The route gate between a stage prediction and the refiner that runs (paper Appendix A.3,
//! "Stage estimator routing").
//!
//! A predicted route is accepted only when its confidence exceeds a threshold (0.9) *and* the same
//! route was predicted for two consecutive chunks. Otherwise the gate keeps the last stable route
//! or, when there is none yet, falls back to the base route, where the reference chunk executes
//! unchanged. `torl adapt --router learned` runs the stage estimator's prediction through it at
//! every reference query; the oracle router of the sim (`--router oracle`) routes the true stage
//! directly (it is never unsure).

use serde::{Deserialize, Serialize};

/// Settings of the gate.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct GateConfig {
    /// A prediction must be more confident than this. Default 0.9.
    pub min_confidence: f64,
    /// Consecutive chunks with the same predicted route before it is accepted. Default 2.
    pub repeats: usize,
}

impl Default for GateConfig {
    fn default() -> Self {
        GateConfig {
            min_confidence: 0.9,
            repeats: 2,
        }
    }
}

/// The gate's state; `R` is the route type (`None` = the base route).
#[derive(Debug, Clone, PartialEq)]
pub struct RouteGate<R> {
    config: GateConfig,
    stable: Option<R>,
    candidate: Option<(Option<R>, usize)>,
    switches: usize,
}

impl<R: Copy + PartialEq> RouteGate<R> {
    /// A gate on the base route.
    pub fn new(config: GateConfig) -> Self {
        RouteGate {
            config,
            stable: None,
            candidate: None,
            switches: 0,
        }
    }

    /// The route in force (`None` = base).
    pub fn route(&self) -> Option<R> {
        self.stable
    }

    /// How often the route in force has changed.
    pub fn switches(&self) -> usize {
        self.switches
    }

    /// Feeds one chunk's prediction (`None` = base) with its confidence; returns the route to run.
    pub fn update(&mut self, predicted: Option<R>, confidence: f64) -> Option<R> {
        let sure = confidence > self.config.min_confidence; // false for NaN
        if !sure {
            // An unsure prediction breaks the run of agreeing ones and changes nothing.
            self.candidate = None;
            return self.stable;
        }
        let count = match self.candidate {
            Some((r, n)) if r == predicted => n + 1,
            _ => 1,
        };
        self.candidate = Some((predicted, count));
        if count >= self.config.repeats && predicted != self.stable {
            self.stable = predicted;
            self.switches += 1;
        }
        self.stable
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[derive(Debug, Clone, Copy, PartialEq)]
    enum W {
        Latch,
        Egg,
    }

    #[test]
    fn a_route_needs_two_confident_agreeing_chunks() {
        let mut g = RouteGate::new(GateConfig::default());
        assert_eq!(
            g.update(Some(W::Latch), 0.95),
            None,
            "one chunk is not enough"
        );
        assert_eq!(g.update(Some(W::Latch), 0.95), Some(W::Latch));
        assert_eq!(
            g.update(Some(W::Egg), 0.99),
            Some(W::Latch),
            "keeps the stable route"
        );
        assert_eq!(g.update(Some(W::Latch), 0.99), Some(W::Latch));
        assert_eq!(g.update(None, 0.97), Some(W::Latch));
        assert_eq!(
            g.update(None, 0.97),
            None,
            "back to base after two base chunks"
        );
        assert_eq!(g.switches(), 2);
    }

    #[test]
    fn unsure_predictions_change_nothing_and_break_the_run() {
        let mut g = RouteGate::new(GateConfig::default());
        assert_eq!(g.update(Some(W::Egg), 0.95), None);
        assert_eq!(g.update(Some(W::Egg), 0.9), None, "0.9 is not above 0.9");
        assert_eq!(g.update(Some(W::Egg), 0.95), None, "the run started again");
        assert_eq!(g.update(Some(W::Egg), 0.95), Some(W::Egg));
        assert_eq!(
            g.update(Some(W::Latch), f64::NAN),
            Some(W::Egg),
            "NaN confidence is unsure"
        );
    }

    #[test]
    fn gate_reduces_switches_on_a_flickering_prediction() {
        // Ground truth: base, then a latch window; the estimator flickers at the boundary.
        let predictions = [
            (None, 0.99),
            (Some(W::Latch), 0.92),
            (None, 0.95),
            (Some(W::Latch), 0.97),
            (Some(W::Latch), 0.98),
            (Some(W::Egg), 0.91),
            (Some(W::Latch), 0.99),
        ];
        let ungated = predictions.windows(2).filter(|w| w[0].0 != w[1].0).count();
        let mut g = RouteGate::new(GateConfig::default());
        for (p, c) in predictions {
            g.update(p, c);
        }
        assert_eq!(g.route(), Some(W::Latch));
        assert_eq!((ungated, g.switches()), (5, 1));
    }
}
