//! The reference-policy interface (docs/design.md §6.1): at each chunk boundary the reference is queried for
//! an H-step action chunk `A_ref`, the fingertip wrench it expects over those steps `Ŵ_ref`, and its
//! compact token `z`. Between queries the loop tells it what actually ran, so a reference that
//! keeps a plan (the scripted one) can re-anchor after a refiner's or a human's steps.

use thiserror::Error;
use torl_hw::types::{ACTION_DIM, Observation, Pose, WRENCH_DIM};

/// One query's answer.
#[derive(Debug, Clone, PartialEq)]
pub struct ReferenceChunk {
    /// `A_ref`: H actions `[dx dy dz rx ry rz gripper]` (m, rad, m), the shared action representation.
    pub actions: Vec<[f64; ACTION_DIM]>,
    /// `Ŵ_ref`: the predicted fingertip wrench after each action, H × `[L fx fy fz τx τy τz, R …]`.
    pub wrench: Vec<[f64; WRENCH_DIM]>,
    /// The compact token `z` exported for the refiners (empty for a reference without one).
    pub z: Vec<f32>,
}

/// Who produced the steps executed since the last query.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Executed {
    /// The reference's own actions, as returned.
    Reference,
    /// Someone else's: a refiner's chunk or a human's correction.
    Other,
}

/// A reference that could not answer.
#[derive(Debug, Error)]
pub enum ReferenceError {
    /// The model failed (shape, numerics, a missing checkpoint).
    #[error("reference policy: {0}")]
    Model(String),
}

/// The instruction of a query: which subtask to do (the stand-in for the VLM's language prompt).
/// It is the subtask type itself, so a stage label's subtask is its instruction.
pub use torl_hw::stage::Subtask as Instruction;

/// What a camera-free prefix sees besides proprioception: the objects' poses, the stand-in for
/// the VLM's images, and the instruction, the stand-in for its language prompt. In sim the poses
/// come from the world and the instruction from the subtask the evaluation asks for.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct Perception {
    /// The subtask asked for.
    pub instruction: Instruction,
    /// Cup position (m) and quaternion `[x, y, z, w]`.
    pub cup_pose: [f64; 7],
    /// Egg position and quaternion.
    pub egg_pose: [f64; 7],
    /// Latch hinge angle, rad.
    pub latch_angle_rad: f64,
}

/// A reference policy; see the module docs.
pub trait ReferencePolicy {
    /// Horizon H of every chunk, steps.
    fn horizon(&self) -> usize;

    /// Width of the token `z`.
    fn z_dim(&self) -> usize;

    /// Folds in the observation after a control step (every step, queried or not).
    fn observe(&mut self, obs: &Observation);

    /// What the prefix sees at the next query (a reference that keeps its own belief ignores it).
    fn perceive(&mut self, _perception: &Perception) {}

    /// The chunk at a chunk boundary, from the latest observation and the measured wrench history
    /// (oldest first).
    fn query(
        &mut self,
        obs: &Observation,
        wrench_history: &[[f64; WRENCH_DIM]],
    ) -> Result<ReferenceChunk, ReferenceError>;

    /// `steps` control steps ran since the last query, produced by `by`; `commanded` is the last TCP
    /// target sent to the robot (world frame).
    fn executed(&mut self, steps: usize, by: Executed, commanded: &Pose);
}
