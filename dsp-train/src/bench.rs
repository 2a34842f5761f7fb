//! `dsp-train bench`: the figures that decide how long a search takes, on a fixed short
//! workload: environment steps per second alone, steps per second with a symbolic policy
//! computing every action through the runtime, and the search's expressions per second.
//!
//! The search part runs the first round of a given configuration, so that the settings that
//! change a round's cost (the stall rule, the dimension searched, a warm start) can be measured
//! as well as the default first round. A later round of a real search runs with the earlier
//! dimensions symbolic: to measure it, fix them to their expressions (`--fix`), since with the
//! anchor on them the round's candidates behave differently, and cost differently.

use std::sync::Arc;
use std::time::Instant;

use crate::anchor::MlpAnchor;
use crate::config::SearchConfig;
use crate::env;
use crate::rollout::{RuntimeController, run_episode};
use crate::search::anchoring::Plan;
use crate::search::rounds::Rounds;
use crate::search::run::Silent;

/// Why the bench could not run: the environment, or the configuration of the round it runs.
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
    /// The configuration, or the anchoring plan over it, is invalid.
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
    /// The round benched: the dimension it searches and the sources of the others, e.g.
    /// `a3 searched, with a1 = anchor; a2 = s4` (`a1 searched` for a single action).
    pub round: String,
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
        writeln!(
            f,
            "  search                     {:>12.1} expressions/s ({} iterations of {} expressions; {:.0}% of samples new)",
            self.expressions_per_second,
            self.iterations,
            self.batch_size,
            100.0 * self.unique_fraction
        )?;
        write!(f, "  round                      {}", self.round)?;
        if let Some((window, min_return)) = self.stall {
            write!(f, "; stall rule: window {window}, min return {min_return}")?;
        }
        if let Some(seconds) = self.warm_start_seconds {
            write!(f, "; after a warm start of {seconds:.1} s")?;
        }
        Ok(())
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

/// Runs the workload in the current rayon pool (the steps-per-second figures on one thread).
/// The search part runs the first round of `config` (the first dimension of
/// `anchoring.order`, or the first not fixed), with its fixed dimensions, stall rule, warm start
/// and the rest, against `anchor`, the network for the dimensions not yet symbolic. The
/// workload's size is the bench's own: one restart of [`workload`]'s batches, no round budgets,
/// no constant optimization, no early stop. `dsp-train bench` without flags passes
/// [`SearchConfig::for_env`] and the environment's shipped anchor
/// ([`crate::search::anchoring::builtin_anchor`]).
pub fn run(env_id: &str, config: &SearchConfig, anchor: Option<Arc<MlpAnchor>>) -> Result<Figures, BenchError> {
    let registration = env::lookup(env_id)?;
    let mut e = env::make(env_id)?;
    let spec = e.spec().clone();

    // The round, checked before anything is measured: as given (as a search would check it),
    // then at the bench's size.
    config.validate_for(&spec, anchor.is_some())?;
    let mut config = config.clone();
    let (iterations, batch_size) = workload(&registration);
    // The warm start's regression keeps its number of gradient steps at the smaller batch.
    config.warm_start.budget = config.warm_start.budget / config.batch_size * batch_size;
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
    let others = search.frame.describe_except(Some(search.dim));
    let round = if others.is_empty() {
        format!("a{} searched", search.dim + 1)
    } else {
        format!("a{} searched, with {others}", search.dim + 1)
    };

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
        round,
        // The round's own: a stall rule may leave this dimension out.
        stall: search.config.stall.as_ref().map(|s| (s.window, s.min_return)),
        warm_start_seconds,
    })
}
