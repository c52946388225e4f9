//! The named seed streams, kept where they always were for the simulator's callers: they live in
//! [`torl_hw::seed`] now, the lowest crate that needs them (the rig and the learner draw from
//! them too).

pub use torl_hw::seed::*;
