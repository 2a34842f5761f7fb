//! The policy evaluator (docs/method.md section 5): a candidate's reward is its mean return over a
//! fixed set of training episodes, its actions computed by dsp-runtime exactly as firmware
//! would compute them (the other action dimensions, in a multi-action search, by the expressions
//! already found and the anchor).
//!
//! The episodes run in lockstep: one environment per training seed, and every step the policy
//! computes all their actions in one batched call ([`dsp_runtime::Policy::act_lanes`]). That
//! amortizes the interpreter's dispatch, and it lets an evaluation stop as soon as the
//! candidate provably cannot reach the threshold the trainer still cares about: the returns so
//! far plus every episode's [`Env::return_bound`] are an upper bound on its reward.

use std::sync::{Arc, Mutex};

use super::library::Library;
use super::run::{Outcome, Scorer};
use crate::env::{Env, Registration};
use crate::hybrid::{Assembly, Hybrid};

/// How often (in steps) a running evaluation compares its bound with the threshold.
const CHECK_EVERY: usize = 8;

/// Scores token sequences for one action dimension of a hybrid policy in one environment.
#[derive(Clone)]
pub struct RewardFunction {
    registration: Registration,
    library: Library,
    assembly: Assembly,
    n_actions: usize,
    seeds: Vec<u64>,
    ceiling: Option<f64>,
    /// Workers whose batch is done, for the next batch to take: making one costs more than
    /// scoring a cheap expression (a Bullet environment loads its models; 6% of a double
    /// pendulum search when every batch made its own).
    idle: Arc<Mutex<Vec<Worker>>>,
}

/// A thread's environments (one per training seed) and buffers.
pub struct Worker {
    envs: Vec<Box<dyn Env>>,
    obs: Vec<f64>,
    actions: Vec<f64>,
    returns: Vec<f64>,
    done: Vec<bool>,
}

impl RewardFunction {
    /// Rewards for expressions of dimension `dim` of `frame` (whose other dimensions are fixed).
    pub fn new(
        registration: Registration,
        library: Library,
        frame: &Hybrid,
        dim: usize,
        seeds: Vec<u64>,
    ) -> RewardFunction {
        let assembly = Assembly::new(frame, library.const_pool(), Some(dim));
        let n_actions = frame.sources.len();
        let idle = Arc::default();
        let mut f = RewardFunction { registration, library, assembly, n_actions, seeds, ceiling: None, idle };
        f.ceiling = f.bound_at_reset();
        f
    }

    /// The mean over the training episodes of each one's bound on the return from its first
    /// state: no expression can score more.
    fn bound_at_reset(&self) -> Option<f64> {
        let mut env = self.make_env();
        let mut obs = vec![0.0; env.spec().observation_size];
        let mut total = 0.0;
        for &seed in &self.seeds {
            env.reset(seed, &mut obs);
            total += env.return_bound()?;
        }
        Some(total / self.seeds.len() as f64)
    }

    fn make_env(&self) -> Box<dyn Env> {
        // The registration was checked to be available when the search was set up.
        self.registration
            .make()
            .unwrap_or_else(|| panic!("{} is not available in this build", self.registration.qualified_id()))
    }

    /// The seeds of the training episodes every expression is scored on.
    pub fn seeds(&self) -> &[u64] {
        &self.seeds
    }
}

impl Scorer for RewardFunction {
    type Worker = Worker;

    fn worker(&self) -> Worker {
        if let Some(w) = self.idle.lock().unwrap_or_else(|e| e.into_inner()).pop() {
            return w;
        }
        let lanes = self.seeds.len();
        let envs: Vec<Box<dyn Env>> = (0..lanes).map(|_| self.make_env()).collect();
        let n_obs = envs[0].spec().observation_size;
        Worker {
            envs,
            obs: vec![0.0; lanes * n_obs],
            actions: vec![0.0; lanes * self.n_actions],
            returns: vec![0.0; lanes],
            done: vec![false; lanes],
        }
    }

    fn release(&self, worker: Worker) {
        // Every episode starts from its seed's reset, so a worker carries nothing over.
        self.idle.lock().unwrap_or_else(|e| e.into_inner()).push(worker);
    }

    fn score(&self, w: &mut Worker, tokens: &[u8], threshold: &dyn Fn() -> f64) -> Outcome {
        let candidate = self.library.runtime_tokens(tokens);
        let bytes = self.assembly.bytecode(Some(&candidate));
        let mut actor = self.assembly.actor(bytes.as_deref());
        let lanes = self.seeds.len();
        let n_obs = w.obs.len() / lanes;
        let n_act = self.n_actions;
        for (k, (env, obs)) in w.envs.iter_mut().zip(w.obs.chunks_exact_mut(n_obs)).enumerate() {
            env.reset(self.seeds[k], obs);
        }
        w.returns.fill(0.0);
        w.done.fill(false);
        let mut active = lanes;
        let mut next = vec![0.0; n_obs];
        let mut step = 0;
        while active > 0 {
            actor.act(lanes, &w.obs, step, &mut w.actions);
            for k in 0..lanes {
                if w.done[k] {
                    continue;
                }
                let s = w.envs[k].step(&w.actions[k * n_act..(k + 1) * n_act], &mut next);
                w.obs[k * n_obs..(k + 1) * n_obs].copy_from_slice(&next);
                w.returns[k] += s.reward;
                if s.done() {
                    w.done[k] = true;
                    active -= 1;
                }
            }
            step += 1;
            if step % CHECK_EVERY == 0 && active > 0 {
                let limit = threshold();
                if limit > f64::NEG_INFINITY {
                    if let Some(bound) = upper_bound(&w.envs, &w.returns, &w.done) {
                        if bound < limit {
                            return Outcome::Below(bound);
                        }
                    }
                }
            }
        }
        Outcome::Exact(w.returns.iter().sum::<f64>() / lanes as f64)
    }

    fn ceiling(&self) -> Option<f64> {
        self.ceiling
    }
}

/// The best mean return the candidate could still reach, if every unfinished episode can bound
/// its rest.
fn upper_bound(envs: &[Box<dyn Env>], returns: &[f64], done: &[bool]) -> Option<f64> {
    let mut total = 0.0;
    for ((env, r), d) in envs.iter().zip(returns).zip(done) {
        total += r + if *d { 0.0 } else { env.return_bound()? };
    }
    Some(total / envs.len() as f64)
}
