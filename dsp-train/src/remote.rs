//! Other processes that share this one's work: the MPI ranks of `mpirun -np N dsp-train
//! search` (the binary's `mpi` feature, docs/mpi.md). The library defines the two kinds of
//! work they take and what they must give back; the binary moves it between processes.
//!
//! Both kinds are queues that this process's threads take from too, and every result is a pure
//! function of the item, so which process did what changes no figure: a search gives the same
//! policy on one process or many.

use crate::evaluate::Episodes;
use crate::search::anchoring::RoundRecord;
use crate::search::run::Job;

/// Other processes (MPI ranks) that take chunks of this process's queues.
pub trait Remote: Sync + Send {
    /// Takes chunks of the batch `job` ([`Job::take`]) for the other processes and records
    /// their outcomes ([`Job::complete`]) until none is left; returns once every chunk it took
    /// has come back. Runs on a thread of its own while this process's threads score too.
    fn serve(&self, job: &Job<'_>);

    /// [`Remote::serve`] for episodes to run ([`Episodes::take`], [`Episodes::complete`]):
    /// validation, constant optimization and held-out evaluation.
    fn serve_episodes(&self, episodes: &Episodes<'_>);

    /// Round `k` (from 0) is about to be scored, after the finished rounds `records`: the
    /// other processes set up its reward function and its frame.
    fn start_round(&self, k: usize, records: &[RoundRecord]) -> Result<(), String>;
}
