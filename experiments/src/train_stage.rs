//! `torl train-stage`: trains the stage estimator ([`torl_policy::stage`]) on a `torl collect`
//! dataset and measures it on the held-out episodes: per-step semantic accuracy, per stage, how
//! many mismatches sit next to a true stage change, and the route switches per episode at the
//! reference's query cadence with and without the route gate.
//!
//! The run directory holds `config.json` (first), `model/` (the estimator),
//! `training_curve.json` and `curve.png` (loss and held-out accuracy per epoch),
//! `heldout_stages.json` and `stages.png` (predicted against true stage along the longest
//! held-out episodes) and `results.json`.

use crate::figures::stages::{HELDOUT_STAGES, HeldoutStages};
use crate::figures::{CurvePanel, TRAINING_CURVE, TrainingCurve};
use crate::rundir::RunDir;
use anyhow::{Context, Result};
use indicatif::{ProgressBar, ProgressStyle};
use serde::{Deserialize, Serialize};
use std::collections::BTreeMap;
use std::path::PathBuf;
use std::time::Instant;

use torl_policy::stage::{HeldoutEpisode, ObjectSource, StageEstimatorConfig, train};
use torl_rl::Device;
use torl_rl::routing::{GateConfig, RouteGate};
use torl_sim::robot::CONTROL_PERIOD_S;
use torl_sim::scene::SceneConfig;

/// Held-out episodes drawn in the stage figure.
const HELDOUT_STAGE_EPISODES: usize = 3;
use torl_sim::task::{ContactWindow, Stage};

/// Everything `train-stage` depends on (`config.json`).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct TrainStageConfig {
    /// The dataset directories (one or more `torl collect` runs, merged by
    /// [`torl_policy::dataset::Dataset::open_all`]).
    pub datasets: Vec<PathBuf>,
    /// The estimator and its training.
    pub estimator: StageEstimatorConfig,
    /// The nominal scene whose belief becomes the object features when
    /// `estimator.features.objects` is `belief` ([`crate::belief_rows`]).
    pub scene: PathBuf,
    /// The route gate the switch counts use.
    pub gate: GateConfig,
    /// Control steps between reference queries (one routing decision each). Default 10.
    pub chunk_len: usize,
}

/// Route switches per held-out episode, averaged.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct RouteSwitches {
    /// Of the ground-truth route.
    pub truth: f64,
    /// Of the raw predicted route (every query's prediction taken).
    pub raw: f64,
    /// Through the gate.
    pub gated: f64,
}

/// `results.json`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct TrainStageResults {
    /// Per-step accuracy on the held-out episodes.
    pub heldout_accuracy: f64,
    /// Accuracy per true stage (held out).
    pub accuracy_by_stage: BTreeMap<String, f64>,
    /// Share of mismatches within `boundary_window_steps` of a true stage change.
    pub mismatches_near_boundary: f64,
    /// Training and held-out sizes.
    pub train_steps: usize,
    /// Held-out steps.
    pub heldout_steps: usize,
    /// Held-out episodes.
    pub heldout_episodes: usize,
    /// Final training loss.
    pub final_loss: f64,
    /// Route switches per episode.
    pub route_switches_per_episode: RouteSwitches,
    /// Training wall time, s.
    pub train_wall_s: f64,
    /// Features nearly constant in the training data (deviation at most `feature_std_floor`):
    /// a run that moves one of them is outside what the estimator has seen.
    #[serde(default)]
    pub near_constant_features: Vec<String>,
}

/// Route switches of one episode at the query cadence: of the truth, of the raw predictions, and
/// through the gate (all starting on the base route).
pub fn switches(
    e: &HeldoutEpisode,
    classes: &[Stage],
    chunk_len: usize,
    gate: &GateConfig,
) -> [usize; 3] {
    let route = |c: usize| classes.get(c).and_then(|s| s.contact_window());
    let queries: Vec<usize> = (0..e.truth.len()).step_by(chunk_len.max(1)).collect();
    let changes = |routes: &mut dyn Iterator<Item = Option<ContactWindow>>| {
        let mut last = None;
        routes
            .filter(|r| {
                let changed = *r != last;
                last = *r;
                changed
            })
            .count()
    };
    let truth = changes(&mut queries.iter().map(|&t| route(e.truth[t])));
    let raw = changes(&mut queries.iter().map(|&t| route(e.predicted[t])));
    let mut g = RouteGate::new(gate.clone());
    for &t in &queries {
        g.update(route(e.predicted[t]), f64::from(e.confidence[t]));
    }
    [truth, raw, g.switches()]
}

fn by_stage(heldout: &[HeldoutEpisode], classes: &[Stage]) -> BTreeMap<String, f64> {
    let mut counts: BTreeMap<String, (usize, usize)> = BTreeMap::new();
    for e in heldout {
        for (p, t) in e.predicted.iter().zip(&e.truth) {
            let c = counts.entry(classes[*t].to_string()).or_default();
            c.0 += usize::from(p == t);
            c.1 += 1;
        }
    }
    counts
        .into_iter()
        .map(|(k, (hit, n))| (k, hit as f64 / n.max(1) as f64))
        .collect()
}

/// Trains and measures `cfg` in `dir`.
pub fn train_stage(cfg: &TrainStageConfig, dir: &RunDir) -> Result<TrainStageResults> {
    let mut data = crate::lerobot::import::open_any(&cfg.datasets)?;
    if cfg.estimator.features.objects == ObjectSource::Belief {
        let scene = SceneConfig::load(&cfg.scene, None)
            .with_context(|| format!("cannot load the scene {}", cfg.scene.display()))?;
        crate::belief_rows::replace_objects_with_belief(&mut data, &scene)?;
    }
    dir.write_json("config.json", cfg)?;
    let bar = ProgressBar::new(cfg.estimator.epochs as u64);
    if let Ok(style) = ProgressStyle::with_template("{bar:30} epoch {pos}/{len}  {msg}  {elapsed}")
    {
        bar.set_style(style);
    }
    let started = Instant::now();
    let (est, report) = train(&data, &cfg.estimator, &Device::flex(), &mut |_, s| {
        bar.inc(1);
        bar.set_message(format!(
            "loss {:.3}  held-out accuracy {:.1}%",
            s.loss,
            100.0 * s.heldout_accuracy
        ));
    })?;
    let train_wall_s = started.elapsed().as_secs_f64();
    bar.finish_and_clear();
    est.save(&dir.path().join("model"))?;
    let classes = est.classes();
    let n = report.heldout.len().max(1) as f64;
    let mut sums = [0usize; 3];
    for e in &report.heldout {
        let s = switches(e, classes, cfg.chunk_len, &cfg.gate);
        sums.iter_mut().zip(s).for_each(|(a, b)| *a += b);
    }
    let curve = TrainingCurve {
        panels: vec![
            CurvePanel {
                title: "training loss".into(),
                y_label: "cross-entropy (nats)".into(),
                y_range: None,
                series: vec![(
                    "train".into(),
                    report.epochs.iter().map(|e| e.loss).collect(),
                )],
            },
            CurvePanel {
                title: "held-out per-step accuracy".into(),
                y_label: "accuracy".into(),
                y_range: Some((0.0, 1.0)),
                series: vec![(
                    "held out".into(),
                    report.epochs.iter().map(|e| e.heldout_accuracy).collect(),
                )],
            },
        ],
    };
    dir.write_json(TRAINING_CURVE, &curve)?;
    // The longest held-out episodes (full-task ones where the data has them), in their order.
    let mut longest: Vec<usize> = (0..report.heldout.len()).collect();
    longest.sort_by_key(|&i| std::cmp::Reverse(report.heldout[i].truth.len()));
    longest.truncate(HELDOUT_STAGE_EPISODES);
    longest.sort_unstable();
    let stages = HeldoutStages {
        classes: classes.iter().map(ToString::to_string).collect(),
        dt_s: CONTROL_PERIOD_S,
        episodes: longest.iter().map(|&i| report.heldout[i].clone()).collect(),
    };
    dir.write_json(HELDOUT_STAGES, &stages)?;
    let results = TrainStageResults {
        heldout_accuracy: report.heldout_accuracy,
        accuracy_by_stage: by_stage(&report.heldout, classes),
        mismatches_near_boundary: report.mismatches_near_boundary,
        train_steps: report.train_steps,
        heldout_steps: report.heldout_steps,
        heldout_episodes: report.heldout_episodes,
        final_loss: report.epochs.last().map_or(f64::NAN, |e| e.loss),
        route_switches_per_episode: RouteSwitches {
            truth: sums[0] as f64 / n,
            raw: sums[1] as f64 / n,
            gated: sums[2] as f64 / n,
        },
        train_wall_s,
        near_constant_features: report.near_constant_features.clone(),
    };
    dir.write_json("results.json", &results)?;
    crate::figures::draw_supported(dir.path())?;
    Ok(results)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_gate_removes_a_one_query_flicker() {
        let classes: Vec<Stage> = ["latch/grip", "latch/flip", "latch/lock"]
            .map(|s| s.parse().unwrap())
            .to_vec();
        // Truth: grip for 3 queries, then the latch window (flip, lock). The prediction flickers
        // into the window for one query early, with full confidence.
        let truth = [0, 0, 0, 1, 1, 2, 2];
        let pred = [0, 1, 0, 1, 1, 2, 2];
        let e = HeldoutEpisode {
            truth: truth.to_vec(),
            predicted: pred.to_vec(),
            confidence: vec![0.99; 7],
        };
        let [t, raw, gated] = switches(&e, &classes, 1, &GateConfig::default());
        assert_eq!(t, 1, "flip and lock are one window");
        assert_eq!(raw, 3, "in, out, in");
        assert_eq!(gated, 1);
    }
}
