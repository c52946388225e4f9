//! `torl-rl`: stage II of the method (paper §3.2), online refinement of the reference's action chunks.
//!
//! - [`targets`]: the pure functions the learner is built from. These are the human fraction and
//!   the intervention-boundary mask, the chunk return, the task and intervention-censored (IC)
//!   critic targets of eq. (3), the behaviour-cloning targets by control source, the IC hinge and
//!   the actor loss of eq. (4).
//! - [`context`]: the refinement context `c_t` and action-chunk normalisation.
//! - [`replay`]: the chunk-level replay with per-step control-source labels.
//! - [`config`]: every hyperparameter of online refinement, with the paper's values as defaults.

pub mod config;
pub mod context;
pub mod replay;
pub mod targets;
