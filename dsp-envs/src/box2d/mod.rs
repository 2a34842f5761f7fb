//! The Box2D environments, `LunarLanderContinuous` and `BipedalWalker`, on the Box2D 2.3.1 C++
//! engine that `wrapped2d` builds.
//!
//! The references drive Box2D through pybox2d, which embeds Box2D r253: the same engine
//! generation, so a world built body by body as the reference builds it steps the same way, with
//! one exception. When continuous collision sub-steps a time of impact, `b2Sweep::Advance`
//! rounds differently: r253 computes `c0 = (1 - beta) c0 + beta c`, 2.3.1 `c0 += beta (c - c0)`.
//! So an episode matches its reference bit for bit until its first sub-stepped impact (with
//! continuous collision switched off in both engines, every recorded step of all four
//! environments matched bit for bit), then drifts: the lander slightly (its recorded episodes
//! stay within 3e-3 and end the same way), the walker chaotically. `tests/traces_box2d.rs`
//! measures both.
//!
//! What this module reproduces of pybox2d, besides the engine itself:
//! - every Python float handed to Box2D is rounded to `f32` (SWIG's `float` conversion), and
//!   every value read back is the exact `f32` as a Python float (`f64`);
//! - `revoluteJointDef` sets `referenceAngle = bodyB.angle - bodyA.angle` when the caller does
//!   not, which both environments rely on;
//! - a fixture definition defaults to friction 0.2, density 0, restitution 0, category 0x0001,
//!   mask 0xFFFF;
//! - the environments' `ContactDetector`, as a contact listener that keeps its flags on the
//!   bodies, where the Python code keeps them too (`leg.ground_contact`).

mod bipedal_walker;
mod lunar_lander;

use std::cell::{Ref, RefMut};
use std::sync::Once;

use wrapped2d::b2;
use wrapped2d::dynamics::world::callbacks::ContactAccess;
use wrapped2d::user_data::{NoUserData, UserData, UserDataTypes};

pub use bipedal_walker::BipedalWalker;
pub use lunar_lander::LunarLanderContinuous;

use super::Reference;
use super::numpy::EnvRng;

/// Simulation steps per second; one environment step is `world.Step(1/FPS, 6*30, 2*30)`.
const FPS: f64 = 50.0;
/// Pixels per metre of the reference's viewport: the unit of its body dimensions.
const SCALE: f64 = 30.0;
const VIEWPORT_W: f64 = 600.0;
const VIEWPORT_H: f64 = 400.0;
const VELOCITY_ITERATIONS: i32 = 6 * 30;
const POSITION_ITERATIONS: i32 = 2 * 30;

/// The reference's environment generator for `seed`: gym's `env.seed(seed)` or Gymnasium's
/// `reset(seed=seed)`.
fn seeded_rng(reference: Reference, seed: u64) -> EnvRng {
    match reference {
        Reference::Gym0154 => EnvRng::gym(seed),
        Reference::Gymnasium1 => EnvRng::gymnasium(seed),
    }
}

/// A Python `(x, y)` tuple as pybox2d hands it to Box2D: each component rounded to `f32`.
fn vec2(x: f64, y: f64) -> b2::Vec2 {
    b2::Vec2 { x: x as f32, y: y as f32 }
}

/// What the reference's `ContactDetector` records about one body.
#[derive(Clone, Copy, Debug, Default)]
struct ContactFlags {
    /// Any contact of this body ends the episode (the lander, the walker's hull).
    fatal: bool,
    /// This body's `ground_contact` is tracked (the lander's legs, the walker's lower legs).
    tracks_ground: bool,
    /// The environment's `game_over`: a contact began on a `fatal` body.
    touched: bool,
    /// `ground_contact`: set when a contact begins, cleared when *any* contact ends, exactly as
    /// the reference's `BeginContact` / `EndContact` do (so it can read false while another
    /// contact still touches).
    ground_contact: bool,
}

impl ContactFlags {
    fn fatal() -> ContactFlags {
        ContactFlags { fatal: true, ..ContactFlags::default() }
    }

    fn tracks_ground() -> ContactFlags {
        ContactFlags { tracks_ground: true, ..ContactFlags::default() }
    }
}

/// The user data the environments attach: contact flags on bodies, nothing elsewhere.
struct EnvData;

impl UserDataTypes for EnvData {
    type BodyData = ContactFlags;
    type JointData = ();
    type FixtureData = ();
}

/// The reference's `ContactDetector`, keeping its flags in the bodies' user data.
struct ContactDetector;

impl b2::ContactListener<EnvData> for ContactDetector {
    fn begin_contact(&mut self, mut contact: ContactAccess<EnvData>) {
        for flags in [contact.body_a.user_data_mut(), contact.body_b.user_data_mut()] {
            flags.touched |= flags.fatal;
            flags.ground_contact |= flags.tracks_ground;
        }
    }

    fn end_contact(&mut self, mut contact: ContactAccess<EnvData>) {
        for flags in [contact.body_a.user_data_mut(), contact.body_b.user_data_mut()] {
            if flags.tracks_ground {
                flags.ground_contact = false;
            }
        }
    }
}

/// A Box2D world with the reference's gravity and contact detector, owned by one environment.
struct World {
    inner: b2::World<EnvData>,
}

// SAFETY: `wrapped2d` marks its world `!Send` because it holds raw pointers. They lead only to
// memory this world owns (the C++ `b2World`, its bodies and joints, the boxed contact listener),
// no handle to them escapes this module, and Box2D keeps no thread-affine state, so the world
// may move to another thread with its environment. Worlds in different threads share only
// Box2D's process-wide statics: two constant tables, filled before any of these worlds exists
// (`fill_box2d_tables`), and profiling counters (`b2_gjkCalls`, `b2_toiCalls`, ...) that Box2D
// increments and never reads, whose increments parallel steps may lose.
unsafe impl Send for World {}

static BOX2D_TABLES: Once = Once::new();

/// Box2D fills two process-wide tables the first time it needs them: the block allocator's size
/// lookup when a world is created, the contact factory's shape-pair registry when the first
/// contact is. Doing both once, in a throwaway world, keeps worlds built in parallel threads
/// from racing to fill them.
fn fill_box2d_tables() {
    let mut world = b2::World::<NoUserData>::new(&b2::Vec2 { x: 0.0, y: -10.0 });
    let ground = world.create_body(&b2::BodyDef::new());
    let edge = b2::EdgeShape::new_with(&vec2(-1.0, 0.0), &vec2(1.0, 0.0));
    world.body_mut(ground).create_fast_fixture(&edge, 0.0);
    let block = world.create_body(&dynamic_body(0.0, 0.25, 0.0));
    let square = b2::PolygonShape::new_box(0.5, 0.5);
    world.body_mut(block).create_fast_fixture(&square, 1.0);
    world.step((1.0 / FPS) as f32, VELOCITY_ITERATIONS, POSITION_ITERATIONS);
}

impl World {
    /// `b2World(gravity=(0, -10))` with the environments' `ContactDetector`.
    fn new() -> World {
        BOX2D_TABLES.call_once(fill_box2d_tables);
        let mut inner = b2::World::new(&b2::Vec2 { x: 0.0, y: -10.0 });
        inner.set_contact_listener(Box::new(ContactDetector));
        World { inner }
    }

    /// A body with one fixture, as pybox2d's `CreateBody(..., fixtures=fixtureDef(...))` makes it.
    fn create_body(
        &mut self,
        body: &b2::BodyDef,
        shape: &dyn b2::Shape,
        fixture: &mut b2::FixtureDef,
        flags: ContactFlags,
    ) -> b2::BodyHandle {
        let handle = self.inner.create_body_with(body, flags);
        self.inner.body_mut(handle).create_fixture_with(shape, fixture, ());
        handle
    }

    /// A motorised, limited revolute joint. Its `referenceAngle` is the bodies' current relative
    /// angle, as pybox2d's `revoluteJointDef(bodyA=..., bodyB=...)` sets it; the difference is
    /// taken in `f64` of the two `f32` angles, then rounded, as in Python.
    fn create_revolute_joint(&mut self, joint: RevoluteJoint) -> b2::JointHandle {
        let reference_angle =
            f64::from(self.inner.body(joint.body_b).angle()) - f64::from(self.inner.body(joint.body_a).angle());
        self.inner.create_joint(&b2::RevoluteJointDef {
            local_anchor_a: joint.local_anchor_a,
            local_anchor_b: joint.local_anchor_b,
            reference_angle: reference_angle as f32,
            enable_limit: true,
            lower_angle: joint.limits.0 as f32,
            upper_angle: joint.limits.1 as f32,
            enable_motor: true,
            motor_speed: joint.motor_speed as f32,
            max_motor_torque: joint.max_motor_torque as f32,
            ..b2::RevoluteJointDef::new(joint.body_a, joint.body_b)
        })
    }

    /// `world.Step(1.0/FPS, 6*30, 2*30)`.
    fn step(&mut self) {
        self.inner.step((1.0 / FPS) as f32, VELOCITY_ITERATIONS, POSITION_ITERATIONS);
    }

    fn body(&self, handle: b2::BodyHandle) -> Ref<'_, b2::MetaBody<EnvData>> {
        self.inner.body(handle)
    }

    fn body_mut(&self, handle: b2::BodyHandle) -> RefMut<'_, b2::MetaBody<EnvData>> {
        self.inner.body_mut(handle)
    }

    fn flags(&self, handle: b2::BodyHandle) -> ContactFlags {
        *self.inner.body(handle).user_data()
    }

    /// `world.RayCast(callback, start, end)`.
    fn ray_cast(&self, callback: &mut impl b2::RayCastCallback, start: &b2::Vec2, end: &b2::Vec2) {
        self.inner.ray_cast(callback, start, end);
    }

    /// Runs `f` on a joint made by [`World::create_revolute_joint`].
    fn with_revolute<R>(&self, handle: b2::JointHandle, f: impl FnOnce(&mut b2::RevoluteJoint) -> R) -> R {
        match &mut **self.inner.joint_mut(handle) {
            b2::UnknownJoint::Revolute(joint) => f(joint),
            _ => unreachable!("the environments create only revolute joints"),
        }
    }
}

/// The parts of a `revoluteJointDef` the environments set.
struct RevoluteJoint {
    body_a: b2::BodyHandle,
    body_b: b2::BodyHandle,
    local_anchor_a: b2::Vec2,
    local_anchor_b: b2::Vec2,
    /// `(lowerAngle, upperAngle)`.
    limits: (f64, f64),
    motor_speed: f64,
    max_motor_torque: f64,
}

/// A dynamic body definition at `(x, y)` and `angle`, as `CreateDynamicBody(position=...,
/// angle=...)` makes it.
fn dynamic_body(x: f64, y: f64, angle: f64) -> b2::BodyDef {
    b2::BodyDef { body_type: b2::BodyType::Dynamic, position: vec2(x, y), angle: angle as f32, ..b2::BodyDef::new() }
}

/// A fixture definition with these values and pybox2d's defaults (restitution 0, no group,
/// not a sensor).
fn fixture_def(density: f64, friction: f64, category_bits: u16, mask_bits: u16) -> b2::FixtureDef {
    b2::FixtureDef {
        density: density as f32,
        friction: friction as f32,
        filter: b2::Filter { category_bits, mask_bits, group_index: 0 },
        ..b2::FixtureDef::new()
    }
}

/// `np.float32(x)` as the `f64` that Python then sees.
fn f32_value(x: f64) -> f64 {
    f64::from(x as f32)
}

/// `np.sign(x)`: 0 for both zeros (unlike `f64::signum`), NaN for NaN.
fn np_sign(x: f64) -> f64 {
    if x > 0.0 {
        1.0
    } else if x < 0.0 {
        -1.0
    } else if x == 0.0 {
        0.0
    } else {
        x
    }
}
