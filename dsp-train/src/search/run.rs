//! One run of the search: sample, score, train, repeat (docs/method.md section 6).

use std::collections::HashMap;
use std::sync::Mutex;
use std::sync::atomic::{AtomicU64, Ordering};
use std::time::Instant;

use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha12Rng;
use rayon::prelude::*;
use serde::{Deserialize, Serialize};

use super::front::{self, Front};
use super::generator::{Adam, Generator, GradientTerm};
use super::library::Library;
use super::prior::Prior;
use super::warm_start::WarmStartRecord;
use crate::config::SearchConfig;
use crate::remote::{Claims, Remote};

/// One row of the training log.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct IterationLog {
    /// The iteration's number, from 1 (iterations done, this one included).
    pub iteration: usize,
    /// Expressions sampled so far in this run.
    pub expressions: usize,
    /// Best reward (mean training return) so far.
    pub best: f64,
    /// The batch's (1 - epsilon) quantile of rewards.
    pub quantile: f64,
    /// Mean reward over the batch's samples whose reward was computed exactly.
    pub mean: f64,
    /// Samples whose scoring stopped early: proven below the quantile, reward not computed.
    pub screened: usize,
    /// Mean over the batch of the discounted entropy of the sampling distributions.
    pub entropy: f64,
    /// Mean number of tokens of the batch's samples.
    pub mean_length: f64,
    /// Distinct expressions in the batch.
    pub unique: usize,
    /// Expressions scored in this batch (the others' outcomes were read from the cache).
    pub evaluated: usize,
    /// Seconds since the run started (or resumed).
    pub seconds: f64,
}

/// An expression and its reward.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Scored {
    /// The expression in prefix order, as indices into the run's library.
    pub tokens: Vec<u8>,
    /// Mean return over the training episodes.
    pub reward: f64,
}

/// The best distinct expressions seen, by reward, then by length.
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct HallOfFame {
    /// Best first: by reward, then shorter first; no two with the same tokens, at most the
    /// configured `hall_of_fame` entries.
    pub entries: Vec<Scored>,
}

impl HallOfFame {
    fn offer(&mut self, capacity: usize, tokens: &[u8], reward: f64) {
        if self.entries.iter().any(|e| e.tokens == tokens) {
            return;
        }
        let better =
            |a: &Scored, reward: f64, len: usize| a.reward > reward || (a.reward == reward && a.tokens.len() <= len);
        if self.entries.len() == capacity && self.entries.last().is_some_and(|last| better(last, reward, tokens.len()))
        {
            return;
        }
        let at = self.entries.iter().position(|e| !better(e, reward, tokens.len())).unwrap_or(self.entries.len());
        self.entries.insert(at, Scored { tokens: tokens.to_vec(), reward });
        self.entries.truncate(capacity);
    }

    /// The best entry; `None` before anything was scored.
    pub fn best(&self) -> Option<&Scored> {
        self.entries.first()
    }
}

/// Everything a run needs to continue exactly where it stopped.
#[derive(Clone, Debug, Serialize, Deserialize)]
pub struct RunState {
    /// Which restart this is, from 0: its seed is the search's `seed + restart`.
    pub restart: usize,
    /// Iterations done.
    pub iteration: usize,
    /// The LSTM, with its parameters as trained so far.
    pub generator: Generator,
    /// The optimizer, with its moment estimates and step count.
    pub adam: Adam,
    /// The run's random stream (sampling), where it stands.
    pub rng: ChaCha12Rng,
    /// The best expressions seen in this run.
    pub hall: HallOfFame,
    /// The best expression at each complexity seen in this run.
    pub front: Front,
    /// Priority queue training's queue: the best distinct samples seen, best first (empty
    /// without [`crate::config::PriorityQueueTraining`]).
    pub queue: Vec<Scored>,
    /// The iteration (counted from 1) in which the front last changed.
    pub front_changed: usize,
    /// Whether the run stopped before its budget because it could not improve
    /// ([`crate::config::EarlyStop`]).
    pub stopped_early: bool,
    /// One row per iteration done.
    pub log: Vec<IterationLog>,
    /// The warm start this run began from, if it had one ([`crate::config::WarmStart`]).
    pub warm_start: Option<WarmStartRecord>,
}

impl RunState {
    /// The state before the first iteration of restart `restart`: a fresh generator drawn from the
    /// restart's seed, nothing scored.
    pub fn new(config: &SearchConfig, library: &Library, restart: usize) -> RunState {
        let mut rng = ChaCha12Rng::seed_from_u64(config.seed.wrapping_add(restart as u64));
        let generator = Generator::new(library, config.hidden, &mut rng);
        let adam = Adam::new(generator.params().len(), config.learning_rate);
        RunState {
            restart,
            iteration: 0,
            generator,
            adam,
            rng,
            hall: HallOfFame::default(),
            front: Front::default(),
            queue: Vec::new(),
            front_changed: 0,
            stopped_early: false,
            log: Vec::new(),
            warm_start: None,
        }
    }

    /// The run's seconds so far: its last logged iteration's, or its warm start's before the
    /// first iteration.
    pub fn seconds(&self) -> f64 {
        self.log.last().map(|l| l.seconds).or(self.warm_start.as_ref().map(|w| w.seconds)).unwrap_or(0.0)
    }

    /// Forgets everything the run learned but its generator's parameters and where its random
    /// stream stands: a fresh optimizer, nothing scored, no iteration done. What a warm start
    /// leaves for the closed-loop search, whose rewards are on another scale.
    pub fn keep_only_generator(&mut self, config: &SearchConfig, library: &Library) {
        let trained = std::mem::replace(self, RunState::new(config, library, self.restart));
        self.generator = trained.generator;
        self.rng = trained.rng;
    }

    /// Whether the run has nothing left to do: its budget spent, or stopped early.
    pub fn is_done(&self, config: &SearchConfig) -> bool {
        self.stopped_early || self.iteration >= config.iterations()
    }

    /// The run's best expression so far (the hall of fame's first).
    pub fn best(&self) -> Option<&Scored> {
        self.hall.best()
    }
}

/// What a run reports while it goes.
pub trait Observer: Sync {
    /// After every iteration.
    fn iteration(&self, state: &RunState, library: &Library);
    /// Every `checkpoint_every` iterations and when the run ends.
    fn checkpoint(&self, state: &RunState);
    /// Polled once per iteration, and between the steps after the runs: stop early (a signal).
    fn should_stop(&self) -> bool;
    /// The steps after the runs ([`crate::search::Search::finish_observed`]) as they go.
    fn stage(&self, _stage: Stage) {}
}

/// A step after the runs, reported as it starts or advances.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Stage {
    /// Held-out episodes of the policy before constant optimization (as found, or as given to a
    /// refit).
    HeldOut {
        /// How many held-out episodes.
        episodes: usize,
    },
    /// Constant optimization of candidate `candidate` of `of`: objective evaluations done of
    /// the most it may spend.
    ConstantOptimization {
        /// The candidate, from 1.
        candidate: usize,
        /// How many candidates are fitted.
        of: usize,
        /// Objective evaluations done.
        evaluations: usize,
        /// The most it may spend (the configured `evaluations`).
        most: usize,
    },
    /// The optimized constants checked on validation episodes.
    Validation {
        /// How many validation episodes.
        episodes: usize,
    },
    /// Held-out episodes of the policy with optimized constants.
    HeldOutOptimized {
        /// How many held-out episodes.
        episodes: usize,
    },
    /// A round's warm start: the anchor's episodes recorded, the regression on them.
    WarmStart {
        /// Episodes of the anchor recorded.
        episodes: usize,
        /// Expressions the regression samples per restart.
        expressions: usize,
    },
    /// A round's finalists scored on the validation episodes.
    ValidatingFinalists {
        /// How many finalists.
        finalists: usize,
        /// Validation episodes each.
        episodes: usize,
    },
    /// The readable rewrite, its constants rounded to `digits`, on the validation episodes.
    Readable {
        /// Significant digits tried.
        digits: usize,
        /// Validation episodes.
        episodes: usize,
    },
}

/// An observer that reports nothing and never stops a run: for library users and tests.
pub struct Silent;

impl Observer for Silent {
    fn iteration(&self, _: &RunState, _: &Library) {}
    fn checkpoint(&self, _: &RunState) {}
    fn should_stop(&self) -> bool {
        false
    }
}

/// The (1 - epsilon) quantile with numpy's "higher" interpolation: the smallest sample at or
/// above the virtual index `(1 - epsilon) * (n - 1)`.
pub fn quantile_higher(values: &[f64], q: f64) -> f64 {
    let mut sorted = values.to_vec();
    sorted.sort_by(f64::total_cmp);
    let index = (q * (sorted.len() - 1) as f64).ceil() as usize;
    sorted[index.min(sorted.len() - 1)]
}

/// The risk-seeking policy gradient's choice of samples and their weights: the samples at or
/// above the quantile, each weighted by `reward - quantile`.
pub fn risk_seeking_selection(rewards: &[f64], epsilon: f64) -> (f64, Vec<(usize, f64)>) {
    let threshold = quantile_higher(rewards, 1.0 - epsilon);
    let kept = rewards.iter().enumerate().filter(|(_, r)| **r >= threshold).map(|(i, r)| (i, r - threshold)).collect();
    (threshold, kept)
}

/// What scoring an expression established: its reward, or only that the reward is below a
/// bound (the evaluation stopped once the bound fell under the threshold that mattered).
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub enum Outcome {
    /// The reward, computed over every training episode.
    Exact(f64),
    /// A bound the reward is at most, below the threshold when scoring stopped.
    Below(f64),
}

/// Scores expressions: a pure function of the token sequence. `Worker` is per-thread state
/// (environment instances), so that scoring runs in parallel without sharing.
pub trait Scorer: Sync {
    /// One thread's scoring state.
    type Worker;
    /// A worker; scoring a batch takes one per parallel task, and gives it back
    /// ([`Scorer::release`]) when the task ends.
    fn worker(&self) -> Self::Worker;
    /// Takes back a worker whose task is done, for a later [`Scorer::worker`] to hand out
    /// again; by default it is dropped.
    fn release(&self, _worker: Self::Worker) {}
    /// The expression's reward; a scorer may instead return `Below(b)` as soon as it can prove
    /// the reward is at most `b < threshold()` (the threshold may rise while it runs).
    fn score(&self, worker: &mut Self::Worker, tokens: &[u8], threshold: &dyn Fn() -> f64) -> Outcome;
    /// The most any expression can score, if the scorer knows it: a run whose best reaches it
    /// cannot improve ([`crate::config::EarlyStop`]).
    fn ceiling(&self) -> Option<f64> {
        None
    }
}

/// The risk-seeking loss of a batch (docs/method.md section 6), from the kept samples' advantages
/// `R - R_eps`, negative log-likelihoods and discounted entropies:
/// `mean[(R - R_eps) * (-log p)] - eta * mean[sum_t gamma^t H_t]`.
///
/// [`run`] descends its gradient, accumulated by [`Generator::accumulate_gradients`] from one
/// term per kept sample with weights `advantage / n` and `eta / n`.
pub fn risk_seeking_loss(kept: &[(f64, f64, f64)], eta: f64) -> f64 {
    let n = kept.len() as f64;
    let pg: f64 = kept.iter().map(|(advantage, nlp, _)| advantage * nlp).sum::<f64>() / n;
    let entropy: f64 = kept.iter().map(|(_, _, h)| h).sum::<f64>() / n;
    pg - eta * entropy
}

/// The scorer's memory. A round's restarts share one (they score with the same scorer): an
/// expression one restart has scored, the others read. Each batch reads the cache once before
/// scoring, so two restarts sampling an expression in the same iteration may both score it.
///
/// Sharing changes what is computed, never a result: a reward is a pure function of the
/// expression, and a bound is reused only where it proves what the reader needs (below its
/// own threshold). What a restart finds in the cache depends on how the restarts' iterations
/// interleave, so, as with threads, the log's `mean`, `screened` and `evaluated` columns may
/// differ from run to run; the rewards, the hall of fame and the front do not.
pub struct RewardCache {
    scores: Mutex<HashMap<Vec<u8>, Outcome>>,
}

impl RewardCache {
    /// An empty cache, as a round starts (or resumes) with.
    pub fn new() -> RewardCache {
        RewardCache { scores: Mutex::new(HashMap::new()) }
    }

    fn lock(&self) -> std::sync::MutexGuard<'_, HashMap<Vec<u8>, Outcome>> {
        self.scores.lock().unwrap_or_else(|e| e.into_inner())
    }

    /// What is known of each of `expressions`.
    fn get_all(&self, expressions: impl Iterator<Item = impl AsRef<[u8]>>) -> Vec<Option<Outcome>> {
        let scores = self.lock();
        expressions.map(|t| scores.get(t.as_ref()).copied()).collect()
    }

    /// Records outcomes. An exact reward is never replaced; of two bounds the lower is kept,
    /// since it proves more.
    fn record(&self, outcomes: impl Iterator<Item = (Vec<u8>, Outcome)>) {
        let mut scores = self.lock();
        for (tokens, outcome) in outcomes {
            let slot = scores.entry(tokens).or_insert(outcome);
            match (*slot, outcome) {
                (Outcome::Exact(_), _) => {}
                (Outcome::Below(_), Outcome::Exact(_)) => *slot = outcome,
                (Outcome::Below(known), Outcome::Below(b)) => {
                    if b < known {
                        *slot = outcome;
                    }
                }
            }
        }
    }
}

impl Default for RewardCache {
    fn default() -> Self {
        Self::new()
    }
}

/// The `k`-th largest of the exactly known rewards, counting each sample: the lowest reward the
/// top `k` samples can have, and so a lower bound on the batch's quantile while rewards are
/// still coming in. Capped by the hall of fame's entry bar, below which a reward matters to
/// nobody either.
struct Threshold {
    k: usize,
    /// Exact rewards with their multiplicities in the batch.
    known: Vec<(f64, usize)>,
    hall_bar: f64,
}

impl Threshold {
    fn add(&mut self, reward: f64, count: usize) -> f64 {
        self.known.push((reward, count));
        self.known.sort_by(|a, b| b.0.total_cmp(&a.0));
        let mut seen = 0;
        for &(r, c) in &self.known {
            seen += c;
            if seen >= self.k {
                return r.min(self.hall_bar);
            }
        }
        f64::NEG_INFINITY
    }
}

fn load(bits: &AtomicU64) -> f64 {
    f64::from_bits(bits.load(Ordering::Relaxed))
}

/// A distinct expression of a batch still to score: its tokens, its multiplicity in the batch and
/// the front's bar at its complexity.
type Todo<'a> = (&'a [u8], usize, f64);

/// A batch being scored: the distinct expressions still to score (tokens, multiplicity in the
/// batch, the front's bar at their complexity), taken from a shared queue by this process's
/// threads and by a [`Remote`]'s processes, with the screening threshold they share.
pub struct Job<'a> {
    todo: &'a [Todo<'a>],
    threshold: Mutex<Threshold>,
    current: AtomicU64,
    claims: Claims,
    results: Vec<Mutex<Option<Outcome>>>,
}

impl Job<'_> {
    /// The batch's distinct expressions still to score, as a queue.
    pub fn claims(&self) -> &Claims {
        &self.claims
    }

    /// Item `i`: its tokens and its own cap on the threshold.
    pub fn item(&self, i: usize) -> (&[u8], f64) {
        (self.todo[i].0, self.todo[i].2)
    }

    /// The screening threshold for an item with cap `cap`, as it stands.
    pub fn threshold(&self, cap: f64) -> f64 {
        load(&self.current).min(cap)
    }

    /// The threshold before any cap: what a remote process screens a chunk against.
    pub fn shared_threshold(&self) -> f64 {
        load(&self.current)
    }

    /// Records item `i`'s outcome, raising the shared threshold with an exact reward.
    pub fn complete(&self, i: usize, outcome: Outcome) {
        if let Outcome::Exact(r) = outcome {
            // Stored under the lock: the k-th largest only rises as rewards are added, and
            // storing in lock order keeps the shared value rising too.
            let mut t = self.threshold.lock().unwrap_or_else(|e| e.into_inner());
            let raised = t.add(r, self.todo[i].1);
            self.current.store(raised.to_bits(), Ordering::Relaxed);
        }
        *self.results[i].lock().unwrap_or_else(|e| e.into_inner()) = Some(outcome);
    }
}

/// Scores a batch: every sample gets its exact reward, or a bound proving it is below the
/// batch's quantile, the hall of fame's bar and its own `cap` (the front's bar at its
/// complexity). Returns the outcomes (by sample) and how many expressions were scored.
///
/// Which samples end up screened depends on the order evaluations finish in, but the exact
/// rewards, the quantile, the selected samples and the hall of fame do not.
fn score_batch<S: Scorer>(
    scorer: &S,
    batch: &[&[u8]],
    k: usize,
    hall_bar: f64,
    cap: &(dyn Fn(&[u8]) -> f64 + Sync),
    cache: &RewardCache,
    remote: Option<&dyn Remote>,
) -> (Vec<Outcome>, usize) {
    // Distinct expressions with their multiplicities, most frequent first: frequent samples
    // are the likely good ones, and scoring them first raises the threshold early.
    let mut distinct: Vec<(&[u8], usize)> = Vec::new();
    let mut index: HashMap<&[u8], usize> = HashMap::new();
    for &t in batch {
        match index.get(t) {
            Some(&i) => distinct[i].1 += 1,
            None => {
                index.insert(t, distinct.len());
                distinct.push((t, 1));
            }
        }
    }
    distinct.sort_by_key(|d| std::cmp::Reverse(d.1));
    let position: HashMap<&[u8], usize> = distinct.iter().enumerate().map(|(i, d)| (d.0, i)).collect();
    // Read once: another restart may record into the cache while this batch is scored.
    let known = cache.get_all(distinct.iter().map(|d| d.0));
    let mut threshold = Threshold { k, known: Vec::new(), hall_bar };
    let mut start = f64::NEG_INFINITY;
    for (&(_, c), outcome) in distinct.iter().zip(&known) {
        if let Some(Outcome::Exact(r)) = outcome {
            start = threshold.add(*r, c);
        }
    }
    // A known bound under the starting threshold stays under it: the threshold only rises.
    let (todo, todo_at): (Vec<Todo>, Vec<usize>) = distinct
        .iter()
        .zip(&known)
        .enumerate()
        .map(|(i, (&(t, c), outcome))| ((t, c, cap(t)), i, outcome))
        .filter(|((_, _, cap), _, outcome)| match outcome {
            None => true,
            Some(Outcome::Exact(_)) => false,
            Some(Outcome::Below(b)) => *b >= start.min(*cap),
        })
        .map(|(item, i, _)| (item, i))
        .unzip();
    let job = Job {
        todo: &todo,
        threshold: Mutex::new(threshold),
        current: AtomicU64::new(start.to_bits()),
        claims: Claims::new(todo.len()),
        results: todo.iter().map(|_| Mutex::new(None)).collect(),
    };
    let workers = rayon::current_num_threads().min(todo.len());
    std::thread::scope(|threads| {
        // Other processes take chunks of the same queue, from a thread of their own.
        if let Some(remote) = remote {
            threads.spawn(|| remote.serve(&job));
        }
        rayon::scope(|scope| {
            for _ in 0..workers {
                scope.spawn(|_| {
                    let mut worker = scorer.worker();
                    while let Some(range) = job.claims.take(1) {
                        let i = range.start;
                        let (tokens, _, cap) = todo[i];
                        let outcome = scorer.score(&mut worker, tokens, &|| job.threshold(cap));
                        job.complete(i, outcome);
                    }
                    scorer.release(worker);
                });
            }
        });
    });
    let mut outcomes_by_distinct = known;
    for (&i, result) in todo_at.iter().zip(job.results) {
        outcomes_by_distinct[i] = result.into_inner().unwrap_or_else(|e| e.into_inner());
    }
    cache.record(todo_at.iter().filter_map(|&i| Some((distinct[i].0.to_vec(), outcomes_by_distinct[i]?))));
    let outcomes = batch
        .iter()
        .map(|t| outcomes_by_distinct[position[t]].expect("every distinct expression is known or scored"))
        .collect();
    (outcomes, todo.len())
}

/// Offers a sample to priority queue training's queue of capacity `k` (best first): a sample
/// already there is not added twice; in a full queue, a sample enters only if it beats the
/// lowest, which leaves.
fn push_queue(queue: &mut Vec<Scored>, k: usize, tokens: &[u8], reward: f64) {
    if queue.iter().any(|e| e.tokens == tokens) {
        return;
    }
    if queue.len() >= k && queue.last().is_none_or(|lowest| lowest.reward >= reward) {
        return;
    }
    let at = queue.iter().position(|e| e.reward < reward).unwrap_or(queue.len());
    queue.insert(at, Scored { tokens: tokens.to_vec(), reward });
    queue.truncate(k);
}

/// Scores `candidates` exactly (nothing screened), rescored by `rescorer` if given, and offers
/// them to the run's hall of fame, front and queue as if they had been sampled; no gradient
/// step, no iteration. Returns their rewards, in order.
pub fn offer_scored<S: Scorer>(
    config: &SearchConfig,
    library: &Library,
    scorer: &S,
    state: &mut RunState,
    candidates: &[Vec<u8>],
    remote: Option<&dyn Remote>,
    rescorer: Option<&Rescorer<S>>,
) -> Vec<f64> {
    let batch: Vec<&[u8]> = candidates.iter().map(Vec::as_slice).collect();
    let rewards = score_exactly(scorer, &batch, &RewardCache::new(), remote);
    let rewards = match rescorer {
        Some(rescorer) => {
            let samples: Vec<(&[u8], f64)> = batch.iter().copied().zip(rewards).collect();
            let rescored = rescorer.rescore(&samples);
            batch.iter().map(|t| rescored[t]).collect()
        }
        None => rewards,
    };
    for (tokens, &r) in batch.iter().zip(&rewards) {
        state.hall.offer(config.hall_of_fame, tokens, r);
        let (complexity, divisions) = (front::complexity(library, tokens), front::divisions(library, tokens));
        state.front.offer(tokens, r, complexity, divisions);
        if let Some(q) = &config.pqt {
            push_queue(&mut state.queue, q.k, tokens, r);
        }
    }
    rewards
}

/// The exact rewards of `batch`, in order: scored against a threshold no reward reaches before
/// all are known, so nothing is screened.
fn score_exactly<S: Scorer>(scorer: &S, batch: &[&[u8]], cache: &RewardCache, remote: Option<&dyn Remote>) -> Vec<f64> {
    let k = batch.len() + 1;
    let (outcomes, _) = score_batch(scorer, batch, k, f64::NEG_INFINITY, &|_| f64::NEG_INFINITY, cache, remote);
    outcomes
        .into_iter()
        .map(|o| match o {
            Outcome::Exact(r) => r,
            Outcome::Below(_) => unreachable!("a threshold of negative infinity screens nothing"),
        })
        .collect()
}

/// The kept samples' second scoring (config `rescore`): the scorer on the further episodes,
/// the round's cache of what it scored (shared by the restarts, like the training rewards'),
/// and how many episodes each scoring has, to weight the two means.
pub struct Rescorer<'a, S> {
    /// Scores on the `rescore.episodes` further training episodes.
    pub scorer: &'a S,
    /// What `scorer` has scored this round.
    pub cache: &'a RewardCache,
    /// Episodes of the first scoring (`train_episodes`).
    pub first: usize,
    /// Episodes of the second (`rescore.episodes`).
    pub further: usize,
}

impl<S: Scorer> Rescorer<'_, S> {
    /// The bound on a rescored reward, given the first scoring's bound: the same mean over all
    /// the episodes.
    fn ceiling(&self, first: Option<f64>) -> Option<f64> {
        let (n1, n2) = (self.first as f64, self.further as f64);
        Some((n1 * first? + n2 * self.scorer.ceiling()?) / (n1 + n2))
    }

    /// The rewards over all the episodes of the distinct samples among `kept` (their first
    /// rewards given), scored on this process's threads.
    fn rescore<'t>(&self, kept: &[(&'t [u8], f64)]) -> HashMap<&'t [u8], f64> {
        let mut distinct: Vec<(&[u8], f64)> = kept.to_vec();
        distinct.sort_unstable_by(|a, b| a.0.cmp(b.0));
        distinct.dedup_by(|a, b| a.0 == b.0);
        let tokens: Vec<&[u8]> = distinct.iter().map(|d| d.0).collect();
        let further = score_exactly(self.scorer, &tokens, self.cache, None);
        let (n1, n2) = (self.first as f64, self.further as f64);
        distinct
            .iter()
            .zip(further)
            .map(|(&(t, first), further)| (t, (n1 * first + n2 * further) / (n1 + n2)))
            .collect()
    }
}

/// Runs iterations until the budget is spent or the observer asks to stop: one run alone.
#[allow(clippy::too_many_arguments)]
pub fn run<S: Scorer>(
    config: &SearchConfig,
    library: &Library,
    prior: &Prior,
    reward: &S,
    reward_scale: Option<(f64, f64)>,
    state: &mut RunState,
    cache: &RewardCache,
    observer: &dyn Observer,
) {
    while !state.is_done(config) && !observer.should_stop() {
        iterate(config, library, prior, reward, reward_scale, state, cache, None, None);
        observer.iteration(state, library);
        if state.iteration % config.checkpoint_every == 0 {
            observer.checkpoint(state);
        }
    }
    observer.checkpoint(state);
}

/// One iteration: sample a batch, score it (with `remote`'s processes too, if given), rescore
/// the samples it keeps with `rescorer` (if given), take one gradient step, log it.
#[allow(clippy::too_many_arguments)]
pub fn iterate<S: Scorer>(
    config: &SearchConfig,
    library: &Library,
    prior: &Prior,
    reward: &S,
    reward_scale: Option<(f64, f64)>,
    state: &mut RunState,
    cache: &RewardCache,
    remote: Option<&dyn Remote>,
    rescorer: Option<&Rescorer<S>>,
) {
    let start = Instant::now();
    let spent = state.seconds();
    let m = config.batch_size;
    // The quantile is the k-th largest reward of the batch (numpy's "higher" interpolation).
    let k = m - ((1.0 - config.epsilon) * (m - 1) as f64).ceil() as usize;
    let batch = state.generator.sample(library, prior, m, config.entropy_gamma, &mut state.rng);
    let tokens: Vec<&[u8]> = batch.iter().map(|s| s.tokens.as_slice()).collect();
    let hall_bar = if state.hall.entries.len() == config.hall_of_fame {
        state.hall.entries.last().map_or(f64::NEG_INFINITY, |e| e.reward)
    } else {
        f64::NEG_INFINITY
    };
    // Simplifying every distinct sample is a few microseconds each: on the pool too.
    let mut distinct = tokens.clone();
    distinct.sort_unstable();
    distinct.dedup();
    let complexities: HashMap<&[u8], usize> =
        distinct.par_iter().map(|&t| (t, front::complexity(library, t))).collect::<Vec<_>>().into_iter().collect();
    let front_bar = |t: &[u8]| state.front.bar(complexities[t]);
    let (outcomes, evaluated) = score_batch(reward, &tokens, k, hall_bar, &front_bar, cache, remote);
    let mut exact: Vec<Option<f64>> =
        outcomes.iter().map(|o| if let Outcome::Exact(r) = o { Some(*r) } else { None }).collect();
    // Screened samples are below the quantile by construction, so the selection sees every
    // reward it needs. With rescoring it is made on the first scoring, since a rescored
    // reward that falls must not let in a screened sample whose reward is unknown: the
    // samples kept, and the first scoring's quantile.
    let rescored = rescorer.map(|rescorer| {
        let first: Vec<f64> = exact.iter().map(|r| r.unwrap_or(f64::NEG_INFINITY)).collect();
        let (quantile, kept) = risk_seeking_selection(&first, config.epsilon);
        let kept: Vec<usize> = kept.into_iter().map(|(i, _)| i).collect();
        // Whatever may enter the hall of fame or the front is rescored too, so that every
        // reward they hold is over the same episodes: a sample at or above their bars as the
        // batch began (they only rise as it is offered, and screening used the same bars).
        let mut rescore = vec![false; m];
        for &i in &kept {
            rescore[i] = true;
        }
        for (i, r) in first.iter().enumerate() {
            rescore[i] |= exact[i].is_some() && (*r >= hall_bar || *r >= front_bar(tokens[i]));
        }
        let samples: Vec<(&[u8], f64)> = (0..m).filter(|&i| rescore[i]).map(|i| (tokens[i], first[i])).collect();
        let rewards = rescorer.rescore(&samples);
        for i in (0..m).filter(|&i| rescore[i]) {
            exact[i] = Some(rewards[tokens[i]]);
        }
        (quantile, kept)
    });
    let mut front_changed = false;
    for (s, r) in batch.iter().zip(&exact) {
        if let Some(r) = r {
            state.hall.offer(config.hall_of_fame, &s.tokens, *r);
            let (complexity, divisions) = (complexities[s.tokens.as_slice()], front::divisions(library, &s.tokens));
            front_changed |= state.front.offer(&s.tokens, *r, complexity, divisions);
        }
    }

    // The policy gradient on scaled rewards.
    let scale = |r: f64| match reward_scale {
        Some((lo, hi)) => (r - lo) / (hi - lo),
        None => r,
    };
    let scaled: Vec<f64> = exact.iter().map(|r| r.map_or(f64::NEG_INFINITY, scale)).collect();
    let (threshold, kept) = match rescored {
        // The same samples, each weighted by its rescored reward less the lowest of theirs.
        Some((quantile, kept)) => {
            let lowest = kept.iter().map(|&i| scaled[i]).fold(f64::INFINITY, f64::min);
            (scale(quantile), kept.into_iter().map(|i| (i, scaled[i] - lowest)).collect())
        }
        None => risk_seeking_selection(&scaled, config.epsilon),
    };
    let n_kept = kept.len() as f64;
    let policy_gradient = config.pqt.as_ref().is_none_or(|q| q.use_pg);
    let mut terms: Vec<GradientTerm> = kept
        .iter()
        .map(|&(i, advantage)| GradientTerm {
            tokens: &batch[i].tokens,
            nll_weight: if policy_gradient { advantage / n_kept } else { 0.0 },
            entropy_weight: config.entropy_weight / n_kept,
        })
        .collect();
    if let Some(q) = &config.pqt {
        // The kept samples' best (the first at equal reward) enters the queue.
        let best_kept = kept.iter().map(|&(i, _)| i).fold(None, |b: Option<usize>, i| match (b, exact[i]) {
            (Some(j), Some(r)) if exact[j].is_some_and(|rj| rj >= r) => Some(j),
            (_, Some(_)) => Some(i),
            (b, None) => b,
        });
        if let Some(i) = best_kept {
            push_queue(&mut state.queue, q.k, &batch[i].tokens, exact[i].unwrap_or(f64::NEG_INFINITY));
        }
        for _ in 0..q.batch_size {
            let pick = state.rng.gen_range(0..state.queue.len());
            terms.push(GradientTerm {
                tokens: &state.queue[pick].tokens,
                nll_weight: q.weight / q.batch_size as f64,
                entropy_weight: 0.0,
            });
        }
    }
    let mut grad = vec![0.0; state.generator.params().len()];
    state.generator.accumulate_gradients(library, prior, &terms, config.entropy_gamma, &mut grad);
    let (params, adam) = (state.generator.params_mut(), &mut state.adam);
    adam.step(params, &grad);

    state.iteration += 1;
    if front_changed {
        state.front_changed = state.iteration;
    }
    let best = state.hall.best().map_or(f64::NEG_INFINITY, |b| b.reward);
    // The hall's rewards are over the rescoring's episodes too, and so is their bound.
    let ceiling = match rescorer {
        Some(rescorer) => rescorer.ceiling(reward.ceiling()),
        None => reward.ceiling(),
    };
    if config.early_stop.enabled
        && ceiling.is_some_and(|ceiling| best >= ceiling)
        && state.iteration - state.front_changed >= config.early_stop.patience
    {
        state.stopped_early = true;
    }
    let unique = distinct.len();
    // With rescoring, the quantile is the first scoring's (the one the samples were kept by)
    // and the mean mixes both scorings' rewards; `evaluated` counts the first scoring only.
    let quantile = match reward_scale {
        Some((lo, hi)) => lo + threshold * (hi - lo),
        None => threshold,
    };
    let known: Vec<f64> = exact.iter().flatten().copied().collect();
    state.log.push(IterationLog {
        iteration: state.iteration,
        expressions: state.iteration * m,
        best,
        quantile,
        mean: known.iter().sum::<f64>() / known.len().max(1) as f64,
        screened: exact.iter().filter(|r| r.is_none()).count(),
        entropy: batch.iter().map(|s| s.entropy).sum::<f64>() / batch.len() as f64,
        mean_length: batch.iter().map(|s| s.tokens.len()).sum::<usize>() as f64 / batch.len() as f64,
        unique,
        evaluated,
        seconds: spent + start.elapsed().as_secs_f64(),
    });
}

#[cfg(test)]
mod tests {
    use super::*;

    struct Quiet;
    impl Observer for Quiet {
        fn iteration(&self, _: &RunState, _: &Library) {}
        fn checkpoint(&self, _: &RunState) {}
        fn should_stop(&self) -> bool {
            false
        }
    }

    /// Rewards expressions by how many times they use `s2`, minus their length: the optimum is
    /// a short expression that is mostly `s2`.
    struct CountS2;
    impl Scorer for CountS2 {
        type Worker = ();
        fn worker(&self) {}
        fn score(&self, _: &mut (), tokens: &[u8], _: &dyn Fn() -> f64) -> Outcome {
            Outcome::Exact(tokens.iter().filter(|&&t| t == 5).count() as f64 - 0.1 * tokens.len() as f64)
        }
    }

    #[test]
    fn quantile_uses_the_higher_sample() {
        let ten: Vec<f64> = (1..=10).map(f64::from).collect();
        assert_eq!(quantile_higher(&ten, 0.9), 10.0); // index ceil(0.9 * 9) = 9
        assert_eq!(quantile_higher(&ten, 0.5), 6.0); // ceil(4.5) = 5
        assert_eq!(quantile_higher(&[5.0, 3.0, 1.0, 4.0, 2.0], 0.5), 3.0); // ceil(2.0) = 2
        assert_eq!(quantile_higher(&[2.0, 2.0, 2.0], 0.9), 2.0);
    }

    #[test]
    fn selection_keeps_the_top_samples_with_their_advantages() {
        let rewards = [0.1, 0.5, 0.9, 0.7, 0.3];
        // epsilon 0.4: the 0.6 quantile, index ceil(0.6 * 4) = 3 of [0.1 0.3 0.5 0.7 0.9].
        let (threshold, kept) = risk_seeking_selection(&rewards, 0.4);
        assert_eq!(threshold, 0.7);
        assert_eq!(kept.len(), 2);
        assert_eq!(kept[0].0, 2);
        assert!((kept[0].1 - 0.2).abs() < 1e-15);
        assert_eq!(kept[1], (3, 0.0));
        // Ties at the quantile are all kept.
        let (t, kept) = risk_seeking_selection(&[1.0, 3.0, 3.0, 3.0, 0.0], 0.1);
        assert_eq!((t, kept.len()), (3.0, 3));
    }

    #[test]
    fn loss_matches_a_hand_computation() {
        // Two kept samples: advantages 0.2 and 0.0, -log p 3.0 and 5.0, entropies 4.0 and 6.0.
        // pg = (0.2*3 + 0*5)/2 = 0.3; entropy term = 0.01 * (4 + 6)/2 = 0.05.
        let loss = risk_seeking_loss(&[(0.2, 3.0, 4.0), (0.0, 5.0, 6.0)], 0.01);
        assert!((loss - 0.25).abs() < 1e-15, "{loss}");
    }

    #[test]
    fn the_policy_gradient_learns_a_simple_reward() {
        let mut config = SearchConfig::default();
        config.budget = 100 * config.batch_size;
        let library = Library::new(&["add".into(), "mul".into(), "sin".into()], &[1.0], 3).unwrap();
        assert_eq!(library.token(5), super::super::library::LibraryToken::Input(1));
        let prior = Prior::new(&library, config.prior.clone());
        let mut state = RunState::new(&config, &library, 0);
        run(&config, &library, &prior, &CountS2, None, &mut state, &RewardCache::new(), &Quiet);
        let first = &state.log[0];
        let last = state.log.last().unwrap();
        eprintln!(
            "mean {} -> {}, quantile {} -> {}, entropy {} -> {}",
            first.mean, last.mean, first.quantile, last.quantile, first.entropy, last.entropy
        );
        assert!(last.mean > first.mean + 1.0, "mean reward {} -> {}", first.mean, last.mean);
        assert!(last.quantile > first.quantile, "quantile {} -> {}", first.quantile, last.quantile);
    }

    /// Rewards expressions by how many of their leaves are `s2`, and records every exact
    /// score: the best at each length is known (a tree of length L has at most (L+1)/2 leaves).
    struct CountLeaves {
        s2: u8,
        scored: Mutex<Vec<(Vec<u8>, f64)>>,
        /// Rewards above this are cut to it, and it is the scorer's ceiling if finite.
        cap: f64,
    }
    impl Scorer for CountLeaves {
        type Worker = ();
        fn worker(&self) {}
        fn score(&self, _: &mut (), tokens: &[u8], _: &dyn Fn() -> f64) -> Outcome {
            let r = (tokens.iter().filter(|&&t| t == self.s2).count() as f64).min(self.cap);
            self.scored.lock().unwrap().push((tokens.to_vec(), r));
            Outcome::Exact(r)
        }
        fn ceiling(&self) -> Option<f64> {
            self.cap.is_finite().then_some(self.cap)
        }
    }

    /// A library without `add`, `sub` and `mul`, so that complexity is the sampled length.
    fn leaf_library() -> (Library, u8) {
        let library = Library::new(&["div".into(), "sin".into(), "exp".into()], &[], 3).unwrap();
        let s2 = library.index_of(super::super::library::LibraryToken::Input(1)).unwrap();
        (library, s2)
    }

    #[test]
    fn the_front_holds_the_best_scored_expression_of_every_complexity() {
        let mut config = SearchConfig::default();
        config.budget = 30 * config.batch_size;
        config.early_stop.enabled = false;
        let (library, s2) = leaf_library();
        let prior = Prior::new(&library, config.prior.clone());
        let scorer = CountLeaves { s2, scored: Mutex::new(Vec::new()), cap: f64::INFINITY };
        let mut state = RunState::new(&config, &library, 0);
        run(&config, &library, &prior, &scorer, None, &mut state, &RewardCache::new(), &Quiet);
        let scored = scorer.scored.into_inner().unwrap();
        let mut best: HashMap<usize, f64> = HashMap::new();
        for (tokens, r) in &scored {
            let e = best.entry(tokens.len()).or_insert(f64::NEG_INFINITY);
            *e = e.max(*r);
        }
        assert_eq!(state.front.members.len(), best.len());
        for m in &state.front.members {
            assert_eq!(m.complexity, m.tokens.len());
            assert_eq!(m.reward, best[&m.complexity], "complexity {}", m.complexity);
            assert!(m.reward <= m.complexity.div_ceil(2) as f64);
        }
        // The optimum itself at the short even lengths: L/2 leaves, all s2, under one unary op
        // (sin(s2/s2), exp(s2/(s2/s2)), ...). The prior's constraints rule out the all-binary
        // trees an odd length needs for its (L+1)/2.
        for length in (4..=12).step_by(2) {
            assert_eq!(state.front.bar(length), (length / 2) as f64, "length {length}");
        }
    }

    #[test]
    fn a_run_at_the_ceiling_stops_once_its_front_settles() {
        let mut config = SearchConfig::default();
        config.budget = 200 * config.batch_size;
        config.early_stop.patience = 3;
        let (library, s2) = leaf_library();
        let prior = Prior::new(&library, config.prior.clone());
        // Rewards capped at 2, which any expression with two s2 leaves reaches: the front
        // fills up at once and then cannot change.
        let scorer = CountLeaves { s2, scored: Mutex::new(Vec::new()), cap: 2.0 };
        let mut state = RunState::new(&config, &library, 0);
        run(&config, &library, &prior, &scorer, None, &mut state, &RewardCache::new(), &Quiet);
        assert!(state.stopped_early);
        assert!(state.is_done(&config));
        assert_eq!(state.iteration, state.front_changed + 3);
        assert!(state.iteration < 200, "{} iterations", state.iteration);
        // Without early stopping the same run spends its budget.
        config.early_stop.enabled = false;
        let mut state = RunState::new(&config, &library, 0);
        let scorer = CountLeaves { s2, scored: Mutex::new(Vec::new()), cap: 2.0 };
        run(&config, &library, &prior, &scorer, None, &mut state, &RewardCache::new(), &Quiet);
        assert_eq!((state.iteration, state.stopped_early), (200, false));
    }

    /// Screens (a bound far below anything) whenever the threshold it is given is finite.
    struct ScreensWhenItCan;
    impl Scorer for ScreensWhenItCan {
        type Worker = ();
        fn worker(&self) {}
        fn score(&self, _: &mut (), tokens: &[u8], threshold: &dyn Fn() -> f64) -> Outcome {
            if threshold() > f64::NEG_INFINITY { Outcome::Below(-1e9) } else { Outcome::Exact(tokens.len() as f64) }
        }
    }

    #[test]
    fn offered_candidates_are_scored_exactly_and_enter_the_hall_and_the_front() {
        let config = SearchConfig::default();
        let (library, s2) = leaf_library();
        let mut state = RunState::new(&config, &library, 0);
        let sin = library.index_of(super::super::library::LibraryToken::Op(dsp_runtime::Op::Sin)).unwrap();
        let candidates = vec![vec![s2], vec![sin, s2], vec![sin, sin, s2], vec![s2]];
        let rewards = offer_scored(&config, &library, &ScreensWhenItCan, &mut state, &candidates, None, None);
        assert_eq!(rewards, [1.0, 2.0, 3.0, 1.0]);
        assert_eq!(state.hall.entries.iter().map(|e| e.reward).collect::<Vec<_>>(), [3.0, 2.0, 1.0]);
        assert_eq!(state.front.members.len(), 3);
        assert_eq!((state.iteration, state.log.len()), (0, 0));
    }

    #[test]
    fn offered_candidates_are_rescored_before_they_enter() {
        let config = SearchConfig::default();
        let (library, s2) = leaf_library();
        let div = library.index_of(super::super::library::LibraryToken::Op(dsp_runtime::Op::Div)).unwrap();
        // One, two and three s2 leaves: capped at 1 on the first episode, counted on the 3 further.
        let candidates = vec![vec![s2], vec![div, s2, s2], vec![div, s2, div, s2, s2]];
        let first = CountLeaves { s2, scored: Mutex::new(Vec::new()), cap: 1.0 };
        let further = CountLeaves { s2, scored: Mutex::new(Vec::new()), cap: f64::INFINITY };
        let cache = RewardCache::new();
        let rescorer = Rescorer { scorer: &further, cache: &cache, first: 1, further: 3 };
        let mut state = RunState::new(&config, &library, 0);
        let rewards = offer_scored(&config, &library, &first, &mut state, &candidates, None, Some(&rescorer));
        assert_eq!(rewards, [1.0, 1.75, 2.5]);
        assert_eq!(state.hall.entries.iter().map(|e| e.reward).collect::<Vec<_>>(), [2.5, 1.75, 1.0]);
        assert_eq!(state.front.members.iter().map(|m| m.reward).collect::<Vec<_>>(), [1.0, 1.75, 2.5]);
        // The bound on a rescored reward is over the same episodes: 1 capped at 1, 3 unbounded.
        assert_eq!(rescorer.ceiling(first.ceiling()), None);
        let capped = CountLeaves { s2, scored: Mutex::new(Vec::new()), cap: 2.0 };
        let bounded = Rescorer { scorer: &capped, cache: &cache, first: 1, further: 3 };
        assert_eq!(bounded.ceiling(first.ceiling()), Some(1.75));
    }

    #[test]
    fn the_queue_keeps_the_k_best_distinct_samples() {
        let mut q = Vec::new();
        push_queue(&mut q, 3, &[1], 1.0);
        push_queue(&mut q, 3, &[2], 3.0);
        push_queue(&mut q, 3, &[1], 9.0);
        assert_eq!(q.iter().map(|e| e.reward).collect::<Vec<_>>(), [3.0, 1.0], "no sample twice");
        push_queue(&mut q, 3, &[3], 2.0);
        push_queue(&mut q, 3, &[4], 1.0);
        assert_eq!(q.len(), 3);
        assert_eq!(q.last().unwrap().tokens, [1], "a tie with the lowest does not enter");
        push_queue(&mut q, 3, &[5], 2.5);
        assert_eq!(q.iter().map(|e| e.tokens[0]).collect::<Vec<_>>(), [2, 5, 3]);
    }

    #[test]
    fn priority_queue_training_learns_a_simple_reward() {
        let mut config = SearchConfig::default();
        config.budget = 100 * config.batch_size;
        config.pqt = Some(crate::config::PriorityQueueTraining::default());
        let library = Library::new(&["add".into(), "mul".into(), "sin".into()], &[1.0], 3).unwrap();
        let prior = Prior::new(&library, config.prior.clone());
        let mut state = RunState::new(&config, &library, 0);
        run(&config, &library, &prior, &CountS2, None, &mut state, &RewardCache::new(), &Quiet);
        let (first, last) = (&state.log[0], state.log.last().unwrap());
        assert_eq!(state.queue.len(), 10);
        assert!(state.queue.windows(2).all(|w| w[0].reward >= w[1].reward));
        assert!(last.mean > first.mean + 1.0, "mean reward {} -> {}", first.mean, last.mean);
    }

    /// Counts `s2` leaves less a tenth of the length, and screens honestly: the leaf count
    /// bounds the reward, and a count under the threshold ends the scoring there.
    struct ScreensOnLeaves {
        s2: u8,
        scored: std::sync::atomic::AtomicUsize,
    }
    impl Scorer for ScreensOnLeaves {
        type Worker = ();
        fn worker(&self) {}
        fn score(&self, _: &mut (), tokens: &[u8], threshold: &dyn Fn() -> f64) -> Outcome {
            self.scored.fetch_add(1, Ordering::Relaxed);
            let leaves = tokens.iter().filter(|&&t| t == self.s2).count() as f64;
            if leaves < threshold() {
                Outcome::Below(leaves)
            } else {
                Outcome::Exact(leaves - 0.1 * tokens.len() as f64)
            }
        }
    }

    /// First rewards that cannot tell the kept samples apart, in miniature: the first scoring
    /// caps rewards at 1, which any expression with an `s2` leaf reaches, so the kept samples
    /// all tie at the quantile and every advantage is 0; the further episodes count the leaves.
    #[test]
    fn rescoring_the_kept_samples_tells_apart_what_the_first_scoring_ties() {
        let mut config = SearchConfig::default();
        config.budget = 60 * config.batch_size;
        config.early_stop.enabled = false;
        let (library, s2) = leaf_library();
        let prior = Prior::new(&library, config.prior.clone());
        let first = CountLeaves { s2, scored: Mutex::new(Vec::new()), cap: 1.0 };
        let further = CountLeaves { s2, scored: Mutex::new(Vec::new()), cap: f64::INFINITY };
        let rescore_cache = RewardCache::new();
        let rescorer = Rescorer { scorer: &further, cache: &rescore_cache, first: 10, further: 30 };
        let train = |rescorer: Option<&Rescorer<CountLeaves>>| {
            let mut state = RunState::new(&config, &library, 0);
            let cache = RewardCache::new();
            while !state.is_done(&config) {
                iterate(&config, &library, &prior, &first, None, &mut state, &cache, None, rescorer);
            }
            state
        };
        let (tied, rescored) = (train(None), train(Some(&rescorer)));
        // A kept sample's reward is the mean over all 40 episodes: 10 capped, 30 counted.
        for e in &rescored.hall.entries {
            let leaves = e.tokens.iter().filter(|&&t| t == s2).count() as f64;
            assert_eq!(e.reward, (10.0 * leaves.min(1.0) + 30.0 * leaves) / 40.0, "{:?}", e.tokens);
        }
        assert!(tied.hall.entries.iter().all(|e| e.reward <= 1.0));
        // Each distinct kept sample was rescored once in all: the cache answered the rest.
        let rescored_tokens = further.scored.into_inner().unwrap();
        let mut distinct: Vec<&Vec<u8>> = rescored_tokens.iter().map(|(t, _)| t).collect();
        distinct.sort();
        distinct.dedup();
        assert_eq!(distinct.len(), rescored_tokens.len());
        // Only the rescored search learns to use more s2 leaves.
        let leaves = |state: &RunState| {
            let mut rng = ChaCha12Rng::seed_from_u64(7);
            let batch = state.generator.sample(&library, &prior, 2000, config.entropy_gamma, &mut rng);
            batch.iter().map(|b| b.tokens.iter().filter(|&&t| t == s2).count()).sum::<usize>() as f64 / 2000.0
        };
        let (tied, rescored) = (leaves(&tied), leaves(&rescored));
        eprintln!("s2 leaves per sample: {tied} tied, {rescored} rescored");
        assert!(rescored > tied + 0.5, "s2 leaves per sample: {tied} tied, {rescored} rescored");
    }

    #[test]
    fn restarts_sharing_a_cache_end_as_they_do_alone_with_fewer_evaluations() {
        let mut config = SearchConfig::default();
        config.budget = 40 * config.batch_size;
        config.early_stop.enabled = false;
        let (library, s2) = leaf_library();
        let prior = Prior::new(&library, config.prior.clone());
        let alone = ScreensOnLeaves { s2, scored: Default::default() };
        let ends_alone: Vec<RunState> = (0..2)
            .map(|restart| {
                let mut state = RunState::new(&config, &library, restart);
                run(&config, &library, &prior, &alone, None, &mut state, &RewardCache::new(), &Quiet);
                state
            })
            .collect();
        // The same two restarts in lockstep on one cache, each reading what the other recorded.
        let shared = ScreensOnLeaves { s2, scored: Default::default() };
        let cache = RewardCache::new();
        let mut ends_shared: Vec<RunState> = (0..2).map(|r| RunState::new(&config, &library, r)).collect();
        while ends_shared.iter().any(|s| !s.is_done(&config)) {
            for state in &mut ends_shared {
                iterate(&config, &library, &prior, &shared, None, state, &cache, None, None);
            }
        }
        for (a, b) in ends_alone.iter().zip(&ends_shared) {
            assert_eq!(a.hall, b.hall, "restart {}", a.restart);
            assert_eq!(a.front, b.front, "restart {}", a.restart);
            assert_eq!(a.generator.params(), b.generator.params(), "restart {}", a.restart);
            let quantiles = |s: &RunState| s.log.iter().map(|l| l.quantile).collect::<Vec<_>>();
            assert_eq!(quantiles(a), quantiles(b), "restart {}", a.restart);
        }
        let (alone, shared) = (alone.scored.into_inner(), shared.scored.into_inner());
        assert!(shared < alone, "{shared} evaluations shared against {alone} alone");
    }
}
