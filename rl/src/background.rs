//! The learner beside a real-time control loop (the rig's mode of paper §3.2): the loop hands each
//! stored chunk over and picks up the newest actor snapshot, and never waits for a gradient step.
//!
//! In sim, `torl adapt` runs the learner in lockstep with the episodes instead, so that the seed
//! fixes every update. Both follow the same [`Schedule`] and take the same step
//! ([`scheduled_step`] of a [`RefinerLearner`]); here the learner thread works off the updates it
//! owes as fast as it can, and falls behind (rather than stalling the robot) when the updates are
//! slower than the chunks arrive.
//!
//! - [`Learn`] is the extension point: store a chunk, take one learner step, hand out the actor.
//!   [`RefinerLearner`] is the refiner on its replay.
//! - [`scheduled_step`] is one learner step and the snapshot the [`Schedule`] makes due after it.
//! - [`BackgroundLearner`] owns the learner on its own thread. [`BackgroundLearner::push`] and
//!   [`BackgroundLearner::latest`] are channel operations: neither takes a lock the learner holds
//!   while it computes.

use std::sync::Arc;
use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::mpsc::{Receiver, Sender, TryRecvError, channel};
use std::thread::JoinHandle;

use rand_chacha::ChaCha8Rng;
use thiserror::Error;

use crate::config::TargetConfig;
use crate::context::ActionScale;
use crate::refiner::{ActorSnapshot, Batch, Refiner, RefinerError};
use crate::replay::{ChunkTransition, Replay, ReplayError};

/// When learner steps are owed: `utd` per stored chunk after a warm-up burst.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Schedule {
    /// Learner steps per stored chunk after warm-up.
    pub utd: u64,
    /// Stored chunks before the first update.
    pub warmup_chunks: usize,
    /// Steps owed at once when the replay first holds `warmup_chunks`.
    pub warmup_updates: u64,
    /// A new actor snapshot every this many learner steps (and at the end of warm-up).
    pub snapshot_every: u64,
}

impl Schedule {
    /// Learner steps owed in total once `stored` chunks are in the replay: none before warm-up,
    /// `warmup_updates` at it, then `utd` for each chunk after it.
    pub fn owed(&self, stored: usize) -> u64 {
        if stored < self.warmup_chunks {
            return 0;
        }
        self.warmup_updates + self.utd * (stored - self.warmup_chunks) as u64
    }

    /// Whether a snapshot is due after learner step number `step` (1-based): at the end of the
    /// warm-up burst (the actor takes over), then every `snapshot_every` steps.
    pub fn snapshot_due(&self, step: u64) -> bool {
        step == self.warmup_updates
            || (step > self.warmup_updates && step.is_multiple_of(self.snapshot_every.max(1)))
    }
}

/// A learner the background thread can drive.
pub trait Learn: Send + 'static {
    /// What the control loop stores.
    type Chunk: Send + 'static;
    /// What the control loop executes.
    type Actor: Send + 'static;
    /// Why a step failed.
    type Error: std::error::Error + Send + Sync + 'static;

    /// Stores one chunk.
    fn store(&mut self, chunk: Self::Chunk) -> Result<(), Self::Error>;
    /// Chunks stored.
    fn stored(&self) -> usize;
    /// Learner steps taken.
    fn steps(&self) -> u64;
    /// One learner step.
    fn step(&mut self) -> Result<(), Self::Error>;
    /// The actor as it is now.
    fn actor(&self) -> Self::Actor;
}

/// The refiner on its replay, sampling batch `n` with `sampler(n)`.
pub struct RefinerLearner {
    /// The refiner.
    pub refiner: Refiner,
    /// Its replay.
    pub replay: Replay,
    batch: Batch,
    batch_size: usize,
    action_scale: ActionScale,
    targets: TargetConfig,
    sampler: Box<dyn Fn(u64) -> ChaCha8Rng + Send>,
}

impl RefinerLearner {
    /// A learner of `refiner` on `replay`; learner step `n` samples with the stream `sampler(n)`.
    pub fn new(
        refiner: Refiner,
        replay: Replay,
        batch_size: usize,
        action_scale: ActionScale,
        sampler: Box<dyn Fn(u64) -> ChaCha8Rng + Send>,
    ) -> Self {
        let c = refiner.config().clone();
        RefinerLearner {
            batch: Batch::zeros(batch_size, c.context_dim, c.action_dim),
            targets: c.targets,
            refiner,
            replay,
            batch_size,
            action_scale,
            sampler,
        }
    }
}

/// Why a [`RefinerLearner`] step failed.
#[derive(Debug, Error)]
pub enum RefinerLearnerError {
    /// Storing or sampling the replay.
    #[error(transparent)]
    Replay(#[from] ReplayError),
    /// The update.
    #[error(transparent)]
    Refiner(#[from] RefinerError),
}

impl Learn for RefinerLearner {
    type Chunk = ChunkTransition;
    type Actor = ActorSnapshot;
    type Error = RefinerLearnerError;

    fn store(&mut self, chunk: ChunkTransition) -> Result<(), Self::Error> {
        Ok(self.replay.push(chunk)?)
    }

    fn stored(&self) -> usize {
        self.replay.len()
    }

    fn steps(&self) -> u64 {
        self.refiner.learner_step()
    }

    fn step(&mut self) -> Result<(), Self::Error> {
        let mut rng = (self.sampler)(self.refiner.learner_step());
        let idx = self.replay.sample_indices(self.batch_size, &mut rng);
        self.replay
            .fill_batch(&idx, &self.action_scale, &self.targets, &mut self.batch)?;
        self.refiner.update(&self.batch)?;
        Ok(())
    }

    fn actor(&self) -> ActorSnapshot {
        self.refiner.actor_snapshot()
    }
}

/// One learner step of `learner`, and the actor to publish when `schedule` makes a snapshot due
/// after it. The one step of both learners: the [`BackgroundLearner`] thread and the lockstep
/// learner of `torl adapt` in sim.
pub fn scheduled_step<L: Learn>(
    learner: &mut L,
    schedule: &Schedule,
) -> Result<Option<Published<L::Actor>>, L::Error> {
    learner.step()?;
    let step = learner.steps();
    Ok(schedule.snapshot_due(step).then(|| Published {
        actor: learner.actor(),
        learner_step: step,
    }))
}

/// An actor the learner published.
#[derive(Debug, Clone)]
pub struct Published<A> {
    /// The actor.
    pub actor: A,
    /// The learner step it was taken at.
    pub learner_step: u64,
}

/// What [`BackgroundLearner::finish`] does with the steps still owed.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Finish {
    /// Take every owed step first (the end of a run: the final actor has its full schedule).
    Drain,
    /// Stop after the step in progress (a quick stop).
    Now,
}

/// The learner thread stopped: it failed or panicked.
#[derive(Debug, Error)]
pub enum BackgroundError<E: std::error::Error + 'static> {
    /// A learner step or store failed; the thread stopped there.
    #[error("the background learner failed: {0}")]
    Learner(#[source] E),
    /// The learner thread panicked.
    #[error("the background learner thread panicked")]
    Panicked,
    /// The thread is gone (it failed earlier; [`BackgroundLearner::finish`] says why).
    #[error("the background learner has stopped")]
    Stopped,
}

enum Message<C> {
    Chunk(C),
    Finish(Finish),
}

/// A learner on its own thread, following a [`Schedule`].
pub struct BackgroundLearner<L: Learn> {
    to_learner: Sender<Message<L::Chunk>>,
    actors: Receiver<Published<L::Actor>>,
    steps: Arc<AtomicU64>,
    thread: JoinHandle<Result<L, L::Error>>,
}

impl<L: Learn> BackgroundLearner<L> {
    /// Starts the learner thread on `learner` (which may already hold chunks and steps, as after
    /// a resume).
    pub fn spawn(learner: L, schedule: Schedule) -> Result<Self, std::io::Error> {
        let (to_learner, inbox) = channel();
        let (publish, actors) = channel();
        let steps = Arc::new(AtomicU64::new(learner.steps()));
        let counter = Arc::clone(&steps);
        let thread = std::thread::Builder::new()
            .name("torl-learner".into())
            .spawn(move || work(learner, schedule, &inbox, &publish, &counter))?;
        Ok(BackgroundLearner {
            to_learner,
            actors,
            steps,
            thread,
        })
    }

    /// Learner steps taken so far (updated after every step; for monitoring).
    pub fn steps(&self) -> u64 {
        self.steps.load(Ordering::Relaxed)
    }

    /// Hands a stored chunk to the learner; returns at once.
    pub fn push(&self, chunk: L::Chunk) -> Result<(), BackgroundError<L::Error>> {
        self.to_learner
            .send(Message::Chunk(chunk))
            .map_err(|_| BackgroundError::Stopped)
    }

    /// The newest actor published since the last call, if any; returns at once.
    pub fn latest(&self) -> Option<Published<L::Actor>> {
        let mut newest = None;
        loop {
            match self.actors.try_recv() {
                Ok(p) => newest = Some(p),
                Err(TryRecvError::Empty | TryRecvError::Disconnected) => return newest,
            }
        }
    }

    /// Asks the thread to stop (after the owed steps with [`Finish::Drain`]); returns at once.
    /// The first request counts.
    pub fn stop(&self, how: Finish) {
        // A failed thread has dropped its inbox; [`BackgroundLearner::finish`] reports why.
        let _ = self.to_learner.send(Message::Finish(how));
    }

    /// Stops the thread as [`BackgroundLearner::stop`] does, waits for it and returns the learner.
    pub fn finish(self, how: Finish) -> Result<L, BackgroundError<L::Error>> {
        self.stop(how);
        match self.thread.join() {
            Ok(Ok(learner)) => Ok(learner),
            Ok(Err(e)) => Err(BackgroundError::Learner(e)),
            Err(_) => Err(BackgroundError::Panicked),
        }
    }
}

/// The learner thread: store what arrived, take an owed step, publish when due; sleep on the inbox
/// when nothing is owed.
fn work<L: Learn>(
    mut learner: L,
    schedule: Schedule,
    inbox: &Receiver<Message<L::Chunk>>,
    publish: &Sender<Published<L::Actor>>,
    steps: &AtomicU64,
) -> Result<L, L::Error> {
    let mut finish = None;
    loop {
        let owed = schedule.owed(learner.stored()) > learner.steps();
        let message = if owed || finish.is_some() {
            inbox.try_recv().ok()
        } else {
            match inbox.recv() {
                Ok(m) => Some(m),
                // Every sender is gone: nobody will read an actor again.
                Err(_) => return Ok(learner),
            }
        };
        match message {
            Some(Message::Chunk(c)) => learner.store(c)?,
            Some(Message::Finish(how)) => {
                finish.get_or_insert(how);
            }
            None => {}
        }
        let owed = schedule.owed(learner.stored()) > learner.steps();
        match finish {
            Some(Finish::Now) => return Ok(learner),
            Some(Finish::Drain) if !owed => return Ok(learner),
            _ => {}
        }
        if owed {
            let published = scheduled_step(&mut learner, &schedule)?;
            steps.store(learner.steps(), Ordering::Relaxed);
            if let Some(p) = published {
                // A control loop that has gone away does not stop the learner from finishing.
                let _ = publish.send(p);
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::sync::mpsc::SyncSender;

    const SCHEDULE: Schedule = Schedule {
        utd: 5,
        warmup_chunks: 3,
        warmup_updates: 7,
        snapshot_every: 4,
    };

    #[test]
    fn owed_steps_follow_warmup_then_utd() {
        assert_eq!(SCHEDULE.owed(0), 0);
        assert_eq!(SCHEDULE.owed(2), 0);
        assert_eq!(SCHEDULE.owed(3), 7);
        assert_eq!(SCHEDULE.owed(4), 12);
        assert_eq!(SCHEDULE.owed(10), 7 + 5 * 7);
        assert!(
            !SCHEDULE.snapshot_due(4),
            "no actor before the warm-up is done"
        );
        assert!(SCHEDULE.snapshot_due(7));
        assert!(SCHEDULE.snapshot_due(8));
        assert!(!SCHEDULE.snapshot_due(9));
    }

    /// A learner whose every step waits for a permit from the test.
    struct Gated {
        stored: usize,
        steps: u64,
        permits: Receiver<()>,
    }

    #[derive(Debug, Error)]
    #[error("the test dropped its permits")]
    struct NoPermit;

    impl Learn for Gated {
        type Chunk = ();
        type Actor = u64;
        type Error = NoPermit;
        fn store(&mut self, _: ()) -> Result<(), NoPermit> {
            self.stored += 1;
            Ok(())
        }
        fn stored(&self) -> usize {
            self.stored
        }
        fn steps(&self) -> u64 {
            self.steps
        }
        fn step(&mut self) -> Result<(), NoPermit> {
            self.permits.recv().map_err(|_| NoPermit)?;
            self.steps += 1;
            Ok(())
        }
        fn actor(&self) -> u64 {
            self.steps
        }
    }

    fn gated() -> (BackgroundLearner<Gated>, SyncSender<()>) {
        let (give, permits) = std::sync::mpsc::sync_channel(1000);
        let learner = Gated {
            stored: 0,
            steps: 0,
            permits,
        };
        (BackgroundLearner::spawn(learner, SCHEDULE).unwrap(), give)
    }

    #[test]
    fn the_control_side_never_waits_for_a_step_in_progress() {
        let (bg, give) = gated();
        // No permits: from the third chunk on the learner is stuck in its first step. The loop
        // still stores every chunk and polls for actors.
        for _ in 0..10 {
            bg.push(()).unwrap();
            assert!(bg.latest().is_none());
        }
        for _ in 0..SCHEDULE.owed(10) {
            give.send(()).unwrap();
        }
        let learner = bg.finish(Finish::Drain).unwrap();
        assert_eq!(learner.stored, 10);
        assert_eq!(learner.steps, SCHEDULE.owed(10));
    }

    #[test]
    fn latest_returns_the_newest_snapshot() {
        let (bg, give) = gated();
        for _ in 0..SCHEDULE.owed(4) {
            give.send(()).unwrap();
        }
        for _ in 0..4 {
            bg.push(()).unwrap();
        }
        // Warm-up (7), then 8 and 12: due snapshots, newest last.
        let steps: Vec<u64> = (0..3)
            .map(|_| bg.actors.recv().unwrap().learner_step)
            .collect();
        assert_eq!(steps, [7, 8, 12]);
        assert!(bg.latest().is_none());
        bg.finish(Finish::Drain).unwrap();
    }

    #[test]
    fn a_quick_stop_leaves_owed_steps_undone() {
        let (bg, give) = gated();
        for _ in 0..4 {
            bg.push(()).unwrap();
        }
        // The stop is queued behind the chunks, before the learner gets its first permit.
        bg.stop(Finish::Now);
        for _ in 0..SCHEDULE.owed(4) {
            give.send(()).unwrap();
        }
        let stopped = bg.finish(Finish::Now).unwrap();
        assert!(stopped.steps >= 1 && stopped.steps < SCHEDULE.owed(4));
    }

    #[test]
    fn a_failed_learner_reports_its_error() {
        let (bg, give) = gated();
        drop(give);
        for _ in 0..3 {
            bg.push(()).unwrap();
        }
        assert!(matches!(
            bg.finish(Finish::Drain),
            Err(BackgroundError::Learner(NoPermit))
        ));
    }
}
