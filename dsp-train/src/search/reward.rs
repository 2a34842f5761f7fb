//! The policy evaluator (docs/method.md section 5): a candidate's reward is its mean return over a
//! fixed set of training episodes, its actions computed by dsp-runtime exactly as firmware
//! would compute them (the other action dimensions, in a multi-action search, by the expressions
//! already found and the anchor).
//!
//! The episodes run in lockstep, up to [`MAX_LANES`] at a time: one environment per episode of
//! the group, and every step the policy computes all their actions in one batched call
//! ([`dsp_runtime::Policy::act_lanes`]). That amortizes the interpreter's dispatch, and it lets
//! an evaluation stop as soon as the candidate provably cannot reach the threshold the trainer
//! still cares about: the returns so far plus every unfinished episode's [`Env::return_bound`]
//! (a later group's from its first state) are an upper bound on its reward.

use std::sync::{Arc, Mutex};

use super::library::Library;
use super::run::{Outcome, Scorer};
use crate::config::Stall;
use crate::env::{Env, Registration};
use crate::hybrid::{Assembly, Hybrid};

/// How often (in steps) a running evaluation compares its bound with the threshold.
const CHECK_EVERY: usize = 8;

/// The most episodes a worker runs in lockstep, and so the most environments it holds: more
/// seeds run in groups of this many, one group after another. A Bullet environment holds its
/// loaded models, and 190 rescoring episodes in lockstep held 13 GiB across a double pendulum
/// search's workers. Each episode's return does not depend on its group (a lane's actions are
/// computed from its own observation alone), and the mean sums them in seed order either way.
pub const MAX_LANES: usize = 16;

/// Scores token sequences for one action dimension of a hybrid policy in one environment.
#[derive(Clone)]
pub struct RewardFunction {
    registration: Registration,
    library: Library,
    assembly: Assembly,
    n_actions: usize,
    seeds: Vec<u64>,
    stall: Option<Stall>,
    /// Each training episode's [`Env::return_bound`] from its first state, if every one has it.
    reset_bounds: Option<Vec<f64>>,
    /// Workers whose batch is done, for the next batch to take: making one costs more than
    /// scoring a cheap expression (a Bullet environment loads its models; 6% of a double
    /// pendulum search when every batch made its own).
    idle: Arc<Mutex<Vec<Worker>>>,
}

/// A thread's environments (one per lane: per training seed, up to [`MAX_LANES`]) and buffers.
pub struct Worker {
    envs: Vec<Box<dyn Env>>,
    obs: Vec<f64>,
    actions: Vec<f64>,
    /// Each training episode's return (by seed, all the groups').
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
        let mut f =
            RewardFunction { registration, library, assembly, n_actions, seeds, stall, reset_bounds: None, idle };
        f.reset_bounds = f.bounds_at_reset();
        f
    }

    /// Each training episode's bound on its return from its first state.
    fn bounds_at_reset(&self) -> Option<Vec<f64>> {
        let mut env = self.make_env();
        let mut obs = vec![0.0; env.spec().observation_size];
        self.seeds
            .iter()
            .map(|&seed| {
                env.reset(seed, &mut obs);
                env.return_bound()
            })
            .collect()
    }

    /// The best mean return the candidate could still reach while the group of `lanes` episodes
    /// from seed index `start` runs in `w`'s lanes, given `others`: the finished groups' returns
    /// and the later groups' bounds from their first states, summed. `None` if an unfinished
    /// episode cannot bound its rest.
    fn upper_bound(&self, w: &Worker, start: usize, lanes: usize, others: (f64, f64)) -> Option<f64> {
        let (finished, later) = others;
        let mut total = finished;
        for (k, env) in w.envs[..lanes].iter().enumerate() {
            total += w.returns[start + k] + if w.done[k] { 0.0 } else { env.return_bound()? };
        }
        total += later;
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
        let lanes = self.seeds.len().min(MAX_LANES);
        let envs: Vec<Box<dyn Env>> = (0..lanes).map(|_| self.make_env()).collect();
        let n_obs = envs[0].spec().observation_size;
        Worker {
            envs,
            obs: vec![0.0; lanes * n_obs],
            actions: vec![0.0; lanes * self.n_actions],
            returns: vec![0.0; self.seeds.len()],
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
        let episodes = self.seeds.len();
        let n_obs = w.obs.len() / w.envs.len();
        let n_act = self.n_actions;
        w.returns.fill(0.0);
        for start in (0..episodes).step_by(w.envs.len()) {
            let lanes = w.envs.len().min(episodes - start);
            for (k, (env, obs)) in w.envs[..lanes].iter_mut().zip(w.obs.chunks_exact_mut(n_obs)).enumerate() {
                env.reset(self.seeds[start + k], obs);
            }
            w.done.fill(false);
            // The other groups' part of the bound, fixed while this group runs.
            let others = self
                .reset_bounds
                .as_ref()
                .map(|bounds| (w.returns[..start].iter().sum::<f64>(), bounds[start + lanes..].iter().sum::<f64>()));
            let mut active = lanes;
            let mut step = 0;
            while active > 0 {
                actor.act(lanes, &w.obs[..lanes * n_obs], step, &mut w.actions[..lanes * n_act]);
                for k in 0..lanes {
                    if w.done[k] {
                        continue;
                    }
                    let s =
                        w.envs[k].step(&w.actions[k * n_act..(k + 1) * n_act], &mut w.obs[k * n_obs..(k + 1) * n_obs]);
                    let ret = &mut w.returns[start + k];
                    *ret += s.reward;
                    if s.done() {
                        w.done[k] = true;
                        active -= 1;
                    } else if let Some(stall) = &self.stall {
                        // The slot holds the return after step `step - window` (written in this
                        // episode, as `step >= window`): the difference is the return of the
                        // last `window` steps.
                        let slot = k * stall.window + step % stall.window;
                        if step >= stall.window && *ret - w.history[slot] <= stall.min_return {
                            w.done[k] = true;
                            active -= 1;
                        }
                        w.history[slot] = *ret;
                    }
                }
                step += 1;
                if step % CHECK_EVERY == 0 && active > 0 {
                    let limit = threshold();
                    if limit > f64::NEG_INFINITY {
                        if let Some(bound) = others.and_then(|o| self.upper_bound(w, start, lanes, o)) {
                            if bound < limit {
                                return Outcome::Below(bound);
                            }
                        }
                    }
                }
            }
        }
        Outcome::Exact(w.returns.iter().sum::<f64>() / episodes as f64)
    }

    /// The mean of the bounds from the first states: no expression can score more.
    fn ceiling(&self) -> Option<f64> {
        self.reset_bounds.as_ref().map(|b| b.iter().sum::<f64>() / b.len() as f64)
    }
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

    /// A one-input, one-action test environment's spec, the action in [-2, 2].
    fn spec(id: &'static str, max_episode_steps: usize, summary: &'static str) -> EnvSpec {
        EnvSpec {
            id,
            reference: None,
            observation_size: 1,
            action_bounds: vec![(-2.0, 2.0)],
            max_episode_steps,
            observation_precision: ObsPrecision::F64,
            reward_scale: (0.0, 10.0),
            summary,
        }
    }

    fn gap() -> Box<dyn Env> {
        Box::new(Gap { spec: spec("Gap-v0", 20, "rewards at both ends"), t: 0 })
    }

    /// The reward of the constant policy `a = 1` (the tokens returned) in `registration` on `seeds`.
    fn constant_one(registration: Registration, seeds: Vec<u64>, stall: Option<Stall>) -> (RewardFunction, Vec<u8>) {
        let library = Library::new(&["add".into()], &[1.0], 1).unwrap();
        let one = vec![library.index_of(LibraryToken::Const(1.0)).unwrap()];
        let frame =
            Hybrid { observation_size: 1, bounds: vec![(-2.0, 2.0)], sources: vec![Source::Zero], anchor: None };
        (RewardFunction::new(registration, library, &frame, 0, seeds, stall), one)
    }

    fn reward(stall: Option<Stall>) -> (RewardFunction, Vec<u8>) {
        constant_one(Registration::custom("Gap-v0", gap), vec![1, 2, 3], stall)
    }

    fn score(f: &RewardFunction, tokens: &[u8]) -> Outcome {
        let mut w = f.worker();
        f.score(&mut w, tokens, &|| f64::NEG_INFINITY)
    }

    /// An episode whose length and pay depend on its seed: `5 + seed % 11` steps, each paying
    /// the action times `(seed % 7 + 1) / 3`, except steps 4 to 7 (from 0), which pay nothing.
    struct Seeded {
        spec: EnvSpec,
        seed: u64,
        t: usize,
    }

    impl Seeded {
        fn rate(&self) -> f64 {
            (self.seed % 7 + 1) as f64 / 3.0
        }
        fn length(&self) -> usize {
            5 + (self.seed % 11) as usize
        }
    }

    impl Env for Seeded {
        fn spec(&self) -> &EnvSpec {
            &self.spec
        }
        fn reset(&mut self, seed: u64, obs: &mut [f64]) {
            (self.seed, self.t) = (seed, 0);
            obs[0] = 0.0;
        }
        fn step(&mut self, action: &[f64], obs: &mut [f64]) -> Step {
            let paid = !(4..8).contains(&self.t);
            self.t += 1;
            obs[0] = self.t as f64;
            let reward = if paid { action[0] * self.rate() } else { 0.0 };
            Step { reward, terminated: false, truncated: self.t >= self.length() }
        }
        fn return_bound(&self) -> Option<f64> {
            Some((self.length() - self.t) as f64 * 2.0 * self.rate())
        }
    }

    fn seeded() -> Box<dyn Env> {
        Box::new(Seeded { spec: spec("Seeded-v0", 15, "seed-dependent episodes"), seed: 0, t: 0 })
    }

    fn seeded_reward(seeds: Vec<u64>, stall: Option<Stall>) -> (RewardFunction, Vec<u8>) {
        constant_one(Registration::custom("Seeded-v0", seeded), seeds, stall)
    }

    #[test]
    fn more_seeds_than_lanes_run_in_groups_that_give_each_episode_its_own_return() {
        let seeds: Vec<u64> = (100..100 + 2 * MAX_LANES as u64 + 5).collect();
        for stall in [None, Some(Stall { window: 3, min_return: 0.5, dims: None })] {
            let (grouped, one) = seeded_reward(seeds.clone(), stall.clone());
            assert_eq!(grouped.worker().envs.len(), MAX_LANES, "a worker holds one group's environments");
            // Each seed alone, then the mean summed in seed order: the grouped reward, bit for bit.
            let alone: Vec<f64> = seeds
                .iter()
                .map(|&seed| match score(&seeded_reward(vec![seed], stall.clone()).0, &one) {
                    Outcome::Exact(r) => r,
                    below => panic!("nothing screens without a threshold: {below:?}"),
                })
                .collect();
            let mean = alone.iter().sum::<f64>() / seeds.len() as f64;
            assert_eq!(score(&grouped, &one), Outcome::Exact(mean), "stall {stall:?}");
            // The worker, reused, starts each score afresh.
            let mut w = grouped.worker();
            for _ in 0..2 {
                assert_eq!(grouped.score(&mut w, &one, &|| f64::NEG_INFINITY), Outcome::Exact(mean));
            }
        }
    }

    #[test]
    fn a_bound_over_groups_counts_the_later_groups_from_their_first_states() {
        let seeds: Vec<u64> = (0..2 * MAX_LANES as u64 + 3).collect();
        let (grouped, one) = seeded_reward(seeds.clone(), None);
        let Outcome::Exact(exact) = score(&grouped, &one) else { panic!("no threshold, no screening") };
        let ceiling = grouped.ceiling().unwrap();
        // A threshold between the reward and the ceiling: scoring stops with a bound that is
        // still at least the reward, and under the threshold.
        let limit = (exact + ceiling) / 2.0;
        let mut w = grouped.worker();
        match grouped.score(&mut w, &one, &|| limit) {
            Outcome::Below(bound) => assert!(exact <= bound && bound < limit, "{exact} <= {bound} < {limit}"),
            exact => panic!("a reward halfway to the ceiling is provably missed: {exact:?}"),
        }
        // A threshold the reward reaches never stops it.
        assert_eq!(grouped.score(&mut w, &one, &|| exact), Outcome::Exact(exact));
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
