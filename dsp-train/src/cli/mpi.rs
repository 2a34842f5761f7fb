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
use mpi::point_to_point::{Destination, MatchedReceiveVec, Source as _};
use mpi::topology::{Communicator, SimpleCommunicator};
use rayon::prelude::*;
use serde::{Deserialize, Serialize};

use dsp_train::anchor::MlpAnchor;
use dsp_train::config::SearchConfig;
use dsp_train::env::{self, Env};
use dsp_train::evaluate::{self, Episodes};
use dsp_train::hybrid::{Hybrid, Source};
use dsp_train::remote::{Claims, Remote};
use dsp_train::search::anchoring::{Plan, RoundRecord};
use dsp_train::search::rounds::Rounds;
use dsp_train::search::run::{Job, Outcome, Scorer};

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
    /// Run these episodes: each task's hybrid (one source per action dimension) from each of
    /// its seeds; the answer is the returns, task by task.
    Episodes { tasks: Vec<(Vec<WireSource>, Vec<u64>)> },
    /// The search is over: leave.
    Stop,
}

/// The tag of set-up messages; batches use 1 and up.
const SETUP_TAG: i32 = 0;
/// The shortest and the longest wait between probes for replies.
const MIN_WAIT: Duration = Duration::from_micros(20);
const MAX_WAIT: Duration = Duration::from_micros(200);
/// Chunks in flight per worker: one being scored, one waiting (taken off the wire by the
/// worker's receiving thread), so that no worker idles between chunks.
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
    /// Per worker: expressions scored and episodes run for this rank, reported at the end.
    done: Vec<[AtomicUsize; 2]>,
}

/// Which count of [`MpiRemote::done`] a queue's items add to.
const EXPRESSIONS: usize = 0;
const EPISODES: usize = 1;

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
            // As many expressions as the worker has threads (the same --threads on every rank).
            chunk: rayon::current_num_threads().max(1),
            timeout: Duration::from_secs(timeout),
            next_tag: AtomicI32::new(1),
            done: workers.iter().map(|_| [AtomicUsize::new(0), AtomicUsize::new(0)]).collect(),
            workers,
        })))
    }
}

impl Drop for MpiRemote {
    fn drop(&mut self) {
        let world = SimpleCommunicator::world();
        for (&w, done) in self.workers.iter().zip(&self.done) {
            let (expressions, episodes) =
                (done[EXPRESSIONS].load(Ordering::Relaxed), done[EPISODES].load(Ordering::Relaxed));
            tell!("MPI: rank {w} scored {expressions} expressions and ran {episodes} episodes");
        }
        for &w in &self.workers {
            send(&world, w, SETUP_TAG, &ToWorker::Stop);
        }
    }
}

impl MpiRemote {
    /// Hands out chunks of a queue to the workers, as they answer, until `claims` has nothing
    /// left and every chunk is back: `message` is the chunk's work, `complete` records item
    /// `i`'s result from a worker's reply (a vector of one `R` per item). Item `i` adds
    /// `size(i)` to the worker's count `count`.
    fn serve_chunks<R: serde::de::DeserializeOwned>(
        &self,
        claims: &Claims,
        chunk: usize,
        count: usize,
        size: &dyn Fn(usize) -> usize,
        message: &dyn Fn(Range<usize>) -> ToWorker,
        complete: &dyn Fn(usize, R),
    ) {
        let world = SimpleCommunicator::world();
        // A tag per queue: restarts score their batches at the same time, and constant
        // optimization runs a generation's candidates at once.
        let tag = 1 + self.next_tag.fetch_add(1, Ordering::Relaxed) % 30_000;
        let mut in_flight: Vec<VecDeque<(Range<usize>, Instant)>> = vec![VecDeque::new(); self.workers.len()];
        // Waiting backs off from 20 to 200 microseconds between probes: a sleep and a clock
        // read per probe took 8% of the CPU of a 2-rank LunarLander search at a fixed 50.
        let backoff = std::cell::Cell::new(MIN_WAIT);
        // Handles one reply of this queue if one has come: true if it did; false after
        // waiting a little (and, at the longest wait, checking that no worker is overdue).
        let receive = |in_flight: &mut [VecDeque<(Range<usize>, Instant)>]| -> bool {
            let Some(probed) = world.any_process().immediate_matched_probe_with_tag(tag) else {
                let wait = backoff.get();
                std::thread::sleep(wait);
                backoff.set((wait * 2).min(MAX_WAIT));
                if wait < MAX_WAIT {
                    return false;
                }
                let now = Instant::now();
                for (slot, &w) in in_flight.iter().zip(&self.workers) {
                    if slot.front().is_some_and(|(_, sent)| now.duration_since(*sent) > self.timeout) {
                        abort(
                            &world,
                            &format!(
                                "rank {w} has not answered for {} s (DSP_MPI_TIMEOUT): the run stops; continue it with --resume",
                                self.timeout.as_secs()
                            ),
                        );
                    }
                }
                return false;
            };
            backoff.set(MIN_WAIT);
            let (bytes, status) = probed.matched_receive_vec::<u8>();
            let from = status.source_rank();
            let Some(worker) = self.workers.iter().position(|&w| w == from) else {
                abort(&world, &format!("a reply from rank {from}, which is no worker"));
            };
            let Some((range, _)) = in_flight[worker].pop_front() else {
                abort(&world, &format!("rank {from} answered a chunk it was not given"));
            };
            // The next chunk's wait starts now: until the worker had answered this one, it
            // was not working on it.
            if let Some((_, started)) = in_flight[worker].front_mut() {
                *started = Instant::now();
            }
            let results: Vec<R> = match postcard::from_bytes(&bytes) {
                Ok(o) => o,
                Err(e) => abort(&world, &format!("rank {from}'s reply does not decode: {e}")),
            };
            if results.len() != range.len() {
                abort(&world, &format!("rank {from} answered {} of {} items", results.len(), range.len()));
            }
            let items: usize = range.clone().map(size).sum();
            self.done[worker][count].fetch_add(items, Ordering::Relaxed);
            for (i, result) in range.zip(results) {
                complete(i, result);
            }
            true
        };
        loop {
            for (k, &w) in self.workers.iter().enumerate() {
                while in_flight[k].len() < IN_FLIGHT {
                    let Some(range) = claims.take(chunk) else { break };
                    // Messages are plain data: postcard cannot fail on them.
                    let bytes = postcard::to_stdvec(&message(range.clone())).unwrap_or_default();
                    in_flight[k].push_back((range, Instant::now()));
                    // A send that does not wait: a message above MPI's eager limit waits for
                    // the worker's receive, while the worker may be waiting for its reply to
                    // an earlier chunk to be received. So replies are taken in the meantime.
                    mpi::request::scope(|scope| {
                        let mut request = world.process_at_rank(w).immediate_send_with_tag(scope, &bytes[..], tag);
                        loop {
                            match request.test() {
                                Ok(_) => break,
                                Err(pending) => request = pending,
                            }
                            receive(&mut in_flight);
                        }
                    });
                }
            }
            if in_flight.iter().all(VecDeque::is_empty) {
                return;
            }
            receive(&mut in_flight);
        }
    }
}

impl Remote for MpiRemote {
    fn serve(&self, job: &Job<'_>) {
        let message = |range: Range<usize>| {
            let items = range
                .map(|i| {
                    let (tokens, cap) = job.item(i);
                    (tokens.to_vec(), cap)
                })
                .collect();
            ToWorker::Work { threshold: job.shared_threshold(), items }
        };
        // At least a worker's threads' worth, and few enough messages that cheap expressions
        // (a Pendulum one scores in a fraction of a millisecond) are not all round trips:
        // about eight chunks per rank and batch.
        let chunk = self.chunk.max(job.claims().len() / (8 * (self.workers.len() + 1)));
        let complete = |i, outcome: Outcome| job.complete(i, outcome);
        self.serve_chunks(job.claims(), chunk, EXPRESSIONS, &|_| 1, &message, &complete);
    }

    fn serve_episodes(&self, episodes: &Episodes<'_>) {
        let message = |range: Range<usize>| {
            let tasks = range
                .map(|i| {
                    let (hybrid, seeds) = episodes.task(i);
                    (hybrid.sources.iter().map(WireSource::of).collect(), seeds.to_vec())
                })
                .collect();
            ToWorker::Episodes { tasks }
        };
        let seeds = |i| episodes.task(i).1.len();
        let complete = |i, returns: Vec<f64>| {
            if returns.len() != seeds(i) {
                let world = SimpleCommunicator::world();
                abort(&world, &format!("a worker answered {} of a task's {} episodes", returns.len(), seeds(i)));
            }
            episodes.complete(i, returns)
        };
        // Two tasks (of up to 16 episodes) per worker thread: a chunk of a costly
        // environment's episodes then takes about as long as a batch's chunk, well inside
        // the timeout, and rank 0's threads take the rest of the queue.
        self.serve_chunks(episodes.claims(), 2 * self.chunk, EPISODES, &seeds, &message, &complete);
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

/// One action dimension of a hybrid on the wire: the expression as policy.json's prefix
/// strings (numbers in shortest round-trip form, so bit-exact), or where else it comes from.
/// The worker has the observation size, the bounds and the anchor network already.
#[derive(Serialize, Deserialize)]
enum WireSource {
    Expr(Vec<String>),
    Anchor,
    Zero,
}

impl WireSource {
    fn of(source: &Source) -> WireSource {
        match source {
            Source::Expr(e) => WireSource::Expr(e.prefix_strings()),
            Source::Anchor => WireSource::Anchor,
            Source::Zero => WireSource::Zero,
        }
    }

    fn source(&self, n_inputs: usize) -> Result<Source, String> {
        Ok(match self {
            WireSource::Expr(prefix) => {
                let terms = prefix
                    .iter()
                    .map(|t| dsp_codegen::expr::parse_term(t).ok_or_else(|| format!("unknown token {t:?}")))
                    .collect::<Result<Vec<_>, _>>()?;
                Source::Expr(dsp_codegen::Expr::new(terms, n_inputs).map_err(|e| e.to_string())?)
            }
            WireSource::Anchor => Source::Anchor,
            WireSource::Zero => Source::Zero,
        })
    }
}

/// A worker rank's life: set up as rank 0 says, score what it sends, until it says stop.
pub fn worker(pool: &rayon::ThreadPool) {
    let world = SimpleCommunicator::world();
    let root = world.process_at_rank(0);
    let mut rounds: Option<Rounds> = None;
    let mut search = None;
    let mut workers = Vec::new();
    let mut envs: Vec<Box<dyn Env>> = Vec::new();
    // A thread of its own receives, so that rank 0's sends complete while this rank scores:
    // a message above MPI's eager limit is only sent once its receive is posted, and rank 0
    // fills every worker's chunks in turn.
    let (inbox, messages) = std::sync::mpsc::channel::<(ToWorker, i32)>();
    std::thread::spawn(move || {
        let world = SimpleCommunicator::world();
        let mut wait = MIN_WAIT;
        loop {
            // Probing with a backoff, not a blocking receive: Open MPI's blocking receive
            // spins, and a spinning thread took a core from the scoring threads (2 ranks of 1
            // thread needed 62-66 s for the LunarLander round in docs/mpi.md instead of 44-45).
            let Some(probed) = world.process_at_rank(0).immediate_matched_probe() else {
                std::thread::sleep(wait);
                wait = (wait * 2).min(MAX_WAIT);
                continue;
            };
            wait = MIN_WAIT;
            let (bytes, status) = probed.matched_receive_vec::<u8>();
            let message: ToWorker = match postcard::from_bytes(&bytes) {
                Ok(m) => m,
                Err(e) => abort(&world, &format!("a message from rank 0 does not decode: {e}")),
            };
            let stop = matches!(message, ToWorker::Stop);
            if inbox.send((message, status.tag())).is_err() || stop {
                return;
            }
        }
    });
    // The receiving thread only ends after passing on Stop.
    while let Ok((message, tag)) = messages.recv() {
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
                root.send_with_tag(&bytes[..], tag);
            }
            ToWorker::Episodes { tasks } => {
                let Some(r) = &rounds else { abort(&world, "episodes before the search") };
                let n_inputs = r.spec.observation_size;
                let mut hybrids = Vec::with_capacity(tasks.len());
                for (sources, _) in &tasks {
                    let sources = match sources.iter().map(|s| s.source(n_inputs)).collect::<Result<Vec<_>, _>>() {
                        Ok(s) => s,
                        Err(e) => abort(&world, &format!("a hybrid from rank 0 does not decode: {e}")),
                    };
                    hybrids.push(Hybrid {
                        observation_size: n_inputs,
                        bounds: r.spec.action_bounds.clone(),
                        sources,
                        anchor: r.plan.start.anchor.clone(),
                    });
                }
                // Environments kept for the whole search, one per thread, as for batches.
                if envs.is_empty() {
                    for _ in 0..pool.current_num_threads() {
                        match r.registration.make() {
                            Some(env) => envs.push(env),
                            None => abort(&world, &format!("{} cannot be made here", r.registration.qualified_id())),
                        }
                    }
                }
                let next = AtomicUsize::new(0);
                let results: Vec<Mutex<Option<Vec<f64>>>> = tasks.iter().map(|_| Mutex::new(None)).collect();
                pool.install(|| {
                    envs.par_iter_mut().for_each(|env| {
                        loop {
                            let i = next.fetch_add(1, Ordering::Relaxed);
                            let (Some(hybrid), Some((_, seeds))) = (hybrids.get(i), tasks.get(i)) else { break };
                            let returns = evaluate::run_seeds(env.as_mut(), hybrid, seeds);
                            *results[i].lock().unwrap_or_else(|e| e.into_inner()) = Some(returns);
                        }
                    })
                });
                // Every task was taken by some thread, so every result is there.
                let returns: Vec<Vec<f64>> =
                    results.into_iter().filter_map(|r| r.into_inner().unwrap_or_else(|e| e.into_inner())).collect();
                let bytes = postcard::to_stdvec(&returns).unwrap_or_default();
                root.send_with_tag(&bytes[..], tag);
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
