//! The stage estimator (paper Appendix A.3, "Stage estimator routing"): a light classifier that,
//! at each reference query, names the stage of the task from the policy-side features, with a
//! confidence the route gate (`torl_rl::routing`) filters.
//!
//! # Features ([`features`])
//! In sim the prefix is state tokens, not images (issue 7): proprioception (6 joints, gripper),
//! the current 12-D wrench, the wrench history (J samples, one every `history_stride_steps`,
//! each minus the current wrench), and the object poses (cup, egg: position and quaternion; the
//! latch's hinge angle). No flag the robot cannot see (locked, broken) is used. Features are
//! standardised with the training set's mean and deviation, which the model keeps.
//!
//! Where the object values come from is a setting ([`ObjectSource`]): the simulator's true state,
//! or the kinematic belief the rig has (nothing on the rig measures the objects). An estimator
//! is fed at run time what it was trained on; the two differ where the belief does (a held
//! latch's angle is the TCP's, which leads the handle), which is why an estimator trained on
//! true objects does not transfer to the rig (docs/design.md §6.2).
//!
//! # Model
//! An MLP, `features → hidden × layers (ReLU) → classes`, trained with softmax cross-entropy and
//! Adam on every step of the training episodes whose label is a stage (`subtask/phase`; the last
//! row of an episode carries its outcome instead). The confidence is the softmax probability of
//! the predicted class.

use std::fs;
use std::path::{Path, PathBuf};

use burn::module::Module;
use burn::nn::Linear;
use burn::optim::{AdamConfig, GradientsParams, ModuleOptimizer};
use burn::tensor::activation::{log_softmax, softmax};
use burn::tensor::{Device, Tensor, TensorData};
use rand::SeedableRng;
use rand::seq::SliceRandom;
use rand_chacha::ChaCha8Rng;
use serde::{Deserialize, Serialize};
use thiserror::Error;
use torl_hw::stage::Stage;

use crate::dataset::{Dataset, ROW_WIDTH, column};
use crate::history::{HistorySpec, centred};
use crate::mlp::mlp_forward;

/// Where the features' object values (cup and egg poses, latch angle) come from.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, Default)]
#[serde(rename_all = "snake_case")]
pub enum ObjectSource {
    /// The recorded state columns: the simulator's true object state. Only the simulator can feed
    /// it at run time; the rig refuses such an estimator. What estimators saved before the
    /// setting existed were trained on.
    True,
    /// The nominal kinematic belief (`torl_sim::belief`) replayed over each episode's measured
    /// TCP and gripper: what the rig knows of the objects, and so what it can feed. The trainer's
    /// caller puts the belief into the object columns before training; the routers run the same
    /// belief. The default.
    #[default]
    Belief,
}

/// What the features hold.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct StageFeatureConfig {
    /// Wrench-history samples J. Default 10.
    pub history_len: usize,
    /// Control steps between history samples. Default 4 (0.2 s at 20 Hz: J = 10 spans 2 s).
    pub history_stride_steps: usize,
    /// Where the object values come from. Default `belief` (an estimator saved before the
    /// setting existed loads as `true`, what it was trained on).
    pub objects: ObjectSource,
}

impl Default for StageFeatureConfig {
    fn default() -> Self {
        let h = HistorySpec::default();
        StageFeatureConfig {
            history_len: h.len,
            history_stride_steps: h.stride_steps,
            objects: ObjectSource::default(),
        }
    }
}

impl StageFeatureConfig {
    /// The wrench history the features hold.
    pub fn history(&self) -> HistorySpec {
        HistorySpec {
            len: self.history_len,
            stride_steps: self.history_stride_steps,
        }
    }

    /// Feature width: 7 proprio + 12 wrench + 12 J history + 15 object values.
    pub fn dim(&self) -> usize {
        7 + 12 + 12 * self.history_len + 15
    }
}

fn cols(name: &str) -> std::ops::Range<usize> {
    // The names are this crate's own layout; a miss is a programming error caught by the tests.
    column(name).unwrap_or(0..0)
}

/// What the features are made of, at one query.
#[derive(Debug, Clone, Copy)]
pub struct FeatureParts<'a> {
    /// Joints (6, rad) and gripper opening (m).
    pub proprio: &'a [f64; 7],
    /// The current wrench.
    pub wrench: &'a [f64; 12],
    /// The wrench history ([`crate::history`]: oldest first).
    pub history: &'a [[f64; 12]],
    /// Cup position (m) and quaternion `[x, y, z, w]`.
    pub cup_pose: &'a [f64; 7],
    /// Egg position and quaternion.
    pub egg_pose: &'a [f64; 7],
    /// Latch hinge angle, rad.
    pub latch_angle_rad: f64,
}

/// The feature vector of one query (`StageFeatureConfig::dim` values for J history samples).
pub fn features_from(p: &FeatureParts<'_>) -> Vec<f32> {
    let mut f: Vec<f32> = Vec::with_capacity(7 + 12 * (p.history.len() + 1) + 15);
    f.extend(p.proprio.iter().map(|v| *v as f32));
    f.extend(centred(p.wrench, p.history));
    f.extend(p.cup_pose.iter().map(|v| *v as f32));
    f.extend(p.egg_pose.iter().map(|v| *v as f32));
    f.push(p.latch_angle_rad as f32);
    f
}

fn take<const N: usize>(row: &[f32], name: &str) -> [f64; N] {
    let mut out = [0.0; N];
    out.iter_mut()
        .zip(&row[cols(name)])
        .for_each(|(o, v)| *o = f64::from(*v));
    out
}

/// The features of row `t` of one episode (`rows`: `steps × ROW_WIDTH`); history samples before
/// the first row repeat the first row.
pub fn features(rows: &[f32], t: usize, cfg: &StageFeatureConfig) -> Vec<f32> {
    let row = |i: usize| &rows[i * ROW_WIDTH..(i + 1) * ROW_WIDTH];
    let now = row(t);
    let q: [f64; 6] = take(now, "q_rad");
    let g: [f64; 1] = take(now, "gripper_m");
    let proprio = [q[0], q[1], q[2], q[3], q[4], q[5], g[0]];
    let history = cfg.history().of_recorded(t, |i| take(row(i), "wrench"));
    let latch: [f64; 1] = take(now, "latch_angle_rad");
    features_from(&FeatureParts {
        proprio: &proprio,
        wrench: &take(now, "wrench"),
        history: &history,
        cup_pose: &take(now, "cup_pose"),
        egg_pose: &take(now, "egg_pose"),
        latch_angle_rad: latch[0],
    })
}

/// Every setting of the estimator and its training.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct StageEstimatorConfig {
    /// The features.
    pub features: StageFeatureConfig,
    /// Hidden width. Default 128.
    pub hidden: usize,
    /// Hidden layers. Default 2.
    pub layers: usize,
    /// Adam learning rate. Default 1e-3.
    pub lr: f64,
    /// Batch size. Default 256.
    pub batch_size: usize,
    /// Passes over the training steps. Default 15.
    pub epochs: usize,
    /// Share of the episodes held out for evaluation (the last ones). Default 0.1.
    pub holdout_fraction: f64,
    /// A held-out mismatch within this many steps of a true stage change counts as a boundary
    /// mismatch. Default 10 (0.5 s).
    pub boundary_window_steps: usize,
    /// Seed of the weights and the batch order. Default 0.
    pub seed: u64,
    /// A feature's standard deviation is floored at this in the standardisation (in the
    /// feature's own unit: m, rad, N). A value nearly constant in the training data, such as an
    /// object's settled height, would otherwise turn a sub-millimetre difference at run time
    /// into an input hundreds of deviations out. Default 1e-3.
    pub feature_std_floor: f64,
}

impl Default for StageEstimatorConfig {
    fn default() -> Self {
        StageEstimatorConfig {
            features: StageFeatureConfig::default(),
            hidden: 128,
            layers: 2,
            lr: 1e-3,
            batch_size: 256,
            epochs: 15,
            holdout_fraction: 0.1,
            boundary_window_steps: 10,
            seed: 0,
            feature_std_floor: 1e-3,
        }
    }
}

/// Estimator errors.
#[derive(Debug, Error)]
pub enum StageError {
    /// A file could not be read or written.
    #[error("{file}: {message}")]
    File {
        /// The file.
        file: PathBuf,
        /// What went wrong.
        message: String,
    },
    /// Not enough data to train or to hold out.
    #[error("{0}")]
    Data(String),
    /// A setting out of its range.
    #[error("estimator setting `{field}` = {value}: {rule}")]
    Config {
        /// The setting.
        field: &'static str,
        /// Its value.
        value: String,
        /// What it must be.
        rule: &'static str,
    },
    /// A feature vector of the wrong width.
    #[error("{got} features, the estimator takes {want}")]
    Width {
        /// Given.
        got: usize,
        /// Expected.
        want: usize,
    },
}

fn file_err(file: &Path, e: impl std::fmt::Display) -> StageError {
    StageError::File {
        file: file.to_path_buf(),
        message: e.to_string(),
    }
}

/// One prediction.
#[derive(Debug, Clone, PartialEq)]
pub struct StagePrediction {
    /// Class index into [`StageEstimator::classes`].
    pub class: usize,
    /// Softmax probability of that class.
    pub confidence: f32,
}

/// What is saved beside the weights.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
struct Saved {
    /// [`FORMAT_VERSION`] of the writer (absent: before the history was oldest first).
    #[serde(default)]
    format_version: u32,
    config: StageEstimatorConfig,
    classes: Vec<Stage>,
    mean: Vec<f32>,
    std: Vec<f32>,
}

/// The trained estimator.
#[derive(Debug, Clone)]
pub struct StageEstimator {
    saved: Saved,
    net: Vec<Linear>,
    device: Device,
}

const META: &str = "stage_estimator.json";
/// Version of the saved estimator. 2: the wrench history in the features is oldest first (the one
/// rule of [`crate::history`]); estimators saved before it read the history newest first. 3: the
/// features name their [`ObjectSource`]; a version-2 estimator was trained on true objects.
const FORMAT_VERSION: u32 = 3;
const WEIGHTS: &str = "stage_estimator.mpk";

fn mlp(dims: &[usize], rng: &mut ChaCha8Rng, device: &Device) -> Vec<Linear> {
    crate::mlp::mlp(dims, rng, &mut 0, device)
}

fn dims(cfg: &StageEstimatorConfig, classes: usize) -> Vec<usize> {
    let mut d = vec![cfg.features.dim()];
    d.extend(std::iter::repeat_n(cfg.hidden, cfg.layers));
    d.push(classes);
    d
}

impl StageEstimator {
    /// The stages, in class order.
    pub fn classes(&self) -> &[Stage] {
        &self.saved.classes
    }

    /// The config it was trained with.
    pub fn config(&self) -> &StageEstimatorConfig {
        &self.saved.config
    }

    fn standardise(&self, f: &[f32]) -> Vec<f32> {
        f.iter()
            .zip(self.saved.mean.iter().zip(&self.saved.std))
            .map(|(x, (m, s))| (x - m) / s)
            .collect()
    }

    /// Predictions for a batch of raw feature vectors (`[B, F]` row-major).
    pub fn predict_batch(&self, features: &[f32]) -> Result<Vec<StagePrediction>, StageError> {
        let width = self.saved.config.features.dim();
        if features.is_empty() || !features.len().is_multiple_of(width) {
            return Err(StageError::Width {
                got: features.len(),
                want: width,
            });
        }
        let b = features.len() / width;
        let x: Vec<f32> = features
            .chunks_exact(width)
            .flat_map(|f| self.standardise(f))
            .collect();
        let x = Tensor::from_data(TensorData::new(x, [b, width]), &self.device);
        let p = softmax(mlp_forward(&self.net, x), 1);
        let p = p
            .into_data()
            .try_to_vec::<f32>()
            .map_err(|e| StageError::Data(format!("read-back: {e:?}")))?;
        let k = self.saved.classes.len();
        Ok(p.chunks_exact(k)
            .map(|row| {
                let (class, confidence) = row
                    .iter()
                    .copied()
                    .enumerate()
                    .fold((0, f32::MIN), |b, (i, v)| if v > b.1 { (i, v) } else { b });
                StagePrediction { class, confidence }
            })
            .collect())
    }

    /// The prediction for one feature vector ([`features`]).
    pub fn predict(&self, features: &[f32]) -> Result<StagePrediction, StageError> {
        let mut p = self.predict_batch(features)?;
        p.pop().ok_or(StageError::Data("no prediction".into()))
    }

    /// Writes `stage_estimator.json` (config, classes, standardisation) and the weights into
    /// `dir`, each atomically.
    pub fn save(&self, dir: &Path) -> Result<(), StageError> {
        fs::create_dir_all(dir).map_err(|e| file_err(dir, e))?;
        let meta = dir.join(META);
        let tmp = dir.join(".stage_estimator.json.tmp");
        let text = serde_json::to_string_pretty(&self.saved).map_err(|e| file_err(&meta, e))?;
        fs::write(&tmp, text).map_err(|e| file_err(&tmp, e))?;
        fs::rename(&tmp, &meta).map_err(|e| file_err(&meta, e))?;
        let weights = dir.join(WEIGHTS);
        let tmp = dir.join(".stage_estimator.tmp.mpk");
        self.net
            .clone()
            .save_file(&tmp)
            .map_err(|e| file_err(&tmp, e))?;
        fs::rename(&tmp, &weights).map_err(|e| file_err(&weights, e))
    }

    /// Loads an estimator saved by [`StageEstimator::save`]; a missing file or weights of another
    /// shape are named.
    pub fn load(dir: &Path, device: &Device) -> Result<Self, StageError> {
        let meta = dir.join(META);
        let text = fs::read_to_string(&meta).map_err(|e| file_err(&meta, e))?;
        let mut saved: Saved = serde_json::from_str(&text).map_err(|e| file_err(&meta, e))?;
        if saved.format_version == 2 {
            saved.config.features.objects = ObjectSource::True;
            saved.format_version = FORMAT_VERSION;
        }
        if saved.format_version != FORMAT_VERSION {
            return Err(file_err(
                &meta,
                format!(
                    "saved in format {} (this build reads {FORMAT_VERSION}: the wrench history became oldest first); retrain it with `torl train-stage`",
                    saved.format_version
                ),
            ));
        }
        let width = saved.config.features.dim();
        if saved.mean.len() != width || saved.std.len() != width || saved.classes.is_empty() {
            return Err(file_err(
                &meta,
                format!(
                    "standardisation of {} / {} values for {width} features, {} classes",
                    saved.mean.len(),
                    saved.std.len(),
                    saved.classes.len()
                ),
            ));
        }
        let mut rng = ChaCha8Rng::seed_from_u64(saved.config.seed);
        let shape = dims(&saved.config, saved.classes.len());
        let weights = dir.join(WEIGHTS);
        if !weights.is_file() {
            return Err(file_err(&weights, "missing"));
        }
        let net = mlp(&shape, &mut rng, &device.clone().autodiff())
            .valid()
            .try_load_file(&weights)
            .map_err(|e| file_err(&weights, e))?;
        Ok(StageEstimator {
            saved,
            net,
            device: device.clone(),
        })
    }
}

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

#[cfg(test)]
mod tests {
    use super::*;
    use crate::dataset::DatasetWriter;
    use rand::Rng;

    #[test]
    fn features_centre_the_history_on_the_current_wrench() {
        let cfg = StageFeatureConfig {
            history_len: 2,
            history_stride_steps: 1,
            ..StageFeatureConfig::default()
        };
        let w = cols("wrench");
        let mut rows = vec![0.0f32; 3 * ROW_WIDTH];
        for t in 0..3 {
            rows[t * ROW_WIDTH + w.start] = t as f32 * 2.0;
        }
        let f = features(&rows, 2, &cfg);
        assert_eq!(f.len(), cfg.dim());
        assert_eq!(f[7], 4.0, "current wrench");
        // Oldest first (the one history rule): two steps back, then one.
        assert_eq!(f[7 + 12], 0.0 - 4.0, "two steps back");
        assert_eq!(f[7 + 24], 2.0 - 4.0, "one step back");
        let f0 = features(&rows, 0, &cfg);
        assert_eq!(f0[7 + 12], 0.0, "before the start repeats the first row");
    }

    #[test]
    fn boundary_mismatches_are_counted_near_changes_only() {
        let e = HeldoutEpisode {
            truth: vec![0, 0, 0, 1, 1, 1, 1, 1, 1, 1],
            predicted: vec![0, 0, 1, 1, 1, 1, 1, 1, 1, 0],
            confidence: vec![1.0; 10],
        };
        assert_eq!(near_boundary(&[e], 2), 0.5);
    }

    /// A dataset where the stage is the sign of the first joint: learnable.
    fn toy(dir: &Path, episodes: usize) -> Dataset {
        let _ = fs::remove_dir_all(dir);
        let mut w = DatasetWriter::create(dir, episodes).unwrap();
        let a = w.stage_index("latch/flip");
        let b = w.stage_index("latch/lock");
        let done = w.stage_index("success");
        let q = cols("q_rad").start;
        let s = cols("stage").start;
        let mut rng = ChaCha8Rng::seed_from_u64(9);
        for e in 0..episodes {
            let rows: Vec<Vec<f32>> = (0..60)
                .map(|t| {
                    let mut r = vec![0.0; ROW_WIDTH];
                    let x: f32 = if t < 30 { -1.0 } else { 1.0 };
                    r[q] = x + rng.random_range(-0.3..0.3);
                    r[q + 1] = rng.random_range(-1.0..1.0);
                    r[s] = if t == 59 {
                        done as f32
                    } else if x < 0.0 {
                        a as f32
                    } else {
                        b as f32
                    };
                    r
                })
                .collect();
            w.push_episode(e as u64, "success", &rows).unwrap();
        }
        Dataset::open(dir).unwrap()
    }

    #[test]
    fn the_estimator_learns_a_separable_stage_and_round_trips() {
        let dir = std::env::temp_dir().join(format!("torl-stage-{}", std::process::id()));
        let data = toy(&dir.join("data"), 10);
        let cfg = StageEstimatorConfig {
            hidden: 16,
            epochs: 30,
            batch_size: 64,
            lr: 3e-3,
            ..Default::default()
        };
        let device = Device::flex();
        let mut seen = 0;
        let (est, report) = train(&data, &cfg, &device, &mut |_, _| seen += 1).unwrap();
        assert_eq!(seen, 30);
        assert_eq!(
            est.classes(),
            ["latch/flip".parse().unwrap(), "latch/lock".parse().unwrap()]
        );
        assert_eq!(report.heldout_episodes, 1);
        assert_eq!(report.heldout_steps, 59, "the outcome row is not a stage");
        assert!(report.heldout_accuracy > 0.95, "{report:?}");
        assert!(report.epochs[0].loss > report.epochs[29].loss);

        est.save(&dir.join("model")).unwrap();
        let back = StageEstimator::load(&dir.join("model"), &device).unwrap();
        let f = features(&data.episodes[9], 5, &cfg.features);
        assert_eq!(est.predict(&f).unwrap(), back.predict(&f).unwrap());
        assert!(est.predict(&f[..3]).is_err());
        let _ = fs::remove_file(dir.join("model").join(WEIGHTS));
        let e = StageEstimator::load(&dir.join("model"), &device).unwrap_err();
        assert!(e.to_string().contains(WEIGHTS), "{e}");
        let _ = fs::remove_dir_all(&dir);
    }
}
