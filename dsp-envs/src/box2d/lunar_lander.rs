//! `LunarLanderContinuous-v2` (gym 0.15.4, the paper's) and `LunarLanderContinuous-v3`
//! (Gymnasium 1.x, `LunarLander-v3` with `continuous=True`): land a rocket on a pad with a
//! throttled main engine and two side engines, 1000 steps.
//!
//! Given the same random draws the two versions are the same simulation. They differ in the
//! generator (so one seed gives different episodes), in v2 rounding the action to `f32` before
//! using it, and in v2 leaving a cosmetic particle body in its world for every engine firing;
//! particles collide only with the ground, never touch the lander's island and draw nothing
//! from the generator, so they are not simulated here.

use wrapped2d::b2;

use super::super::numpy::EnvRng;
use super::super::{Env, EnvSpec, ObsPrecision, Reference, SeedCache, Step, TimeLimit, clip};
use super::{
    ContactFlags, FPS, RevoluteJoint, SCALE, VIEWPORT_H, VIEWPORT_W, World, dynamic_body, f32_value, fixture_def,
    seeded_rng, vec2,
};

const MAIN_ENGINE_POWER: f64 = 13.0;
const SIDE_ENGINE_POWER: f64 = 0.6;
/// The initial push is `U(-1000, 1000)` on each axis.
const INITIAL_RANDOM: f64 = 1000.0;
/// The lander's polygon in pixels; Box2D gets it divided by [`SCALE`].
const LANDER_POLY: [(f64, f64); 6] =
    [(-14.0, 17.0), (-17.0, 0.0), (-17.0, -10.0), (17.0, -10.0), (17.0, 0.0), (14.0, 17.0)];
const LEG_AWAY: f64 = 20.0;
const LEG_DOWN: f64 = 18.0;
const LEG_W: f64 = 2.0;
const LEG_H: f64 = 8.0;
const LEG_SPRING_TORQUE: f64 = 40.0;
const SIDE_ENGINE_HEIGHT: f64 = 14.0;
const SIDE_ENGINE_AWAY: f64 = 12.0;
/// Gymnasium's `MAIN_ENGINE_Y_LOCATION`; gym 0.15.4 writes the literal 4.
const MAIN_ENGINE_Y_LOCATION: f64 = 4.0;
/// Terrain chunks; their 12 random heights are the first draws of an episode.
const CHUNKS: usize = 11;

const W: f64 = VIEWPORT_W / SCALE;
const H: f64 = VIEWPORT_H / SCALE;
const HELIPAD_Y: f64 = H / 4.0;

/// Lunar lander with continuous throttle, in the paper's (v2) or Gymnasium's (v3) version.
pub struct LunarLanderContinuous {
    spec: EnvSpec,
    /// The implementation reproduced (also in `spec`, for users of the trait).
    reference: Reference,
    episode: Episode,
    starts: SeedCache<Start>,
    time: TimeLimit,
}

/// What `reset(seed)` draws before building the world: a pure function of the seed.
#[derive(Clone)]
struct Start {
    /// `smooth_y`: the terrain's 11 vertex heights.
    smooth_y: [f64; CHUNKS],
    /// The initial `ApplyForceToCenter` force.
    force: (f64, f64),
    /// The generator after those draws; each step draws its engine dispersion from it.
    rng: EnvRng,
}

/// One episode's world and the state the reference keeps beside it.
struct Episode {
    world: World,
    lander: b2::BodyHandle,
    legs: [b2::BodyHandle; 2],
    rng: EnvRng,
    /// `None` until the first step (the one `reset` runs), which earns no shaping reward.
    prev_shaping: Option<f64>,
}

/// What one reference `step` computes.
struct Outcome {
    /// The state in `f64`, before the observation's `float32` cast.
    state: [f64; 8],
    reward: f64,
    terminated: bool,
}

impl LunarLanderContinuous {
    /// The environment reproducing `reference`: `LunarLanderContinuous-v2` for gym 0.15.4,
    /// `LunarLanderContinuous-v3` for Gymnasium; reset at seed 0, as the reference's constructor does.
    pub fn new(reference: Reference) -> LunarLanderContinuous {
        let id = match reference {
            Reference::Gym0154 => "LunarLanderContinuous-v2",
            Reference::Gymnasium1 => "LunarLanderContinuous-v3",
        };
        let mut starts = SeedCache::new();
        // The reference's constructor resets too; an episode always exists.
        let episode = Episode::build(starts.get_or(0, |seed| Start::draw(reference, seed)));
        LunarLanderContinuous {
            reference,
            spec: EnvSpec {
                id,
                reference: Some(reference),
                observation_size: 8,
                action_bounds: vec![(-1.0, 1.0); 2],
                max_episode_steps: 1000,
                observation_precision: ObsPrecision::F32,
                reward_scale: (0.0, 272.65),
                summary: "land on the pad with main/side engines; obs [x, y, vx, vy, angle, angle', legs]; +-100 at the end, 1000 steps",
            },
            episode,
            starts,
            time: TimeLimit::default(),
        }
    }

    /// The action as the reference's engines see it: clipped to [-1, 1], and in v2 then cast
    /// to `float32` (`np.clip(action, -1, +1).astype(np.float32)`).
    fn engine_action(&self, action: &[f64]) -> [f64; 2] {
        let clipped = [clip(action[0], -1.0, 1.0), clip(action[1], -1.0, 1.0)];
        match self.reference {
            Reference::Gym0154 => clipped.map(f32_value),
            Reference::Gymnasium1 => clipped,
        }
    }
}

impl Start {
    /// The reset's draws, in the reference's order: 12 terrain heights, then the push.
    fn draw(reference: Reference, seed: u64) -> Start {
        let mut rng = seeded_rng(reference, seed);
        let mut height = [0.0; CHUNKS + 1];
        for h in &mut height {
            *h = rng.uniform(0.0, H / 2.0);
        }
        for h in &mut height[CHUNKS / 2 - 2..=CHUNKS / 2 + 2] {
            *h = HELIPAD_Y;
        }
        let smooth_y = std::array::from_fn(|i| {
            // `height[i - 1]` at i = 0 is Python's `height[-1]`, the last height.
            let before = if i == 0 { height[CHUNKS] } else { height[i - 1] };
            0.33 * (before + height[i] + height[i + 1])
        });
        let force_x = rng.uniform(-INITIAL_RANDOM, INITIAL_RANDOM);
        let force_y = rng.uniform(-INITIAL_RANDOM, INITIAL_RANDOM);
        Start { smooth_y, force: (force_x, force_y), rng }
    }
}

impl Episode {
    /// A fresh world, built in the reference's creation order (which fixes Box2D's solver
    /// order): the moon, the lander and its push, then each leg and its joint.
    fn build(start: Start) -> Episode {
        let mut world = World::new();

        let moon = world.create_body(
            &b2::BodyDef::new(),
            &b2::EdgeShape::new_with(&vec2(0.0, 0.0), &vec2(W, 0.0)),
            // Made with `shapes=`, so a default fixture definition: friction 0.2.
            &mut fixture_def(0.0, 0.2, 0x0001, 0xFFFF),
            ContactFlags::default(),
        );
        let chunk_x = |i: usize| W / (CHUNKS - 1) as f64 * i as f64;
        for i in 0..CHUNKS - 1 {
            let edge = b2::EdgeShape::new_with(
                &vec2(chunk_x(i), start.smooth_y[i]),
                &vec2(chunk_x(i + 1), start.smooth_y[i + 1]),
            );
            world.body_mut(moon).create_fixture_with(&edge, &mut fixture_def(0.0, 0.1, 0x0001, 0xFFFF), ());
        }

        let initial_x = VIEWPORT_W / SCALE / 2.0;
        let initial_y = VIEWPORT_H / SCALE;
        let lander_poly = LANDER_POLY.map(|(x, y)| vec2(x / SCALE, y / SCALE));
        let lander = world.create_body(
            &dynamic_body(initial_x, initial_y, 0.0),
            &b2::PolygonShape::new_with(&lander_poly),
            &mut fixture_def(5.0, 0.1, 0x0010, 0x001),
            ContactFlags::fatal(),
        );
        world.body_mut(lander).apply_force_to_center(&vec2(start.force.0, start.force.1), true);

        let legs = [-1.0, 1.0].map(|i: f64| {
            let leg = world.create_body(
                &dynamic_body(initial_x - i * LEG_AWAY / SCALE, initial_y, i * 0.05),
                &b2::PolygonShape::new_box((LEG_W / SCALE) as f32, (LEG_H / SCALE) as f32),
                &mut fixture_def(1.0, 0.2, 0x0020, 0x001),
                ContactFlags::tracks_ground(),
            );
            let limits = if i < 0.0 { (0.9 - 0.5, 0.9) } else { (-0.9, -0.9 + 0.5) };
            world.create_revolute_joint(RevoluteJoint {
                body_a: lander,
                body_b: leg,
                local_anchor_a: vec2(0.0, 0.0),
                local_anchor_b: vec2(i * LEG_AWAY / SCALE, LEG_DOWN / SCALE),
                limits,
                motor_speed: 0.3 * i,
                max_motor_torque: LEG_SPRING_TORQUE,
            });
            leg
        });

        Episode { world, lander, legs, rng: start.rng, prev_shaping: None }
    }

    /// The reference's `step` for an action already clipped (and rounded, in v2).
    fn advance(&mut self, action: [f64; 2]) -> Outcome {
        let angle = f64::from(self.world.body(self.lander).angle());
        let tip = (angle.sin(), angle.cos());
        let side = (-tip.1, tip.0);
        // Both dispersion draws happen every step, whether an engine fires or not.
        let dispersion = [self.rng.uniform(-1.0, 1.0) / SCALE, self.rng.uniform(-1.0, 1.0) / SCALE];

        let mut main_power = 0.0;
        if action[0] > 0.0 {
            main_power = (clip(action[0], 0.0, 1.0) + 1.0) * 0.5;
            let ox = tip.0 * (MAIN_ENGINE_Y_LOCATION / SCALE + 2.0 * dispersion[0]) + side.0 * dispersion[1];
            let oy = -tip.1 * (MAIN_ENGINE_Y_LOCATION / SCALE + 2.0 * dispersion[0]) - side.1 * dispersion[1];
            self.fire((ox, oy), None, MAIN_ENGINE_POWER, main_power);
        }

        let mut side_power = 0.0;
        if action[1].abs() > 0.5 {
            let direction = action[1].signum();
            side_power = clip(action[1].abs(), 0.5, 1.0);
            let lever = 3.0 * dispersion[1] + direction * SIDE_ENGINE_AWAY / SCALE;
            let ox = tip.0 * dispersion[0] + side.0 * lever;
            let oy = -tip.1 * dispersion[0] - side.1 * lever;
            // `17` where SIDE_ENGINE_HEIGHT (14) was presumably meant: the reference's quirk.
            let mount = (-tip.0 * 17.0 / SCALE, tip.1 * SIDE_ENGINE_HEIGHT / SCALE);
            self.fire((ox, oy), Some(mount), SIDE_ENGINE_POWER, side_power);
        }

        self.world.step();

        let lander = self.world.body(self.lander);
        let (pos, vel) = (lander.position(), lander.linear_velocity());
        let leg_contact = self.legs.map(|leg| f64::from(u8::from(self.world.flags(leg).ground_contact)));
        let state = [
            (f64::from(pos.x) - VIEWPORT_W / SCALE / 2.0) / (VIEWPORT_W / SCALE / 2.0),
            (f64::from(pos.y) - (HELIPAD_Y + LEG_DOWN / SCALE)) / (VIEWPORT_H / SCALE / 2.0),
            f64::from(vel.x) * (VIEWPORT_W / SCALE / 2.0) / FPS,
            f64::from(vel.y) * (VIEWPORT_H / SCALE / 2.0) / FPS,
            f64::from(lander.angle()),
            20.0 * f64::from(lander.angular_velocity()) / FPS,
            leg_contact[0],
            leg_contact[1],
        ];
        let awake = lander.is_awake();
        drop(lander);

        let shaping = -100.0 * (state[0] * state[0] + state[1] * state[1]).sqrt()
            - 100.0 * (state[2] * state[2] + state[3] * state[3]).sqrt()
            - 100.0 * state[4].abs()
            + 10.0 * state[6]
            + 10.0 * state[7];
        let mut reward = self.prev_shaping.map_or(0.0, |prev| shaping - prev);
        self.prev_shaping = Some(shaping);
        reward -= main_power * 0.30;
        reward -= side_power * 0.03;

        let mut terminated = false;
        if self.world.flags(self.lander).touched || state[0].abs() >= 1.0 {
            terminated = true;
            reward = -100.0;
        }
        // Box2D put the lander to sleep: it came to rest.
        if !awake {
            terminated = true;
            reward = 100.0;
        }
        Outcome { state, reward, terminated }
    }

    /// Fires an engine: the impulse `-(ox, oy) * engine_power * throttle`, applied at the
    /// lander's position plus `(ox, oy)`, plus `mount` for a side engine. The sums and products
    /// keep the reference's order (`(pos + ox) + mount`, `(-ox * power) * throttle`), because
    /// another order rounds differently.
    fn fire(&mut self, (ox, oy): (f64, f64), mount: Option<(f64, f64)>, engine_power: f64, throttle: f64) {
        let mut lander = self.world.body_mut(self.lander);
        let pos = *lander.position();
        let (mut x, mut y) = (f64::from(pos.x) + ox, f64::from(pos.y) + oy);
        if let Some((mount_x, mount_y)) = mount {
            x += mount_x;
            y += mount_y;
        }
        let impulse = vec2(-ox * engine_power * throttle, -oy * engine_power * throttle);
        lander.apply_linear_impulse(&impulse, &vec2(x, y), true);
    }
}

fn observe(state: &[f64; 8], obs: &mut [f64]) {
    for (o, &s) in obs.iter_mut().zip(state) {
        *o = f32_value(s);
    }
}

impl Env for LunarLanderContinuous {
    fn spec(&self) -> &EnvSpec {
        &self.spec
    }

    fn reset(&mut self, seed: u64, obs: &mut [f64]) {
        let reference = self.reference;
        let start = self.starts.get_or(seed, |seed| Start::draw(reference, seed));
        self.episode = Episode::build(start);
        self.time.reset();
        // The reference's reset returns the observation of `step([0, 0])`.
        let outcome = self.episode.advance([0.0, 0.0]);
        observe(&outcome.state, obs);
    }

    fn step(&mut self, action: &[f64], obs: &mut [f64]) -> Step {
        let outcome = self.episode.advance(self.engine_action(action));
        observe(&outcome.state, obs);
        Step {
            reward: outcome.reward,
            terminated: outcome.terminated,
            truncated: self.time.tick(self.spec.max_episode_steps),
        }
    }

    /// Rewards telescope the shaping potential, which is at most 20 (both legs down, at rest on
    /// the pad), minus fuel; an ending replaces the last step's reward by +100 or -100. So the
    /// rest of an episode earns at most `20 - shaping + 100`.
    fn return_bound(&self) -> Option<f64> {
        self.episode.prev_shaping.map(|shaping| 120.0 - shaping)
    }
}
