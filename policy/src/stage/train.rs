//! Training the estimator on a dataset and measuring it on the held-out episodes.

use burn::module::Module;
use burn::optim::{AdamConfig, GradientsParams, ModuleOptimizer};
use burn::tensor::activation::log_softmax;
use burn::tensor::{Device, Tensor, TensorData};
use rand::SeedableRng;
use rand::seq::SliceRandom;
use rand_chacha::ChaCha8Rng;
use serde::{Deserialize, Serialize};

use super::features::cols;
use super::{
    FORMAT_VERSION, Saved, StageError, StageEstimator, StageEstimatorConfig, StageFeatureConfig,
    StagePrediction, dims, features, mlp,
};
use crate::dataset::{Dataset, ROW_WIDTH};
use crate::mlp::mlp_forward;
use torl_hw::stage::Stage;

/// One training epoch.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct EpochStats {
    /// Mean training cross-entropy.
    pub loss: f64,
    /// Per-step accuracy on the held-out episodes.
    pub heldout_accuracy: f64,
}

/// What training measured.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct TrainReport {
    /// Per epoch.
    pub epochs: Vec<EpochStats>,
    /// Training steps (rows).
    pub train_steps: usize,
    /// Held-out episodes and steps.
    pub heldout_episodes: usize,
    /// Held-out steps.
    pub heldout_steps: usize,
    /// Final per-step accuracy on the held-out episodes.
    pub heldout_accuracy: f64,
    /// Share of the held-out mismatches within `boundary_window_steps` of a true stage change.
    pub mismatches_near_boundary: f64,
    /// Held-out predictions per episode, for routing analyses.
    pub heldout: Vec<HeldoutEpisode>,
    /// The features ([`super::feature_names`]) whose deviation in the training data is at most
    /// `feature_std_floor`: nearly constant there, so a run that moves them (a joint the
    /// demonstrations never turn) is outside what the estimator has seen.
    pub near_constant_features: Vec<String>,
}

/// One held-out episode, step by step (outcome rows left out).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct HeldoutEpisode {
    /// Predicted class.
    pub predicted: Vec<usize>,
    /// Its confidence.
    pub confidence: Vec<f32>,
    /// True class.
    pub truth: Vec<usize>,
}

/// Labelled feature rows of some episodes.
struct Split {
    x: Vec<f32>,
    y: Vec<usize>,
    /// Per episode, its row range in `y`.
    episodes: Vec<std::ops::Range<usize>>,
}

fn split(
    data: &Dataset,
    episodes: &[usize],
    class_of: &[Option<usize>],
    cfg: &StageFeatureConfig,
) -> Split {
    let stage = cols("stage").start;
    let mut s = Split {
        x: Vec::new(),
        y: Vec::new(),
        episodes: Vec::new(),
    };
    for &e in episodes {
        let rows = &data.episodes[e];
        let start = s.y.len();
        for t in 0..rows.len() / ROW_WIDTH {
            let label = rows[t * ROW_WIDTH + stage] as usize;
            if let Some(Some(c)) = class_of.get(label) {
                s.x.extend(features(rows, t, cfg));
                s.y.push(*c);
            }
        }
        s.episodes.push(start..s.y.len());
    }
    s
}

fn moments(x: &[f32], width: usize, std_floor: f64) -> (Vec<f32>, Vec<f32>) {
    let n = (x.len() / width).max(1) as f64;
    let mut mean = vec![0.0f64; width];
    x.chunks_exact(width)
        .for_each(|r| r.iter().zip(&mut mean).for_each(|(v, m)| *m += *v as f64));
    mean.iter_mut().for_each(|m| *m /= n);
    let mut var = vec![0.0f64; width];
    x.chunks_exact(width).for_each(|r| {
        r.iter()
            .zip(&mean)
            .zip(&mut var)
            .for_each(|((v, m), s)| *s += (*v as f64 - m).powi(2))
    });
    let std = var
        .iter()
        .map(|v| (v / n).sqrt().max(std_floor) as f32)
        .collect();
    (mean.iter().map(|m| *m as f32).collect(), std)
}

/// Trains an estimator on `data` (the last `holdout_fraction` of its episodes held out);
/// `on_epoch` sees each epoch's figures.
pub fn train(
    data: &Dataset,
    cfg: &StageEstimatorConfig,
    device: &Device,
    on_epoch: &mut dyn FnMut(usize, &EpochStats),
) -> Result<(StageEstimator, TrainReport), StageError> {
    let vocab = data.manifest.stage_labels();
    let mut classes: Vec<Stage> = Vec::new();
    for s in vocab.iter().flatten() {
        if !classes.contains(s) {
            classes.push(*s);
        }
    }
    let class_of: Vec<Option<usize>> = vocab
        .iter()
        .map(|s| s.and_then(|s| classes.iter().position(|c| *c == s)))
        .collect();
    let n = data.episodes.len();
    let held = ((n as f64 * cfg.holdout_fraction).ceil() as usize).min(n.saturating_sub(1));
    if n < 2 || held == 0 || classes.len() < 2 {
        return Err(StageError::Data(format!(
            "{n} episodes and {} stage classes: need at least 2 of each to train and hold out",
            classes.len()
        )));
    }
    if !(cfg.feature_std_floor.is_finite() && cfg.feature_std_floor > 0.0) {
        return Err(StageError::Config {
            field: "feature_std_floor",
            value: cfg.feature_std_floor.to_string(),
            rule: "must be a positive number",
        });
    }
    let width = cfg.features.dim();
    let train_eps: Vec<usize> = (0..n - held).collect();
    let held_eps: Vec<usize> = (n - held..n).collect();
    let tr = split(data, &train_eps, &class_of, &cfg.features);
    let te = split(data, &held_eps, &class_of, &cfg.features);
    if tr.y.is_empty() || te.y.is_empty() {
        return Err(StageError::Data("no labelled steps to train on".into()));
    }
    let (mean, std) = moments(&tr.x, width, cfg.feature_std_floor);
    let near_constant_features = super::feature_names(&cfg.features)
        .into_iter()
        .zip(&std)
        .filter(|(_, s)| **s <= cfg.feature_std_floor as f32)
        .map(|(n, _)| n)
        .collect();
    let mut rng = ChaCha8Rng::seed_from_u64(cfg.seed);
    let ad = device.clone().autodiff();
    let mut net = mlp(&dims(cfg, classes.len()), &mut rng, &ad);
    let mut opt: ModuleOptimizer = AdamConfig::new().init();
    let mut est = StageEstimator {
        saved: Saved {
            format_version: FORMAT_VERSION,
            config: cfg.clone(),
            classes,
            mean,
            std,
        },
        net: Vec::new(),
        device: device.clone(),
    };
    let xs: Vec<f32> =
        tr.x.chunks_exact(width)
            .flat_map(|f| est.standardise(f))
            .collect();
    let k = est.saved.classes.len();
    let mut order: Vec<usize> = (0..tr.y.len()).collect();
    let mut epochs = Vec::new();
    for epoch in 0..cfg.epochs {
        order.shuffle(&mut rng);
        let (mut loss_sum, mut batches) = (0.0, 0usize);
        for idx in order.chunks(cfg.batch_size.max(1)) {
            let b = idx.len();
            let x: Vec<f32> = idx
                .iter()
                .flat_map(|&i| xs[i * width..(i + 1) * width].iter().copied())
                .collect();
            let mut onehot = vec![0.0f32; b * k];
            idx.iter()
                .enumerate()
                .for_each(|(r, &i)| onehot[r * k + tr.y[i]] = 1.0);
            let x = Tensor::from_data(TensorData::new(x, [b, width]), &ad);
            let y = Tensor::from_data(TensorData::new(onehot, [b, k]), &ad);
            let loss = (log_softmax(mlp_forward(&net, x), 1) * y)
                .sum_dim(1)
                .mean()
                .neg();
            loss_sum += loss.clone().inner().into_scalar::<f32>() as f64;
            batches += 1;
            let grads = GradientsParams::from_grads(loss.backward(), &net);
            net = opt.step(cfg.lr, net, grads);
        }
        est.net = net.clone().valid();
        let stats = EpochStats {
            loss: loss_sum / batches.max(1) as f64,
            heldout_accuracy: accuracy(&est.predict_batch(&te.x)?, &te.y),
        };
        on_epoch(epoch, &stats);
        epochs.push(stats);
    }
    est.net = net.valid();
    let pred = est.predict_batch(&te.x)?;
    let heldout: Vec<HeldoutEpisode> = te
        .episodes
        .iter()
        .map(|r| HeldoutEpisode {
            predicted: pred[r.clone()].iter().map(|p| p.class).collect(),
            confidence: pred[r.clone()].iter().map(|p| p.confidence).collect(),
            truth: te.y[r.clone()].to_vec(),
        })
        .collect();
    let report = TrainReport {
        train_steps: tr.y.len(),
        heldout_episodes: held,
        heldout_steps: te.y.len(),
        heldout_accuracy: epochs.last().map_or(0.0, |e| e.heldout_accuracy),
        mismatches_near_boundary: near_boundary(&heldout, cfg.boundary_window_steps),
        heldout,
        epochs,
        near_constant_features,
    };
    Ok((est, report))
}

fn accuracy(pred: &[StagePrediction], truth: &[usize]) -> f64 {
    let hits = pred
        .iter()
        .zip(truth)
        .filter(|(p, t)| p.class == **t)
        .count();
    hits as f64 / truth.len().max(1) as f64
}

/// The share of mismatches (prediction ≠ truth) within `window` steps of a change of the truth;
/// 0 without mismatches.
pub fn near_boundary(episodes: &[HeldoutEpisode], window: usize) -> f64 {
    let (mut near, mut all) = (0usize, 0usize);
    for HeldoutEpisode {
        predicted: pred,
        truth,
        ..
    } in episodes
    {
        let changes: Vec<usize> = (1..truth.len())
            .filter(|&t| truth[t] != truth[t - 1])
            .collect();
        for t in (0..truth.len()).filter(|&t| pred[t] != truth[t]) {
            all += 1;
            if changes.iter().any(|&c| t.abs_diff(c) <= window) {
                near += 1;
            }
        }
    }
    if all == 0 {
        0.0
    } else {
        near as f64 / all as f64
    }
}
