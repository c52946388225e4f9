//! `torl-experiments`: the `torl` command's library: run directories, the `run` command, benchmarks.

pub mod bench;
pub mod run;
pub mod rundir;
