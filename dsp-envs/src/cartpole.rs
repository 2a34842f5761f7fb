//! `CartPoleContinuous-v0`: the paper's continuous cart-pole (DSO's
//! `CustomCartPoleContinuousEnv`, a continuous-action version of Sutton's pole.c): force `30*a`,
//! explicit Euler at dt = 0.02, 1000 steps, gym 0.15.4 seeding.

use super::numpy::EnvRng;
use super::real::Real;
use super::{Env, EnvSpec, ObsPrecision, Reference, SeedCache, Step, TimeLimit, clip};

/// Gravitational acceleration, m/s².
pub const GRAVITY: f64 = 9.8;
/// The cart's mass, kg.
pub const MASS_CART: f64 = 1.0;
/// The pole's mass, kg.
pub const MASS_POLE: f64 = 0.1;
/// Half the pole's length, m (the reference's `length`).
pub const LENGTH: f64 = 0.5;
/// Force on the cart at action 1, N: the force is `FORCE_MAG * a` with `a` clipped to [-1, 1].
pub const FORCE_MAG: f64 = 30.0;
/// The Euler time step, s.
pub const TAU: f64 = 0.02;
/// The episode terminates when the cart is farther than this from the centre, m.
pub const X_THRESHOLD: f64 = 2.4;

/// `CartPoleContinuous-v0` (see the module docs); its state is `[x, x', theta, theta']`, the
/// observation.
pub struct CartPoleContinuous {
    spec: EnvSpec,
    state: [f64; 4],
    initial: SeedCache<[f64; 4]>,
    time: TimeLimit,
}

impl CartPoleContinuous {
    /// The environment, before its first `reset`.
    pub fn new() -> CartPoleContinuous {
        CartPoleContinuous {
            spec: EnvSpec {
                id: "CartPoleContinuous-v0",
                reference: Some(Reference::Gym0154),
                observation_size: 4,
                action_bounds: vec![(-1.0, 1.0)],
                max_episode_steps: 1000,
                observation_precision: ObsPrecision::F64,
                reward_scale: (0.0, 1000.0),
                summary: "pole on a cart, force 30*a; obs [x, x', theta, theta']; +1 per step, 1000 steps",
            },
            state: [0.0; 4],
            initial: SeedCache::new(),
            time: TimeLimit::default(),
        }
    }

    /// The pole's angle threshold, as the reference computes it: 12 degrees.
    pub fn theta_threshold() -> f64 {
        12.0 * 2.0 * std::f64::consts::PI / 360.0
    }

    /// The current state `[x, x', theta, theta']`: cart position (m) and velocity (m/s), pole angle
    /// from upright (rad) and angular velocity (rad/s), as the reference's `env.state`.
    pub fn state(&self) -> [f64; 4] {
        self.state
    }

    /// Puts the cart-pole in `state` (after a `reset`, which starts the time limit), as the
    /// reference allows by assigning `env.unwrapped.state`.
    pub fn set_state(&mut self, state: [f64; 4]) {
        self.state = state;
    }

    /// The state derivative used by the Euler step, in the reference's order of operations:
    /// returns `(x'', theta'')` for force `force` at state `[x, x', theta, theta']`.
    ///
    /// Generic so that the stability analysis differentiates exactly these equations.
    pub fn accelerations<R: Real>(state: [R; 4], force: R) -> (R, R) {
        let [_, _, theta, theta_dot] = state;
        let c = R::lift;
        let total_mass = c(MASS_POLE + MASS_CART);
        let polemass_length = c(MASS_POLE * LENGTH);
        let (sin, cos) = (theta.sin(), theta.cos());
        let temp = (force + polemass_length * theta_dot * theta_dot * sin) / total_mass;
        let theta_acc =
            (c(GRAVITY) * sin - cos * temp) / (c(LENGTH) * (c(4.0 / 3.0) - c(MASS_POLE) * cos * cos / total_mass));
        let x_acc = temp - polemass_length * theta_acc * cos / total_mass;
        (x_acc, theta_acc)
    }
}

impl Default for CartPoleContinuous {
    fn default() -> Self {
        Self::new()
    }
}

impl Env for CartPoleContinuous {
    fn spec(&self) -> &EnvSpec {
        &self.spec
    }

    fn reset(&mut self, seed: u64, obs: &mut [f64]) {
        // `uniform(-0.05, 0.05, size=(4,))`: four draws in order.
        self.state = self.initial.get_or(seed, |seed| {
            let mut rng = EnvRng::gym(seed);
            [0; 4].map(|_| rng.uniform(-0.05, 0.05))
        });
        self.time.reset();
        obs.copy_from_slice(&self.state);
    }

    fn step(&mut self, action: &[f64], obs: &mut [f64]) -> Step {
        // DSO clips the action to the box before the reference's step asserts it is inside.
        let force = FORCE_MAG * clip(action[0], -1.0, 1.0);
        let (x_acc, theta_acc) = Self::accelerations(self.state, force);
        let [x, x_dot, theta, theta_dot] = self.state;
        self.state = [x + TAU * x_dot, x_dot + TAU * x_acc, theta + TAU * theta_dot, theta_dot + TAU * theta_acc];
        let [x, _, theta, _] = self.state;
        let limit = Self::theta_threshold();
        // The reference's comparisons, which leave a NaN state not terminated (a range's
        // `contains` would terminate it).
        #[allow(clippy::manual_range_contains)]
        let terminated = x < -X_THRESHOLD || x > X_THRESHOLD || theta < -limit || theta > limit;
        obs.copy_from_slice(&self.state);
        Step { reward: 1.0, terminated, truncated: self.time.tick(self.spec.max_episode_steps) }
    }

    /// +1 per step until the time limit.
    fn return_bound(&self) -> Option<f64> {
        Some(self.spec.max_episode_steps.saturating_sub(self.time.steps()) as f64)
    }
}
