//! The estimator's features: what they hold ([`StageFeatureConfig`]), where the object values come
//! from ([`ObjectSource`]), one rule for a feature vector ([`features_from`]) used on recorded rows
//! ([`features`]) and at run time, and the name of each value ([`feature_names`]).

use serde::{Deserialize, Serialize};

use crate::dataset::ROW_WIDTH;
use crate::dataset::{column, values};
use crate::history::{HistorySpec, centred};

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

pub(super) fn cols(name: &str) -> std::ops::Range<usize> {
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

/// The features of row `t` of one episode (`rows`: `steps × ROW_WIDTH`); history samples before
/// the first row repeat the first row.
pub fn features(rows: &[f32], t: usize, cfg: &StageFeatureConfig) -> Vec<f32> {
    let row = |i: usize| &rows[i * ROW_WIDTH..(i + 1) * ROW_WIDTH];
    let now = row(t);
    let q: [f64; 6] = values(now, "q_rad");
    let g: [f64; 1] = values(now, "gripper_m");
    let proprio = [q[0], q[1], q[2], q[3], q[4], q[5], g[0]];
    let history = cfg.history().of_recorded(t, |i| values(row(i), "wrench"));
    let latch: [f64; 1] = values(now, "latch_angle_rad");
    features_from(&FeatureParts {
        proprio: &proprio,
        wrench: &values(now, "wrench"),
        history: &history,
        cup_pose: &values(now, "cup_pose"),
        egg_pose: &values(now, "egg_pose"),
        latch_angle_rad: latch[0],
    })
}

/// The name of each feature value, in [`features_from`]'s order: `q_rad[i]`, `gripper_m`,
/// `wrench[i]`, `wrench_history[j][i]` (oldest first, minus the current wrench), `cup_pose[i]`,
/// `egg_pose[i]` (position then quaternion) and `latch_angle_rad`.
pub fn feature_names(cfg: &StageFeatureConfig) -> Vec<String> {
    let mut n: Vec<String> = (0..6).map(|i| format!("q_rad[{i}]")).collect();
    n.push("gripper_m".into());
    n.extend((0..12).map(|i| format!("wrench[{i}]")));
    for j in 0..cfg.history_len {
        n.extend((0..12).map(|i| format!("wrench_history[{j}][{i}]")));
    }
    for object in ["cup_pose", "egg_pose"] {
        n.extend((0..7).map(|i| format!("{object}[{i}]")));
    }
    n.push("latch_angle_rad".into());
    n
}
