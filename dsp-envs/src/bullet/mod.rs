//! The PyBullet environments, `InvertedPendulumSwingupBulletEnv-v0`,
//! `InvertedDoublePendulumBulletEnv-v0` and `HopperBulletEnv-v0`, on the Bullet 3.08 C++ engine
//! that `rubullet` builds.
//!
//! The references are pybullet_envs as shipped with pybullet 3.2.7 (the paper used them through
//! gym 0.15.4), whose physics is bit-identical to Bullet 3.08. They drive Bullet through
//! pybullet's C API, and so does `rubullet`: a simulation configured as the references configure
//! theirs, with the same models loaded by the same importer and the same commands in the same
//! order, steps the same way, bit for bit (`tests/traces_bullet.rs`; the one theoretical gap,
//! an ulp in the hopper's pitch, is explained in `hopper.rs`). What this module
//! reproduces of pybullet_envs' setup (`env_bases.py`, `scene_abstract.py`, `robot_bases.py`):
//! - a direct-mode server, `resetSimulation`, `deterministicOverlappingPairs`;
//! - gravity 9.8 (not the models' 9.81), contact ERP 0.9, a fixed step of 0.0165 s with 5
//!   solver iterations, in 1 substep for the pendulums and 4 for the hopper;
//! - for the hopper, the floor first, with friction 0.8 and restitution 0.5;
//! - the robot from its MJCF model with self-collision (excluding all parents), then every joint's
//!   default motor disabled (`POSITION_CONTROL` with gains 0.1 and force 0);
//! - the reset's joint states, each followed by disabling its motor again, and torque control.
//!
//! The models are this crate's own files (`models/`), written from the reference models'
//! parameters; loaded, they give the reference bodies exactly: the same masses, inertias,
//! centres of mass, joint frames and limits, and the same trajectories in pybullet itself.
//!
//! Every environment here observes as DSO does by default: DSO wraps every Bullet environment in
//! `TimeFeatureWrapper`, which appends `1 - t/1000` (1 at the reset) to the observation. The
//! `-notime` ids give pybullet_envs' own observation instead ([`TimeFeature`]).

mod hopper;
mod pendulum;

use std::path::Path;
use std::sync::Mutex;
use std::time::Duration;

use rubullet::{
    BodyId, ChangeDynamicsOptions, ControlCommand, LinkState, LoadModelFlags, Mode, PhysicsClient,
    SetPhysicsEngineParameterOptions, StateId,
};

pub use hopper::Hopper;
pub use pendulum::{InvertedDoublePendulum, InvertedPendulumSwingup};

/// Every environment's time limit (`max_episode_steps` in pybullet_envs' registrations).
const MAX_EPISODE_STEPS: usize = 1000;
/// One environment step: `fixedTimeStep` (the hopper splits it into 4 substeps).
const TIME_STEP: f64 = 0.0165;

/// Whether the observation ends with DSO's time feature.
///
/// DSO (`dso/task/control/utils.py`) wraps every Bullet environment in `TimeFeatureWrapper`,
/// which appends the remaining fraction of the episode, `1 - t/max_steps` with `t` the steps
/// since the reset; the paper's policies read it. `Off` observes as pybullet_envs itself.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum TimeFeature {
    /// The observation ends with `1 - t/max_steps`, as DSO wraps it (the paper's ids).
    On,
    /// pybullet_envs' own observation, no time feature (the `-notime` ids).
    Off,
}

impl TimeFeature {
    /// The observation size with (or without) the time feature after `raw` values.
    fn observation_size(self, raw: usize) -> usize {
        match self {
            TimeFeature::On => raw + 1,
            TimeFeature::Off => raw,
        }
    }

    /// Writes the feature after the first `raw` values of `obs`, `steps` steps after the reset.
    fn write(self, obs: &mut [f64], raw: usize, steps: usize) {
        if self == TimeFeature::On {
            // `1 - (self._current_step / self._max_steps)`: a true division of two ints.
            obs[raw] = 1.0 - steps as f64 / MAX_EPISODE_STEPS as f64;
        }
    }
}

/// A model file of this crate, compiled in.
struct Model {
    file_name: &'static str,
    text: &'static str,
}

const SWINGUP_MODEL: Model = Model {
    file_name: "inverted_pendulum_swingup.xml",
    text: include_str!("../../models/inverted_pendulum_swingup.xml"),
};
const DOUBLE_PENDULUM_MODEL: Model = Model {
    file_name: "inverted_double_pendulum.xml",
    text: include_str!("../../models/inverted_double_pendulum.xml"),
};
const HOPPER_MODEL: Model = Model { file_name: "hopper.xml", text: include_str!("../../models/hopper.xml") };
const FLOOR_MODEL: Model = Model { file_name: "floor.sdf", text: include_str!("../../models/floor.sdf") };

/// What an environment's world holds besides the robot.
#[derive(Clone, Copy)]
enum Scene {
    /// pybullet_envs' `SingleRobotEmptyScene`: nothing (the pendulum models bring their rail).
    Empty,
    /// `SinglePlayerStadiumScene`: the floor, and 4 substeps per step.
    Stadium,
}

/// A Bullet physics server in this process, set up as pybullet_envs sets up theirs.
struct Simulation {
    client: PhysicsClient,
}

// SAFETY: `rubullet` marks its client `!Send` because it holds a raw pointer. It leads to a
// direct-mode server that this client alone owns (the C++ `PhysicsDirect`, its command
// processor, dynamics world and bodies), no handle to them escapes this module, and Bullet keeps
// no thread-affine state (its profiler is compiled out: `BT_NO_PROFILE`), so the server may move
// to another thread with its environment. Servers in different threads share only Bullet's
// process-wide statics:
// - statistics counters (`gNumSplitImpulseRecoveries`, `gOverlappingSimplePairs`, ...) that
//   Bullet increments and never reads, whose increments parallel steps may lose;
// - settings that only server creation writes, each always with the value it already holds
//   after the first server exists (`gDbvtMargin = 0`, `gContactAddedCallback`);
// - the MJCF importer's name counter, which only loading touches; [`SETUP`] serializes loading.
unsafe impl Send for Simulation {}

/// Held while a server is created and its models are loaded (see the `Send` justification).
static SETUP: Mutex<()> = Mutex::new(());

/// A simulation with its robot (and floor), as an environment's constructor builds it.
struct World {
    sim: Simulation,
    robot: BodyId,
    floor: Option<BodyId>,
}

/// Why a world could not be built: Bullet refused a command, or the model files could not be
/// written for it to read (the environments' `try_new` return it).
type SetupError = String;

impl World {
    /// Connects, configures the engine as `scene` needs, and loads the floor (a stadium's) and
    /// then `robot` as `MJCFBaseBulletEnv.reset` does the first time.
    fn build(scene: Scene, robot: &Model) -> Result<World, SetupError> {
        let _setup = SETUP.lock().unwrap_or_else(|poisoned| poisoned.into_inner());
        let mut client = PhysicsClient::connect(Mode::Direct).map_err(|e| format!("Bullet: {e}"))?;
        client.reset_simulation();
        client.set_physics_engine_parameter(SetPhysicsEngineParameterOptions {
            deterministic_overlapping_pairs: Some(true),
            ..Default::default()
        });
        // `World.clean_everything`, which pybullet_envs runs twice with the same values.
        client.set_gravity([0.0, 0.0, -9.8]);
        client.set_physics_engine_parameter(SetPhysicsEngineParameterOptions {
            contact_erp: Some(0.9),
            ..Default::default()
        });
        let sub_steps = match scene {
            Scene::Empty => 1,
            Scene::Stadium => 4,
        };
        client.set_physics_engine_parameter(SetPhysicsEngineParameterOptions {
            // `timestep * frame_skip`, which is 0.0165 exactly for both scenes.
            fixed_time_step: Some(Duration::from_secs_f64(TIME_STEP)),
            num_solver_iterations: Some(5),
            num_sub_steps: Some(sub_steps),
            ..Default::default()
        });
        let mut sim = Simulation { client };

        // Bullet reads models from files: this crate's, written to a directory that lives
        // only while they load.
        let dir = tempfile::Builder::new()
            .prefix("dsp-bullet-models")
            .tempdir()
            .map_err(|e| format!("cannot write the Bullet model files: {e}"))?;
        let floor = match scene {
            Scene::Empty => None,
            Scene::Stadium => Some(sim.load_floor(dir.path())?),
        };
        let robot = sim.load_robot(dir.path(), robot)?;
        Ok(World { sim, robot, floor })
    }
}

impl Simulation {
    /// Writes `model` into `dir` and returns its path.
    fn write_model(dir: &Path, model: &Model) -> Result<std::path::PathBuf, SetupError> {
        let path = dir.join(model.file_name);
        std::fs::write(&path, model.text)
            .map_err(|e| format!("cannot write the Bullet model {}: {e}", path.display()))?;
        Ok(path)
    }

    /// `StadiumScene.episode_restart`: loads the floor and sets its contact properties.
    fn load_floor(&mut self, dir: &Path) -> Result<BodyId, SetupError> {
        let path = Self::write_model(dir, &FLOOR_MODEL)?;
        let bodies = self.client.load_sdf(&path, None).map_err(|e| format!("Bullet: {e}"))?;
        let &[floor] = bodies.as_slice() else {
            return Err(format!("{}: expected one body, Bullet loaded {}", FLOOR_MODEL.file_name, bodies.len()));
        };
        self.client.change_dynamics(
            floor,
            None,
            ChangeDynamicsOptions { lateral_friction: Some(0.8), restitution: Some(0.5), ..Default::default() },
        );
        Ok(floor)
    }

    /// `MJCFBasedRobot.reset`'s first load and `addToScene`: loads `model` and disables every
    /// joint's motor, body by body. The robot is the last body (the others are static: the
    /// pendulums' rail and plane).
    fn load_robot(&mut self, dir: &Path, model: &Model) -> Result<BodyId, SetupError> {
        let path = Self::write_model(dir, model)?;
        let flags = LoadModelFlags::URDF_USE_SELF_COLLISION
            | LoadModelFlags::URDF_USE_SELF_COLLISION_EXCLUDE_ALL_PARENTS
            | LoadModelFlags::URDF_GOOGLEY_UNDEFINED_COLORS;
        let bodies = self.client.load_mjcf(&path, flags).map_err(|e| format!("Bullet: {e}"))?;
        for &body in &bodies {
            for joint in 0..self.client.get_num_joints(body) {
                self.disable_motor(body, joint);
            }
        }
        bodies.last().copied().ok_or_else(|| format!("{}: Bullet loaded no body", model.file_name))
    }

    /// `Joint.disable_motor` (and the motor setup of `addToScene`): position control with
    /// gains 0.1 and no force, which leaves the joint free.
    fn disable_motor(&mut self, body: BodyId, joint: usize) {
        let command = ControlCommand::PositionWithPd {
            target_position: 0.0,
            target_velocity: 0.0,
            position_gain: 0.1,
            velocity_gain: 0.1,
            maximum_velocity: None,
        };
        self.client.set_joint_motor_control(body, joint, command, Some(0.0));
    }

    /// `Joint.reset_current_position(position, 0)`: the joint state, then the motor disabled.
    fn reset_joint(&mut self, body: BodyId, joint: usize, position: f64) {
        self.client.reset_joint_state(body, joint, position, 0.0).expect("the environments' joints exist");
        self.disable_motor(body, joint);
    }

    /// `Joint.set_motor_torque`.
    fn set_torque(&mut self, body: BodyId, joint: usize, torque: f64) {
        self.client.set_joint_motor_control(body, joint, ControlCommand::Torque(torque), None);
    }

    /// `Joint.get_state` of each of `joints`: `(position, velocity)`, from one state request.
    ///
    /// The reference asks once per joint. Each request makes the server report the whole body,
    /// which costs about a microsecond, far more than the vector this allocates.
    fn joints<const N: usize>(&mut self, body: BodyId, joints: [usize; N]) -> [(f64, f64); N] {
        let states = self.client.get_joint_states(body, &joints).expect("the environments' joints exist");
        std::array::from_fn(|i| (states[i].joint_position, states[i].joint_velocity))
    }

    /// `getLinkState(body, link)[0]`: the link's centre of mass in world coordinates, as the
    /// last step (or reset) left it.
    fn link_position(&mut self, body: BodyId, link: usize) -> [f64; 3] {
        let state = self.client.get_link_state(body, link, false, false).expect("the environments' links exist");
        state.world_pose.translation.vector.into()
    }

    /// `getJointInfo`'s `(lowerLimit, upperLimit)`.
    fn joint_limits(&mut self, body: BodyId, joint: usize) -> (f64, f64) {
        let info = self.client.get_joint_info(body, joint);
        (info.joint_lower_limit, info.joint_upper_limit)
    }

    /// `getLinkState(body, link, computeLinkVelocity=1)` of each of `links`, from one state
    /// request (velocities do not change the positions reported; see [`Simulation::joints`]).
    fn link_states(&mut self, body: BodyId, links: &[usize]) -> Vec<LinkState> {
        self.client.get_link_states(body, links, true, false).expect("the environments' links exist")
    }

    /// Whether `link` of `body` touches the base of `other`: a contact point of
    /// `getContactPoints(body, -1, link, -1)` whose body B is `other`.
    ///
    /// When the query finds no contact, rubullet 0.1.0-alpha-3 builds its empty result from
    /// Bullet's null pointer (`PhysicsClient::get_contact_points`): a slice of length 0, never
    /// read, but the standard library's debug checks abort on it. So a debug build must compile
    /// rubullet without debug assertions (`[profile.dev.package.rubullet] debug-assertions =
    /// false` in the workspace's `Cargo.toml`); release builds do not check.
    fn touches(&mut self, body: BodyId, link: usize, other: BodyId) -> bool {
        let contacts = self
            .client
            .get_contact_points(body, other, Some(Some(link)), Some(None))
            .expect("a direct-mode Bullet server reports contacts");
        !contacts.is_empty()
    }

    /// `scene.global_step()`: one `stepSimulation`.
    fn step(&mut self) {
        self.client.step_simulation().expect("a direct-mode Bullet server always steps");
    }

    fn save_state(&mut self) -> Result<StateId, SetupError> {
        self.client.save_state().map_err(|e| format!("Bullet: {e}"))
    }

    /// `restoreState` of a state this simulation saved.
    fn restore_state(&mut self, state: StateId) {
        self.client.restore_state(state).expect("a saved state of this simulation restores");
    }
}
