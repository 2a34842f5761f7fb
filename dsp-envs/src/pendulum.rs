//! `Pendulum-v0` (gym 0.15.4, the paper's) and `Pendulum-v1` (Gymnasium): swing a pendulum up
//! and hold it, torque in [-2, 2], 200 steps. The versions differ in when the angular velocity
//! is clipped and in observation precision.

use std::f64::consts::PI;

use super::numpy::EnvRng;
use super::real::Real;
use super::{Env, EnvSpec, ObsPrecision, Reference, SeedCache, Step, TimeLimit, clip, py_square};

/// The angular velocity is clipped to `[-MAX_SPEED, MAX_SPEED]`, rad/s (gym 0.15.4 clips after
/// the angle update, Gymnasium before).
pub const MAX_SPEED: f64 = 8.0;
/// The torque is clipped to `[-MAX_TORQUE, MAX_TORQUE]`, N·m: the action bounds.
pub const MAX_TORQUE: f64 = 2.0;
/// The (semi-implicit Euler) time step, s.
pub const DT: f64 = 0.05;
/// Gravitational acceleration, m/s² (the reference's default `g`).
pub const G: f64 = 10.0;
/// The pendulum's mass, kg.
pub const M: f64 = 1.0;
/// The pendulum's length, m.
pub const L: f64 = 1.0;

/// `Pendulum-v0` or `Pendulum-v1`, by the reference it reproduces (see the module docs).
pub struct Pendulum {
    spec: EnvSpec,
    /// The implementation reproduced (also in `spec`, for users of the trait).
    reference: Reference,
    /// `[theta, theta_dot]`, float64 in both versions.
    state: [f64; 2],
    initial: SeedCache<[f64; 2]>,
    time: TimeLimit,
}

/// `((x + pi) % (2 pi)) - pi` with numpy's floor-style remainder.
pub fn angle_normalize(x: f64) -> f64 {
    let b = 2.0 * PI;
    let a = x + PI;
    let mut r = a % b;
    if r != 0.0 {
        if (b < 0.0) != (r < 0.0) {
            r += b;
        }
    } else {
        r = 0.0f64.copysign(b);
    }
    r - PI
}

/// The pendulum's angular acceleration at angle `theta` under torque `u`, as each version
/// writes it (the same up to rounding). Generic so that the stability analysis differentiates
/// exactly these equations.
pub fn angular_acceleration<R: Real>(reference: Reference, theta: R, u: R) -> R {
    let c = R::lift;
    match reference {
        Reference::Gym0154 => c(-3.0 * G / (2.0 * L)) * (theta + c(PI)).sin() + c(3.0 / (M * L * L)) * u,
        Reference::Gymnasium1 => c(3.0 * G / (2.0 * L)) * theta.sin() + c(3.0 / (M * L * L)) * u,
    }
}

impl Pendulum {
    /// The environment reproducing `reference`: `Pendulum-v0` for gym 0.15.4, `Pendulum-v1` (float32
    /// observations) for Gymnasium; before its first `reset`.
    pub fn new(reference: Reference) -> Pendulum {
        let (id, precision) = match reference {
            Reference::Gym0154 => ("Pendulum-v0", ObsPrecision::F64),
            Reference::Gymnasium1 => ("Pendulum-v1", ObsPrecision::F32),
        };
        Pendulum {
            reference,
            spec: EnvSpec {
                id,
                reference: Some(reference),
                observation_size: 3,
                action_bounds: vec![(-MAX_TORQUE, MAX_TORQUE)],
                max_episode_steps: 200,
                observation_precision: precision,
                reward_scale: (-1300.0, -147.56),
                summary: "swing up a pendulum, torque 2*a; obs [cos, sin, theta']; cost of angle, speed, torque; 200 steps",
            },
            state: [0.0; 2],
            initial: SeedCache::new(),
            time: TimeLimit::default(),
        }
    }

    /// The current state `[theta, theta_dot]`, as the reference's `env.state`: the angle from
    /// upright (rad, not normalized) and the angular velocity (rad/s), float64 in both versions.
    pub fn state(&self) -> [f64; 2] {
        self.state
    }

    /// Puts the pendulum at `[theta, theta_dot]` (after a `reset`, which starts the time limit).
    pub fn set_state(&mut self, state: [f64; 2]) {
        self.state = state;
    }

    fn observe(&self, obs: &mut [f64]) {
        let [theta, theta_dot] = self.state;
        let values = [theta.cos(), theta.sin(), theta_dot];
        for (o, v) in obs.iter_mut().zip(values) {
            *o = match self.spec.observation_precision {
                ObsPrecision::F64 => v,
                ObsPrecision::F32 => f64::from(v as f32),
            };
        }
    }
}

impl Env for Pendulum {
    fn spec(&self) -> &EnvSpec {
        &self.spec
    }

    fn reset(&mut self, seed: u64, obs: &mut [f64]) {
        let reference = self.reference;
        // `uniform(low=-high, high=high)` with `high = [pi, 1]`: theta, then theta_dot.
        self.state = self.initial.get_or(seed, |seed| {
            let mut rng = match reference {
                Reference::Gym0154 => EnvRng::gym(seed),
                Reference::Gymnasium1 => EnvRng::gymnasium(seed),
            };
            let theta = rng.uniform(-PI, PI);
            [theta, rng.uniform(-1.0, 1.0)]
        });
        self.time.reset();
        self.observe(obs);
    }

    fn step(&mut self, action: &[f64], obs: &mut [f64]) -> Step {
        let [th, thdot] = self.state;
        let u = clip(action[0], -MAX_TORQUE, MAX_TORQUE);
        let norm = angle_normalize(th);
        let cost = py_square(norm) + 0.1 * py_square(thdot) + 0.001 * py_square(u);
        self.state = match self.reference {
            Reference::Gym0154 => {
                let new_thdot = thdot + angular_acceleration(self.reference, th, u) * DT;
                let new_th = th + new_thdot * DT;
                [new_th, clip(new_thdot, -MAX_SPEED, MAX_SPEED)]
            }
            Reference::Gymnasium1 => {
                let new_thdot = clip(thdot + angular_acceleration(self.reference, th, u) * DT, -MAX_SPEED, MAX_SPEED);
                [th + new_thdot * DT, new_thdot]
            }
        };
        self.observe(obs);
        Step { reward: -cost, terminated: false, truncated: self.time.tick(self.spec.max_episode_steps) }
    }

    /// Every reward is a negated cost.
    fn return_bound(&self) -> Option<f64> {
        Some(0.0)
    }
}
