//! Environments: a Gymnasium-shaped interface, the built-in benchmark environments, and a
//! registry by id.
//!
//! Each built-in environment reproduces a reference implementation, the one the paper used
//! (gym 0.15.4, DSO's cart-pole, pybullet_envs) or Gymnasium 1.x, step for step: same
//! observation order and precision, same reward, same seeding. Their physics call the platform's
//! math library (`f64::sin`, ...) as the Python references do; the *policy* is what computes with
//! `libm` (docs/semantics.md).
//!
//! The crate stands on its own: a controller written in plain Rust runs in the environments
//! without the search. An episode of `Pendulum-v0` under a hand-written PD law, from the seed
//! gym 0.15.4's `env.seed(7)` would give:
//!
//! ```
//! let mut env = dsp_envs::make("Pendulum-v0").unwrap();
//! let spec = env.spec().clone();
//! let mut obs = vec![0.0; spec.observation_size];
//! env.reset(7, &mut obs);
//! let mut total = 0.0;
//! loop {
//!     // obs = [cos(theta), sin(theta), theta_dot]
//!     let action = [-2.0 * obs[1] - 0.5 * obs[2]];
//!     let step = env.step(&action, &mut obs);
//!     total += step.reward;
//!     if step.done() {
//!         break;
//!     }
//! }
//! assert!(total < 0.0 && total > -2000.0, "{total}");
//! ```
//!
//! A user's own environment implements [`Env`] and is searched through
//! [`Registration::custom`]; its [`EnvSpec::reference`] is `None`.

#[cfg(feature = "box2d")]
mod box2d;
#[cfg(feature = "bullet")]
mod bullet;
pub mod cartpole;
pub mod mountain_car;
pub mod numpy;
pub mod pendulum;
pub mod real;

use std::fmt;

#[cfg(feature = "box2d")]
pub use box2d::{BipedalWalker, LunarLanderContinuous};
#[cfg(feature = "bullet")]
pub use bullet::{Hopper, InvertedDoublePendulum, InvertedPendulumSwingup, TimeFeature};
pub use cartpole::CartPoleContinuous;
pub use mountain_car::MountainCarContinuous;
pub use pendulum::Pendulum;

/// The reference implementation an environment reproduces.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
pub enum Reference {
    /// gym 0.15.4 with numpy 1.x (the paper's stack): `env.seed(k)` seeding, float64 state.
    Gym0154,
    /// Gymnasium 1.x with numpy 2.x: `reset(seed=k)` seeding, float32 observations.
    Gymnasium1,
}

impl Reference {
    /// The qualifier in environment ids: `gym-0.15.4`, `gymnasium-1`.
    pub fn name(self) -> &'static str {
        match self {
            Reference::Gym0154 => "gym-0.15.4",
            Reference::Gymnasium1 => "gymnasium-1",
        }
    }
}

/// Precision of the reference's observations (ours carry the same values in `f64`).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum ObsPrecision {
    /// The reference returns float32 observations; ours are those values, rounded to f32 and
    /// widened back to f64.
    F32,
    /// The reference returns float64 observations; ours are the same f64 values.
    F64,
}

/// What a policy and a trainer need to know about an environment.
#[derive(Clone, Debug, PartialEq)]
pub struct EnvSpec {
    /// The reference id, e.g. `Pendulum-v0`.
    pub id: &'static str,
    /// The implementation this environment reproduces step for step; `None` for a user's own
    /// environment, which reproduces nothing and is named by its id alone.
    pub reference: Option<Reference>,
    /// How many values an observation has: the length of the buffer `reset` and `step` write.
    pub observation_size: usize,
    /// `(low, high)` of each action dimension; actions are clipped to them.
    pub action_bounds: Vec<(f64, f64)>,
    /// Episodes are truncated after this many steps (the reference's TimeLimit).
    pub max_episode_steps: usize,
    /// Whether the reference's observations are float32 or float64 (see [`ObsPrecision`]).
    pub observation_precision: ObsPrecision,
    /// `(r_min, r_max)`: the reference trainer's scale for rewards (DSO's `REWARD_SCALE`).
    pub reward_scale: (f64, f64),
    /// One line for `dsp-train envs`.
    pub summary: &'static str,
}

impl EnvSpec {
    /// The id with its reference qualifier where the short id alone means another reference:
    /// `gymnasium-1:MountainCarContinuous-v0`.
    pub fn qualified_id(&self) -> String {
        qualified_id(self.id, self.reference)
    }

    /// How many action dimensions there are: the length of `action_bounds`.
    pub fn action_size(&self) -> usize {
        self.action_bounds.len()
    }
}

/// The result of one step.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Step {
    /// The reward of this step, the reference's value in f64.
    pub reward: f64,
    /// The episode reached a terminal state (the pole fell, the car reached the goal).
    pub terminated: bool,
    /// The episode hit the time limit.
    pub truncated: bool,
}

impl Step {
    /// The episode is over: terminated or truncated.
    pub fn done(&self) -> bool {
        self.terminated || self.truncated
    }
}

/// An environment, shaped like Gymnasium's: `reset(seed)`, then `step(action)` until
/// `terminated` or `truncated`.
///
/// Observations are written into the caller's buffer (`spec().observation_size` values), so
/// stepping allocates nothing. `reset` with the same seed must start the same episode, whatever
/// happened before: evaluations depend only on (policy, seed).
pub trait Env: Send {
    /// The environment's interface: id, sizes, action bounds, time limit and reward scale.
    fn spec(&self) -> &EnvSpec;
    /// Starts an episode from `seed` and writes its first observation.
    fn reset(&mut self, seed: u64, obs: &mut [f64]);
    /// Applies `action` (clipped to the bounds as the reference does) and writes the next
    /// observation.
    fn step(&mut self, action: &[f64], obs: &mut [f64]) -> Step;

    /// An upper bound on the reward still to come in this episode, from the current state,
    /// whatever the actions, and over any number of the steps to come (a training episode may
    /// end early, docs/training.md "Stalled episodes"); `None` if the environment cannot bound
    /// it. The trainer uses it to stop scoring candidates that can no longer matter
    /// (docs/training.md), so it must never be lower than what any part of the rest of an
    /// episode can actually earn.
    fn return_bound(&self) -> Option<f64> {
        None
    }
}

/// Counts steps for the time limit.
#[derive(Clone, Copy, Debug, Default)]
pub(crate) struct TimeLimit {
    steps: usize,
}

impl TimeLimit {
    pub(crate) fn reset(&mut self) {
        self.steps = 0;
    }

    /// Counts a step; true when the limit is reached (Gymnasium's `truncated`).
    pub(crate) fn tick(&mut self, max_steps: usize) -> bool {
        self.steps += 1;
        self.steps >= max_steps
    }

    pub(crate) fn steps(&self) -> usize {
        self.steps
    }
}

/// What `reset(seed)` computed, remembered per seed.
///
/// Seeding the reference generators is the most expensive part of a classic-control episode
/// (SHA-512 and a 624-word Mersenne Twister initialization for gym's seeding), and a trainer
/// resets on the same few seeds thousands of times. `reset` is a pure function of the seed, so
/// replaying a remembered result is exact.
#[derive(Clone, Debug)]
pub(crate) struct SeedCache<T> {
    entries: std::collections::HashMap<u64, T>,
}

impl<T: Clone> SeedCache<T> {
    const CAPACITY: usize = 4096;

    pub(crate) fn new() -> Self {
        SeedCache { entries: std::collections::HashMap::new() }
    }

    /// The remembered value for `seed`, or `compute(seed)`, remembered while there is room.
    pub(crate) fn get_or(&mut self, seed: u64, compute: impl FnOnce(u64) -> T) -> T {
        if let Some(v) = self.entries.get(&seed) {
            return v.clone();
        }
        let v = compute(seed);
        if self.entries.len() < Self::CAPACITY {
            self.entries.insert(seed, v.clone());
        }
        v
    }
}

/// Python's `x**2` (and `math.pow(x, 2)`): the C library's `pow`, which is not always the
/// correctly rounded `x*x` (glibc's is within 0.52 ulp). `black_box` hides the constant exponent,
/// because LLVM would otherwise rewrite `pow(x, 2.0)` into `x * x`.
pub(crate) fn py_square(x: f64) -> f64 {
    x.powf(std::hint::black_box(2.0))
}

/// `np.clip(x, low, high)` for one value.
pub(crate) fn clip(x: f64, low: f64, high: f64) -> f64 {
    x.max(low).min(high)
}

/// A built-in environment, as the registry lists it.
#[derive(Clone, Copy)]
pub struct Registration {
    /// The short id, e.g. `MountainCarContinuous-v0`; with `reference` it names the environment
    /// (two references can share an id).
    pub id: &'static str,
    /// As in [`EnvSpec::reference`].
    pub reference: Option<Reference>,
    /// The cargo feature the environment needs, if any.
    pub feature: Option<&'static str>,
    make: Option<fn() -> Box<dyn Env>>,
}

impl Registration {
    /// The id with its reference qualifier where the short id alone means another reference, as
    /// [`EnvSpec::qualified_id`]; what [`lookup`] and [`make`] accept.
    pub fn qualified_id(&self) -> String {
        qualified_id(self.id, self.reference)
    }

    /// A registration for an environment defined outside this crate, so that the search and
    /// the evaluators can run it; `id` names it in outputs. It reproduces no reference.
    pub fn custom(id: &'static str, make: fn() -> Box<dyn Env>) -> Registration {
        Registration { id, reference: None, feature: None, make: Some(make) }
    }

    /// The environment, or `None` if this build lacks its feature.
    pub fn make(&self) -> Option<Box<dyn Env>> {
        self.make.map(|m| m())
    }
}

macro_rules! feature_gated {
    ($feature:literal, $make:expr) => {{
        #[cfg(feature = $feature)]
        let make: Option<fn() -> Box<dyn Env>> = Some($make);
        #[cfg(not(feature = $feature))]
        let make: Option<fn() -> Box<dyn Env>> = None;
        make
    }};
}

/// Every built-in environment.
pub fn registry() -> Vec<Registration> {
    let always = |id, reference, make: fn() -> Box<dyn Env>| Registration {
        id,
        reference: Some(reference),
        feature: None,
        make: Some(make),
    };
    let mut list = vec![
        always("CartPoleContinuous-v0", Reference::Gym0154, || Box::new(CartPoleContinuous::new())),
        always("MountainCarContinuous-v0", Reference::Gym0154, || {
            Box::new(MountainCarContinuous::new(Reference::Gym0154))
        }),
        always("MountainCarContinuous-v0", Reference::Gymnasium1, || {
            Box::new(MountainCarContinuous::new(Reference::Gymnasium1))
        }),
        always("Pendulum-v0", Reference::Gym0154, || Box::new(Pendulum::new(Reference::Gym0154))),
        always("Pendulum-v1", Reference::Gymnasium1, || Box::new(Pendulum::new(Reference::Gymnasium1))),
    ];
    let box2d = |id, reference, make| Registration { id, reference: Some(reference), feature: Some("box2d"), make };
    list.extend([
        box2d(
            "LunarLanderContinuous-v2",
            Reference::Gym0154,
            feature_gated!("box2d", || Box::new(LunarLanderContinuous::new(Reference::Gym0154))),
        ),
        box2d(
            "LunarLanderContinuous-v3",
            Reference::Gymnasium1,
            feature_gated!("box2d", || Box::new(LunarLanderContinuous::new(Reference::Gymnasium1))),
        ),
        box2d(
            "BipedalWalker-v2",
            Reference::Gym0154,
            feature_gated!("box2d", || Box::new(BipedalWalker::new(Reference::Gym0154))),
        ),
        box2d(
            "BipedalWalker-v3",
            Reference::Gymnasium1,
            feature_gated!("box2d", || Box::new(BipedalWalker::new(Reference::Gymnasium1))),
        ),
    ]);
    // The Bullet environments observe as DSO wraps them, with the time feature `1 - t/1000`
    // last; the `-notime` ids are pybullet_envs' own observation.
    let bullet = |id, make| Registration { id, reference: Some(Reference::Gym0154), feature: Some("bullet"), make };
    list.extend([
        bullet(
            "InvertedPendulumSwingupBulletEnv-v0",
            feature_gated!("bullet", || Box::new(InvertedPendulumSwingup::new(TimeFeature::On))),
        ),
        bullet(
            "InvertedPendulumSwingupBulletEnv-v0-notime",
            feature_gated!("bullet", || Box::new(InvertedPendulumSwingup::new(TimeFeature::Off))),
        ),
        bullet(
            "InvertedDoublePendulumBulletEnv-v0",
            feature_gated!("bullet", || Box::new(InvertedDoublePendulum::new(TimeFeature::On))),
        ),
        bullet(
            "InvertedDoublePendulumBulletEnv-v0-notime",
            feature_gated!("bullet", || Box::new(InvertedDoublePendulum::new(TimeFeature::Off))),
        ),
        bullet("HopperBulletEnv-v0", feature_gated!("bullet", || Box::new(Hopper::new(TimeFeature::On)))),
        bullet("HopperBulletEnv-v0-notime", feature_gated!("bullet", || Box::new(Hopper::new(TimeFeature::Off)))),
    ]);
    list
}

/// `id`, qualified by its reference where the short id alone means another one.
fn qualified_id(id: &str, reference: Option<Reference>) -> String {
    match reference {
        Some(r) if r != default_reference(id) => format!("{}:{}", r.name(), id),
        _ => id.to_string(),
    }
}

/// The reference an id means without a qualifier: the paper's where the id is the paper's.
fn default_reference(id: &str) -> Reference {
    match id {
        "Pendulum-v1" | "LunarLanderContinuous-v3" | "BipedalWalker-v3" => Reference::Gymnasium1,
        _ => Reference::Gym0154,
    }
}

/// Why an environment cannot be made.
#[derive(Clone, Debug, PartialEq, Eq)]
pub enum EnvError {
    /// No registered environment has this id (or the qualifier names no reference).
    Unknown {
        /// The id as given.
        id: String,
        /// The qualified id of every registered environment.
        known: Vec<String>,
    },
    /// The environment is registered but this build lacks the cargo feature its engine needs.
    NeedsFeature {
        /// The environment's qualified id.
        id: String,
        /// The cargo feature to build with: `box2d` or `bullet`.
        feature: &'static str,
    },
}

impl fmt::Display for EnvError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            EnvError::Unknown { id, known } => {
                write!(f, "unknown environment {id:?}; known: {}", known.join(", "))
            }
            EnvError::NeedsFeature { id, feature } => write!(
                f,
                "{id} needs the {feature:?} feature: build dsp-train (or dsp-envs) with `--features {feature}` (it builds a C++ engine with cmake)"
            ),
        }
    }
}

impl std::error::Error for EnvError {}

/// An id's reference qualifier, if it has one, and the environment's name:
/// `gymnasium-1:MountainCarContinuous-v0` is `(Some("gymnasium-1"), "MountainCarContinuous-v0")`,
/// `Pendulum-v0` is `(None, "Pendulum-v0")`. Whether the qualifier is known is [`lookup`]'s
/// business.
///
/// ```
/// assert_eq!(dsp_envs::split_id("gym-0.15.4:Pendulum-v0"), (Some("gym-0.15.4"), "Pendulum-v0"));
/// assert_eq!(dsp_envs::split_id("Pendulum-v0"), (None, "Pendulum-v0"));
/// ```
pub fn split_id(id: &str) -> (Option<&str>, &str) {
    match id.split_once(':') {
        Some((qualifier, name)) => (Some(qualifier), name),
        None => (None, id),
    }
}

/// Finds an environment by id: `Pendulum-v0`, or qualified, `gymnasium-1:MountainCarContinuous-v0`.
pub fn lookup(id: &str) -> Result<Registration, EnvError> {
    let (reference, name) = match split_id(id) {
        (Some(q), name) => match [Reference::Gym0154, Reference::Gymnasium1].into_iter().find(|r| r.name() == q) {
            Some(r) => (r, name),
            None => return Err(unknown(id)),
        },
        (None, _) => (default_reference(id), id),
    };
    registry().into_iter().find(|r| r.id == name && r.reference == Some(reference)).ok_or_else(|| unknown(id))
}

/// Makes an environment by id.
pub fn make(id: &str) -> Result<Box<dyn Env>, EnvError> {
    let registration = lookup(id)?;
    registration
        .make()
        .ok_or(EnvError::NeedsFeature { id: registration.qualified_id(), feature: registration.feature.unwrap_or("?") })
}

fn unknown(id: &str) -> EnvError {
    EnvError::Unknown { id: id.to_string(), known: registry().iter().map(Registration::qualified_id).collect() }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// dsp-codegen keeps its own table of the built-in interfaces (so a hand-written
    /// policy.json can name an environment without dsp-train): every registered environment
    /// must be in it with the same sizes and bounds.
    #[test]
    fn every_environment_is_in_codegens_table() {
        for registration in registry() {
            let id = registration.qualified_id();
            let interface =
                dsp_codegen::envs::lookup(&id).unwrap_or_else(|| panic!("{id} is not in dsp-codegen's table"));
            if let Some(env) = registration.make() {
                let spec = env.spec();
                assert_eq!(interface.observation_size, spec.observation_size, "{id}");
                assert_eq!(interface.action_bounds, spec.action_bounds.as_slice(), "{id}");
            }
        }
    }

    #[test]
    fn ids_resolve_with_and_without_their_qualifier() {
        for registration in registry() {
            let found = lookup(&registration.qualified_id()).unwrap();
            assert_eq!((found.id, found.reference), (registration.id, registration.reference));
            let qualified = format!(
                "{}:{}",
                registration.reference.expect("every built-in reproduces a reference").name(),
                registration.id
            );
            assert_eq!(lookup(&qualified).unwrap().id, registration.id);
        }
        assert!(matches!(lookup("gym-9:Pendulum-v0"), Err(EnvError::Unknown { .. })));
    }
}
