//! A whole search: every round of the anchoring algorithm ([`super::anchoring`]; one round for a
//! single-action environment), then constant optimization and the held-out evaluation of the
//! final policy. This is the one round loop: the command line, the tests and the bench all
//! drive it, each through a [`Host`] of its own.
//!
//! The loop resumes anywhere: after any finished round from the round records alone, within a
//! round from the states its host saved, and after the last round with only the final steps
//! left. The host decides where states and records are kept and how progress is shown; the
//! loop decides what runs.

use std::time::Instant;

use dsp_codegen::PolicyFile;

use super::anchoring::{Plan, RoundRecord, RoundValidation};
use super::run::{Observer, RunState, Scored};
use super::validation::FrontFile;
use super::{Finished, RoundResult, Search, SearchError, evaluation_of};
use crate::config::SearchConfig;
use crate::env::{EnvSpec, Registration};
use crate::remote::Remote;

/// What surrounds a search: it keeps the state, shows the progress and asks to stop. As an
/// [`Observer`] it watches the runs of the round in progress and the steps after the last.
pub trait Host: Observer {
    /// Round `k` (from 0) of `rounds` is about to run `search`, starting from `states`.
    fn round_started(&mut self, _k: usize, _rounds: usize, _search: &Search, _states: &[RunState]) {}

    /// The states round `k` stopped at last time, to continue from; `None` to start afresh.
    fn saved_states(&mut self, k: usize, search: &Search) -> Result<Option<Vec<RunState>>, SearchError>;

    /// Round `k`'s runs ended, done or stopped, at `states`: keep them.
    fn runs_ended(&mut self, k: usize, search: &Search, states: &[RunState]) -> Result<(), SearchError>;

    /// Round `k` is done and recorded; `records` holds every finished round, its own last.
    fn round_recorded(&mut self, records: &[RoundRecord], result: &RoundResult) -> Result<(), SearchError>;

    /// Round `k`'s front and finalists are known: after the round, and again, with the final
    /// policy's rows, after the last round's final steps.
    fn front(&mut self, _k: usize, _front: &FrontFile) -> Result<(), SearchError> {
        Ok(())
    }

    /// The constant optimization and held-out evaluation of the final policy start.
    fn finishing(&mut self) {}
}

/// How a search ended.
pub enum Outcome {
    /// Every dimension symbolic, constants optimized, held-out evaluated: the policy, with
    /// every round and the wall time in its provenance.
    Finished(Box<Finished>),
    /// The plan leaves a dimension on the anchor, so the result is the last round's hybrid,
    /// in the last record.
    Hybrid,
    /// The host asked to stop.
    Stopped(Box<Stopped>),
}

/// Where a stopped search stood.
pub struct Stopped {
    /// The round (from 0; the number of rounds if it stopped in the final steps).
    pub round: usize,
    /// The dimension that round searches (from 0).
    pub dim: usize,
    /// The round's best expression so far, as scored and as infix text (as dsp-codegen prints
    /// it); `None` if the round had not scored one yet.
    pub best: Option<(Scored, String)>,
    /// The policy it completes, if every other dimension is an expression.
    pub policy: Option<PolicyFile>,
}

/// A configured search over every round of a plan.
pub struct Rounds {
    /// The environment searched in.
    pub registration: Registration,
    /// Its interface.
    pub spec: EnvSpec,
    /// The configuration every round's search uses.
    pub config: SearchConfig,
    /// Which dimension each round searches, and what the others start as.
    pub plan: Plan,
    /// Other processes that score with this one (MPI ranks); `None` alone.
    pub remote: Option<std::sync::Arc<dyn Remote>>,
}

impl Rounds {
    /// The search of round `k`, after the rounds `done` (at least the `k` before it).
    pub fn round(&self, k: usize, done: &[RoundRecord]) -> Result<Search, SearchError> {
        let dim = *self.plan.rounds.get(k).ok_or(SearchError::NoSuchRound(k + 1))?;
        let frame = self.plan.after(&done[..k.min(done.len())])?;
        Ok(Search::round(self.registration, self.config.clone(), frame, dim)?.with_remote(self.remote.clone()))
    }

    /// Runs (or continues) the search whose finished rounds are `records`.
    pub fn run(&self, mut records: Vec<RoundRecord>, host: &mut dyn Host) -> Result<Outcome, SearchError> {
        let n = self.plan.rounds.len();
        self.plan.after(&records)?;
        // Every round is recorded, the last one too; a search resumed after its last round
        // has only the final steps left.
        let first = records.len().min(n - 1);
        for k in first..n {
            let search = self.round(k, &records)?;
            // A stop asked for between rounds (during the last one's held-out evaluation).
            if host.should_stop() {
                return Ok(stopped(k, &search, None));
            }
            let mut states = match host.saved_states(k, &search)? {
                Some(states) if states.len() == self.config.restarts => states,
                Some(states) => {
                    return Err(SearchError::SavedStates {
                        round: k + 1,
                        saved: states.len(),
                        restarts: self.config.restarts,
                    });
                }
                None => search.initial_states(),
            };
            // Other processes learn the round first: the warm start scores its best fits in
            // closed loop with them.
            if let Some(remote) = &self.remote {
                remote.start_round(k, &records[..k.min(records.len())]).map_err(SearchError::Host)?;
            }
            search.warm_start(&mut states, &*host)?;
            // A resumed round's wall time includes what it spent before the interruption:
            // restarts run in lockstep, so each one's logged time is the round's.
            let spent_before = states.iter().map(RunState::seconds).fold(0.0, f64::max);
            let started = Instant::now();
            let iterations_before: usize = states.iter().map(|s| s.iteration).sum();
            host.round_started(k, n, &search, &states);
            search.run(&mut states, &*host);
            host.runs_ended(k, &search, &states)?;
            let best = search.best(&states).map(|(_, best)| best);
            if host.should_stop() {
                return Ok(stopped(k, &search, best));
            }
            let best = best.ok_or(SearchError::NothingEvaluated)?;
            // Only the last round runs again once recorded (`first` above), and only when a
            // resume raised the budget: then its record is made anew from where it got to.
            let advanced = states.iter().map(|s| s.iteration).sum::<usize>() > iterations_before;
            let mut validated = None;
            if k == records.len() || advanced {
                records.truncate(k);
                // The round's hybrid on held-out seeds: expressions so far, the anchor for the rest.
                // With `each_round`, every round fits its expression's constants, but for the
                // last of a plan that ends symbolic: the final steps fit it with all the others.
                let co = &self.config.constant_optimization;
                let fit = co.enabled && co.each_round && (k + 1 < n || !self.plan.ends_symbolic());
                let Some(result) = search.round_result(&states, fit, &*host)? else {
                    return Ok(stopped(k, &search, Some(best)));
                };
                records.push(RoundRecord {
                    round: k + 1,
                    dim: search.dim + 1,
                    expr: dsp_codegen::infix::print(&result.expr),
                    prefix: result.expr.prefix_strings(),
                    train_reward: result.found.reward,
                    restart: result.restart,
                    policy: result.hybrid.describe(),
                    heldout: evaluation_of(&result.heldout, &self.config),
                    validation: Some(RoundValidation::of(&result.validated)),
                    wall_seconds: tenths(spent_before + started.elapsed().as_secs_f64()),
                    constant_fit: result.constant_fit.clone(),
                });
                host.round_recorded(&records, &result)?;
                host.front(k, &search.front_file(k + 1, &result.validated, None))?;
                validated = Some(result.validated);
            }
            if k + 1 < n {
                continue;
            }
            if !self.plan.ends_symbolic() {
                return Ok(Outcome::Hybrid);
            }
            let started = Instant::now();
            host.finishing();
            let Some(mut finished) = search.finish_observed(&states, validated, &*host)? else {
                return Ok(stopped(n, &search, Some(best)));
            };
            host.front(n - 1, &search.front_file(n, &finished.validated, Some(&finished)))?;
            if let Some(p) = finished.policy.provenance.as_mut() {
                // Every round's search and held-out evaluation, then these final steps.
                let wall = records.iter().map(|r| r.wall_seconds).sum::<f64>() + started.elapsed().as_secs_f64();
                p.extra.insert("wall_seconds".into(), serde_json::json!(tenths(wall)));
                // The search's configuration, not the last round's (whose budget may be its own).
                p.config = serde_json::to_value(&self.config).ok();
                if self.spec.action_size() > 1 {
                    // Records are numbers and strings: they always serialize.
                    if let Ok(rounds) = serde_json::to_value(&records) {
                        p.extra.insert("anchoring_rounds".into(), rounds);
                    }
                }
            }
            return Ok(Outcome::Finished(Box::new(finished)));
        }
        unreachable!("a plan has at least one round, and its last round returns")
    }
}

fn stopped(round: usize, search: &Search, best: Option<&Scored>) -> Outcome {
    Outcome::Stopped(Box::new(Stopped {
        round,
        dim: search.dim,
        best: best.map(|b| (b.clone(), dsp_codegen::infix::print(&search.library.expr(&b.tokens)))),
        policy: best.and_then(|b| search.policy(&b.tokens)),
    }))
}

/// Seconds to a tenth, as the records keep them.
fn tenths(seconds: f64) -> f64 {
    (seconds * 10.0).round() / 10.0
}
