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
use crate::config::Stall;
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
    stall: Option<Stall>,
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
    /// With a [`Stall`] rule: each lane's return after each of its last `window` steps, a ring.
    history: Vec<f64>,
}

impl RewardFunction {
    /// Rewards for expressions of dimension `dim` of `frame` (whose other dimensions are fixed),
    /// on episodes from `seeds` that end early under `stall`, if given.
    pub fn new(
        registration: Registration,
        library: Library,
        frame: &Hybrid,
        dim: usize,
        seeds: Vec<u64>,
        stall: Option<Stall>,
    ) -> RewardFunction {
        let assembly = Assembly::new(frame, library.const_pool(), Some(dim));
        let n_actions = frame.sources.len();
        let idle = Arc::default();
        let mut f = RewardFunction { registration, library, assembly, n_actions, seeds, stall, ceiling: None, idle };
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
            history: vec![0.0; self.stall.as_ref().map_or(0, |s| lanes * s.window)],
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
                } else if let Some(stall) = &self.stall {
                    // The slot holds the return after step `step - window`: the difference is
                    // the return of the last `window` steps.
                    let slot = k * stall.window + step % stall.window;
                    if step >= stall.window && w.returns[k] - w.history[slot] <= stall.min_return {
                        w.done[k] = true;
                        active -= 1;
                    }
                    w.history[slot] = w.returns[k];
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

#[cfg(test)]
mod tests {
    use super::*;
    use crate::config::Stall;
    use crate::env::{EnvSpec, ObsPrecision, Step};
    use crate::hybrid::Source;
    use crate::search::library::LibraryToken;

    /// Twenty steps; the reward is the action, but only in the first five and the last five:
    /// the ten steps between earn nothing whatever the policy does.
    struct Gap {
        spec: EnvSpec,
        t: usize,
    }

    impl Env for Gap {
        fn spec(&self) -> &EnvSpec {
            &self.spec
        }
        fn reset(&mut self, _seed: u64, obs: &mut [f64]) {
            self.t = 0;
            obs[0] = 0.0;
        }
        fn step(&mut self, action: &[f64], obs: &mut [f64]) -> Step {
            let paid = self.t < 5 || self.t >= 15;
            self.t += 1;
            obs[0] = self.t as f64;
            Step { reward: if paid { action[0] } else { 0.0 }, terminated: false, truncated: self.t >= 20 }
        }
    }

    fn gap() -> Box<dyn Env> {
        let spec = EnvSpec {
            id: "Gap-v0",
            reference: None,
            observation_size: 1,
            action_bounds: vec![(-2.0, 2.0)],
            max_episode_steps: 20,
            observation_precision: ObsPrecision::F64,
            reward_scale: (0.0, 10.0),
            summary: "rewards at both ends",
        };
        Box::new(Gap { spec, t: 0 })
    }

    fn reward(stall: Option<Stall>) -> (RewardFunction, Vec<u8>) {
        let library = Library::new(&["add".into()], &[1.0], 1).unwrap();
        let one = vec![library.index_of(LibraryToken::Const(1.0)).unwrap()];
        let frame =
            Hybrid { observation_size: 1, bounds: vec![(-2.0, 2.0)], sources: vec![Source::Zero], anchor: None };
        (RewardFunction::new(Registration::custom("Gap-v0", gap), library, &frame, 0, vec![1, 2, 3], stall), one)
    }

    fn score(f: &RewardFunction, tokens: &[u8]) -> Outcome {
        let mut w = f.worker();
        f.score(&mut w, tokens, &|| f64::NEG_INFINITY)
    }

    #[test]
    fn a_stalled_training_episode_ends_with_its_return_so_far() {
        let (plain, one) = reward(None);
        assert_eq!(score(&plain, &one), Outcome::Exact(10.0));
        // Four steps earning nothing (steps 6 to 9, 1-based) end the episode after its 9th step.
        let (stalled, one) = reward(Some(Stall { window: 4, min_return: 0.5, dims: None }));
        assert_eq!(score(&stalled, &one), Outcome::Exact(5.0));
        // A window longer than the gap never sees a return that low: the reward is the plain one.
        let (patient, one) = reward(Some(Stall { window: 11, min_return: 0.5, dims: None }));
        assert_eq!(score(&patient, &one), Outcome::Exact(10.0));
        // A window of ten sees exactly the ten empty steps once, after step 15.
        let (edge, one) = reward(Some(Stall { window: 10, min_return: 0.0, dims: None }));
        assert_eq!(score(&edge, &one), Outcome::Exact(5.0));
        // The first window is steps 2 to W + 1: an episode runs at least W + 1 steps. With
        // W = 3, steps 2, 3, 4 earn 3 > 2.5 and so do 3, 4, 5; steps 4, 5, 6 earn 2.
        let (early, one) = reward(Some(Stall { window: 3, min_return: 2.5, dims: None }));
        assert_eq!(score(&early, &one), Outcome::Exact(5.0));
        // With a bar no window clears, every episode ends after W + 1 = 2 steps.
        let (at_once, one) = reward(Some(Stall { window: 1, min_return: 100.0, dims: None }));
        assert_eq!(score(&at_once, &one), Outcome::Exact(2.0));
    }
}
