//! The complexity front: for each complexity, the best expression a run has scored, by
//! training reward. A control engineer picks the shortest policy that does the job from it
//! (docs/training.md, "The front").
//!
//! The complexity of an expression is its number of tokens after simplification (like terms
//! collected, constants folded: [`super::simplify`]), so that `s2 + s2` and `2*s2` count the
//! same; without `add`, `sub` and `mul` in the library nothing is simplified and the sampled
//! length counts.
//!
//! At equal reward the member with fewer divisions is kept: a division is where a policy
//! switches (CartPole's `5/(s3 + s4)` is a bang-bang controller whose linearization tells
//! nothing), and a control engineer wants the smooth policy when it does as well.
//!
//! A run's front is as deterministic as its hall of fame: scoring never stops early on an
//! expression that could still enter the front ([`Front::bar`] caps the screening threshold).

use serde::{Deserialize, Serialize};

use dsp_runtime::Op;

use super::library::{Library, LibraryToken};
use super::simplify;

/// One member of a front.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Member {
    /// The expression in prefix order, as indices into the run's library.
    pub tokens: Vec<u8>,
    /// Mean return over the training episodes.
    pub reward: f64,
    /// Tokens after simplification.
    pub complexity: usize,
    /// Division operators in the expression as sampled.
    pub divisions: usize,
}

/// The best expression at each complexity.
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct Front {
    /// By complexity, ascending, at most one per complexity.
    pub members: Vec<Member>,
}

impl Front {
    /// The reward an expression of `complexity` must beat to enter: the member's at that
    /// complexity, or minus infinity where there is none.
    pub fn bar(&self, complexity: usize) -> f64 {
        self.at(complexity).map_or(f64::NEG_INFINITY, |m| m.reward)
    }

    fn at(&self, complexity: usize) -> Option<&Member> {
        self.members.binary_search_by_key(&complexity, |m| m.complexity).ok().map(|i| &self.members[i])
    }

    /// Offers a scored expression with `divisions` division operators; returns whether the
    /// front changed. At equal reward the one with fewer divisions wins, and at equal
    /// divisions the member already there stays (offers come in a deterministic order).
    pub fn offer(&mut self, tokens: &[u8], reward: f64, complexity: usize, divisions: usize) -> bool {
        let member = Member { tokens: tokens.to_vec(), reward, complexity, divisions };
        match self.members.binary_search_by_key(&complexity, |m| m.complexity) {
            Ok(i)
                if self.members[i].reward < reward
                    || self.members[i].reward == reward && divisions < self.members[i].divisions =>
            {
                self.members[i] = member;
                true
            }
            Ok(_) => false,
            Err(i) => {
                self.members.insert(i, member);
                true
            }
        }
    }

    /// The fronts of several runs as one: at each complexity the best, the earlier run's at
    /// equal reward.
    pub fn merge<'a>(fronts: impl IntoIterator<Item = &'a Front>) -> Front {
        let mut merged = Front::default();
        for front in fronts {
            for m in &front.members {
                merged.offer(&m.tokens, m.reward, m.complexity, m.divisions);
            }
        }
        merged
    }
}

/// How many division operators a token sequence of `library` has.
pub fn divisions(library: &Library, tokens: &[u8]) -> usize {
    let div = library.index_of(LibraryToken::Op(Op::Div));
    tokens.iter().filter(|&&t| Some(t) == div).count()
}

/// How complex an expression of `library` tokens is: its tokens after simplification.
pub fn complexity(library: &Library, tokens: &[u8]) -> usize {
    readable(library, &library.expr(tokens)).terms().len()
}

/// `expr` as its complexity counts it: simplified, if the library can simplify.
pub fn readable(library: &Library, expr: &dsp_codegen::Expr) -> dsp_codegen::Expr {
    if library.simplifies() { simplify::simplify(expr) } else { expr.clone() }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_front_keeps_the_best_at_each_complexity() {
        let mut f = Front::default();
        assert!(f.offer(&[1], 1.0, 1, 0));
        assert!(f.offer(&[2, 3, 4], 5.0, 3, 1));
        assert!(!f.offer(&[5, 6, 7], 5.0, 3, 1), "a tie keeps the member already there");
        assert!(f.offer(&[5, 6, 7], 5.0, 3, 0), "at equal reward, fewer divisions win");
        assert!(!f.offer(&[2, 3, 4], 5.0, 3, 1));
        assert!(f.offer(&[8, 9, 10], 6.0, 3, 2), "a better reward wins, divisions or not");
        assert!(f.offer(&[1, 2], 0.5, 2, 0));
        assert_eq!(f.members.iter().map(|m| m.complexity).collect::<Vec<_>>(), [1, 2, 3]);
        assert_eq!(f.members[2].tokens, [8, 9, 10]);
        assert_eq!(f.bar(3), 6.0);
        assert_eq!(f.bar(4), f64::NEG_INFINITY);
    }

    #[test]
    fn merging_prefers_the_earlier_front_at_equal_reward() {
        let mut a = Front::default();
        a.offer(&[1], 2.0, 1, 0);
        let mut b = Front::default();
        b.offer(&[2], 2.0, 1, 0);
        b.offer(&[3, 4, 5], 3.0, 3, 0);
        let m = Front::merge([&a, &b]);
        assert_eq!(m.members.len(), 2);
        assert_eq!(m.members[0].tokens, [1]);
        assert_eq!(m.members[1].tokens, [3, 4, 5]);
    }
}
