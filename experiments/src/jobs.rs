//! `--jobs N`: independent episodes on N threads, their results handed back in episode order.
//!
//! Evaluation trials, curve evaluations, `torl run` and `torl collect` run episodes that share
//! nothing: each rebuilds its world ([`torl_sim::SimRobot::reset`]) and draws every random stream
//! from its own index ([`torl_sim::seed::derive`]). So an episode's result does not depend on which
//! thread ran it or what ran before it on that thread, and handing results to the caller in index
//! order makes every file a command writes the same for any N. [`for_each_in_order`] is that rule,
//! written once; `jobs = 1` runs on the calling thread, with no thread spawned.
//!
//! Each thread builds its own worker state (a simulator, a loaded model) with `make`, so the
//! state needs to be neither `Send` nor `Sync`.

use std::collections::BTreeMap;
use std::num::NonZeroUsize;
use std::ops::Range;
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::sync::mpsc;

/// How many episodes run at once.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Jobs(NonZeroUsize);

impl Jobs {
    /// One at a time, on the calling thread.
    pub const ONE: Jobs = Jobs(NonZeroUsize::MIN);

    /// `n` at once; `None` for `n = 0`.
    pub fn new(n: usize) -> Option<Jobs> {
        NonZeroUsize::new(n).map(Jobs)
    }

    /// As many as the machine has cores (1 where that cannot be read).
    pub fn cores() -> Jobs {
        Jobs(std::thread::available_parallelism().unwrap_or(NonZeroUsize::MIN))
    }

    /// The number.
    pub fn get(self) -> usize {
        self.0.get()
    }
}

/// A worker state: the caller's, lent to the first thread, or one built for another thread.
pub enum Lent<'a, W> {
    /// The caller's state.
    Borrowed(&'a mut W),
    /// A state of this thread's own.
    Owned(W),
}

impl<W> std::ops::Deref for Lent<'_, W> {
    type Target = W;
    fn deref(&self) -> &W {
        match self {
            Lent::Borrowed(w) => w,
            Lent::Owned(w) => w,
        }
    }
}

impl<W> std::ops::DerefMut for Lent<'_, W> {
    fn deref_mut(&mut self) -> &mut W {
        match self {
            Lent::Borrowed(w) => w,
            Lent::Owned(w) => w,
        }
    }
}

/// A `make` for [`for_each_in_order`] that lends `first` to the first thread and builds a state
/// for every other one: with one job nothing is built. Correct only where an episode's result does
/// not depend on what the state did before (as for every episode here).
pub fn lend_first<'a, W: Send, E>(
    first: &'a mut W,
    make: impl Fn() -> Result<W, E> + Sync,
) -> impl Fn() -> Result<Lent<'a, W>, E> + Sync {
    let first = std::sync::Mutex::new(Some(first));
    move || {
        let lent = first.lock().ok().and_then(|mut f| f.take());
        match lent {
            Some(w) => Ok(Lent::Borrowed(w)),
            None => make().map(Lent::Owned),
        }
    }
}

/// What a worker thread sends back.
enum Message<T, E> {
    /// Episode `index` finished (or failed).
    Done(u64, Result<T, E>),
    /// The worker's state could not be built.
    NoWorker(E),
}

/// Runs `run(worker, i)` for every `i` in `indices` on up to `jobs` threads, each with its own
/// worker state from `make`, and calls `deliver(i, result)` on the calling thread in increasing
/// `i`. Stops at the first error (of `make`, `run` or `deliver`) and returns it; episodes already
/// running finish, none start, and nothing after the failed index is delivered.
pub fn for_each_in_order<W, T, E>(
    jobs: Jobs,
    indices: Range<u64>,
    make: impl Fn() -> Result<W, E> + Sync,
    run: impl Fn(&mut W, u64) -> Result<T, E> + Sync,
    mut deliver: impl FnMut(u64, T) -> Result<(), E>,
) -> Result<(), E>
where
    T: Send,
    E: Send,
{
    let count = indices.end.saturating_sub(indices.start);
    let threads = (jobs.get() as u64).min(count);
    if threads <= 1 {
        if count == 0 {
            return Ok(());
        }
        let mut worker = make()?;
        for i in indices {
            deliver(i, run(&mut worker, i)?)?;
        }
        return Ok(());
    }
    let next = AtomicU64::new(indices.start);
    let stop = AtomicBool::new(false);
    let (tx, rx) = mpsc::channel::<Message<T, E>>();
    std::thread::scope(|scope| {
        for _ in 0..threads {
            let tx = tx.clone();
            let (next, stop, make, run) = (&next, &stop, &make, &run);
            scope.spawn(move || {
                let mut worker = match make() {
                    Ok(w) => w,
                    Err(e) => {
                        stop.store(true, Ordering::SeqCst);
                        let _ = tx.send(Message::NoWorker(e));
                        return;
                    }
                };
                while !stop.load(Ordering::SeqCst) {
                    let i = next.fetch_add(1, Ordering::SeqCst);
                    if i >= indices.end {
                        break;
                    }
                    let result = run(&mut worker, i);
                    if result.is_err() {
                        stop.store(true, Ordering::SeqCst);
                    }
                    if tx.send(Message::Done(i, result)).is_err() {
                        break;
                    }
                }
            });
        }
        drop(tx);
        let mut pending = BTreeMap::new();
        let mut due = indices.start;
        let outcome = (|| {
            for message in &rx {
                match message {
                    Message::NoWorker(e) => return Err(e),
                    Message::Done(i, result) => {
                        pending.insert(i, result);
                    }
                }
                while let Some(result) = pending.remove(&due) {
                    deliver(due, result?)?;
                    due += 1;
                }
            }
            Ok(())
        })();
        // Whatever ended the loop, no new episode starts; the scope joins the running ones.
        stop.store(true, Ordering::SeqCst);
        drop(rx);
        outcome
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::sync::Mutex;

    fn squares(jobs: usize, n: u64) -> Vec<(u64, u64)> {
        let mut got = Vec::new();
        for_each_in_order(
            Jobs::new(jobs).unwrap(),
            0..n,
            || Ok::<_, String>(()),
            |_, i| {
                // Later episodes finish first, so delivery has to reorder them.
                std::thread::sleep(std::time::Duration::from_millis((n - i) % 3));
                Ok(i * i)
            },
            |i, v| {
                got.push((i, v));
                Ok(())
            },
        )
        .unwrap();
        got
    }

    #[test]
    fn results_arrive_in_episode_order_for_any_number_of_jobs() {
        let one = squares(1, 17);
        assert_eq!(one, (0..17).map(|i| (i, i * i)).collect::<Vec<_>>());
        for jobs in [2, 3, 8, 40] {
            assert_eq!(squares(jobs, 17), one, "jobs = {jobs}");
        }
    }

    #[test]
    fn every_thread_builds_its_own_worker_and_none_when_there_is_nothing_to_do() {
        let made = Mutex::new(0);
        let make = || {
            *made.lock().unwrap() += 1;
            Ok::<_, String>(())
        };
        for_each_in_order(
            Jobs::new(3).unwrap(),
            0..0,
            make,
            |_, _| Ok(()),
            |_, _| Ok(()),
        )
        .unwrap();
        assert_eq!(*made.lock().unwrap(), 0);
        for_each_in_order(
            Jobs::new(3).unwrap(),
            0..9,
            make,
            |_, _| Ok(()),
            |_, _| Ok(()),
        )
        .unwrap();
        assert_eq!(*made.lock().unwrap(), 3);
    }

    #[test]
    fn the_first_failure_in_order_is_returned_and_nothing_after_it_is_delivered() {
        for jobs in [1, 2, 4] {
            let mut delivered = Vec::new();
            let r = for_each_in_order(
                Jobs::new(jobs).unwrap(),
                0..20,
                || Ok::<_, String>(()),
                |_, i| {
                    if i == 5 {
                        Err(format!("episode {i}"))
                    } else {
                        Ok(i)
                    }
                },
                |i, _| {
                    delivered.push(i);
                    Ok(())
                },
            );
            assert_eq!(r, Err("episode 5".to_owned()), "jobs = {jobs}");
            assert_eq!(delivered, vec![0, 1, 2, 3, 4], "jobs = {jobs}");
        }
    }

    #[test]
    fn a_worker_that_cannot_be_built_fails_the_call() {
        let r = for_each_in_order(
            Jobs::new(2).unwrap(),
            0..4,
            || Err::<(), _>("no simulator".to_owned()),
            |_, i| Ok(i),
            |_, _| Ok(()),
        );
        assert_eq!(r, Err("no simulator".to_owned()));
    }
}
