//! `HopperBulletEnv-v0`: a planar one-legged robot hops towards a target 1 km ahead, torques on
//! its thigh, leg and foot joints, 1000 steps or until it falls. Sources: pybullet_envs'
//! `gym_locomotion_envs.py` (`WalkerBaseBulletEnv`, `HopperBulletEnv`), `robot_locomotors.py`
//! (`WalkerBase`, `Hopper`), `scene_stadium.py`.
//!
//! The reference resets by `restoreState` of the state saved at its first reset, then sets the
//! three joints from the seed's draws. It has one first-episode quirk, which this environment
//! does not reproduce: the floor joins the robot's `parts` only after the first reset computed
//! its observation, so the first episode's initial potential averages 10 positions where every
//! later episode's averages 11, and its first reward differs (by about 0.1). Every episode after
//! the first, whatever came before, is the same function of the seed, and that is what this
//! environment reproduces: DSO keeps one environment for all its episodes.
//!
//! The reference's numpy arithmetic is reproduced operation by operation: `float32` joint and
//! observation values, numpy's pairwise summation in means, BLAS's fused multiply-add in the
//! distance's norm, and pybullet's `getEulerFromQuaternion`.

use rubullet::{BodyId, StateId};

use super::super::numpy::EnvRng;
use super::super::{Env, EnvSpec, ObsPrecision, Reference, SeedCache, Step, TimeLimit, clip};
use super::{HOPPER_MODEL, MAX_EPISODE_STEPS, Scene, Simulation, TIME_STEP, TimeFeature, World};

/// The motorized joints, in `ordered_joints` order: thigh, leg, foot (the root's planar joints
/// 0 to 2 and the fixed joints in between carry no motor).
const JOINTS: [usize; 3] = [4, 6, 8];
/// The torso, `robot_body`: its link carries joint 3, fixed to the planar root.
const TORSO: usize = 3;
/// The foot link, whose contact with the floor the observation reports.
const FOOT: usize = 9;
/// Links 0 to 9, as `get_link_states` reports them.
const LINKS: [usize; 10] = [0, 1, 2, 3, 4, 5, 6, 7, 8, 9];
/// The robot's links in `robot.parts` order (the dictionary's insertion order: `addToScene`
/// inserts "torso" second, for the root, then overwrites it with link 3). The floor follows.
const PARTS: [usize; 10] = [0, 3, 1, 2, 4, 5, 6, 7, 8, 9];
/// `len(robot.parts)`: the ten links and the floor.
const PART_COUNT: f64 = 11.0;
/// `power * power_coef`: `0.75 * 100` N·m per unit of action.
const TORQUE_PER_ACTION: f64 = 0.75 * 100.0;
/// `walk_target_x`: the target is 1 km ahead on the x axis (`walk_target_y = 0`).
const WALK_TARGET_X: f64 = 1e3;
/// `electricity_cost`, `stall_torque_cost`, `joints_at_limit_cost`.
const ELECTRICITY_COST: f64 = -2.0;
const STALL_TORQUE_COST: f64 = -0.1;
const JOINTS_AT_LIMIT_COST: f64 = -0.1;
/// The raw observation's size: 8 body values, 2 per joint, the foot contact.
const RAW_SIZE: usize = 15;

/// `HopperBulletEnv-v0`. Observation (float32 values, each clipped to ±5): `[z − z₀, sin φ,
/// cos φ, 0.3 vx, 0.3 vy, 0.3 vz, roll, pitch]` (φ the angle to the target, v the torso's
/// velocity turned by −yaw), then for each joint its position scaled to ±1 between its limits
/// and `0.1 q̇`, then the foot's floor contact as of the previous step; then the time feature
/// when on.
pub struct Hopper {
    spec: EnvSpec,
    sim: Simulation,
    robot: BodyId,
    floor: BodyId,
    /// The state saved at the first reset.
    start: StateId,
    /// `(lowerLimit, upperLimit)` of each of [`JOINTS`], as Bullet reports them.
    limits: [(f64, f64); 3],
    start_angles: SeedCache<[f64; 3]>,
    time: TimeLimit,
    time_feature: TimeFeature,
    /// `robot.feet_contact[0]`: set after each step's observation, so observed one step late.
    foot_contact: f32,
    /// `robot.initial_z`: the torso's height at the reset.
    initial_z: f64,
    /// `env.potential`: `-walk_target_dist / dt`.
    potential: f64,
}

/// What `calc_state` computes besides the observation, for the reward.
struct BodyState {
    /// The observation before the time feature.
    raw: [f32; RAW_SIZE],
    /// `body_rpy[1]`.
    pitch: f64,
    /// `joint_speeds`: `0.1 q̇` of each joint, as `float32`.
    joint_speeds: [f32; 3],
    /// `joints_at_limit`: joints within 1 % of a limit.
    joints_at_limit: usize,
    /// `walk_target_dist`.
    target_distance: f64,
}

impl Hopper {
    /// # Panics
    /// If Bullet cannot be set up: see [`Hopper::try_new`].
    pub fn new(time_feature: TimeFeature) -> Hopper {
        Self::try_new(time_feature).unwrap_or_else(|e| panic!("HopperBulletEnv-v0: {e}"))
    }

    /// The environment, or why Bullet could not be set up (the model files could not be
    /// written to the temporary directory, or Bullet rejected them).
    pub fn try_new(time_feature: TimeFeature) -> Result<Hopper, String> {
        let (id, summary, precision) = match time_feature {
            TimeFeature::On => (
                "HopperBulletEnv-v0",
                "hop forward on one leg (Bullet), torques 75*a on thigh, leg, foot; obs [height, target angle, velocity, roll, pitch, joints, foot contact, 1-t/1000]; progress + alive - effort, ends on falling, 1000 steps",
                // DSO's wrapper concatenates the float32 observation with a Python float.
                ObsPrecision::F64,
            ),
            TimeFeature::Off => (
                "HopperBulletEnv-v0-notime",
                "as HopperBulletEnv-v0 without the time feature: obs [height, target angle, velocity, roll, pitch, joints, foot contact]",
                ObsPrecision::F32,
            ),
        };
        let World { mut sim, robot, floor } = World::build(Scene::Stadium, &HOPPER_MODEL)?;
        let floor = floor.expect("a stadium world has a floor");
        let limits = JOINTS.map(|joint| sim.joint_limits(robot, joint));
        let mut start_angles = SeedCache::new();
        // The reference's first reset, whose joint angles every later reset overwrites.
        for (joint, angle) in JOINTS.into_iter().zip(start_angles.get_or(0, reset_draws)) {
            sim.reset_joint(robot, joint, angle);
        }
        let start = sim.save_state()?;
        Ok(Hopper {
            spec: EnvSpec {
                id,
                reference: Some(Reference::Gym0154),
                observation_size: time_feature.observation_size(RAW_SIZE),
                action_bounds: vec![(-1.0, 1.0); 3],
                max_episode_steps: MAX_EPISODE_STEPS,
                observation_precision: precision,
                reward_scale: (0.0, 2741.86),
                summary,
            },
            sim,
            robot,
            floor,
            start,
            limits,
            start_angles,
            time: TimeLimit::default(),
            time_feature,
            foot_contact: 0.0,
            initial_z: 0.0,
            potential: 0.0,
        })
    }

    /// `WalkerBase.calc_state`, which also sets `initial_z` the first time after a reset.
    fn calc_state(&mut self, after_reset: bool) -> BodyState {
        // `current_relative_position` of each joint, then `np.array(..., dtype=np.float32)`.
        let mut joint_values = [0.0f32; 6];
        let joints = self.sim.joints(self.robot, JOINTS);
        for (i, (&(position, velocity), &(low, high))) in joints.iter().zip(&self.limits).enumerate() {
            let middle = 0.5 * (low + high);
            joint_values[2 * i] = (2.0 * (position - middle) / (high - low)) as f32;
            joint_values[2 * i + 1] = (0.1 * velocity) as f32;
        }
        let joint_speeds = [joint_values[1], joint_values[3], joint_values[5]];
        // `np.abs(j[0::2]) > 0.99` compares in float32 (numpy 1.x casts the Python float).
        let joints_at_limit =
            [joint_values[0], joint_values[2], joint_values[4]].iter().filter(|v| v.abs() > 0.99f32).count();

        // One state request serves every part's position and the torso's velocity.
        let links = self.sim.link_states(self.robot, &LINKS);
        let torso = &links[TORSO];
        // `parts_xyz[0::3].mean()` and `[1::3].mean()` over the parts; the floor sits at the
        // origin, its zeros added last.
        let part_mean = |axis: usize| {
            let mut values = [0.0; 11];
            for (value, &link) in values.iter_mut().zip(&PARTS) {
                *value = links[link].world_pose.translation.vector[axis];
            }
            numpy_sum(&values) / PART_COUNT
        };
        let (body_x, body_y) = (part_mean(0), part_mean(1));
        let z = torso.world_pose.translation.vector[2];
        if after_reset {
            self.initial_z = z;
        }
        // rubullet hands the orientation over normalized once more, which moves pitch by an ulp
        // in about one step in five (measured in pybullet on 4023 hopper steps). In float32, as
        // the observation has it, none of those steps differed; the fall test `|pitch| < 1`
        // could differ only with pitch within an ulp of 1.
        let rotation = torso.world_pose.rotation;
        let (roll, pitch, yaw) = euler_from_quaternion([rotation.i, rotation.j, rotation.k, rotation.w]);

        // `walk_target_theta`, `walk_target_dist` (`np.linalg.norm` of `[dy, dx]`: BLAS's dot
        // product, `dx * dx` fused into the sum).
        let (dy, dx) = (0.0 - body_y, WALK_TARGET_X - body_x);
        let target_theta = dy.atan2(dx);
        let target_distance = dx.mul_add(dx, dy * dy).sqrt();
        let angle_to_target = target_theta - yaw;

        // The torso's velocity turned by -yaw: `np.dot(rot_speed, speed)`. The hopper is planar,
        // so yaw is ±0 and this is the velocity itself up to the signs of zeros, which these
        // sums reproduce.
        let speed = torso.get_linear_world_velocity().expect("the state request computed link velocities");
        let (cos, sin) = ((-yaw).cos(), (-yaw).sin());
        let vx = (cos * speed[0] + -sin * speed[1]) + 0.0 * speed[2];
        let vy = (sin * speed[0] + cos * speed[1]) + 0.0 * speed[2];
        let vz = (0.0 * speed[0] + 0.0 * speed[1]) + 1.0 * speed[2];

        let more = [
            z - self.initial_z,
            angle_to_target.sin(),
            angle_to_target.cos(),
            0.3 * vx,
            0.3 * vy,
            0.3 * vz,
            roll,
            pitch,
        ];
        let mut raw = [0.0f32; RAW_SIZE];
        for (r, v) in raw.iter_mut().zip(more.iter().map(|&v| v as f32).chain(joint_values).chain([self.foot_contact]))
        {
            // `np.clip(..., -5, +5)`, which keeps NaN.
            *r = v.clamp(-5.0, 5.0);
        }
        BodyState { raw, pitch, joint_speeds, joints_at_limit, target_distance }
    }

    /// `-walk_target_dist / scene.dt`.
    fn potential(state: &BodyState) -> f64 {
        -state.target_distance / TIME_STEP
    }

    fn write_observation(&self, state: &BodyState, obs: &mut [f64]) {
        for (o, &v) in obs.iter_mut().zip(&state.raw) {
            *o = f64::from(v);
        }
        self.time_feature.write(obs, RAW_SIZE, self.time.steps());
    }
}

/// `uniform(low=-0.1, high=0.1)` from gym's seeding of `seed`, for the thigh, leg and foot in
/// that order.
fn reset_draws(seed: u64) -> [f64; 3] {
    let mut rng = EnvRng::gym(seed);
    [0; 3].map(|_| rng.uniform(-0.1, 0.1))
}

/// numpy's `add.reduce` of float64 values: pairwise summation, which sums up to 8 values in
/// order and more in 8 interleaved partial sums (numpy's `pairwise_sum` for at most 128).
fn numpy_sum(values: &[f64]) -> f64 {
    let n = values.len();
    debug_assert!(n <= 128);
    if n < 8 {
        return values.iter().fold(0.0, |sum, &v| sum + v);
    }
    let blocks = n - n % 8;
    let mut partial = [0.0; 8];
    partial.copy_from_slice(&values[..8]);
    for block in values[8..blocks].chunks_exact(8) {
        for (p, &v) in partial.iter_mut().zip(block) {
            *p += v;
        }
    }
    let head = ((partial[0] + partial[1]) + (partial[2] + partial[3]))
        + ((partial[4] + partial[5]) + (partial[6] + partial[7]));
    // The reduction starts from the identity, 0, which only turns a sum of -0s into +0.
    values[blocks..].iter().fold(0.0 + head, |sum, &v| sum + v)
}

/// pybullet's `getEulerFromQuaternion` of `[x, y, z, w]`: `(roll, pitch, yaw)`.
fn euler_from_quaternion([x, y, z, w]: [f64; 4]) -> (f64, f64, f64) {
    let (sqx, sqy, sqz, squ) = (x * x, y * y, z * z, w * w);
    let sarg = -2.0 * (x * z - w * y);
    if sarg <= -0.99999 {
        (0.0, -0.5 * std::f64::consts::PI, 2.0 * x.atan2(-y))
    } else if sarg >= 0.99999 {
        (0.0, 0.5 * std::f64::consts::PI, 2.0 * (-x).atan2(y))
    } else {
        let roll = (2.0 * (y * z + w * x)).atan2(squ - sqx - sqy + sqz);
        let yaw = (2.0 * (x * y + w * z)).atan2(squ + sqx - sqy - sqz);
        (roll, sarg.asin(), yaw)
    }
}

impl Env for Hopper {
    fn spec(&self) -> &EnvSpec {
        &self.spec
    }

    fn reset(&mut self, seed: u64, obs: &mut [f64]) {
        let angles = self.start_angles.get_or(seed, reset_draws);
        self.sim.restore_state(self.start);
        // `WalkerBase.robot_specific_reset`.
        for (joint, angle) in JOINTS.into_iter().zip(angles) {
            self.sim.reset_joint(self.robot, joint, angle);
        }
        self.foot_contact = 0.0;
        self.time.reset();
        let state = self.calc_state(true);
        self.potential = Self::potential(&state);
        self.write_observation(&state, obs);
    }

    fn step(&mut self, action: &[f64], obs: &mut [f64]) -> Step {
        for (&joint, &a) in JOINTS.iter().zip(action) {
            self.sim.set_torque(self.robot, joint, TORQUE_PER_ACTION * clip(a, -1.0, 1.0));
        }
        self.sim.step();
        let at_time_limit = self.time.tick(MAX_EPISODE_STEPS);
        let state = self.calc_state(false);
        self.write_observation(&state, obs);

        // `alive_bonus(state[0] + initial_z, pitch)`: the float32 height difference back in
        // float64.
        let height = f64::from(state.raw[0]) + self.initial_z;
        let alive = if height > 0.8 && state.pitch.abs() < 1.0 { 1.0 } else { -1.0 };
        let terminated = alive < 0.0 || !state.raw.iter().all(|v| v.is_finite());
        let potential_old = self.potential;
        self.potential = Self::potential(&state);
        let progress = self.potential - potential_old;
        // `ground_ids & contact_ids`: a contact of the foot with the floor.
        self.foot_contact = if self.sim.touches(self.robot, FOOT, self.floor) { 1.0 } else { 0.0 };

        // The reference's action as given (it clips only the torques).
        let mut effort = [0.0; 3];
        let mut squares = [0.0; 3];
        for i in 0..3 {
            effort[i] = (action[i] * f64::from(state.joint_speeds[i])).abs();
            squares[i] = action[i] * action[i];
        }
        let electricity =
            ELECTRICITY_COST * (numpy_sum(&effort) / 3.0) + STALL_TORQUE_COST * (numpy_sum(&squares) / 3.0);
        let joints_at_limit = JOINTS_AT_LIMIT_COST * state.joints_at_limit as f64;
        // `sum([alive, progress, electricity, joints_at_limit, feet_collision = 0.0])`.
        let reward = alive + progress + electricity + joints_at_limit;
        Step { reward, terminated, truncated: at_time_limit && !terminated }
    }

    // No `return_bound`: the progress reward sums to the distance the hopper still covers
    // towards the target (divided by the step), which only the physics bounds; the only
    // certain bound, the whole kilometre, is worth about 60 000, too much to ever prune.
}
