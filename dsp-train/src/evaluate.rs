//! Held-out evaluation: a policy's returns over many seeds, in f64 or in the deployment
//! precision f32, in parallel and in seed order (so the figures do not depend on threads).

use dsp_codegen::{FloatType, PolicyFile};
use dsp_runtime::{Policy, Precision};
use rayon::prelude::*;

use crate::anchor::AnchorError;
use crate::env::{Env, EnvError, Registration};
use crate::hybrid::{Assembly, Hybrid};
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
    check_sizes(policy.observation_size, policy.action_bounds.len(), registration).map(|_| ())
}

/// The environment, if a policy reading `inputs` values and writing `actions` fits it.
fn check_sizes(inputs: usize, actions: usize, registration: &Registration) -> Result<Box<dyn Env>, EvalError> {
    let env = registration.make().ok_or_else(|| EnvError::NeedsFeature {
        id: registration.qualified_id(),
        feature: registration.feature.unwrap_or("?"),
    })?;
    let spec = env.spec();
    if inputs != spec.observation_size || actions != spec.action_size() {
        return Err(EvalError::DoesNotFit {
            inputs,
            actions,
            env: registration.qualified_id(),
            observations: spec.observation_size,
            env_actions: spec.action_size(),
        });
    }
    Ok(env)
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
/// the anchored ones in the anchor's float32 network.
pub fn evaluate_hybrid(
    hybrid: &Hybrid,
    registration: &Registration,
    first_seed: u64,
    episodes: usize,
) -> Result<ReturnStats, EvalError> {
    let mut stats = evaluate_hybrids(std::slice::from_ref(hybrid), registration, first_seed, episodes)?;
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
) -> Result<Vec<ReturnStats>, EvalError> {
    let mut assemblies = Vec::with_capacity(hybrids.len());
    for hybrid in hybrids {
        let env = check_sizes(hybrid.observation_size, hybrid.sources.len(), registration)?;
        if let Some(anchor) = &hybrid.anchor {
            anchor.check_fits(env.spec())?;
        }
        let assembly = Assembly::new(hybrid, &[], None);
        let bytes = assembly.bytecode(None);
        assemblies.push((assembly, bytes));
    }
    let seeds: Vec<u64> = (0..episodes as u64).map(|i| first_seed + i).collect();
    // Tasks of up to 16 seeds of one hybrid, each with its own environment; results in order.
    let tasks: Vec<(usize, &[u64])> = (0..hybrids.len()).flat_map(|h| seeds.chunks(16).map(move |c| (h, c))).collect();
    let returns: Vec<(usize, Vec<f64>)> = tasks
        .par_iter()
        .map(|&(h, chunk)| {
            let mut env: Box<dyn Env> = registration.make().unwrap_or_else(|| panic!("checked above"));
            let (assembly, bytes) = &assemblies[h];
            let mut actor = assembly.actor(bytes.as_deref());
            let returns = chunk
                .iter()
                .map(|&seed| run_episode(env.as_mut(), &mut actor, seed, |_, _, _, _, _| {}).total_reward)
                .collect();
            (h, returns)
        })
        .collect();
    let mut per_hybrid: Vec<Vec<f64>> = vec![Vec::with_capacity(episodes); hybrids.len()];
    for (h, r) in returns {
        per_hybrid[h].extend(r);
    }
    Ok(per_hybrid.iter().map(|r| ReturnStats::of(r)).collect())
}
