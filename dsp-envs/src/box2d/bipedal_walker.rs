//! `BipedalWalker-v2` (gym 0.15.4, the paper's) and `BipedalWalker-v3` (Gymnasium 1.x): walk a
//! two-legged robot across gently uneven terrain with four motor torques, 1600 steps.
//!
//! Given the same random draws the versions are the same simulation, except for the lidar:
//! v2's ray-cast callback returns 0, stopping at the first terrain fixture Box2D reports, v3's
//! returns the hit fraction, keeping the closest. v2 observations are `float64`, v3's `float32`.

use wrapped2d::b2;

use super::super::{Env, EnvSpec, ObsPrecision, Reference, SeedCache, Step, TimeLimit, clip};
use super::{
    ContactFlags, FPS, RevoluteJoint, SCALE, VIEWPORT_H, VIEWPORT_W, World, dynamic_body, f32_value, fixture_def,
    np_sign, seeded_rng, vec2,
};

const MOTORS_TORQUE: f64 = 80.0;
const SPEED_HIP: f64 = 4.0;
const SPEED_KNEE: f64 = 6.0;
const LIDAR_RANGE: f64 = 160.0 / SCALE;
const LIDAR_RAYS: usize = 10;
/// The hull's initial push is `U(-5, 5)` along x.
const INITIAL_RANDOM: f64 = 5.0;
/// The hull polygon in pixels; Box2D gets it divided by [`SCALE`].
const HULL_POLY: [(f64, f64); 5] = [(-30.0, 9.0), (6.0, 9.0), (34.0, 1.0), (34.0, -8.0), (-30.0, -8.0)];
const LEG_DOWN: f64 = -8.0 / SCALE;
const LEG_W: f64 = 8.0 / SCALE;
const LEG_H: f64 = 34.0 / SCALE;

const TERRAIN_STEP: f64 = 14.0 / SCALE;
/// Terrain vertices.
const TERRAIN_LENGTH: usize = 200;
const TERRAIN_HEIGHT: f64 = VIEWPORT_H / SCALE / 4.0;
const TERRAIN_GRASS: i64 = 10;
const TERRAIN_STARTPAD: usize = 20;
const FRICTION: f64 = 2.5;
/// The clouds' random draws: 10 clouds of one position and 5 jittered vertices (two draws
/// each). They are only drawn on screen, but the generator must skip them.
const CLOUD_DRAWS: usize = TERRAIN_LENGTH / 20 * (1 + 5 * 2);

/// The walker, in the paper's (v2) or Gymnasium's (v3) version.
pub struct BipedalWalker {
    spec: EnvSpec,
    /// The implementation reproduced (also in `spec`, for users of the trait).
    reference: Reference,
    episode: Episode,
    starts: SeedCache<Start>,
    lidar: Lidar,
    time: TimeLimit,
}

/// The hull's 10 range finders.
#[derive(Clone, Copy)]
struct Lidar {
    /// Whose ray-cast callback to reproduce.
    reference: Reference,
    /// `(sin(1.5 i / 10), cos(1.5 i / 10))`, which the reference recomputes every step.
    directions: [(f64, f64); LIDAR_RAYS],
}

/// What `reset(seed)` draws: a pure function of the seed (no draws happen during steps).
#[derive(Clone)]
struct Start {
    terrain_y: [f64; TERRAIN_LENGTH],
    /// The x component of the hull's initial push.
    force: f64,
}

/// One episode's world and the state the reference keeps beside it.
struct Episode {
    world: World,
    hull: b2::BodyHandle,
    /// The lower legs, whose ground contacts are observed.
    lower_legs: [b2::BodyHandle; 2],
    /// `[hip -1, knee -1, hip +1, knee +1]`, the action order.
    joints: [b2::JointHandle; 4],
    lidar: Lidar,
    /// `None` until the first step (the one `reset` runs), which earns no shaping reward.
    prev_shaping: Option<f64>,
}

/// What one reference `step` computes.
struct Outcome {
    /// The state in `f64`, before v3's `float32` cast.
    state: [f64; 24],
    reward: f64,
    terminated: bool,
}

impl BipedalWalker {
    /// The environment reproducing `reference`: `BipedalWalker-v2` for gym 0.15.4, `BipedalWalker-v3`
    /// (float32 observations) for Gymnasium; reset at seed 0, as the reference's constructor does.
    pub fn new(reference: Reference) -> BipedalWalker {
        let (id, precision) = match reference {
            Reference::Gym0154 => ("BipedalWalker-v2", ObsPrecision::F64),
            Reference::Gymnasium1 => ("BipedalWalker-v3", ObsPrecision::F32),
        };
        let mut starts = SeedCache::new();
        let lidar = Lidar::new(reference);
        // The reference's constructor resets too; an episode always exists.
        let start = starts.get_or(0, |seed| Start::draw(reference, seed));
        let episode = Episode::build(&start, lidar);
        BipedalWalker {
            reference,
            spec: EnvSpec {
                id,
                reference: Some(reference),
                observation_size: 24,
                action_bounds: vec![(-1.0, 1.0); 4],
                max_episode_steps: 1600,
                observation_precision: precision,
                reward_scale: (-60.0, 312.0),
                summary: "walk a 2-legged robot forward with 4 joint torques; obs hull, joints, contacts, 10 lidar; -100 on a fall, 1600 steps",
            },
            episode,
            starts,
            lidar,
            time: TimeLimit::default(),
        }
    }

    /// The observation: the state as is in v2, cast to `float32` in v3.
    fn observe(&self, state: &[f64; 24], obs: &mut [f64]) {
        for (o, &s) in obs.iter_mut().zip(state) {
            *o = match self.spec.observation_precision {
                ObsPrecision::F64 => s,
                ObsPrecision::F32 => f32_value(s),
            };
        }
    }
}

impl Start {
    /// The reset's draws, in the reference's order: terrain, clouds, the hull's push.
    fn draw(reference: Reference, seed: u64) -> Start {
        let mut rng = seeded_rng(reference, seed);
        // `_generate_terrain` for normal (not hardcore) terrain: a random walk pulled towards
        // TERRAIN_HEIGHT, flat over the start pad, held level for one vertex after each
        // grass stretch.
        let mut terrain_y = [0.0; TERRAIN_LENGTH];
        let mut velocity = 0.0;
        let mut y = TERRAIN_HEIGHT;
        let mut counter = TERRAIN_STARTPAD as i64;
        let mut oneshot = false;
        for (i, terrain_y) in terrain_y.iter_mut().enumerate() {
            if !oneshot {
                velocity = 0.8 * velocity + 0.01 * np_sign(TERRAIN_HEIGHT - y);
                if i > TERRAIN_STARTPAD {
                    velocity += rng.uniform(-1.0, 1.0) / SCALE;
                }
                y += velocity;
            }
            oneshot = false;
            *terrain_y = y;
            counter -= 1;
            if counter == 0 {
                // `randint(TERRAIN_GRASS/2, TERRAIN_GRASS)` in v2, `integers(TERRAIN_GRASS//2,
                // TERRAIN_GRASS)` in v3: both take 5 as the low end.
                counter = rng.integers(TERRAIN_GRASS / 2, TERRAIN_GRASS);
                oneshot = true;
            }
        }
        for _ in 0..CLOUD_DRAWS {
            rng.uniform(0.0, 1.0);
        }
        Start { terrain_y, force: rng.uniform(-INITIAL_RANDOM, INITIAL_RANDOM) }
    }
}

impl Episode {
    /// A fresh world, built in the reference's creation order (which fixes Box2D's solver
    /// order): the terrain edges left to right, the hull and its push, then for each side the
    /// leg, the hip, the lower leg and the knee.
    fn build(start: &Start, lidar: Lidar) -> Episode {
        let mut world = World::new();

        let terrain_x = |i: usize| i as f64 * TERRAIN_STEP;
        for i in 0..TERRAIN_LENGTH - 1 {
            let edge = b2::EdgeShape::new_with(
                &vec2(terrain_x(i), start.terrain_y[i]),
                &vec2(terrain_x(i + 1), start.terrain_y[i + 1]),
            );
            world.create_body(
                &b2::BodyDef::new(),
                &edge,
                &mut fixture_def(0.0, FRICTION, 0x0001, 0xFFFF),
                ContactFlags::default(),
            );
        }

        let init_x = TERRAIN_STEP * TERRAIN_STARTPAD as f64 / 2.0;
        let init_y = TERRAIN_HEIGHT + 2.0 * LEG_H;
        let hull = world.create_body(
            &dynamic_body(init_x, init_y, 0.0),
            &b2::PolygonShape::new_with(&HULL_POLY.map(|(x, y)| vec2(x / SCALE, y / SCALE))),
            &mut fixture_def(5.0, 0.1, 0x0020, 0x001),
            ContactFlags::fatal(),
        );
        world.body_mut(hull).apply_force_to_center(&vec2(start.force, 0.0), true);

        let sides = [-1.0, 1.0].map(|i: f64| {
            // The legs' fixtures leave friction at the default 0.2.
            let leg = world.create_body(
                &dynamic_body(init_x, init_y - LEG_H / 2.0 - LEG_DOWN, i * 0.05),
                &b2::PolygonShape::new_box((LEG_W / 2.0) as f32, (LEG_H / 2.0) as f32),
                &mut fixture_def(1.0, 0.2, 0x0020, 0x001),
                ContactFlags::default(),
            );
            let hip = world.create_revolute_joint(RevoluteJoint {
                body_a: hull,
                body_b: leg,
                local_anchor_a: vec2(0.0, LEG_DOWN),
                local_anchor_b: vec2(0.0, LEG_H / 2.0),
                limits: (-0.8, 1.1),
                motor_speed: i,
                max_motor_torque: MOTORS_TORQUE,
            });
            let lower = world.create_body(
                &dynamic_body(init_x, init_y - LEG_H * 3.0 / 2.0 - LEG_DOWN, i * 0.05),
                &b2::PolygonShape::new_box((0.8 * LEG_W / 2.0) as f32, (LEG_H / 2.0) as f32),
                &mut fixture_def(1.0, 0.2, 0x0020, 0x001),
                ContactFlags::tracks_ground(),
            );
            let knee = world.create_revolute_joint(RevoluteJoint {
                body_a: leg,
                body_b: lower,
                local_anchor_a: vec2(0.0, -LEG_H / 2.0),
                local_anchor_b: vec2(0.0, LEG_H / 2.0),
                limits: (-1.6, -0.1),
                motor_speed: 1.0,
                max_motor_torque: MOTORS_TORQUE,
            });
            (hip, knee, lower)
        });
        let [(hip_0, knee_0, lower_0), (hip_1, knee_1, lower_1)] = sides;

        Episode {
            world,
            hull,
            lower_legs: [lower_0, lower_1],
            joints: [hip_0, knee_0, hip_1, knee_1],
            lidar,
            prev_shaping: None,
        }
    }

    /// The reference's `step`.
    fn advance(&mut self, action: [f64; 4]) -> Outcome {
        for (k, (&joint, &a)) in self.joints.iter().zip(&action).enumerate() {
            let speed = if k % 2 == 0 { SPEED_HIP } else { SPEED_KNEE };
            self.world.with_revolute(joint, |joint| {
                joint.set_motor_speed((speed * np_sign(a)) as f32);
                joint.set_max_motor_torque((MOTORS_TORQUE * clip(a.abs(), 0.0, 1.0)) as f32);
            });
        }

        self.world.step();

        let hull = self.world.body(self.hull);
        let pos = *hull.position();
        let vel = *hull.linear_velocity();
        let (hull_angle, hull_angular_velocity) = (hull.angle(), hull.angular_velocity());
        drop(hull);

        let mut state = [0.0; 24];
        state[0] = f64::from(hull_angle);
        state[1] = 2.0 * f64::from(hull_angular_velocity) / FPS;
        state[2] = 0.3 * f64::from(vel.x) * (VIEWPORT_W / SCALE) / FPS;
        state[3] = 0.3 * f64::from(vel.y) * (VIEWPORT_H / SCALE) / FPS;
        for (side, &lower_leg) in self.lower_legs.iter().enumerate() {
            let (hip, knee) = (self.joints[2 * side], self.joints[2 * side + 1]);
            let [hip_angle, hip_speed] =
                self.world.with_revolute(hip, |j| [j.joint_angle(), j.joint_speed()].map(f64::from));
            let [knee_angle, knee_speed] =
                self.world.with_revolute(knee, |j| [j.joint_angle(), j.joint_speed()].map(f64::from));
            let contact = self.world.flags(lower_leg).ground_contact;
            let slots = &mut state[4 + 5 * side..9 + 5 * side];
            slots.copy_from_slice(&[
                hip_angle,
                hip_speed / SPEED_HIP,
                knee_angle + 1.0,
                knee_speed / SPEED_KNEE,
                f64::from(u8::from(contact)),
            ]);
        }
        for (fraction, &(sin, cos)) in state[14..].iter_mut().zip(&self.lidar.directions) {
            let end = vec2(f64::from(pos.x) + sin * LIDAR_RANGE, f64::from(pos.y) - cos * LIDAR_RANGE);
            *fraction = self.lidar.fraction(&self.world, &pos, &end);
        }

        let mut shaping = 130.0 * f64::from(pos.x) / SCALE;
        shaping -= 5.0 * state[0].abs();
        let mut reward = self.prev_shaping.map_or(0.0, |prev| shaping - prev);
        self.prev_shaping = Some(shaping);
        for a in action {
            reward -= 0.00035 * MOTORS_TORQUE * clip(a.abs(), 0.0, 1.0);
        }

        let mut terminated = false;
        if self.world.flags(self.hull).touched || pos.x < 0.0 {
            reward = -100.0;
            terminated = true;
        }
        if f64::from(pos.x) > (TERRAIN_LENGTH as f64 - TERRAIN_GRASS as f64) * TERRAIN_STEP {
            terminated = true;
        }
        Outcome { state, reward, terminated }
    }
}

impl Lidar {
    fn new(reference: Reference) -> Lidar {
        Lidar {
            reference,
            directions: std::array::from_fn(|i| {
                let angle = 1.5 * i as f64 / 10.0;
                (angle.sin(), angle.cos())
            }),
        }
    }

    /// One ray's fraction, 1 when it hits no terrain. The robot's own fixtures (category bit 1
    /// clear) never stop a ray. Box2D reports fixtures in its tree's order, not by distance:
    /// v2's callback answers 0 to the first terrain fixture reported, ending the cast there;
    /// v3's answers the hit fraction, clipping the ray, so the last one reported is the closest.
    fn fraction(&self, world: &World, start: &b2::Vec2, end: &b2::Vec2) -> f64 {
        let reference = self.reference;
        let mut fraction = 1.0;
        let mut report = |body: b2::BodyHandle,
                          fixture: b2::FixtureHandle,
                          _point: &b2::Vec2,
                          _normal: &b2::Vec2,
                          hit: f32|
         -> f32 {
            let category = world.body(body).fixture(fixture).filter_data().category_bits;
            if category & 1 == 0 {
                // v2 answers 1 ("continue unclipped"), v3 -1 ("ignore"); as v2 never clips
                // before it stops, both leave the ray as it is.
                return match reference {
                    Reference::Gym0154 => 1.0,
                    Reference::Gymnasium1 => -1.0,
                };
            }
            fraction = f64::from(hit);
            match reference {
                Reference::Gym0154 => 0.0,
                Reference::Gymnasium1 => hit,
            }
        };
        world.ray_cast(&mut report, start, end);
        fraction
    }
}

impl Env for BipedalWalker {
    fn spec(&self) -> &EnvSpec {
        &self.spec
    }

    fn reset(&mut self, seed: u64, obs: &mut [f64]) {
        let reference = self.reference;
        let start = self.starts.get_or(seed, |seed| Start::draw(reference, seed));
        self.episode = Episode::build(&start, self.lidar);
        self.time.reset();
        // The reference's reset returns the observation of `step([0, 0, 0, 0])`.
        let outcome = self.episode.advance([0.0; 4]);
        self.observe(&outcome.state, obs);
    }

    fn step(&mut self, action: &[f64], obs: &mut [f64]) -> Step {
        let action = [action[0], action[1], action[2], action[3]];
        let outcome = self.episode.advance(action);
        self.observe(&outcome.state, obs);
        Step {
            reward: outcome.reward,
            terminated: outcome.terminated,
            truncated: self.time.tick(self.spec.max_episode_steps),
        }
    }

    /// Rewards telescope the shaping potential `130 x / 30 - 5 |angle|` (minus motor costs); the
    /// hull cannot get past the end of the terrain, so the rest of an episode earns at most
    /// `130 * (terrain length + 1) / 30 - shaping`. A fall replaces the last reward by -100.
    fn return_bound(&self) -> Option<f64> {
        let max_shaping = 130.0 * (TERRAIN_LENGTH as f64 * TERRAIN_STEP + 1.0) / SCALE;
        self.episode.prev_shaping.map(|shaping| max_shaping - shaping)
    }
}
