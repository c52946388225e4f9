//! The learner of a rig run: on its own thread beside the 20 Hz loop while an episode runs, at
//! hand between episodes (to store the judged chunks, checkpoint, and start again).

use super::super::AdaptState;
use super::super::checkpoint;
use super::super::config::AdaptConfig;
use crate::rundir::RunDir;
use anyhow::{Context, Result};
use torl_rl::background::{BackgroundLearner, Finish, Learn, RefinerLearner};
use torl_rl::refiner::ActorSnapshot;
use torl_rl::replay::{ChunkTransition, Replay};

/// The learner of a rig run: on its thread while episodes run, at hand between them.
pub(super) enum LearnerSlot {
    /// `ref-only`: nothing learns; the replay is kept for the record.
    None(Replay),
    /// On its thread.
    Running(BackgroundLearner<RefinerLearner>),
}

impl LearnerSlot {
    pub(super) fn start(learner: RefinerLearner, cfg: &AdaptConfig) -> Result<Self> {
        let b = BackgroundLearner::spawn(learner, cfg.schedule())
            .context("cannot start the learner thread")?;
        Ok(LearnerSlot::Running(b))
    }

    pub(super) fn running(&self) -> Option<&BackgroundLearner<RefinerLearner>> {
        match self {
            LearnerSlot::Running(b) => Some(b),
            LearnerSlot::None(_) => None,
        }
    }

    /// Stops the learner thread (`how`). Returns it with its learner steps and how many steps it
    /// was behind its schedule: the updates already owed that the control loop did not wait for.
    pub(super) fn stop(self, how: Finish, cfg: &AdaptConfig) -> Result<(Stopped, u64, u64)> {
        match self {
            LearnerSlot::None(replay) => Ok((Stopped::None(replay), 0, 0)),
            LearnerSlot::Running(b) => {
                let learner = b.finish(how)?;
                let steps = learner.refiner.learner_step();
                let behind = cfg
                    .schedule()
                    .owed(learner.replay.len())
                    .saturating_sub(steps);
                Ok((Stopped::Learner(Box::new(learner)), steps, behind))
            }
        }
    }
}

/// The learner between episodes, its thread stopped.
pub(super) enum Stopped {
    /// `ref-only`.
    None(Replay),
    /// The refiner on its replay.
    Learner(Box<RefinerLearner>),
}

impl Stopped {
    /// Stores an episode's chunks.
    pub(super) fn store(&mut self, chunks: Vec<ChunkTransition>) -> Result<()> {
        for c in chunks {
            match self {
                Stopped::None(r) => r.push(c)?,
                Stopped::Learner(l) => l.store(c)?,
            }
        }
        Ok(())
    }

    /// Checkpoints the run with `state`; `actor` is the executing snapshot (None: the refiner's
    /// own actor, at the end of the run).
    pub(super) fn save(
        &self,
        dir: &RunDir,
        state: &mut AdaptState,
        actor: Option<&(ActorSnapshot, u64)>,
    ) -> Result<()> {
        match self {
            Stopped::None(replay) => checkpoint::save(dir.path(), state, replay, None),
            Stopped::Learner(l) => {
                let snapshot = match actor {
                    Some((a, step)) => {
                        state.snapshot_step = *step;
                        state.warmed_up = true;
                        a.clone()
                    }
                    None => {
                        state.snapshot_step = state.learner_steps;
                        l.refiner.actor_snapshot()
                    }
                };
                checkpoint::save(dir.path(), state, &l.replay, Some((&l.refiner, &snapshot)))
            }
        }
    }

    /// Starts the learner thread again.
    pub(super) fn restart(self, cfg: &AdaptConfig) -> Result<LearnerSlot> {
        match self {
            Stopped::None(r) => Ok(LearnerSlot::None(r)),
            Stopped::Learner(l) => LearnerSlot::start(*l, cfg),
        }
    }
}
