//! The anchoring algorithm (docs/method.md section 8): a policy with n action dimensions is found in
//! rounds, one dimension per round. In a round, the dimensions already found are their
//! expressions, the searched one is the candidate, and the rest come from the anchor (or are
//! zero without one); the round's best expression is fixed for the rounds after it. The
//! learning signal is always the closed-loop reward of the whole policy.
//!
//! The user chooses the order of the rounds and can fix any dimension beforehand to an
//! expression, to the anchor or to zero ([`AnchoringConfig`]). [`Plan`] turns that into the
//! rounds and, given the rounds done so far ([`RoundRecord`]), the frame of the next one: so a
//! search resumes after any round from its records alone.

use std::sync::Arc;

use dsp_codegen::{Evaluation, Expr, Term};
use serde::{Deserialize, Serialize};

use crate::anchor::MlpAnchor;
use crate::config::{ConfigError, Fixed};
use crate::env::EnvSpec;
use crate::hybrid::{Hybrid, Source};

pub use crate::config::AnchoringConfig;

fn bad(path: &str, message: impl Into<String>) -> ConfigError {
    ConfigError { path: format!("anchoring.{path}"), message: message.into() }
}

/// The result of one round, as `rounds.json` keeps it.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct RoundRecord {
    /// Round number, from 1.
    pub round: usize,
    /// The dimension searched, from 1.
    pub dim: usize,
    /// The expression fixed, readable.
    pub expr: String,
    /// The same in prefix tokens: what a resumed search reads back, exactly.
    pub prefix: Vec<String>,
    /// Its training reward (mean return on the training episodes, within the round's frame), as
    /// found: before a round's constant fit (`constant_fit`).
    pub train_reward: f64,
    /// The restart it came from.
    pub restart: usize,
    /// The hybrid policy after the round: `a1 = ...; a2 = anchor`.
    pub policy: String,
    /// Held-out return of that hybrid.
    pub heldout: Evaluation,
    /// How the expression was chosen among the round's finalists (absent in records written
    /// before selection on validation episodes).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub validation: Option<RoundValidation>,
    /// Wall time of the round in this process (a resumed round counts the last session).
    pub wall_seconds: f64,
    /// The constant fit of the chosen expression within the round's frame, with
    /// `constant_optimization.each_round` (absent without one): `expr` is the fitted expression
    /// when it was kept.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub constant_fit: Option<RoundFit>,
}

/// A round's constant fit ([`super::Search::fit_in_frame`]): the chosen expression's constants
/// fitted with the other dimensions as the round had them.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct RoundFit {
    /// The expression as the round's validation chose it, readable.
    pub found: String,
    /// Fitting episodes per objective evaluation (`constant_optimization.episodes`).
    pub episodes: usize,
    /// Objective evaluations CMA-ES spent.
    pub evaluations: usize,
    /// The hybrid's mean return on the fitting episodes with the expression as found.
    pub train_reward_before: f64,
    /// The same with the fitted constants.
    pub train_reward_after: f64,
    /// The hybrid's validation mean with the expression as found.
    pub validation_before: f64,
    /// The same with the fitted constants.
    pub validation_after: f64,
    /// Whether the fitted expression ends the round: better on both sets of episodes.
    pub improved: bool,
}

/// The validation that chose a round's expression ([`super::validation`]).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct RoundValidation {
    /// The rule: `best`, `train` or `simplest-within=PCT`.
    pub select: String,
    /// Validation episodes per finalist.
    pub episodes: usize,
    /// Finalists scored.
    pub finalists: usize,
    /// Of which on the round's Pareto front.
    pub front_size: usize,
    /// The chosen expression's validation mean (its hybrid's).
    pub mean: f64,
    /// The best validation mean among the finalists.
    pub best: f64,
    /// The chosen expression's complexity (tokens after simplification).
    pub complexity: usize,
}

impl RoundValidation {
    /// The summary of a round's validation.
    pub fn of(v: &super::validation::Validated) -> RoundValidation {
        RoundValidation {
            select: v.rule.to_string(),
            episodes: v.episodes,
            finalists: v.finalists.len(),
            front_size: v.front().count(),
            mean: v.chosen().validation,
            best: v.finalists[v.best].validation,
            complexity: v.chosen().complexity,
        }
    }
}

/// Why round records do not fit a plan.
#[derive(Debug, thiserror::Error)]
pub enum RecordError {
    /// A token of a record's `prefix` is no term dsp-codegen knows.
    #[error("round {round}: unknown token {token:?}")]
    UnknownToken {
        /// The record's round number, from 1.
        round: usize,
        /// The token as recorded.
        token: String,
    },
    /// A record's prefix tokens are not a valid expression over the environment's inputs.
    #[error("round {round}: {source}")]
    Expression {
        /// The record's round number, from 1.
        round: usize,
        /// Why the tokens are not an expression.
        source: dsp_codegen::ExprError,
    },
    /// More rounds are recorded than the plan has.
    #[error("{recorded} rounds recorded, the plan has {planned}")]
    TooMany {
        /// How many records there are.
        recorded: usize,
        /// How many rounds the plan has.
        planned: usize,
    },
    /// A record is not the round the plan has at its place: another round number or dimension.
    #[error(
        "round {round} searched dimension {dim}, the plan says round {round_planned} searches dimension {dim_planned}"
    )]
    OtherDimension {
        /// The record's round number, from 1.
        round: usize,
        /// The dimension the record searched, from 1.
        dim: usize,
        /// The round number the plan has at that place, from 1.
        round_planned: usize,
        /// The dimension the plan searches in that round, from 1.
        dim_planned: usize,
    },
}

impl RoundRecord {
    /// The expression, read back from its prefix tokens.
    pub fn expression(&self, n_inputs: usize) -> Result<Expr, RecordError> {
        let terms = self
            .prefix
            .iter()
            .map(|t| {
                dsp_codegen::expr::parse_term(t)
                    .ok_or_else(|| RecordError::UnknownToken { round: self.round, token: t.clone() })
            })
            .collect::<Result<Vec<Term>, RecordError>>()?;
        Expr::new(terms, n_inputs).map_err(|source| RecordError::Expression { round: self.round, source })
    }
}

/// The rounds of a search and the policy they start from.
#[derive(Clone, Debug)]
pub struct Plan {
    /// The dimension (from 0) searched in each round.
    pub rounds: Vec<usize>,
    /// Every dimension's source before the first round: fixed ones as given, searched ones
    /// from the anchor (zero without one).
    pub start: Hybrid,
}

impl Plan {
    /// The plan for `spec` under `config`, with `anchor` (`None` for `anchor: none`).
    pub fn new(spec: &EnvSpec, config: &AnchoringConfig, anchor: Option<Arc<MlpAnchor>>) -> Result<Plan, ConfigError> {
        if let Some(a) = &anchor {
            a.check_fits(spec).map_err(|e| bad("anchor", e.to_string()))?;
        }
        let order = config.resolve(spec, anchor.is_some())?;
        let sources: Vec<Option<Source>> = order
            .fixed
            .into_iter()
            .map(|f| {
                f.map(|f| match f {
                    Fixed::Anchor => Source::Anchor,
                    Fixed::Expr(e) => Source::Expr(e),
                })
            })
            .collect();
        let rounds = order.rounds;
        let unsearched = if anchor.is_some() { Source::Anchor } else { Source::Zero };
        let start = Hybrid {
            observation_size: spec.observation_size,
            bounds: spec.action_bounds.clone(),
            sources: sources.into_iter().map(|s| s.unwrap_or_else(|| unsearched.clone())).collect(),
            anchor,
        };
        Ok(Plan { rounds, start })
    }

    /// The policy after the rounds `done` (in order): their expressions fixed.
    pub fn after(&self, done: &[RoundRecord]) -> Result<Hybrid, RecordError> {
        if done.len() > self.rounds.len() {
            return Err(RecordError::TooMany { recorded: done.len(), planned: self.rounds.len() });
        }
        let mut hybrid = self.start.clone();
        for (k, record) in done.iter().enumerate() {
            let dim = self.rounds[k];
            if record.round != k + 1 || record.dim != dim + 1 {
                return Err(RecordError::OtherDimension {
                    round: record.round,
                    dim: record.dim,
                    round_planned: k + 1,
                    dim_planned: dim + 1,
                });
            }
            hybrid.sources[dim] = Source::Expr(record.expression(hybrid.observation_size)?);
        }
        Ok(hybrid)
    }

    /// Whether the policy is fully symbolic once every round is done: no dimension fixed to the
    /// anchor.
    pub fn ends_symbolic(&self) -> bool {
        self.start.sources.iter().enumerate().all(|(d, s)| matches!(s, Source::Expr(_)) || self.rounds.contains(&d))
    }
}

/// The anchor shipped for a built-in environment: the paper's pre-trained network (v3 ids use
/// the v2 anchor: the dynamics are the same, see docs/environments.md).
pub fn builtin_anchor(env_id: &str) -> Option<&'static str> {
    let name = env_id.rsplit(':').next().unwrap_or(env_id);
    Some(match name {
        "LunarLanderContinuous-v2" | "LunarLanderContinuous-v3" => {
            include_str!("../../anchors/LunarLanderContinuous-v2.json")
        }
        "BipedalWalker-v2" | "BipedalWalker-v3" => include_str!("../../anchors/BipedalWalker-v2.json"),
        "HopperBulletEnv-v0" | "HopperBulletEnv-v0-notime" => include_str!("../../anchors/HopperBulletEnv-v0.json"),
        _ => return None,
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::env::ObsPrecision;

    fn spec(actions: usize) -> EnvSpec {
        EnvSpec {
            id: "Toy-v0",
            reference: None,
            observation_size: 2,
            action_bounds: vec![(-1.0, 1.0); actions],
            max_episode_steps: 10,
            observation_precision: ObsPrecision::F64,
            reward_scale: (0.0, 1.0),
            summary: "",
        }
    }

    fn config(order: &[usize], fixed: &[(usize, &str)]) -> AnchoringConfig {
        AnchoringConfig {
            anchor: "none".into(),
            order: order.to_vec(),
            fixed: fixed.iter().map(|(d, t)| (*d, t.to_string())).collect(),
            budgets: Default::default(),
        }
    }

    #[test]
    fn rounds_default_to_the_unfixed_dimensions_in_order() {
        let plan = Plan::new(&spec(3), &config(&[], &[(2, "s1 + 0.5")]), None).unwrap();
        assert_eq!(plan.rounds, [0, 2]);
        assert!(matches!(plan.start.sources[1], Source::Expr(_)));
        assert_eq!(plan.start.sources[0], Source::Zero);
        assert!(plan.ends_symbolic());
        let zero = Plan::new(&spec(2), &config(&[], &[(1, "zero")]), None).unwrap();
        assert!(zero.ends_symbolic());
        assert_eq!(zero.rounds, [1]);
    }

    #[test]
    fn bad_orders_and_fixes_are_named() {
        let err =
            |order: &[usize], fixed: &[(usize, &str)]| Plan::new(&spec(3), &config(order, fixed), None).unwrap_err();
        assert!(err(&[1, 2], &[]).message.contains("dimension 3 is neither searched nor fixed"));
        assert!(err(&[1, 1, 2, 3], &[]).message.contains("appears twice"));
        assert!(err(&[4, 1, 2, 3], &[]).message.contains("dimension 4"));
        assert!(err(&[1, 2, 3], &[(2, "s1")]).message.contains("dimension 2 is fixed"));
        let e = err(&[], &[(2, "s9")]);
        assert_eq!(e.path, "anchoring.fixed.2");
        assert!(err(&[], &[(1, "anchor")]).message.contains("no anchor"));
        assert!(err(&[], &[(1, "zero"), (2, "0"), (3, "s1")]).message.contains("nothing to search"));
    }

    #[test]
    fn records_replay_into_the_frame_of_the_next_round() {
        let plan = Plan::new(&spec(2), &config(&[2, 1], &[]), None).unwrap();
        assert_eq!(plan.rounds, [1, 0]);
        let expr = dsp_codegen::infix::parse("s1 - 0.25*s2", 2).unwrap();
        let record = RoundRecord {
            validation: None,
            round: 1,
            dim: 2,
            expr: dsp_codegen::infix::print(&expr),
            prefix: expr.prefix_strings(),
            train_reward: 1.0,
            restart: 0,
            policy: String::new(),
            heldout: Evaluation::default(),
            wall_seconds: 0.0,
            constant_fit: None,
        };
        let after = plan.after(std::slice::from_ref(&record)).unwrap();
        assert_eq!(after.sources, [Source::Zero, Source::Expr(expr)]);
        let wrong = RoundRecord { dim: 1, ..record };
        assert!(plan.after(&[wrong]).unwrap_err().to_string().contains("the plan says round 1 searches dimension 2"));
    }
}
