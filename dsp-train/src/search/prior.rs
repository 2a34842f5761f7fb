//! Priors and in-situ constraints (docs/method.md sections 3 and 4): logit adjustments added to the
//! policy generator's output before each token is sampled. A constraint sets a logit to -inf,
//! so a violating token is never sampled: nothing is rejected afterwards.

use dsp_runtime::Op;

use super::library::{Library, LibraryToken};

pub use crate::config::{PriorConfig, SoftLength, SoftLengthForm};

/// The inverse of a unary op, if the library has a name for it.
pub fn inverse(op: Op) -> Option<Op> {
    match op {
        Op::Exp => Some(Op::Log),
        Op::Log => Some(Op::Exp),
        Op::Square => Some(Op::Sqrt),
        Op::Sqrt => Some(Op::Square),
        Op::Neg => Some(Op::Neg),
        Op::Sin | Op::Cos | Op::Abs | Op::Tanh | Op::Add | Op::Sub | Op::Mul | Op::Div => None,
    }
}

/// Whether `op` is trigonometric (`sin`, `cos`): what the no-nested-trig constraint counts.
pub fn is_trig(op: Op) -> bool {
    matches!(op, Op::Sin | Op::Cos)
}

/// A node whose operands are still being sampled.
#[derive(Clone, Copy, Debug)]
struct Open {
    token: u8,
    arity: u8,
    done: u8,
    first_child: Option<u8>,
}

/// One expression being sampled: what the priors, constraints and the generator's inputs
/// need to know about the partial tree.
#[derive(Clone, Debug)]
pub struct PartialTree {
    tokens: Vec<u8>,
    /// The path from the root to the next token's parent.
    open: Vec<Open>,
    /// Operands still missing: 1 before the first token, each token adds `arity - 1`.
    dangling: usize,
    open_trig: usize,
    has_input: bool,
}

impl Default for PartialTree {
    fn default() -> Self {
        PartialTree { tokens: Vec::new(), open: Vec::new(), dangling: 1, open_trig: 0, has_input: false }
    }
}

/// The generator's inputs for the next token: its parent and its left sibling.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct Relatives {
    /// The parent's library index; `None` for the root.
    pub parent: Option<u8>,
    /// The left sibling's library index when the next token is a second operand; else `None`.
    pub sibling: Option<u8>,
}

impl PartialTree {
    /// The tokens sampled so far, in prefix order, as library indices.
    pub fn tokens(&self) -> &[u8] {
        &self.tokens
    }

    /// Operands still missing (1 before the first token, 0 when complete).
    pub fn dangling(&self) -> usize {
        self.dangling
    }

    /// Whether the tokens form a whole expression (no operand missing).
    pub fn is_complete(&self) -> bool {
        self.dangling == 0
    }

    /// The next token's parent and left sibling, the generator's inputs for it.
    pub fn relatives(&self) -> Relatives {
        match self.open.last() {
            None => Relatives { parent: None, sibling: None },
            Some(top) => {
                Relatives { parent: Some(top.token), sibling: if top.done > 0 { top.first_child } else { None } }
            }
        }
    }

    /// Adds the next token.
    pub fn push(&mut self, library: &Library, token: u8) {
        if let Some(top) = self.open.last_mut() {
            if top.done == 0 && top.first_child.is_none() {
                top.first_child = Some(token);
            }
        }
        self.tokens.push(token);
        let t = library.token(token);
        self.dangling = self.dangling + t.arity() - 1;
        if matches!(t, LibraryToken::Input(_)) {
            self.has_input = true;
        }
        if t.arity() > 0 {
            if let LibraryToken::Op(op) = t {
                if is_trig(op) {
                    self.open_trig += 1;
                }
            }
            self.open.push(Open { token, arity: t.arity() as u8, done: 0, first_child: None });
            return;
        }
        // A terminal completes its subtree, and possibly its ancestors'.
        while let Some(top) = self.open.last_mut() {
            top.done += 1;
            if top.done < top.arity {
                break;
            }
            let finished = top.token;
            self.open.pop();
            if let LibraryToken::Op(op) = library.token(finished) {
                if is_trig(op) {
                    self.open_trig -= 1;
                }
            }
        }
    }
}

/// Precomputed per-library parts of the prior.
#[derive(Clone, Debug)]
pub struct Prior {
    config: PriorConfig,
    /// The uniform-arity adjustment of each token.
    arity_logits: Vec<f64>,
    arities: Vec<usize>,
    kinds: Vec<LibraryToken>,
}

impl Prior {
    /// The priors of `config` over the tokens of `library` (the uniform-arity adjustment computed
    /// once, here).
    pub fn new(library: &Library, config: PriorConfig) -> Prior {
        let arities: Vec<usize> = library.tokens().iter().map(|t| t.arity()).collect();
        let count = |k: usize| arities.iter().filter(|&&a| a == k).count() as f64;
        let arity_logits = arities.iter().map(|&a| if config.uniform_arity { -count(a).ln() } else { 0.0 }).collect();
        Prior { config, arity_logits, arities, kinds: library.tokens().to_vec() }
    }

    /// The priors and constraints this applies.
    pub fn config(&self) -> &PriorConfig {
        &self.config
    }

    /// Writes the logit adjustment of every token for the next position of `tree` into `out`:
    /// `-inf` where a constraint forbids the token.
    pub fn logits(&self, tree: &PartialTree, out: &mut [f64]) {
        let c = &self.config;
        let i = tree.tokens.len(); // tokens so far; the next is at 1-based position i + 1
        let dangling = tree.dangling();
        let completes = dangling == 1;
        let remaining = c.max_length.saturating_sub(i + 1); // tokens that may follow this one
        let parent = tree.relatives().parent.map(|p| self.kinds[usize::from(p)]);
        let soft = c.soft_length.map(|s| {
            let t = match s.form {
                SoftLengthForm::Dsp => (i + 1) as f64,
                SoftLengthForm::Reference => i as f64,
            };
            (t, -(t - s.loc).powi(2) / (2.0 * s.variance), s)
        });
        for (k, slot) in out.iter_mut().enumerate() {
            let arity = self.arities[k];
            let token = self.kinds[k];
            let mut logit = self.arity_logits[k];
            if let Some((t, adjust, s)) = soft {
                let penalized = match s.form {
                    SoftLengthForm::Dsp => {
                        (arity == 2 && t > s.loc)
                            || (arity == 0 && t < s.loc && (completes || !s.terminal_only_when_completing))
                    }
                    SoftLengthForm::Reference if i == 0 => false,
                    SoftLengthForm::Reference if t < s.loc => arity == 0 && completes,
                    SoftLengthForm::Reference => arity > 0,
                };
                if penalized {
                    logit += adjust;
                }
            }
            // Length: a terminal may not complete the tree before min_length; an op may not
            // leave more operands open than the remaining length can fill.
            let forbidden = (arity == 0 && completes && i + 1 < c.min_length)
                || (dangling - 1 + arity > remaining)
                || match (token, parent) {
                    (LibraryToken::Op(op), Some(LibraryToken::Op(p)))
                        if c.no_inverse_child && p.arity() == 1 && inverse(p) == Some(op) =>
                    {
                        true
                    }
                    (LibraryToken::Op(op), _) if c.no_nested_trig && is_trig(op) && tree.open_trig > 0 => true,
                    (LibraryToken::Const(_), _) if c.require_input && completes && !tree.has_input => true,
                    _ => false,
                };
            *slot = if forbidden { f64::NEG_INFINITY } else { logit };
        }
    }
}

#[cfg(test)]
mod tests {
    use rand::SeedableRng;
    use rand_chacha::ChaCha12Rng;

    use super::*;
    use crate::search::generator::Generator;

    fn library() -> Library {
        let ops: Vec<String> = ["add", "sub", "mul", "div", "sin", "cos", "exp", "log", "neg", "square", "sqrt"]
            .iter()
            .map(|s| s.to_string())
            .collect();
        Library::new(&ops, &[0.1, 1.0, 5.0], 4).unwrap()
    }

    fn config() -> PriorConfig {
        PriorConfig {
            uniform_arity: true,
            soft_length: Some(SoftLength {
                loc: 10.0,
                variance: 20.0,
                terminal_only_when_completing: true,
                form: SoftLengthForm::Dsp,
            }),
            min_length: 4,
            max_length: 30,
            no_inverse_child: true,
            no_nested_trig: true,
            require_input: true,
        }
    }

    /// The soft length prior alone, by hand: library `add`, `sin`, `s1` (indices 0, 1, 2),
    /// loc 10, sigma^2 5, so the adjustment at `t` is `-(t - 10)^2 / 10`.
    #[test]
    fn soft_length_forms_give_the_hand_computed_adjustments() {
        let ops: Vec<String> = vec!["add".into(), "sin".into()];
        let library = Library::new(&ops, &[], 1).unwrap();
        let logits = |form: SoftLengthForm, prefix: &[u8]| -> Vec<f64> {
            let config = PriorConfig {
                uniform_arity: false,
                soft_length: Some(SoftLength { loc: 10.0, variance: 5.0, terminal_only_when_completing: true, form }),
                min_length: 1,
                max_length: 64,
                no_inverse_child: false,
                no_nested_trig: false,
                require_input: false,
            };
            let prior = Prior::new(&library, config);
            let mut tree = PartialTree::default();
            for &t in prefix {
                tree.push(&library, t);
            }
            let mut out = vec![f64::NAN; library.len()];
            prior.logits(&tree, &mut out);
            out
        };
        let (add, sin) = (0u8, 1u8);
        let sins = |n: usize| vec![sin; n];
        // (prefix, [add, sin, s1] for the reference form, the same for dsp's form)
        let cases: [(Vec<u8>, [f64; 3], [f64; 3]); 5] = [
            // The first token: no adjustment in the reference (it has no initial prior); dsp's
            // position 1 penalizes the terminal that would complete the expression.
            (vec![], [0.0, 0.0, 0.0], [0.0, 0.0, -8.1]),
            // One token so far, a terminal would complete: t = 1 against position 2.
            (sins(1), [0.0, 0.0, -8.1], [0.0, 0.0, -6.4]),
            // A terminal would not complete: neither form penalizes it.
            (vec![add], [0.0, 0.0, 0.0], [0.0, 0.0, 0.0]),
            // Ten tokens so far: the reference reaches loc (adjustment -0 on every operator);
            // dsp's position 11 penalizes binary operators only.
            (sins(10), [-0.0, -0.0, 0.0], [-0.1, 0.0, 0.0]),
            // Twelve so far: -0.4 on unary and binary operators against -0.9 on binary ones.
            (sins(12), [-0.4, -0.4, 0.0], [-0.9, 0.0, 0.0]),
        ];
        for (prefix, reference, dsp) in cases {
            for (form, expected) in [(SoftLengthForm::Reference, reference), (SoftLengthForm::Dsp, dsp)] {
                let got = logits(form, &prefix);
                for (k, (g, e)) in got.iter().zip(expected).enumerate() {
                    assert!((g - e).abs() < 1e-12, "{form:?} after {} tokens, token {k}: {g} != {e}", prefix.len());
                }
            }
        }
    }

    #[test]
    fn a_small_sample_completes() {
        let library = library();
        let prior = Prior::new(&library, config());
        let mut rng = ChaCha12Rng::seed_from_u64(1);
        let generator = Generator::new(&library, 8, &mut rng);
        let samples = generator.sample(&library, &prior, 5, 1.0, &mut rng);
        for s in samples {
            assert!(s.tokens.len() >= 4 && s.tokens.len() <= 30, "{:?}", s.tokens);
        }
    }
}

#[cfg(test)]
mod sampled_tests {
    //! Properties over many samples: the constraints hold on every one, and the prior alone
    //! gives the distributions it is meant to.
    use rand::{Rng, SeedableRng};
    use rand_chacha::ChaCha12Rng;

    use super::*;
    use crate::search::generator::Generator;

    fn full_library() -> Library {
        let ops: Vec<String> = dsp_runtime::Op::ALL.iter().map(|o| o.name().to_string()).collect();
        Library::new(&ops, &[0.1, 1.0, 5.0], 3).unwrap()
    }

    fn paper_config() -> PriorConfig {
        PriorConfig {
            uniform_arity: true,
            soft_length: Some(SoftLength {
                loc: 10.0,
                variance: 20.0,
                terminal_only_when_completing: true,
                form: SoftLengthForm::Dsp,
            }),
            min_length: 4,
            max_length: 30,
            no_inverse_child: true,
            no_nested_trig: true,
            require_input: true,
        }
    }

    /// Parent (by position) of every token of a prefix sequence.
    fn parents(library: &Library, tokens: &[u8]) -> Vec<Option<usize>> {
        let mut out = Vec::new();
        let mut open: Vec<(usize, usize)> = Vec::new(); // (position, operands still missing)
        for (i, &t) in tokens.iter().enumerate() {
            out.push(open.last().map(|o| o.0));
            if let Some(top) = open.last_mut() {
                top.1 -= 1;
            }
            while open.last().is_some_and(|o| o.1 == 0) {
                open.pop();
            }
            let arity = library.arity(t);
            if arity > 0 {
                open.push((i, arity));
            }
        }
        out
    }

    #[test]
    fn constraints_hold_on_every_sample() {
        let library = full_library();
        let prior = Prior::new(&library, paper_config());
        let mut rng = ChaCha12Rng::seed_from_u64(11);
        let mut generator = Generator::new(&library, 16, &mut rng);
        // Random weights, far from the prior, so that constraints are what keeps samples valid.
        for p in generator.params_mut() {
            *p = rng.gen_range(-2.0..2.0);
        }
        let samples = generator.sample(&library, &prior, 20_000, 1.0, &mut rng);
        for s in &samples {
            let t = &s.tokens;
            assert!((4..=30).contains(&t.len()), "length {}: {t:?}", t.len());
            let expr = library.expr(t); // panics unless a valid expression
            assert!(expr.terms().iter().any(|x| matches!(x, dsp_codegen::Term::Input(_))), "no input: {t:?}");
            let parent = parents(&library, t);
            for (i, &tok) in t.iter().enumerate() {
                let LibraryToken::Op(op) = library.token(tok) else {
                    continue;
                };
                if let Some(p) = parent[i] {
                    if let LibraryToken::Op(po) = library.token(t[p]) {
                        assert!(!(po.arity() == 1 && inverse(po) == Some(op)), "{po}({op}(...)) in {t:?}");
                    }
                }
                if is_trig(op) {
                    let mut a = parent[i];
                    while let Some(p) = a {
                        assert!(
                            !matches!(library.token(t[p]), LibraryToken::Op(o) if is_trig(o)),
                            "nested trig in {t:?}"
                        );
                        a = parent[p];
                    }
                }
            }
        }
    }

    #[test]
    fn the_uniform_arity_prior_makes_arities_equally_likely() {
        let library = full_library();
        // Only the arity prior: the first token's arity is uniform over {0, 1, 2}.
        let config = PriorConfig {
            soft_length: None,
            min_length: 1,
            max_length: 256,
            no_inverse_child: false,
            no_nested_trig: false,
            require_input: false,
            ..paper_config()
        };
        let prior = Prior::new(&library, config);
        let mut rng = ChaCha12Rng::seed_from_u64(5);
        let generator = Generator::new(&library, 8, &mut rng);
        let n = 30_000;
        let samples = generator.sample(&library, &prior, n, 1.0, &mut rng);
        let mut counts = [0usize; 3];
        for s in &samples {
            counts[library.arity(s.tokens[0])] += 1;
        }
        for c in counts {
            let share = c as f64 / n as f64;
            assert!((share - 1.0 / 3.0).abs() < 0.015, "arity shares {counts:?}");
        }
    }

    /// The exact length distribution the prior induces, by dynamic programming over
    /// (position, operands missing): with only the arity prior, the soft length prior and the
    /// length constraints, the next token's arity depends on nothing else.
    fn length_distribution(library: &Library, prior: &Prior, max: usize) -> Vec<f64> {
        let by_arity: Vec<Vec<u8>> =
            (0..3).map(|a| (0..library.len() as u8).filter(|&t| library.arity(t) == a).collect()).collect();
        let mut mass = vec![vec![0.0; max + 2]; max + 1]; // mass[i][d]: i tokens placed, d missing
        mass[0][1] = 1.0;
        let mut lengths = vec![0.0; max + 1];
        let mut adjust = vec![0.0; library.len()];
        for i in 0..max {
            for d in 1..=max {
                let p = mass[i][d];
                if p == 0.0 {
                    continue;
                }
                // A tree with i tokens and d missing operands: binaries, one unary if the parity
                // needs it, then terminals.
                let mut tree = PartialTree::default();
                let (x, u, b) = (by_arity[0][0], by_arity[1][0], by_arity[2][0]);
                let unary = (i + d - 1) % 2;
                let binaries = (i + d - 1 - unary) / 2;
                for _ in 0..binaries {
                    tree.push(library, b);
                }
                for _ in 0..unary {
                    tree.push(library, u);
                }
                for _ in 0..i - binaries - unary {
                    tree.push(library, x);
                }
                assert_eq!((tree.tokens().len(), tree.dangling()), (i, d));
                prior.logits(&tree, &mut adjust);
                let max_logit = adjust.iter().copied().fold(f64::NEG_INFINITY, f64::max);
                let weights: Vec<f64> = adjust.iter().map(|l| (l - max_logit).exp()).collect();
                let total: f64 = weights.iter().sum();
                for (a, tokens) in by_arity.iter().enumerate() {
                    let pa: f64 = tokens.iter().map(|&t| weights[usize::from(t)]).sum::<f64>() / total;
                    let nd = d + a - 1;
                    if nd == 0 {
                        lengths[i + 1] += p * pa;
                    } else {
                        mass[i + 1][nd] += p * pa;
                    }
                }
            }
        }
        lengths
    }

    #[test]
    fn sampled_lengths_follow_the_distribution_the_prior_defines() {
        let library = full_library();
        for soft in [
            Some(SoftLength {
                loc: 10.0,
                variance: 20.0,
                terminal_only_when_completing: false,
                form: SoftLengthForm::Dsp,
            }),
            Some(SoftLength {
                loc: 10.0,
                variance: 5.0,
                terminal_only_when_completing: true,
                form: SoftLengthForm::Dsp,
            }),
            Some(SoftLength {
                loc: 10.0,
                variance: 5.0,
                terminal_only_when_completing: true,
                form: SoftLengthForm::Reference,
            }),
            None,
        ] {
            let config = PriorConfig {
                soft_length: soft,
                no_inverse_child: false,
                no_nested_trig: false,
                require_input: false,
                ..paper_config()
            };
            let prior = Prior::new(&library, config);
            let exact = length_distribution(&library, &prior, 30);
            assert!((exact.iter().sum::<f64>() - 1.0).abs() < 1e-9);
            let mut rng = ChaCha12Rng::seed_from_u64(9);
            let generator = Generator::new(&library, 8, &mut rng);
            let n = 40_000;
            let mut counts = vec![0usize; 31];
            for s in generator.sample(&library, &prior, n, 1.0, &mut rng) {
                counts[s.tokens.len()] += 1;
            }
            let tv: f64 = counts.iter().zip(&exact).map(|(&c, &p)| (c as f64 / n as f64 - p).abs()).sum::<f64>() / 2.0;
            assert!(tv < 0.02, "{soft:?}: total variation {tv} between sampled and exact length distributions");
        }
    }
}
