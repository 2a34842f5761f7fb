//! `dsp-train bench`: the figures that decide how long a search takes, on a fixed short
//! workload: environment steps per second alone, steps per second with a symbolic policy
//! computing every action through the runtime, and the search's expressions per second.
//!
//! The search part runs the first round of a given configuration, so that the rounds that
//! dominate a long search, and the settings that change their cost (the stall rule, the order
//! of the dimensions, fixed dimensions), can be measured as well as the default first round.

use std::sync::Arc;
use std::time::Instant;

use crate::anchor::MlpAnchor;
use crate::config::SearchConfig;
use crate::env;
use crate::rollout::{RuntimeController, run_episode};
use crate::search::anchoring::Plan;
use crate::search::rounds::Rounds;
use crate::search::run::Silent;

/// Why the bench could not run (its workload is fixed: only the environment can be wrong).
#[derive(Debug, thiserror::Error)]
pub enum BenchError {
    /// The environment id is unknown or needs a feature this build lacks.
    #[error(transparent)]
    Env(#[from] env::EnvError),
    /// The fixed formula did not parse for the environment's observation size.
    #[error(transparent)]
    Infix(#[from] dsp_codegen::infix::InfixError),
    /// The formula's policy does not fit the environment's interface.
    #[error(transparent)]
    Policy(#[from] dsp_codegen::policy::PolicyError),
    /// The policy could not be encoded as runtime bytecode.
    #[error(transparent)]
    Encode(#[from] dsp_runtime::EncodeError),
    /// The encoded bytecode did not decode.
    #[error(transparent)]
    Decode(#[from] dsp_runtime::DecodeError),
    /// The environment's default configuration, or the anchoring plan over it, is invalid.
    #[error("config: {0}")]
    Config(#[from] crate::config::ConfigError),
    /// The search workload could not be set up.
    #[error(transparent)]
    Search(#[from] crate::search::SearchError),
}

/// What `bench` measured.
#[derive(Clone, Debug, PartialEq)]
pub struct Figures {
    /// The qualified id of the environment measured.
    pub env: String,
    /// Steps per second of the environment alone, on one thread, with zero actions.
    pub env_steps_per_second: f64,
    /// Steps per second on one thread with `policy` computing every action through the runtime.
    pub policy_steps_per_second: f64,
    /// The infix formula of that policy, the same for every action dimension.
    pub policy: String,
    /// Sampled expressions per second of the search (its budget over the wall-clock time), on
    /// `threads` threads.
    pub expressions_per_second: f64,
    /// How many search iterations ran ([`workload`]).
    pub iterations: usize,
    /// Expressions per iteration.
    pub batch_size: usize,
    /// The size of the rayon pool the search ran in.
    pub threads: usize,
    /// The fraction of the sampled expressions scored for the first time (the others were cached),
    /// in [0, 1].
    pub unique_fraction: f64,
    /// The action dimension the benched round searches (1-based; 1 for a single action).
    pub dimension: usize,
    /// The stall rule the round's training episodes ran under, `(window, min_return)`.
    pub stall: Option<(usize, f64)>,
    /// The seconds of the round's warm start, when one is configured (not counted in
    /// `expressions_per_second`).
    pub warm_start_seconds: Option<f64>,
}

impl std::fmt::Display for Figures {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        writeln!(f, "{} on {} thread(s)", self.env, self.threads)?;
        writeln!(
            f,
            "  environment alone          {:>12.0} steps/s (1 thread, zero actions)",
            self.env_steps_per_second
        )?;
        writeln!(
            f,
            "  with a symbolic policy     {:>12.0} steps/s (1 thread, a = {})",
            self.policy_steps_per_second, self.policy
        )?;
        let mut settings = String::new();
        if let Some((window, min_return)) = self.stall {
            settings += &format!("; stall rule: window {window}, min return {min_return}");
        }
        if let Some(seconds) = self.warm_start_seconds {
            settings += &format!("; after a warm start of {seconds:.1} s");
        }
        write!(
            f,
            "  search                     {:>12.0} expressions/s ({} iterations of {} expressions, round searching a{}{settings}; {:.0}% of samples new)",
            self.expressions_per_second,
            self.iterations,
            self.batch_size,
            self.dimension,
            100.0 * self.unique_fraction
        )
    }
}

/// The search part's workload, `(iterations, batch size)`: 25 batches of 200 for the classic
/// environments; 4 batches of 50 for the Box2D and Bullet ones, whose expressions cost a
/// thousand times more to score (BipedalWalker and Hopper about a second each on one core),
/// so that every bench ends within two minutes on 2 cores. The workload is fixed per
/// environment: two builds compare on the same expressions.
pub fn workload(registration: &env::Registration) -> (usize, usize) {
    if registration.feature.is_some() { (4, 50) } else { (25, 200) }
}

/// Runs the workload in the current rayon pool. The search part runs the first round of
/// `config` (its first dimension in `anchoring.order`, with its fixed dimensions, stall rule and
/// the rest) against `anchor`, the network for the dimensions not yet symbolic: one restart of
/// [`workload`]'s batches, constant optimization and early stopping off. The default workload
/// is [`SearchConfig::for_env`] with the environment's shipped anchor
/// ([`crate::search::anchoring::builtin_anchor`]).
pub fn run(env_id: &str, config: &SearchConfig, anchor: Option<Arc<MlpAnchor>>) -> Result<Figures, BenchError> {
    let registration = env::lookup(env_id)?;
    let mut e = env::make(env_id)?;
    let spec = e.spec().clone();

    // The environment alone.
    let mut obs = vec![0.0; spec.observation_size];
    let zeros = vec![0.0; spec.action_size()];
    let start = Instant::now();
    let mut steps = 0u64;
    let mut seed = 0;
    e.reset(seed, &mut obs);
    while start.elapsed().as_secs_f64() < 1.0 {
        for _ in 0..1000 {
            steps += 1;
            if e.step(&zeros, &mut obs).done() {
                seed = (seed + 1) % 10;
                e.reset(seed, &mut obs);
            }
        }
    }
    let env_rate = steps as f64 / start.elapsed().as_secs_f64();

    // With a policy whose every action goes through the runtime.
    let formula = match spec.observation_size {
        1 => "-s1".to_string(),
        2 => "10*s2 + 0.1*s1".to_string(),
        _ => "-2*s2 - (8*s2 + 2*s3)/s1".to_string(),
    };
    let expr = dsp_codegen::infix::parse(&formula, spec.observation_size)?;
    let bounds = spec.action_bounds.clone();
    let actions = vec![expr; spec.action_size()];
    let policy = dsp_codegen::PolicyFile::new(None, spec.observation_size, bounds, actions)?;
    let bytes = policy.to_bytecode::<f64>()?;
    let decoded = dsp_runtime::Policy::<f64>::decode(&bytes)?;
    let mut controller = RuntimeController::new(decoded);
    let start = Instant::now();
    let mut steps = 0u64;
    let mut seed = 0;
    while start.elapsed().as_secs_f64() < 1.0 {
        steps += run_episode(e.as_mut(), &mut controller, seed, |_, _, _, _, _| {}).steps as u64;
        seed = (seed + 1) % 10;
    }
    let policy_rate = steps as f64 / start.elapsed().as_secs_f64();

    // The search itself: a few iterations of one restart of the first round.
    let mut config = config.clone();
    let (iterations, batch_size) = workload(&registration);
    config.restarts = 1;
    config.batch_size = batch_size;
    config.budget = iterations * batch_size;
    config.constant_optimization.enabled = false;
    // The whole workload runs, solved or not.
    config.early_stop.enabled = false;
    config.anchoring.budgets.clear();
    config.validate_for(&spec, anchor.is_some())?;
    let plan = Plan::new(&spec, &config.anchoring, anchor)?;
    let rounds = Rounds { registration, spec: spec.clone(), config: config.clone(), plan, remote: None };
    let search = rounds.round(0, &[])?;
    let dimension = search.dim + 1;
    let mut states = search.initial_states();
    // A configured warm start shapes the generator the round starts from; its own cost is
    // timed apart from the search's.
    let warm_start_seconds = if config.warm_start.enabled {
        let start = Instant::now();
        search.warm_start(&mut states, &Silent)?;
        Some(start.elapsed().as_secs_f64())
    } else {
        None
    };
    let start = Instant::now();
    search.run(&mut states, &Silent);
    let seconds = start.elapsed().as_secs_f64();
    let log = &states[0].log;
    let evaluated: usize = log.iter().map(|l| l.evaluated).sum();
    Ok(Figures {
        env: registration.qualified_id(),
        env_steps_per_second: env_rate,
        policy_steps_per_second: policy_rate,
        policy: formula,
        expressions_per_second: config.budget as f64 / seconds,
        iterations: log.len(),
        batch_size,
        threads: rayon::current_num_threads(),
        unique_fraction: evaluated as f64 / config.budget as f64,
        dimension,
        stall: config.stall.as_ref().map(|s| (s.window, s.min_return)),
        warm_start_seconds,
    })
}
