//! Every hyperparameter of online refinement in one place (cleanrl style), with the paper's values
//! (Appendix A.3, Table "Key hyperparameters") as documented defaults.

use serde::{Deserialize, Serialize};

/// Critic-target and actor-loss settings.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct TargetConfig {
    /// Per-step discount γ. Default 0.99.
    pub gamma: f64,
    /// Executed chunk length K, steps. Default 10.
    pub chunk_len: usize,
    /// Intervention cost c_int subtracted at a boundary chunk. Default 1.0.
    pub intervention_cost: f64,
    /// Human-control threshold ρ_int on the human fraction of a chunk. Default 0.5.
    pub human_threshold: f64,
    /// Weight λ_bc of the behaviour-cloning term. Default 1.0.
    pub lambda_bc: f64,
    /// Weight λ_task of the task-value term. Default 1.0.
    pub lambda_task: f64,
    /// Weight λ_ic of the IC hinge. Default 1.0.
    pub lambda_ic: f64,
    /// Weight of each action dimension's squared error in `L_bc` (x, y, z, rx, ry, rz, gripper),
    /// the same at every step of the chunk. Default 1 each: the error in the actor's normalised
    /// units. `torl adapt` derives it from its `bc_units` setting.
    pub bc_weights: [f64; 7],
    /// Range `[lo, hi]` of the return an episode can earn: the sparse success reward gives
    /// `[0, 1]`. Bootstrapped target values are clipped to it (the IC critic's to
    /// `[lo − c_int, hi]`), which stops the runaway overestimation of a critic trained many times
    /// over on a small warm-up replay and changes no target whose value is reachable.
    /// Default [0, 1].
    pub return_range: [f64; 2],
}

impl Default for TargetConfig {
    fn default() -> Self {
        TargetConfig {
            gamma: 0.99,
            chunk_len: 10,
            intervention_cost: 1.0,
            human_threshold: 0.5,
            lambda_bc: 1.0,
            lambda_task: 1.0,
            lambda_ic: 1.0,
            bc_weights: [1.0; 7],
            return_range: [0.0, 1.0],
        }
    }
}

impl TargetConfig {
    /// The values a task critic can take, `return_range`.
    pub fn task_value_range(&self) -> [f64; 2] {
        self.return_range
    }

    /// The values an IC critic can take: a boundary charges `c_int` once and stops there.
    pub fn ic_value_range(&self) -> [f64; 2] {
        let [lo, hi] = self.return_range;
        [lo - self.intervention_cost, hi]
    }

    /// γ^K, the discount across one executed chunk.
    pub fn chunk_discount(&self) -> f64 {
        self.gamma.powi(self.chunk_len as i32)
    }
}
