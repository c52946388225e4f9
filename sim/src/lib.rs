//! `torl-sim`: everything rapier. The latch-box world with the Piper arm loaded from its URDF, task
//! predicates and outcome labels from physical state, ground-truth stages, the privileged scripted expert,
//! and [`robot::SimRobot`], the simulator behind the shared `torl_hw::Robot` trait.
//!
//! # Modelling choices (where docs/design.md leaves room)
//! - **The arm stands on a pedestal** (`arm.base_height_m`, 0.2 m above the table). With J5 limited to
//!   ±70°, a downward-pointing gripper needs the forearm to point below horizontal, which at table height
//!   leaves almost no workspace; on the pedestal every start region and holder is reachable top-down.
//! - **The arm is a multibody** (reduced coordinates) with ForceBased PD joint motors and torque limits; its
//!   own weight is compensated (gravity scale 0 on the links), as the real servo does.
//! - **The latch swings about a vertical hinge**: a peg handle on an arm, a torque-limited return spring
//!   (the detent), and a keeper that ratchets the hinge once the physical angle passes the locking edge.
//! - **The egg is a ball** with angular damping, resting on seats made of a ring of balls (a convex-hull
//!   egg sank into thin box rims and wedged between seat balls). It breaks when the contact force from any
//!   one partner, averaged over 10 ms, exceeds its threshold — squeeze and impact alike.
//! - **The cup is a 24-sided prism**: a true cylinder touches a flat pad at one solver point, so a held
//!   cup pivots freely about the grip axis and jams; the prism's edges give line contacts.
//! - **Contacts use rapier's default softness (30 Hz)**, which is mass-scaled: light objects give way
//!   under a squeeze (the pads sink ~2 mm into a 10 N cup grasp and ~12 mm into an over-squeezed egg).
//!   60 Hz halves that but jammed 2 of 30 cup insertions; it is a scene setting.

pub mod belief;
pub mod coverage;
pub mod dagger;
pub mod episode;
pub mod expert;
pub mod follower;
pub mod operator;
pub mod parts;
pub mod reference;
pub mod rig_episode;
pub mod robot;
pub mod scene;
pub mod seed;
pub mod tactile;
pub mod task;
pub mod world;

pub use robot::SimRobot;
