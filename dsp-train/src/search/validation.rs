//! Selection on validation episodes: a round's finalists (every restart's hall of fame and the
//! members of the merged front) are scored on episodes that neither training nor the
//! held-out evaluation sees, and the result is chosen on those scores by the configured rule
//! ([`Selection`]).
//!
//! Ten training episodes cannot see a rare failing start (MountainCar stalls on 2 of 1000);
//! a thousand validation episodes can. The reference code selects on the training reward;
//! docs/training.md ("Selection") records the measured difference.

use dsp_codegen::PolicyFile;
use serde::{Deserialize, Serialize};

use super::front::Front;
use super::run::RunState;
use crate::config::Selection;
use crate::rollout::ReturnStats;

/// An expression a round may end with, and its scores.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Finalist {
    /// The expression in prefix order, as indices into the round's library.
    pub tokens: Vec<u8>,
    /// Mean return over the training episodes.
    pub train_reward: f64,
    /// Tokens after simplification ([`super::front::complexity`]).
    pub complexity: usize,
    /// The first restart that found it.
    pub restart: usize,
    /// Whether it is a member of the round's front (else only of a hall of fame).
    pub on_front: bool,
    /// Mean return over the validation episodes; NaN until scored.
    pub validation: f64,
}

/// The finalists of a round and the one chosen.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Validated {
    /// Every finalist, in the order they were gathered: the front's members by complexity,
    /// then each restart's hall of fame by rank.
    pub finalists: Vec<Finalist>,
    /// Index into `finalists` of the best by validation mean.
    pub best: usize,
    /// Index into `finalists` of the one the rule chose.
    pub chosen: usize,
    /// The rule.
    pub rule: Selection,
    /// How many validation episodes each finalist was scored on.
    pub episodes: usize,
}

impl Validated {
    /// The finalist chosen.
    pub fn chosen(&self) -> &Finalist {
        &self.finalists[self.chosen]
    }

    /// Every finalist's index, best first by `best`'s order: validation mean, then lower
    /// complexity, then higher training reward, then the earlier.
    pub fn ranking(&self) -> Vec<usize> {
        let mut order: Vec<usize> = (0..self.finalists.len()).collect();
        let key = |f: &Finalist| if f.validation.is_nan() { f64::NEG_INFINITY } else { f.validation };
        order.sort_by(|&a, &b| {
            let (fa, fb) = (&self.finalists[a], &self.finalists[b]);
            key(fb)
                .total_cmp(&key(fa))
                .then(fa.complexity.cmp(&fb.complexity))
                .then(fb.train_reward.total_cmp(&fa.train_reward))
                .then(a.cmp(&b))
        });
        order
    }

    /// The front's members, by complexity.
    pub fn front(&self) -> impl Iterator<Item = (usize, &Finalist)> {
        self.finalists.iter().enumerate().filter(|(_, f)| f.on_front)
    }
}

/// The finalists of `states`, not yet scored: the members of their merged front, then every
/// hall of fame entry not among them. `complexity` measures a token sequence.
pub fn gather(states: &[RunState], complexity: &dyn Fn(&[u8]) -> usize) -> Vec<Finalist> {
    let front = Front::merge(states.iter().map(|s| &s.front));
    let found_in = |tokens: &[u8]| {
        states
            .iter()
            .find(|s| {
                s.front.members.iter().any(|m| m.tokens == tokens) || s.hall.entries.iter().any(|e| e.tokens == tokens)
            })
            .map_or(0, |s| s.restart)
    };
    let mut finalists: Vec<Finalist> = front
        .members
        .iter()
        .map(|m| Finalist {
            tokens: m.tokens.clone(),
            train_reward: m.reward,
            complexity: m.complexity,
            restart: found_in(&m.tokens),
            on_front: true,
            validation: f64::NAN,
        })
        .collect();
    for s in states {
        for e in &s.hall.entries {
            if finalists.iter().all(|f| f.tokens != e.tokens) {
                finalists.push(Finalist {
                    tokens: e.tokens.clone(),
                    train_reward: e.reward,
                    complexity: complexity(&e.tokens),
                    restart: s.restart,
                    on_front: false,
                    validation: f64::NAN,
                });
            }
        }
    }
    finalists
}

/// Why no finalist can be chosen.
#[derive(Clone, Debug, PartialEq, thiserror::Error)]
pub enum ChooseError {
    /// There are no finalists.
    #[error("no finalists to choose from")]
    Empty,
}

/// Chooses among scored finalists by `rule`. `range` is the reward range (the environment's
/// reward scale) that `simplest-within` measures its percentage of.
///
/// `best`: the highest validation mean; at equal means the lower complexity, then the higher
/// training reward, then the earlier finalist. `train`: the highest training reward, then the
/// shorter, then the earlier finalist. `simplest-within=P`: of the front's members
/// (and the best finalist), the lowest complexity whose validation mean is at least the best's
/// less `P` percent of `range`; at equal complexity the higher validation mean. A NaN
/// validation mean ranks below every number.
pub fn choose(
    finalists: Vec<Finalist>,
    rule: Selection,
    range: f64,
    episodes: usize,
) -> Result<Validated, ChooseError> {
    let key = |f: &Finalist| if f.validation.is_nan() { f64::NEG_INFINITY } else { f.validation };
    let mut best: Option<usize> = None;
    for (i, f) in finalists.iter().enumerate() {
        let wins = match best {
            None => true,
            Some(b) => {
                let b = &finalists[b];
                key(f) > key(b)
                    || key(f) == key(b)
                        && (f.complexity < b.complexity
                            || f.complexity == b.complexity && f.train_reward > b.train_reward)
            }
        };
        if wins {
            best = Some(i);
        }
    }
    let best = best.ok_or(ChooseError::Empty)?;
    let chosen = match rule {
        Selection::Best => best,
        Selection::Train => {
            // The hall of fame's order: reward, then length; the restarts' halls in order.
            let mut chosen = 0;
            for (i, f) in finalists.iter().enumerate() {
                let c = &finalists[chosen];
                if f.train_reward > c.train_reward
                    || f.train_reward == c.train_reward && f.tokens.len() < c.tokens.len()
                {
                    chosen = i;
                }
            }
            chosen
        }
        Selection::SimplestWithin(pct) => {
            let bar = key(&finalists[best]) - pct / 100.0 * range.abs();
            let mut chosen = best;
            for (i, f) in finalists.iter().enumerate() {
                if !(f.on_front || i == best) || key(f) < bar {
                    continue;
                }
                let c = &finalists[chosen];
                if f.complexity < c.complexity || f.complexity == c.complexity && key(f) > key(c) {
                    chosen = i;
                }
            }
            chosen
        }
    };
    Ok(Validated { finalists, best, chosen, rule, episodes })
}

/// Finalists' validation means from their statistics, in order.
pub fn with_scores(mut finalists: Vec<Finalist>, stats: &[ReturnStats]) -> Vec<Finalist> {
    for (f, s) in finalists.iter_mut().zip(stats) {
        f.validation = s.mean;
    }
    finalists
}

/// A round's front and finalists as `front.json` keeps them: what `dsp-train front` shows and
/// picks from.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct FrontFile {
    /// Always [`FRONT_FORMAT`].
    pub format: String,
    /// The environment's qualified id.
    pub env: String,
    /// Its observation size.
    pub observation_size: usize,
    /// Its action bounds.
    pub action_bounds: Vec<(f64, f64)>,
    /// The library's names (policy.json's `library` field).
    pub library: Vec<String>,
    /// The round, from 1.
    pub round: usize,
    /// The dimension the round searched, from 1.
    pub dim: usize,
    /// The selection rule.
    pub select: String,
    /// Validation episodes per row.
    pub validation_episodes: usize,
    /// The first validation seed.
    pub validation_first_seed: u64,
    /// The rows: the front by complexity, then the other finalists, then the final policy's
    /// optimized and readable forms.
    pub rows: Vec<FrontRow>,
}

/// The format tag of [`FrontFile`].
pub const FRONT_FORMAT: &str = "dsp-front/1";

/// One row of a [`FrontFile`].
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct FrontRow {
    /// `front` (the best at its complexity), `hall` (a hall of fame entry off the front), `optimized`
    /// (the final policy with its fitted constants) or `readable` (its readable rewrite).
    pub kind: String,
    /// Tokens after simplification.
    pub complexity: usize,
    /// Operators in the expression (dsp-codegen's count).
    pub ops: usize,
    /// Mean training return; for `optimized` and `readable`, that of the expression they
    /// came from.
    pub train_reward: f64,
    /// Mean return over the validation episodes.
    pub validation: f64,
    /// The round dimension's expression, infix, as scored.
    pub expression: String,
    /// The same simplified, to read (it computes other bits: `--pick` writes `expression`).
    pub simplified: String,
    /// The same in prefix tokens.
    pub prefix: Vec<String>,
    /// Whether the round chose it (for `optimized` and `readable`: whether it is the policy
    /// written).
    pub chosen: bool,
    /// Every dimension's expression in prefix tokens, for rows that are whole policies
    /// (`optimized`, `readable`): what `front --pick` writes.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub policy: Option<Vec<Vec<String>>>,
}

impl FrontRow {
    /// The row's policy: its own dimension's expression in `base` (a finished search's
    /// policy, for the other dimensions; `None` for a single action), or its whole policy.
    pub fn to_policy(&self, front: &FrontFile, base: Option<&PolicyFile>) -> Result<PolicyFile, FrontError> {
        let n = front.observation_size;
        let actions = match (&self.policy, base) {
            (Some(whole), _) => whole.iter().map(|p| expr_of(p, n)).collect::<Result<Vec<_>, _>>()?,
            (None, _) if front.action_bounds.len() == 1 => vec![expr_of(&self.prefix, n)?],
            (None, Some(base)) => {
                let mut actions = base.actions.clone();
                let slot = actions.get_mut(front.dim - 1).ok_or(FrontError::NoBase)?;
                *slot = expr_of(&self.prefix, n)?;
                actions
            }
            (None, None) => return Err(FrontError::NoBase),
        };
        let mut policy = PolicyFile::new(Some(front.env.clone()), n, front.action_bounds.clone(), actions)
            .map_err(|e| FrontError::Policy(e.to_string()))?;
        policy.library = front.library.clone();
        Ok(policy)
    }
}

/// Why a front row is not a policy.
#[derive(Clone, Debug, PartialEq, thiserror::Error)]
pub enum FrontError {
    /// A prefix token is no term dsp-codegen knows.
    #[error("unknown token {0:?}")]
    UnknownToken(String),
    /// The prefix tokens are not one expression over the environment's inputs.
    #[error("{0}")]
    Expression(String),
    /// A multi-action row needs the finished policy's other dimensions.
    #[error(
        "the row is one dimension of a multi-action policy: the search's policy.json gives the others, and there is none"
    )]
    NoBase,
    /// The expressions do not make a policy for the environment.
    #[error("{0}")]
    Policy(String),
}

fn expr_of(prefix: &[String], n_inputs: usize) -> Result<dsp_codegen::Expr, FrontError> {
    let terms = prefix
        .iter()
        .map(|t| dsp_codegen::expr::parse_term(t).ok_or_else(|| FrontError::UnknownToken(t.clone())))
        .collect::<Result<Vec<_>, _>>()?;
    dsp_codegen::Expr::new(terms, n_inputs).map_err(|e| FrontError::Expression(e.to_string()))
}

#[cfg(test)]
mod tests {
    use super::*;

    fn finalist(complexity: usize, train: f64, validation: f64, on_front: bool) -> Finalist {
        Finalist {
            tokens: vec![complexity as u8, (train * 10.0) as u8],
            train_reward: train,
            complexity,
            restart: 0,
            on_front,
            validation,
        }
    }

    #[test]
    fn best_takes_the_highest_validation_mean_then_the_simpler() {
        let f = vec![
            finalist(3, 50.0, 40.0, true),
            finalist(9, 90.0, 80.0, true),
            finalist(15, 99.0, 79.0, true),
            finalist(12, 95.0, 80.0, false),
        ];
        let v = choose(f.clone(), Selection::Best, 100.0, 10).unwrap();
        // 9 and 12 tie on validation: the lower complexity wins; the training reward does not.
        assert_eq!((v.best, v.chosen), (1, 1));
        // The reference's rule: the training reward alone.
        assert_eq!(choose(f, Selection::Train, 100.0, 10).unwrap().chosen, 2);
    }

    #[test]
    fn simplest_within_takes_the_shortest_front_member_near_the_best() {
        let front = vec![
            finalist(3, 50.0, 40.0, true),
            finalist(5, 80.0, 97.5, true),
            finalist(7, 85.0, 98.0, true),
            finalist(20, 99.0, 99.0, true),
            // Off the front: never chosen by the rule, however short.
            finalist(4, 70.0, 98.9, false),
        ];
        let pick = |pct: f64| choose(front.clone(), Selection::SimplestWithin(pct), 200.0, 10).unwrap().chosen;
        // 1% of a range of 200 is 2 points below the best 99: 97.5 qualifies.
        assert_eq!(pick(1.0), 1);
        // 0.5%: one point below, so 98 and 99 qualify; 98 is simpler.
        assert_eq!(pick(0.5), 2);
        assert_eq!(pick(0.0), 3);
        assert_eq!(pick(100.0), 0);
    }

    #[test]
    fn nan_validation_ranks_last() {
        let f = vec![finalist(3, 50.0, f64::NAN, true), finalist(5, 10.0, -1e9, true)];
        assert_eq!(choose(f, Selection::Best, 1.0, 10).unwrap().chosen, 1);
        assert_eq!(choose(Vec::new(), Selection::Best, 1.0, 10), Err(ChooseError::Empty));
    }
}
