//! Other processes that share this one's work: the MPI ranks of `mpirun -np N dsp-train
//! search` (the binary's `mpi` feature, docs/mpi.md). The library defines the two kinds of
//! work they take and what they must give back; the binary moves it between processes.
//!
//! Both kinds are queues that this process's threads take from too, and every result is a pure
//! function of the item, so which process did what changes no figure: a search gives the same
//! policy on one process or many.

use std::ops::Range;
use std::sync::atomic::{AtomicUsize, Ordering};

use crate::evaluate::Episodes;
use crate::search::anchoring::RoundRecord;
use crate::search::run::Job;

/// Other processes (MPI ranks) that take chunks of this process's queues.
pub trait Remote: Sync + Send {
    /// Takes chunks of the batch `job` ([`Job::claims`]) for the other processes and records
    /// their outcomes ([`Job::complete`]) until none is left; returns once every chunk it took
    /// has come back. Runs on a thread of its own while this process's threads score too.
    fn serve(&self, job: &Job<'_>);

    /// [`Remote::serve`] for episodes to run ([`Episodes::claims`], [`Episodes::complete`]):
    /// validation, constant optimization and held-out evaluation.
    fn serve_episodes(&self, episodes: &Episodes<'_>);

    /// Round `k` (from 0) is about to be scored, after the finished rounds `records`: the
    /// other processes set up its reward function and its frame.
    fn start_round(&self, k: usize, records: &[RoundRecord]) -> Result<(), String>;
}

/// The items `0..len` of a queue, handed out in order in chunks, each to whichever thread or
/// process asks first.
pub struct Claims {
    next: AtomicUsize,
    len: usize,
}

impl Claims {
    /// A queue of `len` items, none taken.
    pub fn new(len: usize) -> Claims {
        Claims { next: AtomicUsize::new(0), len }
    }

    /// The next `n` items (fewer at the end); `None` once every item is taken.
    pub fn take(&self, n: usize) -> Option<Range<usize>> {
        let start = self.next.fetch_add(n, Ordering::Relaxed);
        (start < self.len).then(|| start..(start + n).min(self.len))
    }

    /// How many items the queue has.
    pub fn len(&self) -> usize {
        self.len
    }

    /// Whether the queue has no item.
    pub fn is_empty(&self) -> bool {
        self.len == 0
    }
}
