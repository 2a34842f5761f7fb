//! The Deep Symbolic Policy search for single-action environments: restarts of a run
//! ([`run::run`]), the best expression kept, its constants optimized, the result evaluated on
//! held-out seeds.
//!
//! Parallelism lives in the current rayon pool (the binary builds one with `threads` workers);
//! every result is independent of the number of threads.

pub mod constants;
pub mod generator;
pub mod library;
pub mod prior;
pub mod reward;
pub mod run;
pub mod simplify;

use rayon::prelude::*;

use dsp_codegen::{Evaluation, FloatType, PolicyFile, Provenance};

use crate::config::SearchConfig;
use crate::env::{self, EnvSpec, Registration};
use crate::evaluate::{EvalError, evaluate};
use crate::rollout::ReturnStats;
use library::Library;
use prior::Prior;
use reward::RewardFunction;
use run::{Observer, RewardCache, RunState, Scored};

/// Why a search cannot start.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct SearchError(pub String);

impl std::fmt::Display for SearchError {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(&self.0)
    }
}

impl std::error::Error for SearchError {}

/// A configured search in one environment.
pub struct Search {
    pub config: SearchConfig,
    pub registration: Registration,
    pub spec: EnvSpec,
    pub library: Library,
    prior: Prior,
    reward: RewardFunction,
}

impl Search {
    pub fn new(env_id: &str, config: SearchConfig) -> Result<Search, SearchError> {
        config.validate().map_err(|e| SearchError(format!("config: {e}")))?;
        let registration = env::lookup(env_id).map_err(|e| SearchError(e.to_string()))?;
        let env = env::make(env_id).map_err(|e| SearchError(e.to_string()))?;
        let spec = env.spec().clone();
        if spec.action_size() != 1 {
            return Err(SearchError(format!(
                "{} has {} action dimensions; multi-action policies are found one dimension at a time with anchoring",
                spec.id,
                spec.action_size()
            )));
        }
        let library = Library::new(&config.library.ops, &config.library.constants, spec.observation_size)
            .map_err(|e| SearchError(format!("config: library: {e}")))?;
        let prior = Prior::new(&library, config.prior.clone());
        let reward = RewardFunction::new(registration, library.clone(), spec.action_bounds[0], config.train_seeds());
        Ok(Search { config, registration, spec, library, prior, reward })
    }

    /// Fresh states for every restart.
    pub fn initial_states(&self) -> Vec<RunState> {
        (0..self.config.restarts).map(|r| RunState::new(&self.config, &self.library, r)).collect()
    }

    /// Runs (or continues) every restart. The restarts advance in lockstep, one iteration each
    /// per round and the rounds' iterations in parallel, so that all restarts share the cores
    /// to the end instead of the last one running alone.
    pub fn run(&self, states: &mut [RunState], observer: &dyn Observer) {
        let scale = self.config.scale_rewards.then_some(self.spec.reward_scale);
        let c = &self.config;
        let mut caches: Vec<RewardCache> = states.iter().map(|_| RewardCache::new()).collect();
        while !observer.should_stop() {
            let active: Vec<(&mut RunState, &mut RewardCache)> =
                states.iter_mut().zip(caches.iter_mut()).filter(|(s, _)| s.iteration < c.iterations()).collect();
            if active.is_empty() {
                break;
            }
            active.into_par_iter().for_each(|(state, cache)| {
                run::iterate(c, &self.library, &self.prior, &self.reward, scale, state, cache);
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

    /// The policy file for a token sequence, without provenance.
    pub fn policy(&self, tokens: &[u8]) -> PolicyFile {
        let expr = self.library.expr(tokens);
        let mut policy = PolicyFile::new(
            Some(self.spec.qualified_id()),
            self.spec.observation_size,
            self.spec.action_bounds.clone(),
            vec![expr],
        )
        .unwrap_or_else(|e| panic!("a sampled expression does not fit its environment: {e}"));
        policy.library = self.library.names();
        policy
    }

    /// Constant optimization (if enabled) and held-out evaluation of the best expression;
    /// returns the final policy with its provenance.
    pub fn finish(&self, states: &[RunState]) -> Result<Finished, SearchError> {
        let (restart, best) = self.best(states).ok_or_else(|| SearchError("no expression was evaluated".into()))?;
        let found = self.policy(&best.tokens);
        let c = &self.config;
        let heldout = |p: &PolicyFile| {
            evaluate(p, &self.registration, c.evaluation.first_seed, c.evaluation.episodes, FloatType::F64)
                .map_err(|e: EvalError| SearchError(e.to_string()))
        };
        let before = heldout(&found)?;
        let mut policy = found.clone();
        let mut optimization = None;
        let mut simplified_text = None;
        if c.constant_optimization.enabled {
            // Constants are fitted on the simplified expression (like terms collected, so each
            // coefficient is one parameter), on more episodes than training used; the result
            // replaces the found expression only if it does better on those episodes.
            let seeds: Vec<u64> = (0..c.constant_optimization.episodes as u64).map(|i| c.train_seed + i).collect();
            let found_score = constants::mean_return_on(&found, &self.registration, &seeds);
            let mut start = found.clone();
            if ["add", "sub", "mul"].iter().all(|op| self.library.names().iter().any(|n| n == op)) {
                start.actions[0] = simplify::simplify(&found.actions[0]);
                simplified_text = Some(dsp_codegen::infix::print(&start.actions[0]));
            }
            let result =
                constants::optimize(&start, 0, &self.registration, &seeds, c.constant_optimization.evaluations, c.seed)
                    .map_err(|e| SearchError(e.to_string()))?;
            let improved = result.after > found_score;
            if improved {
                policy.actions[0] = result.expr.clone();
            }
            optimization = Some(constants::Optimized { before: found_score, improved, ..result });
        }
        let after = if optimization.as_ref().is_some_and(|o| o.improved) { heldout(&policy)? } else { before };
        let evaluation = |s: &ReturnStats| Evaluation {
            episodes: s.episodes,
            first_seed: c.evaluation.first_seed,
            precision: "f64".into(),
            mean: s.mean,
            std: s.std,
            min: s.min,
            max: s.max,
        };
        let mut extra = serde_json::Map::new();
        extra.insert("restart".into(), restart.into());
        extra.insert("expression_found".into(), dsp_codegen::infix::print(&found.actions[0]).into());
        if let Some(text) = simplified_text {
            extra.insert("expression_simplified".into(), text.into());
        }
        if let Some(o) = &optimization {
            extra.insert(
                "constant_optimization".into(),
                serde_json::json!({
                    "episodes": c.constant_optimization.episodes,
                    "evaluations": o.evaluations,
                    "train_reward_before": o.before,
                    "train_reward_after": o.after,
                    "improved": o.improved,
                }),
            );
        }
        policy.provenance = Some(Provenance {
            dsp_version: env!("CARGO_PKG_VERSION").into(),
            seed: Some(c.seed),
            train_reward: Some(best.reward),
            heldout: Some(evaluation(&after)),
            heldout_before_constant_optimization: optimization.as_ref().map(|_| evaluation(&before)),
            config: serde_json::to_value(c).ok(),
            extra: extra.into_iter().collect(),
        });
        Ok(Finished {
            policy,
            restart,
            found: best.clone(),
            heldout_before: before,
            heldout_after: after,
            optimization,
        })
    }
}

/// The result of a finished search.
pub struct Finished {
    /// The final policy, with provenance.
    pub policy: PolicyFile,
    /// The restart it came from.
    pub restart: usize,
    /// The expression the search found (before constant optimization).
    pub found: Scored,
    pub heldout_before: ReturnStats,
    pub heldout_after: ReturnStats,
    pub optimization: Option<constants::Optimized>,
}
