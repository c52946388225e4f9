//! The learned wrench-aware reference (paper §3.1): an action chunk and the future wrench predicted
//! together by joint action–wrench flow matching, trained on demonstrations.
//!
//! - [`config`]: every setting, the ablation switches and the named variants.
//! - [`net`]: the network (prefix tokens, wrench-history token, late fusion, soft MoE, bypass,
//!   action expert).
//! - [`data`]: training queries from a dataset and the standardisation saved with the model.
//! - [`train`]: training with held-out losses, atomic checkpoints and resume.
//!
//! [`WrenchRef`] is a trained model: [`WrenchRef::predict`] samples a chunk by integrating the
//! learned flow, and it implements [`ReferencePolicy`], told what the camera-free prefix sees
//! through [`ReferencePolicy::perceive`].

pub mod chunk;
pub mod config;
pub mod data;
pub mod net;
pub mod train;

use crate::dataset::DatasetError;
use crate::flow::euler_sample;
use crate::history::centred;
use crate::reference::{Executed, Perception, ReferenceChunk, ReferenceError, ReferencePolicy};
use burn::module::Module;
use burn::tensor::{Device, Tensor, TensorData};
use config::{ChunkTargets, WrenchRefConfig};
use data::Standardisation;
use net::{ACTION_DIM, PREFIX_DIM, RefNet, WRENCH_DIM, joint_dim, wrench_input_dim};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use serde::{Deserialize, Serialize};
use std::fs;
use std::path::{Path, PathBuf};
use thiserror::Error;
use torl_hw::intervention::GRIPPER_MAX_M;
use torl_hw::types::{Observation, Pose};

/// Why the learned reference failed.
#[derive(Debug, Error)]
pub enum WrenchRefError {
    /// A file could not be read, written or understood; the path and the cause are named.
    #[error("{path}: {detail}")]
    File {
        /// The file.
        path: PathBuf,
        /// What was wrong.
        detail: String,
    },
    /// A checkpoint from another model configuration.
    #[error("{path}: saved with `{field}` = {found}, this run has {expected}")]
    ConfigMismatch {
        /// The config file.
        path: PathBuf,
        /// The first differing field.
        field: String,
        /// This run's value.
        expected: String,
        /// The saved value.
        found: String,
    },
    /// The dataset.
    #[error(transparent)]
    Dataset(#[from] DatasetError),
    /// Bad settings or inputs.
    #[error("{0}")]
    Invalid(String),
}

fn file_err(path: &Path, detail: impl std::fmt::Display) -> WrenchRefError {
    WrenchRefError::File {
        path: path.to_owned(),
        detail: detail.to_string(),
    }
}

/// One sampled chunk.
#[derive(Debug, Clone, PartialEq)]
pub struct Prediction {
    /// H actions (m, rad, m) in the model's [`ChunkTargets`] form ([`WrenchRef::increments`]
    /// turns them into what the robot takes).
    pub actions: Vec<[f64; ACTION_DIM]>,
    /// H predicted wrenches (the current wrench plus the predicted residuals; the current wrench
    /// held without future-wrench prediction).
    pub wrench: Vec<[f64; WRENCH_DIM]>,
    /// The compact token `z` (`d_model` values).
    pub z: Vec<f32>,
}

/// The file names of a saved model.
const CONFIG_FILE: &str = "reference_config.json";
const STATS_FILE: &str = "standardisation.json";
const WEIGHTS_FILE: &str = "reference.bpk";

/// A trained reference; see the module docs.
#[derive(Debug)]
pub struct WrenchRef {
    config: WrenchRefConfig,
    stats: Standardisation,
    net: RefNet,
    device: Device,
    /// Flow-noise stream of the queries (seeded from the config, so runs repeat).
    noise: ChaCha8Rng,
    /// Scale of the starting noise (1: the learned distribution).
    noise_scale: f32,
    perception: Perception,
}

/// The saved description of a model.
#[derive(Debug, Clone, Serialize, Deserialize)]
struct Meta {
    config: WrenchRefConfig,
}

impl WrenchRef {
    /// A model of `net` with its settings and standardisation.
    pub fn new(
        config: WrenchRefConfig,
        stats: Standardisation,
        net: RefNet,
        device: &Device,
    ) -> Self {
        WrenchRef {
            noise: ChaCha8Rng::seed_from_u64(config.seed ^ 0xf10),
            config,
            stats,
            net,
            device: device.clone(),
            noise_scale: 1.0,
            perception: Perception::default(),
        }
    }

    /// This model sampling from noise scaled by `scale` (1: the learned distribution; 0: the
    /// flow integrated from the noise's centre, deterministic).
    pub fn with_noise_scale(mut self, scale: f32) -> Self {
        self.noise_scale = scale;
        self
    }

    /// The settings.
    pub fn config(&self) -> &WrenchRefConfig {
        &self.config
    }

    /// The network.
    pub fn net(&self) -> &RefNet {
        &self.net
    }

    /// Restarts the flow-noise stream (one per episode keeps resumed runs identical).
    pub fn reseed(&mut self, seed: u64) {
        self.noise = ChaCha8Rng::seed_from_u64(seed);
    }

    /// Samples one chunk for `prefix` (raw, [`data::assemble_prefix`]) and `wrench` (raw:
    /// the current wrench, then the J history samples oldest first, absolute), integrating the
    /// flow in `flow_steps` Euler steps from seeded noise.
    pub fn predict(
        &mut self,
        prefix: &[f32; PREFIX_DIM],
        current: &[f64; WRENCH_DIM],
        history: &[[f64; WRENCH_DIM]],
    ) -> Result<Prediction, WrenchRefError> {
        let cfg = &self.config;
        if history.len() != cfg.history_len {
            return Err(WrenchRefError::Invalid(format!(
                "{} wrench-history samples, the model takes {}",
                history.len(),
                cfg.history_len
            )));
        }
        let mut p = prefix.to_vec();
        self.stats.prefix.standardise(&mut p);
        let mut w = centred(current, history);
        self.stats.wrench.standardise(&mut w);
        let (h, y) = (cfg.horizon, joint_dim(&cfg.switches));
        let cond = self.net.condition(
            Tensor::from_data(TensorData::new(p, [1, PREFIX_DIM]), &self.device),
            Tensor::from_data(TensorData::new(w, [1, wrench_input_dim(cfg)]), &self.device),
        );
        let z = cond
            .z
            .clone()
            .into_data()
            .try_to_vec::<f32>()
            .map_err(|e| WrenchRefError::Invalid(format!("token read-back: {e:?}")))?;
        let noise: Vec<f32> = (0..h * y)
            .map(|_| self.noise_scale * standard_normal(&mut self.noise))
            .collect();
        let (net, device) = (&self.net, &self.device);
        let mut out = euler_sample(noise, cfg.flow_steps, |x, s| {
            let x = Tensor::from_data(TensorData::new(x.to_vec(), [1, h, y]), device);
            net.velocity(&cond, x, &[s])
                .into_data()
                .try_to_vec::<f32>()
                .map_err(|e| WrenchRefError::Invalid(format!("velocity read-back: {e:?}")))
        })?;
        self.stats.target.restore(&mut out);
        // A sampled gripper command can fall outside the stroke; the safety layer limits the rest.
        let actions = out
            .chunks_exact(y)
            .map(|r| {
                let mut a: [f64; ACTION_DIM] = std::array::from_fn(|i| f64::from(r[i]));
                a[ACTION_DIM - 1] = a[ACTION_DIM - 1].clamp(0.0, GRIPPER_MAX_M);
                a
            })
            .collect();
        let wrench = out
            .chunks_exact(y)
            .map(|r| {
                std::array::from_fn(|i| {
                    let residual = r.get(ACTION_DIM + i).copied().unwrap_or(0.0);
                    current[i] + f64::from(residual)
                })
            })
            .collect();
        Ok(Prediction { actions, wrench, z })
    }

    /// The increments the robot takes for a chunk `actions` in this model's form, queried with
    /// the TCP `measured` and the commander at `commanded` (both base frame).
    pub fn increments(
        &self,
        actions: &[[f64; ACTION_DIM]],
        measured: &Pose,
        commanded: &Pose,
    ) -> Vec<[f64; ACTION_DIM]> {
        match self.config.targets {
            ChunkTargets::Increments => actions.to_vec(),
            ChunkTargets::RelativeToState => {
                chunk::increments_from_relative(actions, measured, commanded)
            }
        }
    }

    /// Writes the config, the standardisation and the weights into `dir`, each atomically.
    pub fn save(&self, dir: &Path) -> Result<(), WrenchRefError> {
        fs::create_dir_all(dir).map_err(|e| file_err(dir, e))?;
        let meta = serde_json::to_string_pretty(&Meta {
            config: self.config.clone(),
        })
        .map_err(|e| file_err(&dir.join(CONFIG_FILE), e))?;
        write_atomic(&dir.join(CONFIG_FILE), meta.as_bytes())?;
        let stats =
            serde_json::to_string(&self.stats).map_err(|e| file_err(&dir.join(STATS_FILE), e))?;
        write_atomic(&dir.join(STATS_FILE), stats.as_bytes())?;
        let weights = dir.join(WEIGHTS_FILE);
        let tmp = dir.join(".reference.tmp.bpk");
        self.net
            .clone()
            .save_file(&tmp)
            .map_err(|e| file_err(&tmp, e))?;
        fs::rename(&tmp, &weights).map_err(|e| file_err(&weights, e))
    }

    /// Loads a model saved by [`WrenchRef::save`]. With `expected`, refuses a model saved with
    /// another configuration, naming the first differing field; a missing file, a corrupt file or
    /// weights that do not fit the saved configuration are named.
    pub fn load(
        dir: &Path,
        expected: Option<&WrenchRefConfig>,
        device: &Device,
    ) -> Result<Self, WrenchRefError> {
        let config = load_config(dir)?;
        if let Some(want) = expected {
            check_config(&dir.join(CONFIG_FILE), want, &config, &[])?;
        }
        let stats_path = dir.join(STATS_FILE);
        let text = fs::read_to_string(&stats_path).map_err(|e| file_err(&stats_path, e))?;
        let stats: Standardisation =
            serde_json::from_str(&text).map_err(|e| file_err(&stats_path, e))?;
        let widths = [
            (stats.prefix.mean.len(), PREFIX_DIM),
            (stats.wrench.mean.len(), wrench_input_dim(&config)),
            (stats.target.mean.len(), data::target_width(&config)),
        ];
        if widths.iter().any(|(got, want)| got != want) {
            return Err(file_err(
                &stats_path,
                format!(
                    "standardisation widths {widths:?} (found, expected) do not fit the saved configuration"
                ),
            ));
        }
        let weights = dir.join(WEIGHTS_FILE);
        if !weights.is_file() {
            return Err(file_err(&weights, "missing"));
        }
        let net = RefNet::init_inference(&config, device)
            .try_load_file(&weights)
            .map_err(|e| {
                file_err(
                    &weights,
                    format!("does not fit the saved configuration: {e}"),
                )
            })?;
        Ok(WrenchRef::new(config, stats, net, device))
    }
}

/// The configuration saved in `dir`.
pub fn load_config(dir: &Path) -> Result<WrenchRefConfig, WrenchRefError> {
    let path = dir.join(CONFIG_FILE);
    let text = fs::read_to_string(&path).map_err(|e| file_err(&path, e))?;
    let meta: Meta = serde_json::from_str(&text).map_err(|e| file_err(&path, e))?;
    meta.config.validate().map_err(|e| file_err(&path, e))?;
    Ok(meta.config)
}

/// Refuses `found` (saved in `path`) where it differs from `want` (top-level fields in `ignore`
/// aside).
fn check_config(
    path: &Path,
    want: &WrenchRefConfig,
    found: &WrenchRefConfig,
    ignore: &[&str],
) -> Result<(), WrenchRefError> {
    let (w, f) = (
        serde_json::to_value(want).map_err(|e| file_err(path, e))?,
        serde_json::to_value(found).map_err(|e| file_err(path, e))?,
    );
    match crate::config_diff::first_difference(&w, &f, ignore) {
        Some((field, expected, found)) => Err(WrenchRefError::ConfigMismatch {
            path: path.to_owned(),
            field,
            expected,
            found,
        }),
        None => Ok(()),
    }
}

fn write_atomic(path: &Path, bytes: &[u8]) -> Result<(), WrenchRefError> {
    let name = path
        .file_name()
        .map(|n| n.to_string_lossy().into_owned())
        .unwrap_or_default();
    let tmp = path.with_file_name(format!(".{name}.tmp"));
    fs::write(&tmp, bytes).map_err(|e| file_err(&tmp, e))?;
    fs::rename(&tmp, path).map_err(|e| file_err(path, e))
}

fn pose_array(p: &Pose) -> [f64; 7] {
    let (t, q) = (p.position_m, p.quaternion_xyzw);
    [t[0], t[1], t[2], q[0], q[1], q[2], q[3]]
}

/// A standard normal draw (Box–Muller).
pub fn standard_normal(rng: &mut ChaCha8Rng) -> f32 {
    let u1: f64 = rng.random_range(f64::EPSILON..1.0);
    let u2: f64 = rng.random_range(0.0..1.0);
    ((-2.0 * u1.ln()).sqrt() * (std::f64::consts::TAU * u2).cos()) as f32
}

impl ReferencePolicy for WrenchRef {
    fn horizon(&self) -> usize {
        self.config.horizon
    }

    fn z_dim(&self) -> usize {
        self.config.d_model
    }

    fn observe(&mut self, _obs: &Observation) {}

    fn perceive(&mut self, p: &Perception) {
        self.perception = *p;
    }

    fn query(
        &mut self,
        obs: &Observation,
        wrench_history: &[[f64; WRENCH_DIM]],
    ) -> Result<ReferenceChunk, ReferenceError> {
        let robot = data::Proprio {
            q_rad: obs.q_rad,
            gripper_m: obs.gripper_m,
            ee_pose: pose_array(&obs.ee_pose),
        };
        let prefix = data::assemble_prefix(&robot, &self.perception);
        let current = obs
            .tactile
            .as_ref()
            .map(|t| t.wrench)
            .unwrap_or([0.0; WRENCH_DIM]);
        let pred = self
            .predict(&prefix, &current, wrench_history)
            .map_err(|e| ReferenceError::Model(e.to_string()))?;
        Ok(ReferenceChunk {
            actions: self.increments(&pred.actions, &obs.ee_pose, &obs.ee_target),
            wrench: pred.wrench,
            z: pred.z,
        })
    }

    /// A learned reference keeps no plan: each query starts from what it sees.
    fn executed(&mut self, _steps: usize, _by: Executed, _commanded: &Pose) {}
}

#[cfg(test)]
#[allow(clippy::unwrap_used)]
mod tests {
    use super::data::{Moments, target_width};
    use super::*;
    use torl_hw::types::Observation;

    fn model(targets: ChunkTargets) -> WrenchRef {
        let cfg = WrenchRefConfig {
            horizon: 4,
            executed_steps: 2,
            history_len: 2,
            d_model: 8,
            d_action: 8,
            experts: 2,
            expert_blocks: 1,
            targets,
            ..WrenchRefConfig::default()
        };
        let unit = |w: usize| Moments {
            mean: vec![0.0; w],
            std: vec![0.01; w],
            floor: 0.0,
        };
        let stats = Standardisation {
            prefix: unit(PREFIX_DIM),
            wrench: unit(wrench_input_dim(&cfg)),
            target: unit(target_width(&cfg)),
        };
        let device = Device::flex();
        let net = RefNet::init_inference(&cfg, &device);
        WrenchRef::new(cfg, stats, net, &device)
    }

    fn observation(commanded_x_m: f64) -> Observation {
        let at = |x: f64| Pose {
            position_m: [x, -0.1, 0.2],
            quaternion_xyzw: [1.0, 0.0, 0.0, 0.0],
        };
        Observation {
            t_s: 0.0,
            joint_stamp_s: 0.0,
            q_rad: [0.0; 6],
            qd_rad_s: [0.0; 6],
            gripper_m: 0.03,
            ee_pose: at(0.3),
            ee_target: at(commanded_x_m),
            tactile: None,
        }
    }

    #[test]
    fn a_state_relative_chunk_is_executed_from_the_measured_pose_whatever_the_commander_held() {
        let mut m = model(ChunkTargets::RelativeToState);
        let history = vec![[0.0; WRENCH_DIM]; 2];
        let mut first = |commanded_x_m: f64| {
            m.reseed(7);
            m.query(&observation(commanded_x_m), &history)
                .unwrap()
                .actions
        };
        let (on, off) = (first(0.3), first(0.305));
        // The commander 5 mm ahead is brought back by the first step; the rest is the same.
        assert!(
            (on[0][0] - off[0][0] - 0.005).abs() < 1e-9,
            "{on:?} {off:?}"
        );
        for (a, b) in on.iter().zip(&off).skip(1) {
            for (x, y) in a.iter().zip(b) {
                assert!((x - y).abs() < 1e-9);
            }
        }
    }

    #[test]
    fn an_increments_chunk_is_executed_as_predicted() {
        let mut m = model(ChunkTargets::Increments);
        let history = vec![[0.0; WRENCH_DIM]; 2];
        let prefix = data::assemble_prefix(
            &data::Proprio {
                q_rad: [0.0; 6],
                gripper_m: 0.03,
                ee_pose: pose_array(&observation(0.3).ee_pose),
            },
            &Perception::default(),
        );
        m.reseed(3);
        let predicted = m.predict(&prefix, &[0.0; WRENCH_DIM], &history).unwrap();
        m.reseed(3);
        let ran = m.query(&observation(0.31), &history).unwrap();
        assert_eq!(ran.actions, predicted.actions);
    }
}
