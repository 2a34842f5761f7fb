//! `MountainCarContinuous-v0`: drive an underpowered car up a hill; +100 at the goal minus
//! 0.1*a^2 per step, 999 steps.
//!
//! The id has two reference behaviours, and which one runs is explicit:
//! - `MountainCarContinuous-v0` (the paper's, gym 0.15.4 with numpy 1.x): float64 throughout,
//!   `env.seed(k)` seeding;
//! - `gymnasium-1:MountainCarContinuous-v0` (Gymnasium 1.x with numpy 2): the state is stored as
//!   float32 after every step while the step's arithmetic, given float64 actions as dsp passes
//!   them, runs in float64 (NEP 50 promotion); `3 * position` is a float32 product; the first
//!   step after a reset starts from the float64 reset state; `reset(seed=k)` seeding. Over an
//!   episode the two differ by about 3e-7.

use super::numpy::EnvRng;
use super::real::Real;
use super::{Env, EnvSpec, ObsPrecision, Reference, SeedCache, Step, TimeLimit, py_square};

/// The left end of the track: the position is clamped to it, and a car that hits it while
/// moving left stops (velocity set to 0).
pub const MIN_POSITION: f64 = -1.2;
/// The right end of the track: the position is clamped to it.
pub const MAX_POSITION: f64 = 0.6;
/// The velocity is clamped to `[-MAX_SPEED, MAX_SPEED]`, position units per step.
pub const MAX_SPEED: f64 = 0.07;
/// The episode terminates (+100) when the car is at or right of this position with a
/// non-negative velocity.
pub const GOAL_POSITION: f64 = 0.45;
/// The engine's velocity change per step at force 1 (the action clipped to [-1, 1]).
pub const POWER: f64 = 0.0015;

/// The change of velocity in one step at `3 * position` under force `force`. Generic so that
/// the stability analysis differentiates exactly this equation.
pub fn velocity_change<R: Real>(three_position: R, force: R) -> R {
    force * R::lift(POWER) - R::lift(0.0025) * three_position.cos()
}

/// `MountainCarContinuous-v0` in one of its two reference behaviours (see the module docs).
pub struct MountainCarContinuous {
    spec: EnvSpec,
    /// The implementation reproduced (also in `spec`, for users of the trait).
    reference: Reference,
    /// `[position, velocity]`; in the Gymnasium version float32 values after the first step.
    state: [f64; 2],
    /// Gymnasium: whether the state still is the float64 one `reset` stored.
    fresh: bool,
    initial: SeedCache<f64>,
    time: TimeLimit,
}

impl MountainCarContinuous {
    /// The environment reproducing `reference` (float32 observations for Gymnasium), before its
    /// first `reset`.
    pub fn new(reference: Reference) -> MountainCarContinuous {
        let precision = match reference {
            Reference::Gym0154 => ObsPrecision::F64,
            Reference::Gymnasium1 => ObsPrecision::F32,
        };
        MountainCarContinuous {
            reference,
            spec: EnvSpec {
                id: "MountainCarContinuous-v0",
                reference: Some(reference),
                observation_size: 2,
                action_bounds: vec![(-1.0, 1.0)],
                max_episode_steps: 999,
                observation_precision: precision,
                reward_scale: (0.0, 93.95),
                summary: "drive an underpowered car up a hill; obs [position, velocity]; +100 at the goal, -0.1*a^2 per step; 999 steps",
            },
            state: [0.0; 2],
            fresh: true,
            initial: SeedCache::new(),
            time: TimeLimit::default(),
        }
    }

    /// The current state `[position, velocity]`, as the reference's `env.state`: position on the
    /// track (`MIN_POSITION..=MAX_POSITION`; gravity pulls with `cos(3 * position)`) and velocity
    /// in position units per step; float32 values in the Gymnasium version after the first step.
    pub fn state(&self) -> [f64; 2] {
        self.state
    }

    /// Puts the car at `[position, velocity]` (after a `reset`, which starts the time limit), as
    /// a float64 state the way `reset` leaves it.
    pub fn set_state(&mut self, state: [f64; 2]) {
        self.state = state;
        self.fresh = true;
    }
}

impl Env for MountainCarContinuous {
    fn spec(&self) -> &EnvSpec {
        &self.spec
    }

    fn reset(&mut self, seed: u64, obs: &mut [f64]) {
        let reference = self.reference;
        let position = self.initial.get_or(seed, |seed| {
            let mut rng = match reference {
                Reference::Gym0154 => EnvRng::gym(seed),
                Reference::Gymnasium1 => EnvRng::gymnasium(seed),
            };
            rng.uniform(-0.6, -0.4)
        });
        self.state = [position, 0.0];
        self.fresh = true;
        self.time.reset();
        obs[0] = match self.spec.observation_precision {
            ObsPrecision::F64 => self.state[0],
            ObsPrecision::F32 => f64::from(self.state[0] as f32),
        };
        obs[1] = 0.0;
    }

    fn step(&mut self, action: &[f64], obs: &mut [f64]) -> Step {
        let [position, velocity] = self.state;
        let a = action[0];
        // Python's `min(max(a, -1.0), 1.0)`.
        let force = if -1.0 > a { -1.0 } else { a };
        let force = if 1.0 < force { 1.0 } else { force };
        let three_p = match (self.reference, self.fresh) {
            (Reference::Gymnasium1, false) => f64::from(3.0f32 * position as f32),
            _ => 3.0 * position,
        };
        // `clamp` computes what the reference's two comparisons do, NaN included.
        let mut velocity = (velocity + velocity_change(three_p, force)).clamp(-MAX_SPEED, MAX_SPEED);
        let position = (position + velocity).clamp(MIN_POSITION, MAX_POSITION);
        if position == MIN_POSITION && velocity < 0.0 {
            velocity = 0.0;
        }
        let terminated = position >= GOAL_POSITION && velocity >= 0.0;
        let reward = if terminated { 100.0 } else { 0.0 } - py_square(a) * 0.1;
        self.state = match self.reference {
            Reference::Gym0154 => [position, velocity],
            Reference::Gymnasium1 => [f64::from(position as f32), f64::from(velocity as f32)],
        };
        self.fresh = false;
        obs.copy_from_slice(&self.state);
        Step { reward, terminated, truncated: self.time.tick(self.spec.max_episode_steps) }
    }

    /// Every step costs `0.1*a^2 >= 0`; reaching the goal, once, earns 100.
    fn return_bound(&self) -> Option<f64> {
        Some(100.0)
    }
}
