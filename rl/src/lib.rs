//! `torl-rl`: stage II of the method (paper §3.2), online refinement of the reference's action chunks.
//!
//! - [`targets`]: the pure functions the learner is built from. These are the human fraction and
//!   the intervention-boundary mask, the chunk return, the task and intervention-censored (IC)
//!   critic targets of eq. (3), the behaviour-cloning targets by control source, the IC hinge and
//!   the actor loss of eq. (4).
//! - [`context`]: the refinement context `c_t` and action-chunk normalisation.
//! - [`scale_fit`]: a contact window's action scale fitted to its reference actions.
//! - [`replay`]: the chunk-level replay with per-step control-source labels.
//! - [`replay_log`]: the replay on disk, an append-only log: a checkpoint writes only new chunks.
//! - [`routing`]: the route gate (confidence > 0.9 and the same route twice in a row).
//! - [`config`]: every hyperparameter of online refinement, with the paper's values as defaults.
//! - [`refiner`]: the neural refiner (actor, twin task and IC critics, targets, Adam, EMA) on burn
//!   0.22's `flex` CPU backend; save/load.
//! - [`background`]: the learner on its own thread beside a real-time control loop (the rig), on
//!   the same schedule as the lockstep learner of `torl adapt`.
//! - [`fused`]: one-pass Adam and target EMA, bit-identical to burn's multi-pass forms.
//! - [`learner_bench`]: updates/s of the exact learner update on fixed random inputs.

pub mod background;
pub mod config;
pub mod context;
pub mod fused;
pub mod learner_bench;
pub mod refiner;
pub mod replay;
pub mod replay_log;
pub mod routing;
pub mod scale_fit;
pub mod targets;

/// The tensor device the refiners run on (`Device::flex()` for the CPU backend).
pub use burn::tensor::Device;
