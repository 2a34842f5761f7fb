//! Closed-loop episodes: a controller acting in an environment.
//!
//! Every reward dsp reports comes from an episode whose symbolic actions dsp-runtime's
//! interpreter computed, the code that runs on the firmware (docs/semantics.md): here, one
//! episode at a time ([`run_episode`]: held-out evaluation, rollouts), or in the search's
//! lockstep evaluator (`search::reward`).

use dsp_runtime::{Policy, Precision};

use crate::env::{Env, Step};

/// Computes an action for an observation.
pub trait Controller {
    /// Writes the action for `obs`, the observation at step `t` of the episode (0 at reset).
    fn act(&mut self, obs: &[f64], t: usize, action: &mut [f64]);
}

/// A symbolic policy evaluated by the runtime in precision `T`: observations are rounded to
/// `T`, actions come back as the `T` values widened to `f64`.
pub struct RuntimeController<'a, T> {
    policy: Policy<'a, T>,
    obs: Vec<T>,
    act: Vec<T>,
    scratch: Vec<T>,
}

impl<'a, T: Precision> RuntimeController<'a, T> {
    /// A controller for `policy`, its buffers sized from the policy once, so acting allocates
    /// nothing.
    pub fn new(policy: Policy<'a, T>) -> Self {
        RuntimeController {
            obs: vec![T::ZERO; policy.n_inputs()],
            act: vec![T::ZERO; policy.n_outputs()],
            scratch: vec![T::ZERO; policy.stack_depth()],
            policy,
        }
    }
}

impl<T: Precision> Controller for RuntimeController<'_, T> {
    #[inline]
    fn act(&mut self, obs: &[f64], _t: usize, action: &mut [f64]) {
        for (o, &v) in self.obs.iter_mut().zip(obs) {
            *o = T::from_f64(v);
        }
        // Sizes were fixed at construction from the same policy: this cannot fail.
        if self.policy.act(&self.obs, &mut self.act, &mut self.scratch).is_ok() {
            for (a, &v) in action.iter_mut().zip(&self.act) {
                *a = v.to_f64();
            }
        }
    }
}

/// The outcome of one episode.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Episode {
    /// The sum of the step rewards, in step order.
    pub total_reward: f64,
    /// How many steps the episode ran, the terminating or truncating one included.
    pub steps: usize,
    /// Whether it ended in a terminal state; `false` when it was truncated at the time limit.
    pub terminated: bool,
}

/// Runs one episode from `seed` until it terminates or is truncated. `on_step` sees every
/// transition: step index, observation before, action, the step's result and the observation
/// after.
pub fn run_episode(
    env: &mut dyn Env,
    controller: &mut dyn Controller,
    seed: u64,
    mut on_step: impl FnMut(usize, &[f64], &[f64], &Step, &[f64]),
) -> Episode {
    let spec = env.spec();
    let mut obs = vec![0.0; spec.observation_size];
    let mut next = vec![0.0; spec.observation_size];
    let mut action = vec![0.0; spec.action_size()];
    env.reset(seed, &mut obs);
    let mut total = 0.0;
    let mut t = 0;
    loop {
        controller.act(&obs, t, &mut action);
        let step = env.step(&action, &mut next);
        on_step(t, &obs, &action, &step, &next);
        total += step.reward;
        t += 1;
        std::mem::swap(&mut obs, &mut next);
        if step.done() {
            return Episode { total_reward: total, steps: t, terminated: step.terminated };
        }
    }
}

/// The mean return of `controller` over episodes from `seeds`.
pub fn mean_return(env: &mut dyn Env, controller: &mut dyn Controller, seeds: &[u64]) -> f64 {
    let total: f64 = seeds.iter().map(|&s| run_episode(env, controller, s, |_, _, _, _, _| {}).total_reward).sum();
    total / seeds.len() as f64
}

/// Statistics of episode returns.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct ReturnStats {
    /// How many returns the statistics are over.
    pub episodes: usize,
    /// The mean of the returns.
    pub mean: f64,
    /// Population standard deviation (as the paper reports).
    pub std: f64,
    /// The lowest return.
    pub min: f64,
    /// The highest return.
    pub max: f64,
}

impl ReturnStats {
    /// The statistics of `returns`; of no returns, the mean and std are NaN.
    pub fn of(returns: &[f64]) -> ReturnStats {
        let n = returns.len() as f64;
        let mean = returns.iter().sum::<f64>() / n;
        let var = returns.iter().map(|r| (r - mean) * (r - mean)).sum::<f64>() / n;
        ReturnStats {
            episodes: returns.len(),
            mean,
            std: var.sqrt(),
            min: returns.iter().copied().fold(f64::INFINITY, f64::min),
            max: returns.iter().copied().fold(f64::NEG_INFINITY, f64::max),
        }
    }
}
