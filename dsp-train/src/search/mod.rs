//! The Deep Symbolic Policy search for one action dimension: restarts of a run ([`run`]), the
//! best expression kept, its constants optimized, the result evaluated on held-out seeds. A
//! multi-action policy runs one such search per dimension ([`anchoring`]).
//!
//! Parallelism lives in the current rayon pool (the binary builds one with `threads` workers);
//! every result is independent of the number of threads.

pub mod anchoring;
pub mod constants;
pub mod front;
pub mod generator;
pub mod library;
pub mod prior;
pub mod refit;
pub mod reward;
pub mod rounds;
pub mod run;
pub mod simplify;
pub mod validation;
pub mod warm_start;

use rayon::prelude::*;

use dsp_codegen::{Evaluation, PolicyFile, Provenance};

use crate::config::{SearchConfig, Selection};
use crate::env::{self, EnvSpec, Registration};
use crate::evaluate::{EvalError, evaluate_hybrid, evaluate_hybrids};
use crate::hybrid::{Hybrid, Source};
use crate::rollout::ReturnStats;
use library::Library;
use prior::Prior;
use reward::RewardFunction;
use run::{Observer, RewardCache, RunState, Scored, Stage};
use validation::Validated;

pub use anchoring::RoundFit;

/// Why a search cannot start or go on.
#[derive(Debug, thiserror::Error)]
pub enum SearchError {
    /// The environment cannot be made (unknown, or its feature is not built).
    #[error(transparent)]
    Env(#[from] env::EnvError),
    /// The configuration is invalid.
    #[error("config: {0}")]
    Config(#[from] crate::config::ConfigError),
    /// The configured ops and constants are not a library over the environment's inputs.
    #[error("config: library: {0}")]
    Library(#[from] library::LibraryError),
    /// A held-out evaluation or constant optimization failed.
    #[error(transparent)]
    Eval(#[from] EvalError),
    /// The recorded rounds do not fit the plan (a resumed multi-action search).
    #[error(transparent)]
    Records(#[from] anchoring::RecordError),
    /// [`Search::new`] or [`Search::single`] on an environment with more than one action
    /// dimension, which needs the anchoring rounds.
    #[error(
        "{env} has {actions} action dimensions: they are found one at a time, against an anchor (see docs/anchoring.md)"
    )]
    MultiAction {
        /// The environment's id.
        env: String,
        /// Its action dimensions.
        actions: usize,
    },
    /// The dimension to search is out of range, or the frame has another number of dimensions
    /// than the environment.
    #[error("dimension {dim} of a {actions}-action policy for {env}")]
    NoSuchDimension {
        /// The dimension asked for, from 1.
        dim: usize,
        /// The frame's action dimensions.
        actions: usize,
        /// The environment's id.
        env: String,
    },
    /// A round number past the plan's last; it holds the number, from 1.
    #[error("the plan has no round {0}")]
    NoSuchRound(usize),
    /// Saved run states of a round to resume are for another number of restarts.
    #[error("round {round}: the saved states have {saved} restarts, the config {restarts}")]
    SavedStates {
        /// The round, from 1.
        round: usize,
        /// How many run states were saved.
        saved: usize,
        /// [`SearchConfig::restarts`].
        restarts: usize,
    },
    /// No run has scored an expression, so there is no best one.
    #[error("no expression was evaluated")]
    NothingEvaluated,
    /// The final steps were asked for while some dimension still comes from the anchor (or is
    /// zero): the result would not be a symbolic policy.
    #[error("the policy is not fully symbolic yet: some dimensions still come from the anchor")]
    NotSymbolic,
    /// What the [`rounds::Host`] around the search failed at, in its words.
    #[error("{0}")]
    Host(String),
}

/// A configured search for one action dimension of a policy in one environment.
pub struct Search {
    /// The configuration, validated.
    pub config: SearchConfig,
    /// The environment searched in.
    pub registration: Registration,
    /// Its interface.
    pub spec: EnvSpec,
    /// The tokens sampled: the configured ops and constants, and the environment's inputs.
    pub library: Library,
    /// The policy the candidates slot into: the other dimensions' sources.
    pub frame: Hybrid,
    /// The dimension searched.
    pub dim: usize,
    prior: Prior,
    reward: RewardFunction,
    /// The kept samples' second scoring, with `rescore`.
    rescore: Option<RewardFunction>,
    remote: Option<std::sync::Arc<dyn crate::remote::Remote>>,
}

impl Search {
    /// A search for a single-action environment.
    pub fn new(env_id: &str, config: SearchConfig) -> Result<Search, SearchError> {
        let registration = env::lookup(env_id)?;
        Search::single(registration, config)
    }

    /// A search for a single-action environment given by its registration (built-in or
    /// [`Registration::custom`]).
    pub fn single(registration: Registration, config: SearchConfig) -> Result<Search, SearchError> {
        let spec = make(&registration)?.spec().clone();
        if spec.action_size() != 1 {
            return Err(SearchError::MultiAction { env: spec.id.to_string(), actions: spec.action_size() });
        }
        let frame = Hybrid {
            observation_size: spec.observation_size,
            bounds: spec.action_bounds.clone(),
            sources: vec![Source::Zero],
            anchor: None,
        };
        Search::round(registration, config, frame, 0)
    }

    /// A search for dimension `dim` of `frame`, whose other dimensions stay as they are: one
    /// round of the anchoring algorithm ([`anchoring`]). Its `config.budget` is the dimension's
    /// own where `anchoring.budgets` has one.
    pub fn round(
        registration: Registration,
        mut config: SearchConfig,
        frame: Hybrid,
        dim: usize,
    ) -> Result<Search, SearchError> {
        config.validate()?;
        if let Some(&budget) = config.anchoring.budgets.get(&(dim + 1)) {
            config.budget = budget;
        }
        if config.stall.as_ref().is_some_and(|s| !s.applies_to(dim + 1)) {
            config.stall = None;
        }
        let spec = make(&registration)?.spec().clone();
        if frame.sources.len() != spec.action_size() || dim >= spec.action_size() {
            return Err(SearchError::NoSuchDimension {
                dim: dim + 1,
                actions: frame.sources.len(),
                env: spec.id.to_string(),
            });
        }
        let library = Library::new(&config.library.ops, &config.library.constants, spec.observation_size)?;
        let prior = Prior::new(&library, config.prior.clone());
        let reward_on =
            |seeds| RewardFunction::new(registration, library.clone(), &frame, dim, seeds, config.stall.clone());
        let reward = reward_on(config.train_seeds());
        let rescore = config.rescore.is_some().then(|| reward_on(config.rescore_seeds()));
        Ok(Search { config, registration, spec, library, frame, dim, prior, reward, rescore, remote: None })
    }

    /// The kept samples' second scoring, with `rescore`, recording into `cache`.
    fn rescorer<'a>(&'a self, cache: &'a RewardCache) -> Option<run::Rescorer<'a, RewardFunction>> {
        let further = self.config.rescore.as_ref()?.episodes;
        let scorer = self.rescore.as_ref()?;
        Some(run::Rescorer { scorer, cache, first: self.config.train_episodes, further })
    }

    /// The search with batches scored by `remote`'s processes too.
    pub fn with_remote(mut self, remote: Option<std::sync::Arc<dyn crate::remote::Remote>>) -> Search {
        self.remote = remote;
        self
    }

    fn remote(&self) -> Option<&dyn crate::remote::Remote> {
        self.remote.as_deref()
    }

    /// Returns of `policy` on the held-out episodes (`evaluation`).
    fn heldout(&self, policy: &PolicyFile) -> Result<ReturnStats, SearchError> {
        let e = &self.config.evaluation;
        Ok(evaluate_hybrid(&Hybrid::of_policy(policy), &self.registration, e.first_seed, e.episodes, self.remote())?)
    }

    /// The mean return of a fully symbolic policy on the validation episodes.
    fn validation_mean(&self, policy: &PolicyFile) -> Result<f64, SearchError> {
        self.hybrid_validation_mean(&Hybrid::of_policy(policy))
    }

    /// The mean return of `hybrid` on the validation episodes.
    fn hybrid_validation_mean(&self, hybrid: &Hybrid) -> Result<f64, SearchError> {
        let v = &self.config.validation;
        Ok(evaluate_hybrid(hybrid, &self.registration, v.first_seed, v.episodes, self.remote())?.mean)
    }

    /// The reward function candidates are scored by.
    pub fn scorer(&self) -> &RewardFunction {
        &self.reward
    }

    /// The frame with `tokens` as the searched dimension.
    pub fn hybrid(&self, tokens: &[u8]) -> Hybrid {
        self.hybrid_with(self.library.expr(tokens))
    }

    /// The frame with `expr` as the searched dimension.
    fn hybrid_with(&self, expr: dsp_codegen::Expr) -> Hybrid {
        let mut h = self.frame.clone();
        h.sources[self.dim] = Source::Expr(expr);
        h
    }

    /// Fresh states for every restart.
    pub fn initial_states(&self) -> Vec<RunState> {
        (0..self.config.restarts).map(|r| RunState::new(&self.config, &self.library, r)).collect()
    }

    /// The warm start ([`crate::config::WarmStart`]) of every restart that has neither had one
    /// nor done an iteration; nothing without a warm start configured or when the searched
    /// dimension is not the anchor's. Stopped by `observer` midway, it leaves the states as they
    /// were (a resume does it again, with the same result).
    pub fn warm_start(&self, states: &mut [RunState], observer: &dyn Observer) -> Result<(), SearchError> {
        let w = &self.config.warm_start;
        if !w.enabled || self.frame.sources[self.dim] != Source::Anchor {
            return Ok(());
        }
        let cold: Vec<usize> =
            (0..states.len()).filter(|&i| states[i].iteration == 0 && states[i].warm_start.is_none()).collect();
        if cold.is_empty() {
            return Ok(());
        }
        let started = std::time::Instant::now();
        let mut fit_config = self.config.clone();
        fit_config.budget = w.budget;
        fit_config.early_stop.enabled = false;
        observer.stage(Stage::WarmStart {
            episodes: w.episodes,
            expressions: fit_config.iterations() * fit_config.batch_size,
        });
        let seeds: Vec<u64> = (0..w.episodes as u64).map(|i| w.first_seed + i).collect();
        let demonstrations = warm_start::Demonstrations::record(&self.frame, self.dim, &self.registration, &seeds);
        let samples = demonstrations.len();
        let imitation = warm_start::Imitation::new(self.library.clone(), self.frame.bounds[self.dim], demonstrations);
        // The regression of each restart, in lockstep as the closed-loop runs go.
        let mut warmed: Vec<RunState> = cold.iter().map(|&i| states[i].clone()).collect();
        let cache = RewardCache::new();
        while warmed.iter().any(|s| !s.is_done(&fit_config)) {
            if observer.should_stop() {
                return Ok(());
            }
            warmed.par_iter_mut().filter(|s| !s.is_done(&fit_config)).for_each(|state| {
                run::iterate(&fit_config, &self.library, &self.prior, &imitation, None, state, &cache, None, None);
            });
        }
        let rescore_cache = RewardCache::new();
        for (mut state, &i) in warmed.into_iter().zip(&cold) {
            let Some(best) = state.best().cloned() else { return Err(SearchError::NothingEvaluated) };
            let fits: Vec<Vec<u8>> = state.hall.entries.iter().take(w.seeded).map(|e| e.tokens.clone()).collect();
            let expressions = state.iteration * fit_config.batch_size;
            state.keep_only_generator(&self.config, &self.library);
            let rescorer = self.rescorer(&rescore_cache);
            let (config, library, remote) = (&self.config, &self.library, self.remote());
            let rewards =
                run::offer_scored(config, library, &self.reward, &mut state, &fits, remote, rescorer.as_ref());
            state.warm_start = Some(warm_start::WarmStartRecord {
                samples,
                expressions,
                best_nrmse: imitation.fit(&best.tokens, &mut Vec::new()).1,
                best: best.tokens,
                seeded: rewards.len(),
                best_seeded_reward: rewards.iter().copied().fold(f64::NEG_INFINITY, f64::max),
                seconds: 0.0,
            });
            states[i] = state;
        }
        let seconds = started.elapsed().as_secs_f64();
        for &i in &cold {
            if let Some(record) = states[i].warm_start.as_mut() {
                record.seconds = seconds;
            }
        }
        Ok(())
    }

    /// Runs (or continues) every restart. The restarts advance in lockstep, one iteration each
    /// per round and the rounds' iterations in parallel, so that all restarts share the cores
    /// to the end instead of the last one running alone.
    pub fn run(&self, states: &mut [RunState], observer: &dyn Observer) {
        let scale = self.config.scale_rewards.then_some(self.spec.reward_scale);
        let c = &self.config;
        // One cache for the round's restarts: what one has scored, the others read.
        let cache = RewardCache::new();
        let rescore_cache = RewardCache::new();
        let rescorer = self.rescorer(&rescore_cache);
        while !observer.should_stop() {
            let active: Vec<&mut RunState> = states.iter_mut().filter(|s| !s.is_done(c)).collect();
            if active.is_empty() {
                break;
            }
            active.into_par_iter().for_each(|state| {
                let (remote, rescorer) = (self.remote(), rescorer.as_ref());
                run::iterate(c, &self.library, &self.prior, &self.reward, scale, state, &cache, remote, rescorer);
                observer.iteration(state, &self.library);
                if state.iteration % c.checkpoint_every == 0 {
                    observer.checkpoint(state);
                }
            });
        }
        for state in states.iter() {
            observer.checkpoint(state);
        }
    }

    /// The best expression over all restarts (by training reward, then length, then restart).
    pub fn best<'s>(&self, states: &'s [RunState]) -> Option<(usize, &'s Scored)> {
        let mut best: Option<(usize, &Scored)> = None;
        for (r, s) in states.iter().enumerate() {
            if let Some(candidate) = s.best() {
                let wins = match best {
                    None => true,
                    Some((_, b)) => {
                        candidate.reward > b.reward
                            || (candidate.reward == b.reward && candidate.tokens.len() < b.tokens.len())
                    }
                };
                if wins {
                    best = Some((r, candidate));
                }
            }
        }
        best
    }

    /// The policy file for a token sequence (all other dimensions being expressions), without
    /// provenance; `None` while some dimension is still an anchor or zero.
    pub fn policy(&self, tokens: &[u8]) -> Option<PolicyFile> {
        let actions = self.hybrid(tokens).expressions()?;
        let mut policy = PolicyFile::new(
            Some(self.spec.qualified_id()),
            self.spec.observation_size,
            self.spec.action_bounds.clone(),
            actions,
        )
        .unwrap_or_else(|e| panic!("a sampled expression does not fit its environment: {e}"));
        policy.library = self.library.names();
        constants::list_ops_used(&mut policy);
        Some(policy)
    }

    /// The round's finalists (the merged front's Pareto members and every hall of fame entry)
    /// scored on the validation episodes, and the one the configured rule chooses
    /// ([`validation`]).
    pub fn validate(&self, states: &[RunState], observer: &dyn Observer) -> Result<Validated, SearchError> {
        let complexity = |t: &[u8]| front::complexity(&self.library, t);
        let finalists = validation::gather(states, &complexity);
        let v = &self.config.validation;
        observer.stage(Stage::ValidatingFinalists { finalists: finalists.len(), episodes: v.episodes });
        let hybrids: Vec<Hybrid> = finalists.iter().map(|f| self.hybrid(&f.tokens)).collect();
        let stats = evaluate_hybrids(&hybrids, &self.registration, v.first_seed, v.episodes, self.remote())?;
        let finalists = validation::with_scores(finalists, &stats);
        let (lo, hi) = self.spec.reward_scale;
        validation::choose(finalists, v.select, hi - lo, v.episodes).map_err(|_| SearchError::NothingEvaluated)
    }

    /// The front file of this round: its validated finalists, and for the last round of a
    /// finished search the final policy's optimized and readable forms.
    pub fn front_file(
        &self,
        round: usize,
        validated: &Validated,
        finished: Option<&Finished>,
    ) -> validation::FrontFile {
        let row = |kind: &str, expr: &dsp_codegen::Expr, train: f64, validation: f64, chosen: bool| {
            let simple = front::readable(&self.library, expr);
            validation::FrontRow {
                kind: kind.to_string(),
                complexity: simple.terms().len(),
                simplified: dsp_codegen::infix::print(&simple),
                ops: expr.op_count(),
                train_reward: train,
                validation,
                expression: dsp_codegen::infix::print(expr),
                prefix: expr.prefix_strings(),
                chosen,
                policy: None,
            }
        };
        let final_kind =
            finished.map(|f| if f.optimization.as_ref().is_some_and(|o| o.improved) { "optimized" } else { "" });
        let mut rows: Vec<validation::FrontRow> = validated
            .finalists
            .iter()
            .enumerate()
            .map(|(i, f)| {
                let kind = if f.on_front { "front" } else { "hall" };
                let mut r =
                    row(kind, &self.library.expr(&f.tokens), f.train_reward, f.validation, i == validated.chosen);
                // The search's own choice is not the policy written when optimized constants replace it.
                r.chosen &= final_kind != Some("optimized");
                r
            })
            .collect();
        if let Some(f) = finished {
            let whole = |actions: &[dsp_codegen::Expr]| Some(actions.iter().map(|e| e.prefix_strings()).collect());
            if final_kind == Some("optimized") {
                let mut r = row("optimized", &f.policy.actions[self.dim], f.found.reward, f.final_validation, true);
                r.policy = whole(&f.policy.actions);
                rows.push(r);
            }
            if let Some(readable) = &f.readable {
                let mut r = row("readable", &readable.actions[self.dim], f.found.reward, readable.validation, false);
                r.policy = whole(&readable.actions);
                rows.push(r);
            }
        }
        validation::FrontFile {
            format: validation::FRONT_FORMAT.to_string(),
            env: self.spec.qualified_id(),
            observation_size: self.spec.observation_size,
            action_bounds: self.spec.action_bounds.clone(),
            library: self.library.names(),
            round,
            dim: self.dim + 1,
            select: validated.rule.to_string(),
            validation_episodes: validated.episodes,
            validation_first_seed: self.config.validation.first_seed,
            rows,
        }
    }

    /// The expression this round ends with, chosen on validation episodes
    /// ([`Search::validate`]), and the held-out return of the hybrid it completes (expressions
    /// found so far, the anchor for the rest). With `fit`, the chosen expression's constants are
    /// fitted within the round's frame first ([`Search::fit_in_frame`]), and the fitted one ends
    /// the round if it does better on the fitting and the validation episodes. `None` if the
    /// observer stopped the fit (nothing is half done: a second call redoes it all).
    pub fn round_result(
        &self,
        states: &[RunState],
        fit: bool,
        observer: &dyn Observer,
    ) -> Result<Option<RoundResult>, SearchError> {
        let validated = self.validate(states, observer)?;
        let chosen = validated.chosen();
        let found = Scored { tokens: chosen.tokens.clone(), reward: chosen.train_reward };
        let mut expr = self.library.expr(&found.tokens);
        let mut constant_fit = None;
        if fit {
            let Some((record, fitted)) = self.fit_in_frame(&expr, chosen.validation, observer)? else {
                return Ok(None);
            };
            if let Some(fitted) = fitted {
                expr = fitted;
            }
            constant_fit = Some(record);
        }
        let hybrid = self.hybrid_with(expr.clone());
        let c = &self.config;
        let heldout = evaluate_hybrid(
            &hybrid,
            &self.registration,
            c.evaluation.first_seed,
            c.evaluation.episodes,
            self.remote(),
        )?;
        Ok(Some(RoundResult {
            dim: self.dim,
            restart: chosen.restart,
            expr,
            found,
            hybrid,
            heldout,
            validated,
            constant_fit,
        }))
    }

    /// The constants of the round's expression `found` (validation mean `validation`) fitted
    /// within the round's frame, the other dimensions as they are: as the final constant fit
    /// does ([`Search::fit_constants`]), on the same episodes and budget, for this dimension
    /// alone: its record, and the fitted expression if it was kept. `None` if the observer
    /// stopped it.
    pub fn fit_in_frame(
        &self,
        found: &dsp_codegen::Expr,
        validation: f64,
        observer: &dyn Observer,
    ) -> Result<Option<(RoundFit, Option<dsp_codegen::Expr>)>, SearchError> {
        let policy_of = |exprs: &[dsp_codegen::Expr]| self.hybrid_with(exprs[0].clone());
        let Some(fit) = self.fit_within(std::slice::from_ref(found), &policy_of, validation, 0, 1, observer)? else {
            return Ok(None);
        };
        let o = &fit.optimized;
        let record = RoundFit {
            found: dsp_codegen::infix::print(found),
            episodes: self.config.constant_optimization.episodes,
            evaluations: o.evaluations,
            train_reward_before: o.before,
            train_reward_after: o.after,
            validation_before: fit.validation.0,
            validation_after: fit.validation.1,
            improved: o.improved,
        };
        Ok(Some((record, o.improved.then(|| o.exprs[0].clone()))))
    }

    /// Constant optimization (if enabled) and held-out evaluation of the best expression, which
    /// completes the policy (every other dimension already an expression); returns the final
    /// policy with its provenance.
    pub fn finish(&self, states: &[RunState]) -> Result<Finished, SearchError> {
        let finished = self.finish_observed(states, None, &run::Silent)?;
        Ok(finished.unwrap_or_else(|| unreachable!("a silent observer never stops the search")))
    }

    /// [`Search::finish`], reporting each step to `observer` and stopping between steps and
    /// between CMA-ES generations once it asks to: `None` then (nothing is half done; calling
    /// this again on the same states redoes it all and gives the same result). `validated`:
    /// the round's validation ([`Search::validate`]) if it was done already.
    pub fn finish_observed(
        &self,
        states: &[RunState],
        validated: Option<Validated>,
        observer: &dyn Observer,
    ) -> Result<Option<Finished>, SearchError> {
        let validated = match validated {
            Some(v) => v,
            None => self.validate(states, observer)?,
        };
        let c = &self.config;
        // The finalists whose constants are fitted: the chosen one, and under `best` the next
        // best by validation, up to `constant_optimization.candidates`.
        let mut candidates = vec![validated.chosen];
        if c.constant_optimization.enabled && c.validation.select == Selection::Best {
            for i in validated.ranking() {
                if candidates.len() >= c.constant_optimization.candidates {
                    break;
                }
                if !candidates.contains(&i) {
                    candidates.push(i);
                }
            }
        }
        let mut fits = Vec::new();
        if c.constant_optimization.enabled {
            for (n, &i) in candidates.iter().enumerate() {
                let found = self.policy(&validated.finalists[i].tokens).ok_or(SearchError::NotSymbolic)?;
                let Some(fit) =
                    self.fit_constants(&found, validated.finalists[i].validation, n, candidates.len(), observer)?
                else {
                    return Ok(None);
                };
                fits.push((i, fit));
            }
        }
        // The final policy: the best on validation of the chosen finalist as found and every
        // fit that improved on both its fitting and the validation episodes (the earlier at a tie).
        let mut winner: Option<usize> = None;
        let mut final_validation = validated.chosen().validation;
        for (k, (_, fit)) in fits.iter().enumerate() {
            if fit.optimized.improved && fit.validation.1 > final_validation {
                winner = Some(k);
                final_validation = fit.validation.1;
            }
        }
        let source = winner.map_or(validated.chosen, |k| fits[k].0);
        let chosen = validated.finalists[source].clone();
        let restart = chosen.restart;
        let best = Scored { tokens: chosen.tokens.clone(), reward: chosen.train_reward };
        let found = self.policy(&best.tokens).ok_or(SearchError::NotSymbolic)?;
        // The fit reported: the winner's, or the chosen finalist's when none won.
        let fit = winner.map(|k| &fits[k].1).or_else(|| fits.first().map(|(_, f)| f));
        let mut policy = match winner {
            Some(k) => constants::with_fitted(&found, &fits[k].1.optimized.exprs),
            None => found.clone(),
        };
        let episodes = c.evaluation.episodes;
        if observer.should_stop() {
            return Ok(None);
        }
        observer.stage(Stage::HeldOut { episodes });
        let before = self.heldout(&found)?;
        let improved = winner.is_some();
        let after = if improved {
            observer.stage(Stage::HeldOutOptimized { episodes });
            self.heldout(&policy)?
        } else {
            before
        };
        let simplified = fit.map(|f| f.simplified.clone()).unwrap_or_default();
        let optimization = fit.map(|f| (constants::Optimized { improved, ..f.optimized.clone() }, f.validation));
        if observer.should_stop() {
            return Ok(None);
        }
        let readable = self.readable(&policy, final_validation, observer)?;
        let mut extra = serde_json::Map::new();
        extra.insert("restart".into(), restart.into());
        extra.insert(
            "validation".into(),
            serde_json::json!({
                "episodes": validated.episodes,
                "first_seed": c.validation.first_seed,
                "select": validated.rule.to_string(),
                "finalists": validated.finalists.len(),
                "front_size": validated.front().count(),
                "chosen_complexity": chosen.complexity,
                "chosen_validation": chosen.validation,
                "best_validation": validated.finalists[validated.best].validation,
                "final_validation": final_validation,
            }),
        );
        if let Some(r) = &readable {
            extra.insert("readable".into(), r.record());
        }
        let texts =
            |ps: &PolicyFile| -> serde_json::Value { ps.formulas().into_iter().map(serde_json::Value::from).collect() };
        extra.insert("expressions_found".into(), texts(&found));
        if !simplified.is_empty() {
            extra
                .insert("expressions_simplified".into(), simplified.into_iter().map(serde_json::Value::from).collect());
        }
        if let Some((o, validation)) = &optimization {
            extra.insert(
                "constant_optimization".into(),
                serde_json::json!({
                    "episodes": c.constant_optimization.episodes,
                    "evaluations": o.evaluations,
                    "train_reward_before": o.before,
                    "train_reward_after": o.after,
                    "validation_before": validation.0,
                    "validation_after": validation.1,
                    "improved": o.improved,
                }),
            );
            if fits.len() > 1 {
                extra.insert(
                    "constant_optimization_candidates".into(),
                    fits.iter()
                        .map(|(i, f)| {
                            serde_json::json!({
                                "expression": dsp_codegen::infix::print(&self.library.expr(&validated.finalists[*i].tokens)),
                                "validation_before": f.validation.0,
                                "validation_after": f.validation.1,
                                "improved": f.optimized.improved,
                            })
                        })
                        .collect(),
                );
            }
        }
        let optimization = optimization.map(|(o, _)| o);
        policy.provenance = Some(Provenance {
            dsp_version: env!("CARGO_PKG_VERSION").into(),
            seed: Some(c.seed),
            train_reward: Some(best.reward),
            heldout: Some(evaluation_of(&after, c)),
            heldout_before_constant_optimization: optimization.as_ref().map(|_| evaluation_of(&before, c)),
            config: serde_json::to_value(c).ok(),
            extra: extra.into_iter().collect(),
        });
        Ok(Some(Finished {
            policy,
            restart,
            found: best.clone(),
            heldout_before: before,
            heldout_after: after,
            optimization,
            validated,
            final_validation,
            readable,
        }))
    }

    /// Constant optimization of `found` (validation mean `validation`, candidate `n` of
    /// `of`): the expressions simplified, their constants fitted by CMA-ES on the fitting
    /// episodes, the result scored on the validation episodes; `None` if the observer stopped
    /// it. `optimized.improved` says whether it beat `found` on the fitting episodes.
    fn fit_constants(
        &self,
        found: &PolicyFile,
        validation: f64,
        n: usize,
        of: usize,
        observer: &dyn Observer,
    ) -> Result<Option<Fit>, SearchError> {
        let policy_of = |exprs: &[dsp_codegen::Expr]| {
            let mut p = found.clone();
            p.actions = exprs.to_vec();
            Hybrid::of_policy(&p)
        };
        self.fit_within(&found.actions, &policy_of, validation, n, of, observer)
    }

    /// The constants of `found` fitted in the policy `policy_of` makes of them (all of a
    /// policy's actions, or the searched one within the round's frame), as [`Search::fit_constants`]
    /// describes.
    fn fit_within(
        &self,
        found: &[dsp_codegen::Expr],
        policy_of: &(dyn Fn(&[dsp_codegen::Expr]) -> Hybrid + Sync),
        validation: f64,
        n: usize,
        of: usize,
        observer: &dyn Observer,
    ) -> Result<Option<Fit>, SearchError> {
        // Constants are fitted on the simplified expressions (like terms collected, so each
        // coefficient is one parameter), all the given dimensions at once, on more episodes than
        // training used; the result counts only if it does better on those episodes and on
        // the validation episodes (fitted constants can overfit the episodes they were fitted
        // on: MountainCar lost 1.6 held-out points that way before this check).
        let c = &self.config;
        let seeds: Vec<u64> = (0..c.constant_optimization.episodes as u64).map(|i| c.train_seed + i).collect();
        let score = |exprs: &[dsp_codegen::Expr]| {
            constants::hybrid_mean_return_on(&policy_of(exprs), &self.registration, &seeds, self.remote())
        };
        let found_score = score(found);
        let mut start = found.to_vec();
        let mut simplified = Vec::new();
        if self.library.simplifies() {
            for e in &mut start {
                *e = simplify::simplify(e);
                simplified.push(dsp_codegen::infix::print(e));
            }
        }
        let evaluations = c.constant_optimization.evaluations;
        if observer.should_stop() {
            return Ok(None);
        }
        let stage =
            |done: usize| Stage::ConstantOptimization { candidate: n + 1, of, evaluations: done, most: evaluations };
        observer.stage(stage(0));
        let progress = |done: usize| {
            observer.stage(stage(done));
            !observer.should_stop()
        };
        let (n_inputs, step) = (self.spec.observation_size, c.constant_optimization.step);
        let result = constants::optimize(&start, n_inputs, &score, evaluations, step, c.seed, &progress)?;
        let Some(result) = result else { return Ok(None) };
        observer.stage(Stage::Validation { episodes: c.validation.episodes });
        let after = self.hybrid_validation_mean(&policy_of(&result.exprs))?;
        let improved = result.after > found_score && after > validation;
        Ok(Some(Fit {
            optimized: constants::Optimized { before: found_score, improved, ..result },
            validation: (validation, after),
            simplified,
        }))
    }

    /// The readable rewrite of `policy`: simplified, its constants rounded to the fewest
    /// significant digits (1 to 6) whose validation mean stays within 0.1% of the reward range
    /// of `keep` (the policy's own); `None` if no rounding keeps it, or nothing changes.
    fn readable(
        &self,
        policy: &PolicyFile,
        keep: f64,
        observer: &dyn Observer,
    ) -> Result<Option<Readable>, SearchError> {
        if !self.library.simplifies() {
            return Ok(None);
        }
        let v = &self.config.validation;
        let (lo, hi) = self.spec.reward_scale;
        let tolerance = 0.001 * (hi - lo).abs();
        let simplified: Vec<dsp_codegen::Expr> = policy.actions.iter().map(simplify::simplify).collect();
        let mut tried: Vec<Vec<dsp_codegen::Expr>> = vec![policy.actions.clone()];
        for digits in 1..=6 {
            let actions: Vec<dsp_codegen::Expr> =
                simplified.iter().map(|e| simplify::round_constants(e, digits)).collect();
            if tried.contains(&actions) {
                continue;
            }
            tried.push(actions.clone());
            observer.stage(Stage::Readable { digits, episodes: v.episodes });
            let mut candidate = policy.clone();
            candidate.actions = actions.clone();
            let validation = self.validation_mean(&candidate)?;
            if validation >= keep - tolerance {
                return Ok(Some(Readable { actions, digits, validation }));
            }
        }
        Ok(None)
    }
}

/// One candidate's constant optimization.
struct Fit {
    /// What CMA-ES did; `improved`: better on the fitting and the validation episodes.
    optimized: constants::Optimized,
    /// The validation means before and after.
    validation: (f64, f64),
    /// The simplified expressions the fit started from (empty if the library cannot simplify).
    simplified: Vec<String>,
}

/// A policy's readable rewrite: simplified, constants rounded.
#[derive(Clone, Debug, PartialEq)]
pub struct Readable {
    /// The rewritten expressions, one per action dimension.
    pub actions: Vec<dsp_codegen::Expr>,
    /// Significant digits the constants were rounded to.
    pub digits: usize,
    /// Its mean return on the validation episodes.
    pub validation: f64,
}

impl Readable {
    /// The rewrite as policy.json's provenance records it, under `readable`.
    pub fn record(&self) -> serde_json::Value {
        serde_json::json!({
            "expressions": self.actions.iter().map(dsp_codegen::infix::print).collect::<Vec<_>>(),
            "digits": self.digits,
            "validation": self.validation,
        })
    }
}

fn make(registration: &Registration) -> Result<Box<dyn env::Env>, SearchError> {
    registration.make().ok_or_else(|| {
        SearchError::Env(env::EnvError::NeedsFeature {
            id: registration.qualified_id(),
            feature: registration.feature.unwrap_or("?"),
        })
    })
}

/// Held-out statistics as policy.json records them.
pub fn evaluation_of(s: &ReturnStats, c: &SearchConfig) -> Evaluation {
    Evaluation {
        episodes: s.episodes,
        first_seed: c.evaluation.first_seed,
        precision: "f64".into(),
        mean: s.mean,
        std: s.std,
        min: s.min,
        max: s.max,
    }
}

/// One round of a multi-action search.
#[derive(Clone, Debug)]
pub struct RoundResult {
    /// The dimension searched, from 0.
    pub dim: usize,
    /// The restart the best expression came from.
    pub restart: usize,
    /// The best expression, in library tokens, with its training reward.
    pub found: Scored,
    /// The expression the round ends with, as dsp-codegen's `Expr`: `found`, or its fitted
    /// form (`constant_fit`).
    pub expr: dsp_codegen::Expr,
    /// The policy after the round: expressions so far, anchor for the rest.
    pub hybrid: Hybrid,
    /// The held-out returns of `hybrid` (the configured evaluation episodes).
    pub heldout: ReturnStats,
    /// The round's finalists on the validation episodes, and the choice among them.
    pub validated: Validated,
    /// The constant fit of the chosen expression within the round's frame, if the round had one
    /// (`constant_optimization.each_round`); `expr` is the fitted one when it was kept.
    pub constant_fit: Option<RoundFit>,
}

/// The result of a finished search.
pub struct Finished {
    /// The final policy, with provenance.
    pub policy: PolicyFile,
    /// The restart it came from.
    pub restart: usize,
    /// The expression the search found (before constant optimization).
    pub found: Scored,
    /// The held-out returns of the expression found, before constant optimization.
    pub heldout_before: ReturnStats,
    /// The held-out returns of the final policy: with the optimized constants when they were
    /// kept, else the same as `heldout_before`.
    pub heldout_after: ReturnStats,
    /// What constant optimization did; `None` when it is disabled.
    pub optimization: Option<constants::Optimized>,
    /// The last round's finalists on the validation episodes, and the choice among them.
    pub validated: Validated,
    /// The final policy's validation mean (with its optimized constants, when kept).
    pub final_validation: f64,
    /// The final policy's readable rewrite, when there is one that keeps its validation mean.
    pub readable: Option<Readable>,
}
