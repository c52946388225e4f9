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

mod features;
mod train;

pub use features::{
    FeatureParts, ObjectSource, StageFeatureConfig, feature_names, features, features_from,
};
pub use train::{EpochStats, HeldoutEpisode, TrainReport, near_boundary, train};

use std::fs;
use std::path::{Path, PathBuf};

use burn::module::Module;
use burn::nn::Linear;
use burn::tensor::activation::softmax;
use burn::tensor::{Device, Tensor, TensorData};
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use serde::{Deserialize, Serialize};
use thiserror::Error;
use torl_hw::stage::Stage;

use crate::mlp::mlp_forward;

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

#[cfg(test)]
mod tests {
    use super::features::cols;
    use super::*;
    use crate::dataset::{Dataset, DatasetWriter, ROW_WIDTH};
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
    fn every_feature_has_a_name() {
        let cfg = StageFeatureConfig::default();
        let names = feature_names(&cfg);
        assert_eq!(names.len(), cfg.dim());
        assert_eq!(names[3], "q_rad[3]");
        assert_eq!(names[19 + 12], "wrench_history[1][0]");
        assert_eq!(names.last().map(String::as_str), Some("latch_angle_rad"));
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
