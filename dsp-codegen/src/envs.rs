//! The interfaces (observation size, action bounds) of dsp's built-in environments, so that a
//! hand-written policy.json can name its environment instead of spelling out sizes and bounds.
//!
//! dsp-train's registry test checks that every environment it implements is listed here with
//! the same interface, so this table cannot drift from the environments themselves.

/// What a policy needs to know about an environment.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct EnvInterface {
    /// The environment id, as policy.json names it.
    pub id: &'static str,
    /// Inputs `s1..sn`.
    pub observation_size: usize,
    /// `(low, high)` of each action.
    pub action_bounds: &'static [(f64, f64)],
}

const UNIT: (f64, f64) = (-1.0, 1.0);

/// Every built-in environment, by its reference id. The Bullet environments' sizes include the
/// time feature, which is on by default for them.
pub const BUILT_IN: &[EnvInterface] = &[
    EnvInterface { id: "CartPoleContinuous-v0", observation_size: 4, action_bounds: &[UNIT] },
    EnvInterface { id: "MountainCarContinuous-v0", observation_size: 2, action_bounds: &[UNIT] },
    EnvInterface { id: "Pendulum-v0", observation_size: 3, action_bounds: &[(-2.0, 2.0)] },
    EnvInterface { id: "Pendulum-v1", observation_size: 3, action_bounds: &[(-2.0, 2.0)] },
    EnvInterface { id: "LunarLanderContinuous-v2", observation_size: 8, action_bounds: &[UNIT, UNIT] },
    EnvInterface { id: "LunarLanderContinuous-v3", observation_size: 8, action_bounds: &[UNIT, UNIT] },
    EnvInterface { id: "BipedalWalker-v2", observation_size: 24, action_bounds: &[UNIT, UNIT, UNIT, UNIT] },
    EnvInterface { id: "BipedalWalker-v3", observation_size: 24, action_bounds: &[UNIT, UNIT, UNIT, UNIT] },
    EnvInterface { id: "InvertedPendulumSwingupBulletEnv-v0", observation_size: 6, action_bounds: &[UNIT] },
    EnvInterface { id: "InvertedDoublePendulumBulletEnv-v0", observation_size: 10, action_bounds: &[UNIT] },
    EnvInterface { id: "HopperBulletEnv-v0", observation_size: 16, action_bounds: &[UNIT, UNIT, UNIT] },
    // pybullet_envs' own observations, without the time feature DSO appends.
    EnvInterface { id: "InvertedPendulumSwingupBulletEnv-v0-notime", observation_size: 5, action_bounds: &[UNIT] },
    EnvInterface { id: "InvertedDoublePendulumBulletEnv-v0-notime", observation_size: 9, action_bounds: &[UNIT] },
    EnvInterface { id: "HopperBulletEnv-v0-notime", observation_size: 15, action_bounds: &[UNIT, UNIT, UNIT] },
];

/// The interface of a built-in environment. Accepts a reference-stack qualifier
/// (`gymnasium-1:MountainCarContinuous-v0`), which changes dynamics, not the interface.
pub fn lookup(id: &str) -> Option<&'static EnvInterface> {
    let name = id.rsplit_once(':').map_or(id, |(_, name)| name);
    BUILT_IN.iter().find(|e| e.id == name)
}
