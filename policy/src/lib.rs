//! `torl-policy`: stage I of the method (paper §3.1). Reference policies behind one trait, so the
//! online-refinement loop, the evaluation protocol and the rig run any of them unchanged.
//!
//! - [`reference`](mod@reference): the [`ReferencePolicy`] trait. The scripted reference (the sim's expert planning
//!   on nominal conditions) lives in `torl-sim` and is adapted to this trait in `torl-experiments`,
//!   so this crate never depends on the simulator.
//! - [`dataset`]: demonstration datasets (`torl collect`): a manifest and one binary file per
//!   episode, written atomically and resumable, refused when incomplete or truncated.
//! - [`mlp`]: the seeded MLP the stage estimator and the refiners share.
//! - [`stage`]: the stage estimator (features, an MLP classifier with confidence, training and
//!   its held-out figures).
//! - [`flow`]: flow matching's pure parts (interpolation, target velocity, the Euler sampler).
//! - [`wrench_ref`]: the learned wrench-aware reference (paper §3.1): the network, its ablation
//!   switches and baselines, training on a dataset, checkpoints, and the [`ReferencePolicy`] it
//!   implements.
//! - [`average`]: weight EMAs (the refiners' target networks, the learned reference's saved
//!   weights).
//! - [`config_diff`]: the first differing field of two saved configurations.
//! - [`start`]: [`start::Start`], fresh or resumed, shared by every resumable run.

pub mod average;
pub mod backend;
pub mod config_diff;
pub mod dataset;
pub mod flow;
pub mod history;
pub mod mlp;
pub mod reference;
pub mod stage;
pub mod start;
pub mod wrench_ref;

pub use reference::{
    Executed, Instruction, Perception, ReferenceChunk, ReferenceError, ReferencePolicy,
};
