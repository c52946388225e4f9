//! `torl-sim`: everything rapier. The latch-box world with the Piper arm loaded from its URDF, task
//! predicates and outcome labels from physical state, ground-truth stages, the privileged scripted expert,
//! and [`robot::SimRobot`], the simulator behind the shared `torl_hw::Robot` trait.

pub mod robot;
pub mod scene;
pub mod seed;
pub mod world;

pub use robot::SimRobot;
pub mod episode;
pub mod expert;
pub mod task;
