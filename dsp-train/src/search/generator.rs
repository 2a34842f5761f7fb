//! The policy generator (docs/method.md section 2): a single-layer LSTM whose input at each step is
//! the one-hot parent and sibling of the node being sampled, followed by a linear layer to one
//! logit per library token. Sampling is batched and autoregressive; gradients are computed by
//! hand-written backpropagation through time (checked against finite differences in the tests).
//!
//! The cell is TensorFlow's `LSTMCell` as the reference uses it: gates in the order
//! input, candidate, forget, output; a forget bias of 1 added inside the cell; no peepholes.
//! Initialization follows the reference too: the LSTM's weights and biases start at zero and the
//! output layer's weights are Glorot-uniform, so the first distribution is the prior alone while
//! the output weights still carry gradient into the cell.

use rand::Rng;
use rand_chacha::ChaCha12Rng;
use rayon::prelude::*;

use super::library::Library;
use super::prior::{PartialTree, Prior, Relatives};

/// Sizes and the parameter layout.
#[derive(Clone, Debug, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
struct Shape {
    hidden: usize,
    tokens: usize,
    /// Parent one-hot slots: one per library token with operands, plus "empty".
    parent_slots: usize,
    /// Sibling one-hot slots: one per library token, plus "empty".
    sibling_slots: usize,
}

impl Shape {
    fn gates(&self) -> usize {
        4 * self.hidden
    }
    fn inputs(&self) -> usize {
        self.parent_slots + self.sibling_slots
    }
    // Offsets of the parameter blocks in the flat parameter vector.
    fn wx(&self) -> usize {
        0
    }
    fn wh(&self) -> usize {
        self.inputs() * self.gates()
    }
    fn bias(&self) -> usize {
        self.wh() + self.hidden * self.gates()
    }
    fn wo(&self) -> usize {
        self.bias() + self.gates()
    }
    fn bo(&self) -> usize {
        self.wo() + self.hidden * self.tokens
    }
    fn len(&self) -> usize {
        self.bo() + self.tokens
    }
}

/// The LSTM generator's parameters and what it needs to encode its inputs.
#[derive(Clone, Debug, serde::Serialize, serde::Deserialize)]
pub struct Generator {
    shape: Shape,
    /// `[Wx (inputs x 4H) | Wh (H x 4H) | b (4H) | Wo (H x L) | bo (L)]`, each row-major with
    /// the gate or token index fastest, so every inner loop runs over contiguous memory.
    params: Vec<f64>,
    /// The parent slot of each token (`parent_slots - 1` for terminals, which are never parents).
    parent_slot: Vec<usize>,
}

/// A sampled expression.
#[derive(Clone, Debug, PartialEq)]
pub struct Sample {
    /// The expression in prefix order, as indices into the [`super::library::Library`].
    pub tokens: Vec<u8>,
    /// The discounted entropy `sum_t gamma^t H_t` of the distributions it was sampled from.
    pub entropy: f64,
}

fn sigmoid(x: f64) -> f64 {
    1.0 / (1.0 + (-x).exp())
}

/// `tanh` through one `exp`: the generator's numbers need determinism, not the last ulp, and
/// the platform's `tanh` costs several times an `exp`.
fn tanh(x: f64) -> f64 {
    2.0 * sigmoid(2.0 * x) - 1.0
}

/// Where [`Generator::cell`] stores the input, forget, cell and output gate activations.
type GateOutputs<'a> = (&'a mut [f64], &'a mut [f64], &'a mut [f64], &'a mut [f64]);

/// One step's cell values, kept for backpropagation.
#[derive(Clone, Debug)]
struct CellTrace {
    parent: usize,
    sibling: usize,
    i: Vec<f64>,
    g: Vec<f64>,
    f: Vec<f64>,
    o: Vec<f64>,
    c: Vec<f64>,
    h: Vec<f64>,
    probs: Vec<f64>,
    log_probs: Vec<f64>,
    entropy: f64,
}

/// One term of a loss: `nll_weight * (-log p(tokens)) - entropy_weight * sum_t gamma^t H_t`.
#[derive(Clone, Copy, Debug)]
pub struct GradientTerm<'a> {
    /// The expression, as sampled.
    pub tokens: &'a [u8],
    /// The weight of its negative log-likelihood: the policy gradient's advantage share.
    pub nll_weight: f64,
    /// The weight of its discounted entropy, which the loss subtracts.
    pub entropy_weight: f64,
}

/// One term's backward pass: the forward trace, and per step `t` the derivatives with respect to
/// the logits (`dz_out[t * L..]`) and to the gate pre-activations (`dz[t * 4H..]`).
struct Backward {
    steps: Vec<CellTrace>,
    dz_out: Vec<f64>,
    dz: Vec<f64>,
}

impl Generator {
    /// A generator for `library` with `hidden` LSTM units, initialized as the reference does.
    pub fn new(library: &Library, hidden: usize, rng: &mut ChaCha12Rng) -> Generator {
        let tokens = library.len();
        let mut parent_slot = vec![0; tokens];
        let mut next = 0;
        for (k, t) in library.tokens().iter().enumerate() {
            if t.arity() > 0 {
                parent_slot[k] = next;
                next += 1;
            }
        }
        let parent_slots = next + 1;
        for (k, t) in library.tokens().iter().enumerate() {
            if t.arity() == 0 {
                parent_slot[k] = parent_slots - 1;
            }
        }
        let shape = Shape { hidden, tokens, parent_slots, sibling_slots: tokens + 1 };
        let mut params = vec![0.0; shape.len()];
        let limit = (6.0 / (hidden + tokens) as f64).sqrt();
        for w in &mut params[shape.wo()..shape.bo()] {
            *w = rng.gen_range(-limit..limit);
        }
        Generator { shape, params, parent_slot }
    }

    /// Every weight and bias in one vector, `[Wx | Wh | b | Wo | bo]`, each row-major with the
    /// gate or token index fastest (what the optimizer steps and a checkpoint stores).
    pub fn params(&self) -> &[f64] {
        &self.params
    }

    /// The parameters to change in place (the optimizer's step, a restored checkpoint).
    pub fn params_mut(&mut self) -> &mut [f64] {
        &mut self.params
    }

    /// The number of LSTM units (H).
    pub fn hidden(&self) -> usize {
        self.shape.hidden
    }

    fn input_slots(&self, r: Relatives) -> (usize, usize) {
        let parent = r.parent.map_or(self.shape.parent_slots - 1, |p| self.parent_slot[usize::from(p)]);
        let sibling = r.sibling.map_or(self.shape.tokens, usize::from);
        (parent, self.shape.parent_slots + sibling)
    }

    /// Gate pre-activations for input slots `(p, s)` and previous hidden state `h`, into `z`.
    fn preactivations(&self, (p, s): (usize, usize), h: &[f64], z: &mut [f64]) {
        let g = self.shape.gates();
        let (wx, wh, b) = (self.shape.wx(), self.shape.wh(), self.shape.bias());
        let rows = (&self.params[wx + p * g..wx + (p + 1) * g], &self.params[wx + s * g..wx + (s + 1) * g]);
        for (k, zk) in z.iter_mut().enumerate() {
            *zk = rows.0[k] + rows.1[k] + self.params[b + k];
        }
        for (j, &hj) in h.iter().enumerate() {
            if hj != 0.0 {
                let row = &self.params[wh + j * g..wh + (j + 1) * g];
                for (zk, w) in z.iter_mut().zip(row) {
                    *zk += hj * w;
                }
            }
        }
    }

    /// Applies the cell to pre-activations `z`, updating `c` and `h` in place; stores the gate
    /// activations in `gates_out` when given (for backpropagation).
    fn cell(&self, z: &[f64], c: &mut [f64], h: &mut [f64], gates_out: Option<GateOutputs<'_>>) {
        let n = self.shape.hidden;
        let mut store = gates_out;
        for j in 0..n {
            let i = sigmoid(z[j]);
            let g = tanh(z[n + j]);
            let f = sigmoid(z[2 * n + j] + 1.0);
            let o = sigmoid(z[3 * n + j]);
            c[j] = f * c[j] + i * g;
            h[j] = o * tanh(c[j]);
            if let Some((si, sg, sf, so)) = store.as_mut() {
                si[j] = i;
                sg[j] = g;
                sf[j] = f;
                so[j] = o;
            }
        }
    }

    /// Logits of the output layer for hidden state `h`, into `out`.
    fn output(&self, h: &[f64], out: &mut [f64]) {
        let l = self.shape.tokens;
        let (wo, bo) = (self.shape.wo(), self.shape.bo());
        out.copy_from_slice(&self.params[bo..bo + l]);
        for (j, &hj) in h.iter().enumerate() {
            if hj != 0.0 {
                let row = &self.params[wo + j * l..wo + (j + 1) * l];
                for (o, w) in out.iter_mut().zip(row) {
                    *o += hj * w;
                }
            }
        }
    }

    /// Samples `count` complete expressions. Batched: all trees advance one token per step,
    /// in parallel in the current rayon pool. Each draw takes one `u64` from `rng` at the
    /// position it has in the serial order (tree by tree within a step, step by step), so the
    /// samples and the stream's final position are the same whatever the number of threads.
    /// `gamma` discounts the entropies reported with each sample.
    pub fn sample(
        &self,
        library: &Library,
        prior: &Prior,
        count: usize,
        gamma: f64,
        rng: &mut ChaCha12Rng,
    ) -> Vec<Sample> {
        let n = self.shape.hidden;
        let mut trees: Vec<Sampling> = (0..count)
            .map(|_| Sampling {
                tree: PartialTree::default(),
                h: vec![0.0; n],
                c: vec![0.0; n],
                entropy: 0.0,
                draw: None,
            })
            .collect();
        let mut discount = 1.0;
        loop {
            // Each active tree's place in this step's draws.
            let base = rng.get_word_pos();
            let mut active = 0u128;
            for t in &mut trees {
                t.draw = (!t.tree.is_complete()).then(|| {
                    active += 1;
                    base + WORDS_PER_DRAW * (active - 1)
                });
            }
            if active == 0 {
                break;
            }
            let scratch = || Scratch::new(&self.shape);
            let stream: &ChaCha12Rng = rng;
            trees.par_iter_mut().with_min_len(8).for_each_init(scratch, |scratch, t| {
                let Some(position) = t.draw else { return };
                self.preactivations(self.input_slots(t.tree.relatives()), &t.h, &mut scratch.z);
                self.cell(&scratch.z, &mut t.c, &mut t.h, None);
                self.output(&t.h, &mut scratch.logits);
                prior.logits(&t.tree, &mut scratch.adjust);
                let mut draw = rng_at(stream, position);
                let (token, h) = sample_categorical(&scratch.logits, &scratch.adjust, &mut scratch.weights, &mut draw);
                t.entropy += discount * h;
                t.tree.push(library, token as u8);
            });
            rng.set_word_pos(base + WORDS_PER_DRAW * active);
            discount *= gamma;
        }
        trees.into_iter().map(|t| Sample { tokens: t.tree.tokens().to_vec(), entropy: t.entropy }).collect()
    }

    /// Replays the sampling of `tokens`, keeping what backpropagation needs.
    fn trace(&self, library: &Library, prior: &Prior, tokens: &[u8]) -> Vec<CellTrace> {
        let n = self.shape.hidden;
        let l = self.shape.tokens;
        let mut tree = PartialTree::default();
        let mut h = vec![0.0; n];
        let mut c = vec![0.0; n];
        let mut z = vec![0.0; self.shape.gates()];
        let mut logits = vec![0.0; l];
        let mut adjust = vec![0.0; l];
        let mut steps = Vec::with_capacity(tokens.len());
        for &token in tokens {
            let (parent, sibling) = self.input_slots(tree.relatives());
            self.preactivations((parent, sibling), &h, &mut z);
            let (mut i, mut g, mut f, mut o) = (vec![0.0; n], vec![0.0; n], vec![0.0; n], vec![0.0; n]);
            self.cell(&z, &mut c, &mut h, Some((&mut i, &mut g, &mut f, &mut o)));
            self.output(&h, &mut logits);
            prior.logits(&tree, &mut adjust);
            let (probs, log_probs, entropy) = softmax_with_entropy(&logits, &adjust);
            steps.push(CellTrace {
                parent,
                sibling,
                i,
                g,
                f,
                o,
                c: c.clone(),
                h: h.clone(),
                probs,
                log_probs,
                entropy,
            });
            tree.push(library, token);
        }
        steps
    }

    /// `-log p(tokens)` and the discounted entropy `sum_t gamma^t H_t` of one expression.
    pub fn neglogp_and_entropy(&self, library: &Library, prior: &Prior, tokens: &[u8], gamma: f64) -> (f64, f64) {
        let steps = self.trace(library, prior, tokens);
        let mut nlp = 0.0;
        let mut entropy = 0.0;
        let mut weight = 1.0;
        for (s, &a) in steps.iter().zip(tokens) {
            nlp -= s.log_probs[usize::from(a)];
            entropy += weight * s.entropy;
            weight *= gamma;
        }
        (nlp, entropy)
    }

    /// Adds to `grad` the gradient of the sum of `terms` with respect to the parameters.
    ///
    /// The expressions' backward passes run in parallel in the current rayon pool, and so does
    /// the accumulation, split by rows of the parameter layout. Every parameter still receives
    /// its additions in one order, term by term and within a term from the last step to the
    /// first, so `grad` is the same bit for bit whatever the number of threads.
    pub fn accumulate_gradients(
        &self,
        library: &Library,
        prior: &Prior,
        terms: &[GradientTerm<'_>],
        gamma: f64,
        grad: &mut [f64],
    ) {
        let sh = &self.shape;
        let (n, l, g, inputs) = (sh.hidden, sh.tokens, sh.gates(), sh.inputs());
        let passes: Vec<Backward> = terms.par_iter().map(|term| self.backward(library, prior, term, gamma)).collect();
        // `[Wx | Wh | b]` are rows of `4H`, `[Wo | bo]` rows of `L`: see `Generator::params`.
        let (cell, output) = grad[..sh.len()].split_at_mut(sh.wo());
        rayon::join(
            || {
                cell.par_chunks_mut(g).enumerate().for_each(|(r, row)| {
                    for pass in &passes {
                        for t in (0..pass.steps.len()).rev() {
                            let s = &pass.steps[t];
                            let dz = &pass.dz[t * g..(t + 1) * g];
                            if r < inputs {
                                if s.parent == r || s.sibling == r {
                                    row.iter_mut().zip(dz).for_each(|(w, d)| *w += d);
                                }
                            } else if r < inputs + n {
                                let hp = if t > 0 { pass.steps[t - 1].h[r - inputs] } else { 0.0 };
                                row.iter_mut().zip(dz).for_each(|(w, d)| *w += hp * d);
                            } else {
                                row.iter_mut().zip(dz).for_each(|(w, d)| *w += d);
                            }
                        }
                    }
                });
            },
            || {
                output.par_chunks_mut(l).enumerate().for_each(|(j, row)| {
                    for pass in &passes {
                        for t in (0..pass.steps.len()).rev() {
                            let dz_out = &pass.dz_out[t * l..(t + 1) * l];
                            if j < n {
                                let hj = pass.steps[t].h[j];
                                row.iter_mut().zip(dz_out).for_each(|(w, d)| *w += hj * d);
                            } else {
                                row.iter_mut().zip(dz_out).for_each(|(w, d)| *w += d);
                            }
                        }
                    }
                });
            },
        );
    }

    /// One term's backward pass through time: its trace and, per step, the term's derivatives
    /// with respect to the output logits and the gate pre-activations. Reads only the
    /// parameters, so terms can run in parallel.
    fn backward(&self, library: &Library, prior: &Prior, term: &GradientTerm<'_>, gamma: f64) -> Backward {
        let sh = &self.shape;
        let (n, l, gsz) = (sh.hidden, sh.tokens, sh.gates());
        let tokens = term.tokens;
        let steps = self.trace(library, prior, tokens);
        let mut dz_out_all = vec![0.0; steps.len() * l];
        let mut dz_all = vec![0.0; steps.len() * gsz];
        let mut dh_next = vec![0.0; n];
        let mut dc_next = vec![0.0; n];
        let mut dh = vec![0.0; n];
        let zeros = vec![0.0; n];
        for t in (0..steps.len()).rev() {
            let s = &steps[t];
            let a = usize::from(tokens[t]);
            let coeff = term.entropy_weight * gamma.powi(t as i32);
            let dz_out = &mut dz_out_all[t * l..(t + 1) * l];
            // d/dz of nll_weight * (-log p_a) - coeff * H, over the tokens the prior allows.
            for (k, slot) in dz_out.iter_mut().enumerate() {
                let p = s.probs[k];
                let mut d = term.nll_weight * (p - if k == a { 1.0 } else { 0.0 });
                if p > 0.0 {
                    d += coeff * p * (s.log_probs[k] + s.entropy);
                }
                *slot = d;
            }
            // Through the output layer.
            for (j, dh_j) in dh.iter_mut().enumerate() {
                let wrow = &self.params[sh.wo() + j * l..sh.wo() + (j + 1) * l];
                *dh_j = wrow.iter().zip(dz_out.iter()).fold(dh_next[j], |acc, (w, d)| acc + w * d);
            }
            // Through the cell.
            let dz = &mut dz_all[t * gsz..(t + 1) * gsz];
            let c_prev: &[f64] = if t > 0 { &steps[t - 1].c } else { &zeros };
            for j in 0..n {
                let tc = tanh(s.c[j]);
                let d_o = dh[j] * tc;
                let dc = dh[j] * s.o[j] * (1.0 - tc * tc) + dc_next[j];
                let d_i = dc * s.g[j];
                let d_g = dc * s.i[j];
                let d_f = dc * c_prev[j];
                dc_next[j] = dc * s.f[j];
                dz[j] = d_i * s.i[j] * (1.0 - s.i[j]);
                dz[n + j] = d_g * (1.0 - s.g[j] * s.g[j]);
                dz[2 * n + j] = d_f * s.f[j] * (1.0 - s.f[j]);
                dz[3 * n + j] = d_o * s.o[j] * (1.0 - s.o[j]);
            }
            for (j, dh_j) in dh_next.iter_mut().enumerate() {
                let wrow = &self.params[sh.wh() + j * gsz..sh.wh() + (j + 1) * gsz];
                *dh_j = wrow.iter().zip(dz.iter()).fold(0.0, |acc, (w, d)| acc + w * d);
            }
        }
        Backward { steps, dz_out: dz_out_all, dz: dz_all }
    }
}

/// Softmax of `logits + adjust` (entries with `adjust = -inf` get probability 0), its logs, and
/// its entropy (`0 log 0 = 0`).
fn softmax_with_entropy(logits: &[f64], adjust: &[f64]) -> (Vec<f64>, Vec<f64>, f64) {
    let z: Vec<f64> = logits.iter().zip(adjust).map(|(a, b)| a + b).collect();
    let max = z.iter().copied().fold(f64::NEG_INFINITY, f64::max);
    let sum: f64 = z.iter().map(|&v| (v - max).exp()).sum();
    let log_sum = sum.ln() + max;
    let log_probs: Vec<f64> = z.iter().map(|&v| v - log_sum).collect();
    let probs: Vec<f64> = log_probs.iter().map(|&lp| lp.exp()).collect();
    let entropy = -probs.iter().zip(&log_probs).filter(|(p, _)| **p > 0.0).map(|(p, lp)| p * lp).sum::<f64>();
    (probs, log_probs, entropy)
}

/// A tree being sampled: its LSTM state, its discounted entropy so far, and where this step's
/// draw comes from in the run's stream (`None` once the tree is complete).
struct Sampling {
    tree: PartialTree,
    h: Vec<f64>,
    c: Vec<f64>,
    entropy: f64,
    draw: Option<u128>,
}

/// One thread's buffers for a sampling step.
struct Scratch {
    z: Vec<f64>,
    logits: Vec<f64>,
    adjust: Vec<f64>,
    weights: Vec<f64>,
}

impl Scratch {
    fn new(shape: &Shape) -> Scratch {
        let l = shape.tokens;
        Scratch { z: vec![0.0; shape.gates()], logits: vec![0.0; l], adjust: vec![0.0; l], weights: vec![0.0; l] }
    }
}

/// 32-bit words of the ChaCha stream one draw takes: `gen::<f64>()` reads one `u64`.
const WORDS_PER_DRAW: u128 = 2;

/// A copy of `rng` positioned at `word`.
fn rng_at(rng: &ChaCha12Rng, word: u128) -> ChaCha12Rng {
    let mut r = rng.clone();
    r.set_word_pos(word);
    r
}

/// Draws an index from the softmax of `logits + adjust` by inverting its cumulative sum;
/// returns it with the distribution's entropy.
fn sample_categorical(logits: &[f64], adjust: &[f64], weights: &mut [f64], rng: &mut ChaCha12Rng) -> (usize, f64) {
    let mut max = f64::NEG_INFINITY;
    for (w, (a, b)) in weights.iter_mut().zip(logits.iter().zip(adjust)) {
        *w = a + b;
        max = max.max(*w);
    }
    let mut sum = 0.0;
    for w in weights.iter_mut() {
        *w = (*w - max).exp();
        sum += *w;
    }
    // H = log(sum) - sum_k w_k (z_k - max) / sum, with w_k = exp(z_k - max).
    let mut weighted = 0.0;
    for (w, (a, b)) in weights.iter().zip(logits.iter().zip(adjust)) {
        if *w > 0.0 {
            weighted += w * (a + b - max);
        }
    }
    let entropy = sum.ln() - weighted / sum;
    let target = rng.r#gen::<f64>() * sum;
    let mut acc = 0.0;
    let mut last_allowed = 0;
    for (k, &w) in weights.iter().enumerate() {
        if w > 0.0 {
            acc += w;
            last_allowed = k;
            if target < acc {
                return (k, entropy);
            }
        }
    }
    (last_allowed, entropy)
}

/// Adam as TensorFlow's `AdamOptimizer` applies it (the reference's optimizer).
#[derive(Clone, Debug, serde::Serialize, serde::Deserialize)]
pub struct Adam {
    /// The step size (alpha), before the bias correction of each step.
    pub learning_rate: f64,
    m: Vec<f64>,
    v: Vec<f64>,
    t: u64,
}

impl Adam {
    const BETA1: f64 = 0.9;
    const BETA2: f64 = 0.999;
    const EPSILON: f64 = 1e-8;

    /// An optimizer for `size` parameters, its moment estimates at zero.
    pub fn new(size: usize, learning_rate: f64) -> Adam {
        Adam { learning_rate, m: vec![0.0; size], v: vec![0.0; size], t: 0 }
    }

    /// One step of gradient descent on `params` along `grad`.
    pub fn step(&mut self, params: &mut [f64], grad: &[f64]) {
        self.t += 1;
        let t = self.t as i32;
        let lr = self.learning_rate * (1.0 - Self::BETA2.powi(t)).sqrt() / (1.0 - Self::BETA1.powi(t));
        for ((p, g), (m, v)) in params.iter_mut().zip(grad).zip(self.m.iter_mut().zip(self.v.iter_mut())) {
            *m = Self::BETA1 * *m + (1.0 - Self::BETA1) * g;
            *v = Self::BETA2 * *v + (1.0 - Self::BETA2) * g * g;
            *p -= lr * *m / (v.sqrt() + Self::EPSILON);
        }
    }
}

#[cfg(test)]
mod tests {
    use rand::SeedableRng;

    use super::*;
    use crate::search::prior::{PriorConfig, SoftLength, SoftLengthForm};

    fn setup() -> (Library, Prior, Generator) {
        let ops: Vec<String> =
            ["add", "sub", "mul", "div", "sin", "cos", "exp", "log"].iter().map(|s| s.to_string()).collect();
        let library = Library::new(&ops, &[0.1, 1.0, 5.0], 3).unwrap();
        let config = PriorConfig {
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
        };
        let prior = Prior::new(&library, config);
        let mut rng = ChaCha12Rng::seed_from_u64(7);
        let mut generator = Generator::new(&library, 8, &mut rng);
        // Non-zero everywhere so that every parameter's gradient is exercised.
        for p in generator.params_mut() {
            *p = rng.gen_range(-0.5..0.5);
        }
        (library, prior, generator)
    }

    #[test]
    fn gradient_matches_finite_differences() {
        let (library, prior, mut generator) = setup();
        let mut rng = ChaCha12Rng::seed_from_u64(3);
        let samples = generator.sample(&library, &prior, 4, 0.85, &mut rng);
        let (w_nll, w_ent, gamma) = (0.7, 0.05, 0.85);
        let loss = |g: &Generator| -> f64 {
            samples
                .iter()
                .map(|s| {
                    let (nlp, ent) = g.neglogp_and_entropy(&library, &prior, &s.tokens, gamma);
                    w_nll * nlp - w_ent * ent
                })
                .sum()
        };
        let mut grad = vec![0.0; generator.params().len()];
        let terms: Vec<GradientTerm> = samples
            .iter()
            .map(|s| GradientTerm { tokens: &s.tokens, nll_weight: w_nll, entropy_weight: w_ent })
            .collect();
        generator.accumulate_gradients(&library, &prior, &terms, gamma, &mut grad);
        let mut worst: f64 = 0.0;
        let mut checked = 0;
        for k in (0..grad.len()).step_by(3) {
            let original = generator.params()[k];
            let eps = 1e-5;
            generator.params_mut()[k] = original + eps;
            let up = loss(&generator);
            generator.params_mut()[k] = original - eps;
            let down = loss(&generator);
            generator.params_mut()[k] = original;
            let numeric = (up - down) / (2.0 * eps);
            // Relative error, plus an absolute allowance for the central difference's rounding
            // noise (about |loss| * 1e-16 / eps = 1e-9 here) so that it does not count
            // against tiny gradients.
            let error = (numeric - grad[k]).abs() / (numeric.abs().max(grad[k].abs()) + 5e-4);
            worst = worst.max(error);
            checked += 1;
        }
        assert!(checked > 300, "{checked}");
        assert!(worst < 1e-5, "worst relative error {worst}");
    }

    #[test]
    fn the_gradient_is_the_same_on_any_number_of_threads() {
        let (library, prior, generator) = setup();
        let mut rng = ChaCha12Rng::seed_from_u64(5);
        let samples = generator.sample(&library, &prior, 24, 0.85, &mut rng);
        let terms: Vec<GradientTerm> = samples
            .iter()
            .enumerate()
            .map(|(i, s)| GradientTerm { tokens: &s.tokens, nll_weight: 0.1 * i as f64 - 1.0, entropy_weight: 0.02 })
            .collect();
        let gradient = |threads: usize| {
            let pool = rayon::ThreadPoolBuilder::new().num_threads(threads).build().unwrap();
            let mut grad = vec![0.0; generator.params().len()];
            pool.install(|| generator.accumulate_gradients(&library, &prior, &terms, 0.85, &mut grad));
            grad.iter().map(|g| g.to_bits()).collect::<Vec<u64>>()
        };
        let one = gradient(1);
        assert!(one.iter().filter(|&&b| f64::from_bits(b) != 0.0).count() > one.len() / 2);
        assert_eq!(one, gradient(2));
        assert_eq!(one, gradient(5));
    }

    #[test]
    fn first_distribution_is_the_prior_alone() {
        let (library, prior, _) = setup();
        let mut rng = ChaCha12Rng::seed_from_u64(1);
        let generator = Generator::new(&library, 32, &mut rng);
        let (nlp, _) = generator.neglogp_and_entropy(&library, &prior, &[0, 11, 2, 12, 13], 1.0);
        // Zero LSTM weights: the hidden state stays 0, so the logits are the output bias (0).
        let mut expected = 0.0;
        let mut tree = PartialTree::default();
        let mut adjust = vec![0.0; library.len()];
        for &t in &[0u8, 11, 2, 12, 13] {
            prior.logits(&tree, &mut adjust);
            let (_, log_probs, _) = softmax_with_entropy(&vec![0.0; library.len()], &adjust);
            expected -= log_probs[usize::from(t)];
            tree.push(&library, t);
        }
        assert!((nlp - expected).abs() < 1e-12, "{nlp} vs {expected}");
    }
}
