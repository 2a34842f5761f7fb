//! Held-out evaluation: a policy's returns over many seeds, in f64 or in the deployment
//! precision f32, in parallel and in seed order (so the figures do not depend on threads).

use dsp_codegen::{FloatType, PolicyFile};
use dsp_runtime::{Policy, Precision};
use std::sync::Mutex;

use rayon::prelude::*;

use crate::anchor::AnchorError;
use crate::env::{Env, EnvError, EnvSpec, Registration};
use crate::hybrid::{Assembly, Hybrid};
use crate::remote::{Claims, Remote};
use crate::rollout::{Episode, ReturnStats, RuntimeController, run_episode};

/// Why a policy cannot be evaluated in an environment.
#[derive(Debug, thiserror::Error)]
pub enum EvalError {
    /// The environment cannot be made (unknown, or its feature is not built).
    #[error(transparent)]
    Env(#[from] EnvError),
    /// The policy's input or action count differs from the environment's.
    #[error(
        "the policy reads {inputs} inputs and writes {actions} actions; {env} has {observations} observations and {env_actions} actions"
    )]
    DoesNotFit {
        /// The policy's observation size.
        inputs: usize,
        /// The policy's action dimensions.
        actions: usize,
        /// The environment's qualified id.
        env: String,
        /// The environment's observation size.
        observations: usize,
        /// The environment's action dimensions.
        env_actions: usize,
    },
    /// The policy does not encode in the requested precision (a constant or bound overflows f32).
    #[error("the policy cannot run in {precision}: {source}")]
    Precision {
        /// The precision's name, `f32` or `f64`.
        precision: &'static str,
        /// The runtime encoder's refusal.
        source: dsp_runtime::EncodeError,
    },
    /// A hybrid policy's anchor network does not fit the environment.
    #[error("anchor: {0}")]
    Anchor(#[from] AnchorError),
    /// CMA-ES could not be set up for constant optimization; it holds the optimizer's error.
    #[error("constant optimization: {0}")]
    Optimizer(String),
}

/// Checks that `policy` fits the environment: observation size and action dimensions.
pub fn check_fits(policy: &PolicyFile, registration: &Registration) -> Result<(), EvalError> {
    make_fitting(policy.observation_size, policy.action_bounds.len(), registration).map(|_| ())
}

/// The environment, if this build has it.
fn make(registration: &Registration) -> Result<Box<dyn Env>, EvalError> {
    let env = registration.make().ok_or_else(|| EnvError::NeedsFeature {
        id: registration.qualified_id(),
        feature: registration.feature.unwrap_or("?"),
    })?;
    Ok(env)
}

/// The environment, if a policy reading `inputs` values and writing `actions` fits it.
fn make_fitting(inputs: usize, actions: usize, registration: &Registration) -> Result<Box<dyn Env>, EvalError> {
    let env = make(registration)?;
    check_sizes(inputs, actions, registration, env.spec())?;
    Ok(env)
}

/// Whether a policy reading `inputs` values and writing `actions` fits `spec`.
fn check_sizes(inputs: usize, actions: usize, registration: &Registration, spec: &EnvSpec) -> Result<(), EvalError> {
    if inputs != spec.observation_size || actions != spec.action_size() {
        return Err(EvalError::DoesNotFit {
            inputs,
            actions,
            env: registration.qualified_id(),
            observations: spec.observation_size,
            env_actions: spec.action_size(),
        });
    }
    Ok(())
}

/// The episodes of `policy` from each seed, in precision `float`.
pub fn episodes(
    policy: &PolicyFile,
    registration: &Registration,
    seeds: &[u64],
    float: FloatType,
) -> Result<Vec<Episode>, EvalError> {
    check_fits(policy, registration)?;
    let bytes = match float {
        FloatType::F32 => policy.to_bytecode::<f32>(),
        FloatType::F64 => policy.to_bytecode::<f64>(),
    }
    .map_err(|source| EvalError::Precision { precision: float.name(), source })?;
    Ok(match float {
        FloatType::F32 => run_all::<f32>(&bytes, registration, seeds),
        FloatType::F64 => run_all::<f64>(&bytes, registration, seeds),
    })
}

fn run_all<T: Precision>(bytes: &[u8], registration: &Registration, seeds: &[u64]) -> Vec<Episode> {
    // Chunks of seeds per task: one environment per chunk, results collected in seed order.
    seeds
        .par_chunks(16)
        .flat_map_iter(|chunk| {
            let mut env: Box<dyn Env> = registration.make().unwrap_or_else(|| panic!("checked by check_fits"));
            let policy = Policy::<T>::decode(bytes).unwrap_or_else(|e| panic!("encoder and decoder disagree: {e}"));
            let mut controller = RuntimeController::new(policy);
            chunk
                .iter()
                .map(|&seed| run_episode(env.as_mut(), &mut controller, seed, |_, _, _, _, _| {}))
                .collect::<Vec<_>>()
        })
        .collect()
}

/// Return statistics over `episodes` consecutive seeds from `first_seed`.
pub fn evaluate(
    policy: &PolicyFile,
    registration: &Registration,
    first_seed: u64,
    episodes: usize,
    float: FloatType,
) -> Result<ReturnStats, EvalError> {
    let seeds: Vec<u64> = (0..episodes as u64).map(|i| first_seed + i).collect();
    let returns: Vec<f64> =
        self::episodes(policy, registration, &seeds, float)?.iter().map(|e| e.total_reward).collect();
    Ok(ReturnStats::of(&returns))
}

/// Return statistics of a hybrid policy (expressions, anchor, zeros) over `episodes`
/// consecutive seeds from `first_seed`, in f64: the expression dimensions run in dsp-runtime,
/// the anchored ones in the anchor's float32 network. With `remote`, other processes run
/// some of the episodes too; the figures are the same.
pub fn evaluate_hybrid(
    hybrid: &Hybrid,
    registration: &Registration,
    first_seed: u64,
    episodes: usize,
    remote: Option<&dyn Remote>,
) -> Result<ReturnStats, EvalError> {
    let mut stats = evaluate_hybrids(std::slice::from_ref(hybrid), registration, first_seed, episodes, remote)?;
    Ok(stats.remove(0))
}

/// [`evaluate_hybrid`] of several hybrids on the same seeds, all their episodes spread over the
/// threads at once (so that a few hybrids on few seeds still use every core); the statistics
/// in the order of `hybrids`.
pub fn evaluate_hybrids(
    hybrids: &[Hybrid],
    registration: &Registration,
    first_seed: u64,
    episodes: usize,
    remote: Option<&dyn Remote>,
) -> Result<Vec<ReturnStats>, EvalError> {
    let seeds: Vec<u64> = (0..episodes as u64).map(|i| first_seed + i).collect();
    let returns = hybrid_returns(hybrids, registration, &seeds, remote)?;
    Ok(returns.iter().map(|r| ReturnStats::of(r)).collect())
}

/// The return of each of `hybrids` from each of `seeds` (f64), in the order of both.
pub fn hybrid_returns(
    hybrids: &[Hybrid],
    registration: &Registration,
    seeds: &[u64],
    remote: Option<&dyn Remote>,
) -> Result<Vec<Vec<f64>>, EvalError> {
    // Tasks of up to 16 seeds of one hybrid: small enough to balance, large enough that a
    // task's set-up (compiling the hybrid) is noise beside its episodes.
    let tasks: Vec<(&Hybrid, &[u64])> = hybrids.iter().flat_map(|h| seeds.chunks(16).map(move |c| (h, c))).collect();
    let mut returns = run_tasks(registration, &tasks, remote)?.into_iter();
    Ok(hybrids.iter().map(|_| returns.by_ref().take(seeds.len().div_ceil(16)).flatten().collect()).collect())
}

/// Episodes to run: tasks of one hybrid on a few seeds, taken from a shared queue by this
/// process's threads and by a [`Remote`]'s processes, their returns kept in task order.
pub struct Episodes<'a> {
    tasks: &'a [(&'a Hybrid, &'a [u64])],
    claims: Claims,
    results: Vec<Mutex<Option<Vec<f64>>>>,
}

impl Episodes<'_> {
    /// The tasks, as a queue.
    pub fn claims(&self) -> &Claims {
        &self.claims
    }

    /// Task `i`: the hybrid and the seeds of its episodes.
    pub fn task(&self, i: usize) -> (&Hybrid, &[u64]) {
        self.tasks[i]
    }

    /// Records task `i`'s returns, one per seed.
    pub fn complete(&self, i: usize, returns: Vec<f64>) {
        *self.results[i].lock().unwrap_or_else(|e| e.into_inner()) = Some(returns);
    }
}

/// The returns of each task's hybrid from each of its seeds, in task order: on this process's
/// threads, and with `remote` on other processes too.
///
/// # Panics
/// If `remote` returns before every task it took has come back, or with a task's returns
/// missing: a remote must not lose work silently.
pub fn run_tasks(
    registration: &Registration,
    tasks: &[(&Hybrid, &[u64])],
    remote: Option<&dyn Remote>,
) -> Result<Vec<Vec<f64>>, EvalError> {
    if tasks.is_empty() {
        return Ok(Vec::new());
    }
    let env = make(registration)?;
    for (hybrid, _) in tasks {
        check_sizes(hybrid.observation_size, hybrid.sources.len(), registration, env.spec())?;
        if let Some(anchor) = &hybrid.anchor {
            anchor.check_fits(env.spec())?;
        }
    }
    let job =
        Episodes { tasks, claims: Claims::new(tasks.len()), results: tasks.iter().map(|_| Mutex::new(None)).collect() };
    let workers = rayon::current_num_threads().min(tasks.len());
    let first_env = Mutex::new(Some(env));
    std::thread::scope(|threads| {
        if let Some(remote) = remote {
            threads.spawn(|| remote.serve_episodes(&job));
        }
        rayon::scope(|scope| {
            for _ in 0..workers {
                scope.spawn(|_| {
                    // One environment per worker for the whole job: every episode starts from
                    // its seed's reset, and making one costs more than a cheap episode (and
                    // loads models, for Bullet).
                    let made = first_env.lock().unwrap_or_else(|e| e.into_inner()).take();
                    let mut env: Box<dyn Env> =
                        made.unwrap_or_else(|| registration.make().unwrap_or_else(|| panic!("made above")));
                    while let Some(range) = job.claims.take(1) {
                        let (hybrid, seeds) = tasks[range.start];
                        job.complete(range.start, run_seeds(env.as_mut(), hybrid, seeds));
                    }
                });
            }
        });
    });
    Ok(job
        .results
        .into_iter()
        .enumerate()
        .map(|(i, r)| {
            r.into_inner().unwrap_or_else(|e| e.into_inner()).unwrap_or_else(|| panic!("task {i} never came back"))
        })
        .collect())
}

/// The returns of `hybrid` from each of `seeds` in `env`.
pub fn run_seeds(env: &mut dyn Env, hybrid: &Hybrid, seeds: &[u64]) -> Vec<f64> {
    let assembly = Assembly::new(hybrid, &[], None);
    let bytes = assembly.bytecode(None);
    let mut actor = assembly.actor(bytes.as_deref());
    seeds.iter().map(|&seed| run_episode(env, &mut actor, seed, |_, _, _, _, _| {}).total_reward).collect()
}
