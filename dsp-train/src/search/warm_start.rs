//! The warm start from the anchor ([`crate::config::WarmStart`], docs/anchoring.md): the
//! anchor's own trajectories recorded as (observation, action) samples, and the reward of a
//! candidate expression as an imitation of them, which the ordinary search ([`super::run`])
//! maximizes for a while before it turns to the closed-loop reward.
//!
//! Scoring a candidate here costs one batched pass of dsp-runtime over the samples (thousands
//! of candidates per second), against ten episodes of the environment in closed loop.

use rayon::prelude::*;
use serde::{Deserialize, Serialize};

use super::library::Library;
use super::run::{Outcome, Scorer};
use crate::env::Registration;
use crate::hybrid::{Assembly, Hybrid, Source};
use crate::rollout::{ReturnStats, run_episode};

/// Samples scored per batched runtime call: the scratch of a long expression stays in cache.
const LANES: usize = 512;

/// The anchor's trajectories in one action dimension: what the regression imitates.
#[derive(Clone, Debug)]
pub struct Demonstrations {
    /// The observations, `observation_size` values each, every step of every episode in order.
    pub observations: Vec<f64>,
    /// The frame's action in the dimension at each observation, clipped to the bounds.
    pub targets: Vec<f64>,
    /// Values per observation.
    pub observation_size: usize,
}

impl Demonstrations {
    /// Runs `frame` (whose dimension `dim` is the anchor's) for an episode from each seed and
    /// records every step. Episodes run in parallel; the samples are in seed order.
    pub fn record(frame: &Hybrid, dim: usize, registration: &Registration, seeds: &[u64]) -> Demonstrations {
        let assembly = Assembly::new(frame, &[], None);
        let bytes = assembly.bytecode(None);
        let (lo, hi) = frame.bounds[dim];
        let episodes: Vec<(Vec<f64>, Vec<f64>)> = seeds
            .par_iter()
            .map(|&seed| {
                // The registration was checked to be available when the search was set up.
                let mut env = registration
                    .make()
                    .unwrap_or_else(|| panic!("{} is not available in this build", registration.qualified_id()));
                let mut actor = assembly.actor(bytes.as_deref());
                let (mut observations, mut targets) = (Vec::new(), Vec::new());
                run_episode(env.as_mut(), &mut actor, seed, |_, obs, action, _, _| {
                    observations.extend_from_slice(obs);
                    // The environment clips its actions: so does the imitation's target.
                    targets.push(action[dim].clamp(lo, hi));
                });
                (observations, targets)
            })
            .collect();
        let mut d =
            Demonstrations { observations: Vec::new(), targets: Vec::new(), observation_size: frame.observation_size };
        for (observations, targets) in episodes {
            d.observations.extend(observations);
            d.targets.extend(targets);
        }
        d
    }

    /// How many samples.
    pub fn len(&self) -> usize {
        self.targets.len()
    }

    /// Whether there are none.
    pub fn is_empty(&self) -> bool {
        self.targets.is_empty()
    }
}

/// Rewards a candidate for dimension `dim` by how closely its actions (computed by dsp-runtime,
/// clipped to the dimension's bounds, a non-finite one 0, as in closed loop) follow the
/// demonstrations: `1 / (1 + NRMSE)`, the root mean squared error over the targets' standard
/// deviation (the reference code's `inv_nrmse`).
pub struct Imitation {
    library: Library,
    assembly: Assembly,
    demonstrations: Demonstrations,
    /// The targets' standard deviation; 1 if they are constant.
    scale: f64,
}

impl Imitation {
    /// The imitation reward for candidates of dimension `dim` of a policy with `bounds`.
    pub fn new(library: Library, bounds: (f64, f64), demonstrations: Demonstrations) -> Imitation {
        let single = Hybrid {
            observation_size: demonstrations.observation_size,
            bounds: vec![bounds],
            sources: vec![Source::Zero],
            anchor: None,
        };
        let assembly = Assembly::new(&single, library.const_pool(), Some(0));
        // Of no samples the std is NaN, and the scale 1 too.
        let std = ReturnStats::of(&demonstrations.targets).std;
        let scale = if std > 0.0 { std } else { 1.0 };
        Imitation { library, assembly, demonstrations, scale }
    }

    /// The fit of `tokens`: `(1 / (1 + NRMSE), NRMSE)`.
    pub fn fit(&self, tokens: &[u8], actions: &mut Vec<f64>) -> (f64, f64) {
        let candidate = self.library.runtime_tokens(tokens);
        let bytes = self.assembly.bytecode(Some(&candidate));
        let mut actor = self.assembly.actor(bytes.as_deref());
        let d = &self.demonstrations;
        let n_obs = d.observation_size;
        let mut squares = 0.0;
        for (obs, targets) in d.observations.chunks(LANES * n_obs).zip(d.targets.chunks(LANES)) {
            let lanes = targets.len();
            actions.resize(lanes, 0.0);
            actor.act(lanes, obs, 0, actions);
            squares += actions.iter().zip(targets).map(|(a, y)| (a - y) * (a - y)).sum::<f64>();
        }
        let nrmse = (squares / d.len().max(1) as f64).sqrt() / self.scale;
        (1.0 / (1.0 + nrmse), nrmse)
    }
}

impl Scorer for Imitation {
    /// The actions of one chunk of samples.
    type Worker = Vec<f64>;

    fn worker(&self) -> Vec<f64> {
        Vec::with_capacity(LANES)
    }

    fn score(&self, actions: &mut Vec<f64>, tokens: &[u8], _threshold: &dyn Fn() -> f64) -> Outcome {
        Outcome::Exact(self.fit(tokens, actions).0)
    }

    fn ceiling(&self) -> Option<f64> {
        Some(1.0)
    }
}

/// What a restart's warm start did, as its checkpoint keeps it.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct WarmStartRecord {
    /// Samples imitated.
    pub samples: usize,
    /// Expressions the regression sampled.
    pub expressions: usize,
    /// The best fit, as prefix tokens of the run's library.
    pub best: Vec<u8>,
    /// Its NRMSE against the anchor's actions.
    pub best_nrmse: f64,
    /// The fits scored in closed loop, and the best training reward among them.
    pub seeded: usize,
    /// See `seeded`; negative infinity if none was scored.
    pub best_seeded_reward: f64,
    /// Seconds the warm start took, counted in the run's time.
    pub seconds: f64,
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::search::library::LibraryToken;

    fn library() -> Library {
        Library::new(&["add".into(), "log".into()], &[], 1).unwrap()
    }

    fn tokens(library: &Library, text: &[LibraryToken]) -> Vec<u8> {
        text.iter().map(|t| library.index_of(*t).unwrap()).collect()
    }

    /// Four samples of `y = 2 x` at x = -1, -0.5, 0.5, 1, within bounds (-3, 3).
    fn doubling() -> Demonstrations {
        Demonstrations {
            observations: vec![-1.0, -0.5, 0.5, 1.0],
            targets: vec![-2.0, -1.0, 1.0, 2.0],
            observation_size: 1,
        }
    }

    #[test]
    fn the_fit_is_one_over_one_plus_the_nrmse() {
        use LibraryToken::{Input, Op};
        let l = library();
        let add = Op(dsp_runtime::Op::Add);
        let imitation = Imitation::new(l.clone(), (-3.0, 3.0), doubling());
        let mut buffer = Vec::new();
        // s1 + s1 is the target exactly.
        assert_eq!(imitation.fit(&tokens(&l, &[add, Input(0), Input(0)]), &mut buffer), (1.0, 0.0));
        // s1 misses by x: RMSE sqrt((1 + 0.25 + 0.25 + 1)/4) = sqrt(0.625), over the targets' std
        // sqrt((4 + 1 + 1 + 4)/4) = sqrt(2.5): NRMSE 0.5, fit 2/3.
        let (fit, nrmse) = imitation.fit(&tokens(&l, &[Input(0)]), &mut buffer);
        assert!((nrmse - 0.5).abs() < 1e-15 && (fit - 2.0 / 3.0).abs() < 1e-15, "{fit} {nrmse}");
    }

    #[test]
    fn candidates_are_clipped_and_non_finite_actions_are_zero_as_in_closed_loop() {
        use LibraryToken::{Input, Op};
        let l = library();
        let add = Op(dsp_runtime::Op::Add);
        // Bounds (-1, 1): s1 + s1 becomes (-1, -1, 1, 1), against targets clipped the same way
        // by the recording; here the targets are given unclipped, so the error is 1 at |x| = 1.
        let imitation = Imitation::new(l.clone(), (-1.0, 1.0), doubling());
        let (_, nrmse) = imitation.fit(&tokens(&l, &[add, Input(0), Input(0)]), &mut Vec::new());
        assert!((nrmse - (0.5f64).sqrt() / 2.5f64.sqrt()).abs() < 1e-15, "{nrmse}");
        // log(s1) is NaN at negative x: 0 there, so errors 2, 1 and then |log 0.5 - 1|, |0 - 2|
        // (clipped: log 0.5 ~ -0.69 is inside the bounds).
        let imitation = Imitation::new(l.clone(), (-3.0, 3.0), doubling());
        let (_, nrmse) = imitation.fit(&tokens(&l, &[Op(dsp_runtime::Op::Log), Input(0)]), &mut Vec::new());
        let e = [2.0f64, 1.0, (0.5f64).ln() - 1.0, -2.0];
        let rmse = (e.iter().map(|v| v * v).sum::<f64>() / 4.0).sqrt();
        assert!((nrmse - rmse / 2.5f64.sqrt()).abs() < 1e-15, "{nrmse} vs {}", rmse / 2.5f64.sqrt());
    }

    #[test]
    fn more_samples_than_one_chunk_give_the_same_fit() {
        use LibraryToken::Input;
        let l = library();
        let n = 3 * LANES + 7;
        let x: Vec<f64> = (0..n).map(|i| (i as f64 / n as f64) * 2.0 - 1.0).collect();
        let d = Demonstrations {
            observations: x.clone(),
            targets: x.iter().map(|v| 2.0 * v).collect(),
            observation_size: 1,
        };
        let (_, nrmse) = Imitation::new(l.clone(), (-3.0, 3.0), d).fit(&tokens(&l, &[Input(0)]), &mut Vec::new());
        let rmse = (x.iter().map(|v| v * v).sum::<f64>() / n as f64).sqrt();
        let mean = x.iter().map(|v| 2.0 * v).sum::<f64>() / n as f64;
        let std = (x.iter().map(|v| (2.0 * v - mean) * (2.0 * v - mean)).sum::<f64>() / n as f64).sqrt();
        assert!((nrmse - rmse / std).abs() < 1e-12, "{nrmse} vs {}", rmse / std);
    }
}
