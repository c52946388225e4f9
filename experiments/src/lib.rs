//! `torl-experiments`: the `torl` command's library: run directories, the `run` command, benchmarks and
//! the rerun adapter ([`viz`], the only place rerun is used).

pub mod ablate;
pub mod ablate_ref;
pub mod adapt;
pub mod belief_rows;
pub mod bench;
pub mod collect;
pub mod dagger_rounds;
pub mod figures;
pub mod grid_steps;
pub mod jobs;
pub mod learned_episode;
pub mod lerobot;
pub mod paper_tables;
pub mod piper_bench;
pub mod plot;
pub mod procs;
pub mod rig;
pub mod rig_collect;
pub mod run;
pub mod rundir;
pub mod slurm;
pub mod soak;
pub mod train_ref;
pub mod train_stage;
pub mod viz;
