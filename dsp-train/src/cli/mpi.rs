//! `mpirun -np N dsp-train search ...` (feature `mpi`, docs/mpi.md): rank 0 runs the search as
//! without MPI; every other rank scores chunks of each batch's expressions with its own
//! threads and sends the outcomes back.
//!
//! The protocol is point to point on `MPI_COMM_WORLD`, postcard messages as bytes. Rank 0 sends
//! a worker the search (environment, configuration, anchor network), then each round's records
//! as the round starts, then chunks of work, each tagged with its batch's number so that the
//! restarts' concurrent batches do not mix; the worker answers a chunk with its outcomes under
//! the same tag. Work is handed out as it is asked for (two chunks in flight per worker), so
//! episodes of very different lengths balance themselves. A worker that does not answer within
//! the timeout (`DSP_MPI_TIMEOUT`, seconds, default 600) ends the whole run with a message; the
//! run directory keeps its last checkpoint, which `--resume` continues on any number of ranks.
//!
//! Exact rewards are a pure function of the expression, and a screened one is below a threshold
//! that only rises, so the policy does not depend on which rank scored what, nor on how many
//! ranks there are (`dsp-train/tests/mpi.rs`).

use std::collections::VecDeque;
use std::ops::Range;
use std::sync::atomic::{AtomicI32, AtomicUsize, Ordering};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

use mpi::Threading;
use mpi::point_to_point::{Destination, MatchedReceiveVec, Source};
use mpi::topology::{Communicator, SimpleCommunicator};
use rayon::prelude::*;
use serde::{Deserialize, Serialize};

use dsp_train::anchor::MlpAnchor;
use dsp_train::config::SearchConfig;
use dsp_train::env;
use dsp_train::search::anchoring::{Plan, RoundRecord};
use dsp_train::search::rounds::Rounds;
use dsp_train::search::run::{Job, Outcome, Remote, Scorer};

/// What rank 0 sends a worker.
#[derive(Serialize, Deserialize)]
enum ToWorker {
    /// The search: the environment's qualified id, the configuration (JSON), the anchor
    /// network's file text (empty without one).
    Search { env: String, config: String, anchor: String },
    /// Round `k` (from 0) starts, after these finished rounds (rounds.json's JSON).
    Round { k: usize, records: String },
    /// Score these expressions (tokens, the front's bar) against `threshold`.
    Work { threshold: f64, items: Vec<(Vec<u8>, f64)> },
    /// The search is over: leave.
    Stop,
}

/// The tag of set-up messages; batches use 1 and up.
const SETUP_TAG: i32 = 0;
/// Chunks in flight per worker: one being scored, one waiting, so that no worker idles
/// between chunks.
const IN_FLIGHT: usize = 2;

/// MPI for the `search` command: initialized before the search, finalized when dropped.
pub struct Mpi {
    _universe: mpi::environment::Universe,
}

impl Mpi {
    /// Initializes MPI (several threads call it: the restarts' batches are served
    /// concurrently).
    pub fn initialize() -> Result<Mpi, String> {
        let (universe, threading) =
            mpi::initialize_with_threading(Threading::Multiple).ok_or("MPI: initialized already")?;
        if threading != Threading::Multiple {
            return Err(format!(
                "MPI: the library offers thread level {threading:?}; dsp-train needs Multiple (concurrent batches)"
            ));
        }
        Ok(Mpi { _universe: universe })
    }

    /// This process's rank and the number of ranks.
    pub fn rank_and_size(&self) -> (i32, i32) {
        let world = SimpleCommunicator::world();
        (world.rank(), world.size())
    }
}

fn send(world: &SimpleCommunicator, rank: i32, tag: i32, message: &ToWorker) {
    // Messages are plain data: postcard cannot fail on them.
    let bytes = postcard::to_stdvec(message).unwrap_or_default();
    world.process_at_rank(rank).send_with_tag(&bytes[..], tag);
}

/// Ends every rank with `message`: the error path of a distributed run (a rank gone silent,
/// a message that does not decode). The run directory keeps its last checkpoint.
fn abort(world: &SimpleCommunicator, message: &str) -> ! {
    tell!("dsp-train (MPI rank {}): {message}", world.rank());
    world.abort(1)
}

/// Rank 0's side: the other ranks as a [`Remote`].
pub struct MpiRemote {
    workers: Vec<i32>,
    chunk: usize,
    timeout: Duration,
    next_tag: AtomicI32,
}

impl MpiRemote {
    /// Sends the search to every other rank; `None` when running alone.
    pub fn start(env: &str, config: &SearchConfig, anchor: &str) -> Result<Option<Arc<MpiRemote>>, String> {
        let world = SimpleCommunicator::world();
        if world.size() < 2 {
            return Ok(None);
        }
        let timeout =
            match std::env::var("DSP_MPI_TIMEOUT") {
                Ok(text) => text.parse::<u64>().ok().filter(|&s| s > 0).ok_or_else(|| {
                    format!("DSP_MPI_TIMEOUT={text:?}: expected a whole number of seconds, at least 1")
                })?,
                Err(_) => 600,
            };
        let config = serde_json::to_string(config).map_err(|e| e.to_string())?;
        let search = ToWorker::Search { env: env.to_string(), config, anchor: anchor.to_string() };
        let workers: Vec<i32> = (1..world.size()).collect();
        for &w in &workers {
            send(&world, w, SETUP_TAG, &search);
        }
        Ok(Some(Arc::new(MpiRemote {
            workers,
            // As many expressions as the worker has threads (the same --threads on every rank).
            chunk: rayon::current_num_threads().max(1),
            timeout: Duration::from_secs(timeout),
            next_tag: AtomicI32::new(1),
        })))
    }
}

impl Drop for MpiRemote {
    fn drop(&mut self) {
        let world = SimpleCommunicator::world();
        for &w in &self.workers {
            send(&world, w, SETUP_TAG, &ToWorker::Stop);
        }
    }
}

impl Remote for MpiRemote {
    fn serve(&self, job: &Job<'_>) {
        let world = SimpleCommunicator::world();
        // A tag per batch: restarts score their batches at the same time.
        let tag = 1 + self.next_tag.fetch_add(1, Ordering::Relaxed) % 30_000;
        // At least a worker's threads' worth, and few enough messages that cheap expressions
        // (a Pendulum episode takes microseconds) are not all round trips: about eight chunks
        // per rank and batch.
        let ranks = self.workers.len() + 1;
        let chunk = self.chunk.max(job.len() / (8 * ranks));
        let mut in_flight: Vec<VecDeque<(Range<usize>, Instant)>> = vec![VecDeque::new(); self.workers.len()];
        loop {
            for (slot, &w) in in_flight.iter_mut().zip(&self.workers) {
                while slot.len() < IN_FLIGHT {
                    let Some(range) = job.take(chunk) else { break };
                    let items = range
                        .clone()
                        .map(|i| {
                            let (tokens, cap) = job.item(i);
                            (tokens.to_vec(), cap)
                        })
                        .collect();
                    send(&world, w, tag, &ToWorker::Work { threshold: job.shared_threshold(), items });
                    slot.push_back((range, Instant::now()));
                }
            }
            if in_flight.iter().all(VecDeque::is_empty) {
                return;
            }
            match world.any_process().immediate_matched_probe_with_tag(tag) {
                Some(probed) => {
                    let (bytes, status) = probed.matched_receive_vec::<u8>();
                    let from = status.source_rank();
                    let Some(slot) = self.workers.iter().position(|&w| w == from).map(|i| &mut in_flight[i]) else {
                        abort(&world, &format!("a reply from rank {from}, which is no worker"));
                    };
                    let Some((range, _)) = slot.pop_front() else {
                        abort(&world, &format!("rank {from} answered a chunk it was not given"));
                    };
                    let outcomes: Vec<Outcome> = match postcard::from_bytes(&bytes) {
                        Ok(o) => o,
                        Err(e) => abort(&world, &format!("rank {from}'s reply does not decode: {e}")),
                    };
                    if outcomes.len() != range.len() {
                        abort(
                            &world,
                            &format!("rank {from} answered {} of {} expressions", outcomes.len(), range.len()),
                        );
                    }
                    for (i, outcome) in range.zip(outcomes) {
                        job.complete(i, outcome);
                    }
                }
                None => {
                    for (slot, &w) in in_flight.iter().zip(&self.workers) {
                        if let Some((_, sent)) = slot.front() {
                            if sent.elapsed() > self.timeout {
                                abort(
                                    &world,
                                    &format!(
                                        "rank {w} has not answered for {} s (DSP_MPI_TIMEOUT): the run stops; continue it with --resume",
                                        self.timeout.as_secs()
                                    ),
                                );
                            }
                        }
                    }
                    std::thread::sleep(Duration::from_micros(50));
                }
            }
        }
    }

    fn start_round(&self, k: usize, records: &[RoundRecord]) -> Result<(), String> {
        let world = SimpleCommunicator::world();
        let records = serde_json::to_string(records).map_err(|e| e.to_string())?;
        for &w in &self.workers {
            send(&world, w, SETUP_TAG, &ToWorker::Round { k, records: records.clone() });
        }
        Ok(())
    }
}

/// A worker rank's life: set up as rank 0 says, score what it sends, until it says stop.
pub fn worker(pool: &rayon::ThreadPool) {
    let world = SimpleCommunicator::world();
    let root = world.process_at_rank(0);
    let mut rounds: Option<Rounds> = None;
    let mut search = None;
    let mut workers = Vec::new();
    loop {
        let (bytes, status) = root.receive_vec::<u8>();
        let message: ToWorker = match postcard::from_bytes(&bytes) {
            Ok(m) => m,
            Err(e) => abort(&world, &format!("a message from rank 0 does not decode: {e}")),
        };
        match message {
            ToWorker::Search { env, config, anchor } => match set_up(&env, &config, &anchor) {
                Ok(r) => rounds = Some(r),
                Err(e) => abort(&world, &format!("setting up the search: {e}")),
            },
            ToWorker::Round { k, records } => {
                let Some(r) = &rounds else { abort(&world, "a round before the search") };
                let records: Vec<RoundRecord> = match serde_json::from_str(&records) {
                    Ok(records) => records,
                    Err(e) => abort(&world, &format!("round {}: the records do not decode: {e}", k + 1)),
                };
                match r.round(k, &records) {
                    Ok(s) => {
                        search = Some(s);
                        workers.clear();
                    }
                    Err(e) => abort(&world, &format!("round {}: {e}", k + 1)),
                }
            }
            ToWorker::Work { threshold, items } => {
                let Some(s) = &search else { abort(&world, "work before a round") };
                let scorer = s.scorer();
                // One set of environments per thread for the whole round: making them costs
                // more than scoring a cheap expression (and loads models, for Bullet).
                if workers.is_empty() {
                    workers = (0..pool.current_num_threads()).map(|_| scorer.worker()).collect();
                }
                let next = AtomicUsize::new(0);
                let results: Vec<Mutex<Option<Outcome>>> = items.iter().map(|_| Mutex::new(None)).collect();
                pool.install(|| {
                    workers.par_iter_mut().for_each(|w| {
                        loop {
                            let i = next.fetch_add(1, Ordering::Relaxed);
                            let Some((tokens, cap)) = items.get(i) else { break };
                            let outcome = scorer.score(w, tokens, &|| threshold.min(*cap));
                            *results[i].lock().unwrap_or_else(|e| e.into_inner()) = Some(outcome);
                        }
                    })
                });
                // Every item was taken by some thread, so every result is there.
                let outcomes: Vec<Outcome> =
                    results.into_iter().filter_map(|r| r.into_inner().unwrap_or_else(|e| e.into_inner())).collect();
                let bytes = postcard::to_stdvec(&outcomes).unwrap_or_default();
                root.send_with_tag(&bytes[..], status.tag());
            }
            ToWorker::Stop => return,
        }
    }
}

/// The search rank 0 described, as a worker rebuilds it.
fn set_up(env_id: &str, config: &str, anchor: &str) -> Result<Rounds, String> {
    let registration = env::lookup(env_id).map_err(|e| e.to_string())?;
    let spec = env::make(env_id).map_err(|e| e.to_string())?.spec().clone();
    let config: SearchConfig = serde_json::from_str(config).map_err(|e| format!("config: {e}"))?;
    let anchor = if anchor.is_empty() {
        None
    } else {
        Some(Arc::new(MlpAnchor::from_json(anchor).map_err(|e| format!("anchor: {e}"))?))
    };
    let plan = Plan::new(&spec, &config.anchoring, anchor).map_err(|e| e.to_string())?;
    Ok(Rounds { registration, spec, config, plan, remote: None })
}
