//! Ground-truth stage labels as types (docs/design.md §4.2): the subtask, its phase, and the contact
//! windows that get a stage-specific refiner. They live in the lowest crate so that the simulator
//! (which computes them from the physical state), the datasets and the stage estimator (which learn
//! them), the router and the rig share one type: a label is parsed once, where it enters as text
//! (a dataset's vocabulary, a command-line flag), and travels typed from there.

use serde::{Deserialize, Serialize};
use std::fmt;

/// One of the three contact-rich subtasks; also what a reference is instructed to do (the
/// stand-in for the VLA's language prompt).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Default, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Subtask {
    /// Coffee cup insertion.
    #[default]
    Cup,
    /// Latch flip and lock.
    Latch,
    /// Egg transfer.
    Egg,
}

/// Phase within a subtask (docs/design.md §4.2 stage lists).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Phase {
    /// Moving toward the object.
    Approach,
    /// Closing on the cup or egg.
    Grasp,
    /// Closing on the latch handle.
    Grip,
    /// Carrying the object.
    Transport,
    /// Lowering the cup into the holder.
    Insert,
    /// Turning the latch toward the keeper.
    Flip,
    /// Pressing the latch past the detent.
    Lock,
    /// Lowering the egg onto its holder.
    Place,
    /// Letting go.
    Release,
}

impl Phase {
    /// Every phase.
    pub const ALL: [Phase; 9] = [
        Phase::Approach,
        Phase::Grasp,
        Phase::Grip,
        Phase::Transport,
        Phase::Insert,
        Phase::Flip,
        Phase::Lock,
        Phase::Place,
        Phase::Release,
    ];

    /// Moving in free space (approach, transport): no contact the motion depends on.
    pub fn is_free_space(self) -> bool {
        matches!(self, Phase::Approach | Phase::Transport)
    }
}

/// A ground-truth stage label, e.g. `cup/insert` (its text form, also in JSON and TOML).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub struct Stage {
    /// The subtask.
    pub subtask: Subtask,
    /// The phase within it.
    pub phase: Phase,
}

/// The contact-rich windows that get a stage-specific refiner (paper §3.2, Appendix A.3): cup
/// insertion, latch engagement and locking, egg grasping and egg placement. Everything else is
/// the base route, where the reference chunk runs unchanged.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum ContactWindow {
    /// `cup/insert`.
    CupInsert,
    /// `latch/flip` and `latch/lock`: engaging the detent and pushing past it.
    Latch,
    /// `egg/grasp`.
    EggGrasp,
    /// `egg/place`.
    EggPlace,
}

impl Stage {
    /// The contact window this stage belongs to, if any (the oracle route).
    pub fn contact_window(&self) -> Option<ContactWindow> {
        match (self.subtask, self.phase) {
            (Subtask::Cup, Phase::Insert) => Some(ContactWindow::CupInsert),
            (Subtask::Latch, Phase::Flip | Phase::Lock) => Some(ContactWindow::Latch),
            (Subtask::Egg, Phase::Grasp) => Some(ContactWindow::EggGrasp),
            (Subtask::Egg, Phase::Place) => Some(ContactWindow::EggPlace),
            _ => None,
        }
    }
}

impl Subtask {
    /// Every subtask, in the full task's order (and one-hot order).
    pub const ALL: [Subtask; 3] = [Subtask::Cup, Subtask::Latch, Subtask::Egg];

    /// Position in [`Subtask::ALL`].
    pub fn index(self) -> usize {
        self as usize
    }

    /// Lower-case name, as in stage labels.
    pub fn name(self) -> &'static str {
        match self {
            Subtask::Cup => "cup",
            Subtask::Latch => "latch",
            Subtask::Egg => "egg",
        }
    }

    /// The subtask's phases in the order a demonstration goes through them (docs/design.md §4.2):
    /// what a demonstrator on the rig steps through when marking stages.
    pub fn phases(self) -> &'static [Phase] {
        match self {
            Subtask::Cup => &[
                Phase::Approach,
                Phase::Grasp,
                Phase::Transport,
                Phase::Insert,
                Phase::Release,
            ],
            Subtask::Latch => &[
                Phase::Approach,
                Phase::Grip,
                Phase::Flip,
                Phase::Lock,
                Phase::Release,
            ],
            Subtask::Egg => &[
                Phase::Approach,
                Phase::Grasp,
                Phase::Transport,
                Phase::Place,
                Phase::Release,
            ],
        }
    }

    /// The subtask as a sentence: its task string in exported datasets (a LeRobot dataset's
    /// `tasks`), where other stacks expect a language instruction.
    pub fn instruction(self) -> &'static str {
        match self {
            Subtask::Cup => "insert the coffee cup into its holder",
            Subtask::Latch => "flip the latch until it locks",
            Subtask::Egg => "move the egg into its nest without breaking it",
        }
    }
}

impl Phase {
    /// Lower-case name, as in stage labels.
    pub fn name(self) -> &'static str {
        match self {
            Phase::Approach => "approach",
            Phase::Grasp => "grasp",
            Phase::Grip => "grip",
            Phase::Transport => "transport",
            Phase::Insert => "insert",
            Phase::Flip => "flip",
            Phase::Lock => "lock",
            Phase::Place => "place",
            Phase::Release => "release",
        }
    }
}

impl Stage {
    /// The stage a label such as `cup/insert` names (the inverse of `Display`).
    pub fn parse(label: &str) -> Option<Stage> {
        let (sub, phase) = label.split_once('/')?;
        let subtask = Subtask::ALL.into_iter().find(|s| s.name() == sub)?;
        let phase = Phase::ALL.into_iter().find(|p| p.name() == phase)?;
        Some(Stage { subtask, phase })
    }
}

impl fmt::Display for Stage {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(f, "{}/{}", self.subtask.name(), self.phase.name())
    }
}

/// The text of a stage label that names no stage.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
#[error("`{0}` is not a stage (expected `subtask/phase`, e.g. `latch/flip`)")]
pub struct NotAStage(pub String);

impl std::str::FromStr for Stage {
    type Err = NotAStage;

    fn from_str(s: &str) -> Result<Self, Self::Err> {
        Stage::parse(s).ok_or_else(|| NotAStage(s.to_owned()))
    }
}

impl Serialize for Stage {
    fn serialize<S: serde::Serializer>(&self, s: S) -> Result<S::Ok, S::Error> {
        s.collect_str(self)
    }
}

impl<'de> Deserialize<'de> for Stage {
    fn deserialize<D: serde::Deserializer<'de>>(d: D) -> Result<Self, D::Error> {
        let text = String::deserialize(d)?;
        text.parse().map_err(serde::de::Error::custom)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn every_stage_round_trips_through_its_label() {
        for subtask in Subtask::ALL {
            for phase in Phase::ALL {
                let s = Stage { subtask, phase };
                assert_eq!(s.to_string().parse::<Stage>(), Ok(s));
            }
        }
        assert!("success".parse::<Stage>().is_err());
        assert!("cup/fly".parse::<Stage>().is_err());
    }
}
