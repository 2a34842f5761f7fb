//! `InvertedPendulumSwingupBulletEnv-v0` (swing a pole up from hanging and hold it, reward
//! `cos θ` per step) and `InvertedDoublePendulumBulletEnv-v0` (balance two poles in a chain,
//! until the upper one's centre drops): a cart driven along a ±1 m rail, 1000 steps. Sources:
//! pybullet_envs' `gym_pendulum_envs.py` and `robot_pendula.py`.
//!
//! Both reset as the reference does from its second episode on: `restoreState` of the state
//! saved at the first reset (cart at rest at 0), then the poles' joints set from the seed's
//! draws. The reference's first episode, which has no state to restore, comes out identical.

use rubullet::{BodyId, StateId};

use super::super::numpy::EnvRng;
use super::super::{Env, EnvSpec, ObsPrecision, Reference, SeedCache, Step, TimeLimit, clip, py_square};
use super::{
    DOUBLE_PENDULUM_MODEL, MAX_EPISODE_STEPS, Model, SWINGUP_MODEL, Scene, SetupError, Simulation, TimeFeature, World,
};

/// The cart's prismatic joint; joint 1 fixes the cart's body to it.
const SLIDER: usize = 0;
/// The (lower) pole's hinge on the cart.
const HINGE: usize = 2;
/// The double pendulum's upper hinge, at the tip of the lower pole.
const HINGE2: usize = 4;
/// The double pendulum's upper pole: the link whose centre of mass the reward watches.
const POLE2: usize = 5;

/// The swing-up's hanging start: `3.1415 + U(-0.1, 0.1)`, as the reference writes it (not π).
#[allow(clippy::approx_constant)]
const SWINGUP_START_ANGLE: f64 = 3.1415;
/// `100 * clip(a, -1, 1)` newtons on the swing-up's cart.
const SWINGUP_FORCE: f64 = 100.0;
/// `200 * clip(a, -1, 1)` newtons on the double pendulum's cart.
const DOUBLE_PENDULUM_FORCE: f64 = 200.0;
/// The double pendulum's `alive_bonus`.
const ALIVE_BONUS: f64 = 10.0;
/// The highest the upper pole's centre of mass can be, both poles upright: the lower pole's
/// length plus half the upper one's, as the importer rounds them (to `f32`), with room for
/// the engine's rounding.
const POLE2_HIGHEST_CENTRE: f64 = 0.6000000238418579 + 0.30000001192092896 + 1e-9;
/// The largest reward a double-pendulum step can earn: no distance penalty but the height's.
const DOUBLE_PENDULUM_MAX_REWARD: f64 =
    ALIVE_BONUS - (POLE2_HIGHEST_CENTRE + 0.3 - 2.0) * (POLE2_HIGHEST_CENTRE + 0.3 - 2.0);

/// `uniform(low=-.1, high=.1)` from gym's seeding of `seed`, `N` times in a row.
fn reset_draws<const N: usize>(seed: u64) -> [f64; N] {
    let mut rng = EnvRng::gym(seed);
    [0; N].map(|_| rng.uniform(-0.1, 0.1))
}

/// What both pendulums keep: the world, the state their resets restore, the time limit.
struct Pendulum {
    sim: Simulation,
    robot: BodyId,
    /// The state saved at the first reset.
    start: StateId,
    time: TimeLimit,
    time_feature: TimeFeature,
}

impl Pendulum {
    /// Builds the world and runs the reference's first reset (`initial_angles` for the poles'
    /// hinges, which later resets overwrite), saving the state every later reset restores.
    fn build(
        model: &Model,
        hinges: &[usize],
        initial_angles: &[f64],
        time_feature: TimeFeature,
    ) -> Result<Pendulum, SetupError> {
        let World { mut sim, robot, .. } = World::build(Scene::Empty, model)?;
        Self::set_poles(&mut sim, robot, hinges, initial_angles);
        let start = sim.save_state()?;
        Ok(Pendulum { sim, robot, start, time: TimeLimit::default(), time_feature })
    }

    /// `robot_specific_reset` after the draws: each hinge at its angle, at rest, with its motor
    /// disabled; then each hinge's torque set to 0.
    fn set_poles(sim: &mut Simulation, robot: BodyId, hinges: &[usize], angles: &[f64]) {
        for (&hinge, &angle) in hinges.iter().zip(angles) {
            sim.reset_joint(robot, hinge, angle);
        }
        for &hinge in hinges {
            sim.set_torque(robot, hinge, 0.0);
        }
    }

    /// `InvertedPendulumBulletEnv.reset` from the second episode on: the first reset's state,
    /// then the poles.
    fn reset(&mut self, hinges: &[usize], angles: &[f64]) {
        self.sim.restore_state(self.start);
        Self::set_poles(&mut self.sim, self.robot, hinges, angles);
        self.time.reset();
    }

    /// `apply_action` and `scene.global_step()`: the cart's force, one step.
    fn push(&mut self, force: f64, action: &[f64]) {
        self.sim.set_torque(self.robot, SLIDER, force * clip(action[0], -1.0, 1.0));
        self.sim.step();
    }

    /// Counts a step (before it is observed: the time feature counts it); true at the time
    /// limit, where gym's `TimeLimit` truncates the episode unless it terminated.
    fn count_step(&mut self) -> bool {
        self.time.tick(MAX_EPISODE_STEPS)
    }

    fn remaining_steps(&self) -> usize {
        MAX_EPISODE_STEPS.saturating_sub(self.time.steps())
    }
}

/// `InvertedPendulumSwingupBulletEnv-v0`. Observation `[x, ẋ, cos θ, sin θ, θ̇]` (float64, θ = 0
/// upright), then the time feature when on.
pub struct InvertedPendulumSwingup {
    spec: EnvSpec,
    pendulum: Pendulum,
    start_offsets: SeedCache<[f64; 1]>,
}

impl InvertedPendulumSwingup {
    /// # Panics
    /// If Bullet cannot be set up: see [`InvertedPendulumSwingup::try_new`].
    pub fn new(time_feature: TimeFeature) -> InvertedPendulumSwingup {
        Self::try_new(time_feature).unwrap_or_else(|e| panic!("InvertedPendulumSwingupBulletEnv-v0: {e}"))
    }

    /// The environment, or why Bullet could not be set up (the model files could not be
    /// written to the temporary directory, or Bullet rejected them).
    pub fn try_new(time_feature: TimeFeature) -> Result<InvertedPendulumSwingup, String> {
        let id = match time_feature {
            TimeFeature::On => "InvertedPendulumSwingupBulletEnv-v0",
            TimeFeature::Off => "InvertedPendulumSwingupBulletEnv-v0-notime",
        };
        let mut start_offsets = SeedCache::new();
        let [offset] = start_offsets.get_or(0, reset_draws::<1>);
        let pendulum = Pendulum::build(&SWINGUP_MODEL, &[HINGE], &[SWINGUP_START_ANGLE + offset], time_feature)?;
        Ok(InvertedPendulumSwingup {
            spec: EnvSpec {
                id,
                reference: Some(Reference::Gym0154),
                observation_size: time_feature.observation_size(5),
                action_bounds: vec![(-1.0, 1.0)],
                max_episode_steps: MAX_EPISODE_STEPS,
                observation_precision: ObsPrecision::F64,
                reward_scale: (0.0, 891.34),
                summary: match time_feature {
                    TimeFeature::On => {
                        "swing up and balance a pole on a cart (Bullet), force 100*a; obs [x, x', cos, sin, theta', 1-t/1000]; reward cos(theta), 1000 steps"
                    }
                    TimeFeature::Off => {
                        "as InvertedPendulumSwingupBulletEnv-v0 without the time feature: obs [x, x', cos, sin, theta']"
                    }
                },
            },
            pendulum,
            start_offsets,
        })
    }

    /// `calc_state`; returns θ for the reward.
    fn observe(&mut self, obs: &mut [f64]) -> f64 {
        let p = &mut self.pendulum;
        let [(theta, theta_dot), (x, x_dot)] = p.sim.joints(p.robot, [HINGE, SLIDER]);
        obs[..5].copy_from_slice(&[x, x_dot, theta.cos(), theta.sin(), theta_dot]);
        p.time_feature.write(obs, 5, p.time.steps());
        theta
    }
}

impl Env for InvertedPendulumSwingup {
    fn spec(&self) -> &EnvSpec {
        &self.spec
    }

    fn reset(&mut self, seed: u64, obs: &mut [f64]) {
        let [offset] = self.start_offsets.get_or(seed, reset_draws::<1>);
        self.pendulum.reset(&[HINGE], &[SWINGUP_START_ANGLE + offset]);
        self.observe(obs);
    }

    fn step(&mut self, action: &[f64], obs: &mut [f64]) -> Step {
        self.pendulum.push(SWINGUP_FORCE, action);
        let truncated = self.pendulum.count_step();
        let theta = self.observe(obs);
        Step { reward: theta.cos(), terminated: false, truncated }
    }

    /// `cos θ ≤ 1` per step, and no step ends the episode early.
    fn return_bound(&self) -> Option<f64> {
        Some(self.pendulum.remaining_steps() as f64)
    }
}

/// `InvertedDoublePendulumBulletEnv-v0`. Observation `[x, ẋ, x₂, cos θ₁, sin θ₁, θ̇₁, cos θ₂,
/// sin θ₂, θ̇₂]` (float64; `x₂` the upper pole's centre of mass, θ₂ relative to the lower pole),
/// then the time feature when on.
pub struct InvertedDoublePendulum {
    spec: EnvSpec,
    pendulum: Pendulum,
    start_angles: SeedCache<[f64; 2]>,
}

impl InvertedDoublePendulum {
    /// # Panics
    /// If Bullet cannot be set up: see [`InvertedDoublePendulum::try_new`].
    pub fn new(time_feature: TimeFeature) -> InvertedDoublePendulum {
        Self::try_new(time_feature).unwrap_or_else(|e| panic!("InvertedDoublePendulumBulletEnv-v0: {e}"))
    }

    /// The environment, or why Bullet could not be set up (the model files could not be
    /// written to the temporary directory, or Bullet rejected them).
    pub fn try_new(time_feature: TimeFeature) -> Result<InvertedDoublePendulum, String> {
        let id = match time_feature {
            TimeFeature::On => "InvertedDoublePendulumBulletEnv-v0",
            TimeFeature::Off => "InvertedDoublePendulumBulletEnv-v0-notime",
        };
        let mut start_angles = SeedCache::new();
        let angles = start_angles.get_or(0, reset_draws::<2>);
        let pendulum = Pendulum::build(&DOUBLE_PENDULUM_MODEL, &[HINGE, HINGE2], &angles, time_feature)?;
        Ok(InvertedDoublePendulum {
            spec: EnvSpec {
                id,
                reference: Some(Reference::Gym0154),
                observation_size: time_feature.observation_size(9),
                action_bounds: vec![(-1.0, 1.0)],
                max_episode_steps: MAX_EPISODE_STEPS,
                observation_precision: ObsPrecision::F64,
                reward_scale: (0.0, 9357.77),
                summary: match time_feature {
                    TimeFeature::On => {
                        "balance two poles on a cart (Bullet), force 200*a; obs [x, x', x2, cos1, sin1, theta1', cos2, sin2, theta2', 1-t/1000]; 10 - height/position penalty, ends when the poles fall, 1000 steps"
                    }
                    TimeFeature::Off => {
                        "as InvertedDoublePendulumBulletEnv-v0 without the time feature: obs [x, x', x2, cos1, sin1, theta1', cos2, sin2, theta2']"
                    }
                },
            },
            pendulum,
            start_angles,
        })
    }

    /// `calc_state`; returns the upper pole's centre of mass `(x, z)` for the reward.
    fn observe(&mut self, obs: &mut [f64]) -> (f64, f64) {
        let p = &mut self.pendulum;
        let [(theta, theta_dot), (gamma, gamma_dot), (x, x_dot)] = p.sim.joints(p.robot, [HINGE, HINGE2, SLIDER]);
        // `pole2.pose().xyz()`: `getLinkState(...)[0]`, the link's centre of mass.
        let centre = p.sim.link_position(p.robot, POLE2);
        obs[..9].copy_from_slice(&[
            x,
            x_dot,
            centre[0],
            theta.cos(),
            theta.sin(),
            theta_dot,
            gamma.cos(),
            gamma.sin(),
            gamma_dot,
        ]);
        p.time_feature.write(obs, 9, p.time.steps());
        (centre[0], centre[2])
    }
}

impl Env for InvertedDoublePendulum {
    fn spec(&self) -> &EnvSpec {
        &self.spec
    }

    fn reset(&mut self, seed: u64, obs: &mut [f64]) {
        // `uniform(low=-.1, high=.1, size=[2])`: the lower hinge's angle, then the upper's.
        let angles = self.start_angles.get_or(seed, reset_draws::<2>);
        self.pendulum.reset(&[HINGE, HINGE2], &angles);
        self.observe(obs);
    }

    fn step(&mut self, action: &[f64], obs: &mut [f64]) -> Step {
        self.pendulum.push(DOUBLE_PENDULUM_FORCE, action);
        let at_time_limit = self.pendulum.count_step();
        let (x, z) = self.observe(obs);
        // `0.01 * pos_x**2 + (pos_y + 0.3 - 2)**2`; the upright pole's centre is at 0.9, the
        // 0.3 makes it the tip's height, 1.2.
        let distance_penalty = 0.01 * py_square(x) + py_square(z + 0.3 - 2.0);
        let terminated = z + 0.3 <= 1.0;
        let truncated = at_time_limit && !terminated;
        // `sum([alive_bonus, -dist_penalty, -vel_penalty])` with `vel_penalty = 0`: adding the
        // zeros changes no bit.
        Step { reward: ALIVE_BONUS - distance_penalty, terminated, truncated }
    }

    /// At most [`DOUBLE_PENDULUM_MAX_REWARD`] (9.36) per remaining step.
    fn return_bound(&self) -> Option<f64> {
        Some(self.pendulum.remaining_steps() as f64 * DOUBLE_PENDULUM_MAX_REWARD)
    }
}
