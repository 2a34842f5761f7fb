//! Hybrid policies: each action dimension comes from an expression, from an anchor network, or
//! is zero (docs/method.md section 8). While a multi-action policy is found one dimension at a time,
//! the dimensions already found are expressions, the one being searched is the candidate, and
//! the rest come from the anchor.
//!
//! The expression dimensions always run as one dsp-runtime policy, so a hybrid's rewards are
//! computed with the firmware's semantics too.

use std::sync::Arc;

use dsp_codegen::{ConstPool, Expr, PolicyFile};
use dsp_runtime::{Policy, PolicyParts, Token};

use crate::anchor::{AnchorScratch, MlpAnchor};

/// Where one action dimension comes from.
#[derive(Clone, Debug, PartialEq)]
pub enum Source {
    /// An expression over the observation, run by dsp-runtime and clipped to the bounds.
    Expr(Expr),
    /// The anchor network's action for this dimension.
    Anchor,
    /// Always 0.
    Zero,
}

/// A policy assembled from expressions, an anchor and zeros.
#[derive(Clone, Debug)]
pub struct Hybrid {
    /// How many values an observation has; expressions read `s1..=sN` of them.
    pub observation_size: usize,
    /// `(low, high)` of each action dimension, the environment's; expression dimensions are
    /// clipped to them.
    pub bounds: Vec<(f64, f64)>,
    /// Where each action dimension comes from, one per dimension.
    pub sources: Vec<Source>,
    /// The network behind the [`Source::Anchor`] dimensions; `None` when there are none.
    pub anchor: Option<Arc<MlpAnchor>>,
}

impl Hybrid {
    /// A fully symbolic policy as a hybrid.
    pub fn of_policy(policy: &PolicyFile) -> Hybrid {
        Hybrid {
            observation_size: policy.observation_size,
            bounds: policy.action_bounds.clone(),
            sources: policy.actions.iter().cloned().map(Source::Expr).collect(),
            anchor: None,
        }
    }

    /// The expressions, if every dimension has one.
    pub fn expressions(&self) -> Option<Vec<Expr>> {
        self.sources.iter().map(|s| if let Source::Expr(e) = s { Some(e.clone()) } else { None }).collect()
    }

    /// A readable summary: `a1 = 10*s3 + s4; a2 = anchor`.
    pub fn describe(&self) -> String {
        self.describe_except(None)
    }

    /// [`Hybrid::describe`] without dimension `skip` (from 0), e.g. the one a round searches.
    pub fn describe_except(&self, skip: Option<usize>) -> String {
        self.sources
            .iter()
            .enumerate()
            .filter(|&(i, _)| Some(i) != skip)
            .map(|(i, s)| match s {
                Source::Expr(e) => format!("a{} = {}", i + 1, dsp_codegen::infix::print(e)),
                Source::Anchor => format!("a{} = anchor", i + 1),
                Source::Zero => format!("a{} = 0", i + 1),
            })
            .collect::<Vec<_>>()
            .join("; ")
    }
}

/// A hybrid compiled for running: the expression dimensions' programs over one constant pool,
/// with at most one open slot (the candidate of a search round) filled per evaluation.
#[derive(Clone, Debug)]
pub struct Assembly {
    n_inputs: usize,
    n_actions: usize,
    /// `(dimension, program)` of the expression dimensions in dimension order; `None` is the
    /// candidate's slot.
    programs: Vec<(usize, Option<Vec<Token>>)>,
    bounds: Vec<(f64, f64)>,
    pool: Vec<f64>,
    anchored: Vec<usize>,
    anchor: Option<Arc<MlpAnchor>>,
}

impl Assembly {
    /// Compiles `hybrid`, with dimension `candidate` (if any) left open. The pool starts with
    /// `pool_prefix`, so that a candidate's tokens can refer to those constants by index.
    pub fn new(hybrid: &Hybrid, pool_prefix: &[f64], candidate: Option<usize>) -> Assembly {
        let mut pool = ConstPool::default();
        for &c in pool_prefix {
            pool.intern(c);
        }
        let mut programs = Vec::new();
        let mut anchored = Vec::new();
        for (dim, source) in hybrid.sources.iter().enumerate() {
            match source {
                _ if Some(dim) == candidate => programs.push((dim, None)),
                Source::Expr(e) => programs.push((dim, Some(e.to_tokens(&mut pool)))),
                Source::Anchor => anchored.push(dim),
                Source::Zero => {}
            }
        }
        let bounds = programs.iter().map(|(d, _)| hybrid.bounds[*d]).collect();
        Assembly {
            n_inputs: hybrid.observation_size,
            n_actions: hybrid.sources.len(),
            programs,
            bounds,
            pool: pool.values().to_vec(),
            anchored,
            anchor: hybrid.anchor.clone(),
        }
    }

    /// The f64 bytecode of the expression dimensions, `candidate` in the open slot. `None`
    /// when there is no expression dimension at all.
    pub fn bytecode(&self, candidate: Option<&[Token]>) -> Option<Vec<u8>> {
        if self.programs.is_empty() {
            return None;
        }
        let programs: Vec<&[Token]> =
            self.programs.iter().map(|(_, p)| p.as_deref().or(candidate).unwrap_or(&[])).collect();
        let parts =
            PolicyParts { n_inputs: self.n_inputs, bounds: &self.bounds, consts: &self.pool, programs: &programs };
        // Programs are validated expressions and the candidate a complete sampled sequence.
        let mut bytes =
            vec![0; parts.encoded_len().unwrap_or_else(|e| panic!("an assembled policy does not encode: {e}"))];
        parts.encode(&mut bytes).unwrap_or_else(|e| panic!("an assembled policy does not encode: {e}"));
        Some(bytes)
    }

    /// An actor for the policy `bytes` (from [`Assembly::bytecode`]).
    pub fn actor<'a>(&'a self, bytes: Option<&'a [u8]>) -> LaneActor<'a> {
        let policy =
            bytes.map(|b| Policy::<f64>::decode(b).unwrap_or_else(|e| panic!("encoder and decoder disagree: {e}")));
        LaneActor {
            assembly: self,
            policy,
            symbolic: Vec::new(),
            scratch: Vec::new(),
            anchored: Vec::new(),
            anchor_scratch: AnchorScratch::default(),
        }
    }
}

/// Computes a hybrid's actions for several observations at once ("lanes", one per episode
/// running in lockstep): the runtime's batched interpreter for the expression dimensions, the
/// anchor's batched float32 pass for the anchored ones.
pub struct LaneActor<'a> {
    assembly: &'a Assembly,
    policy: Option<Policy<'a, f64>>,
    symbolic: Vec<f64>,
    scratch: Vec<f64>,
    anchored: Vec<f64>,
    anchor_scratch: AnchorScratch,
}

impl LaneActor<'_> {
    /// Writes `lanes * n_actions` actions for `lanes` observations at step `t`.
    ///
    /// # Panics
    /// If `obs` does not hold `lanes` observations of the assembly's size, or `actions` room
    /// for `lanes` actions: scoring a wrong-sized batch would give wrong rewards silently.
    pub fn act(&mut self, lanes: usize, obs: &[f64], t: usize, actions: &mut [f64]) {
        let a = self.assembly;
        assert_eq!(obs.len(), lanes * a.n_inputs, "{lanes} lanes of {}-value observations", a.n_inputs);
        assert_eq!(actions.len(), lanes * a.n_actions, "{lanes} lanes of {} actions", a.n_actions);
        actions.fill(0.0);
        if let Some(policy) = &self.policy {
            let k = a.programs.len();
            self.symbolic.resize(lanes * k, 0.0);
            self.scratch.resize(policy.stack_depth() * lanes, 0.0);
            // The observations are checked above; the outputs and scratch are sized here from
            // the same assembly as the policy.
            if let Err(e) = policy.act_lanes(lanes, obs, &mut self.symbolic, &mut self.scratch) {
                unreachable!("buffers sized from the policy's own assembly: {e}");
            }
            for lane in 0..lanes {
                for (j, (dim, _)) in a.programs.iter().enumerate() {
                    actions[lane * a.n_actions + dim] = self.symbolic[lane * k + j];
                }
            }
        }
        if let (Some(anchor), false) = (&a.anchor, a.anchored.is_empty()) {
            let m = anchor.act_dim();
            self.anchored.resize(lanes * m, 0.0);
            anchor.act_lanes(lanes, obs, t, &mut self.anchored, &mut self.anchor_scratch);
            for lane in 0..lanes {
                for &dim in &a.anchored {
                    actions[lane * a.n_actions + dim] = self.anchored[lane * m + dim];
                }
            }
        }
    }
}

impl crate::rollout::Controller for LaneActor<'_> {
    fn act(&mut self, obs: &[f64], t: usize, action: &mut [f64]) {
        LaneActor::act(self, 1, obs, t, action);
    }
}
