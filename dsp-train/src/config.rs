//! The search configuration: every default in one place, the paper's values unless a
//! measurement recorded in docs/training.md says otherwise.
//!
//! A config file (JSON) holds any subset of these fields; unknown keys are errors, named by
//! their JSON path.

use serde::{Deserialize, Serialize};

use crate::env::EnvSpec;
use crate::search::anchoring::AnchoringConfig;
use crate::search::library::Library;
use crate::search::prior::{PriorConfig, SoftLength};

/// Everything that determines a search, given the environment.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct SearchConfig {
    /// Seed of the whole search; restart `k` uses `seed + k`.
    pub seed: u64,
    /// Independent runs per action dimension; the best (by training reward) is kept.
    pub restarts: usize,
    /// Expressions sampled per run (the paper: 200,000).
    pub budget: usize,
    /// Expressions per iteration (M).
    pub batch_size: usize,
    /// Risk-seeking quantile: train on the top `epsilon` of each batch.
    pub epsilon: f64,
    /// Weight of the hierarchical entropy bonus (eta).
    pub entropy_weight: f64,
    /// Decay of the entropy bonus along the expression (gamma; 1 is the plain bonus).
    pub entropy_gamma: f64,
    pub learning_rate: f64,
    /// LSTM units.
    pub hidden: usize,
    pub library: LibraryConfig,
    pub prior: PriorConfig,
    /// Episodes per reward while training, on seeds `train_seed + i`, disjoint from the
    /// evaluation seeds.
    pub train_episodes: usize,
    pub train_seed: u64,
    /// Scale rewards to `(R - r_min)/(r_max - r_min)` with the environment's reference scale
    /// before the policy gradient, as the reference trainer does.
    pub scale_rewards: bool,
    pub constant_optimization: ConstantOptimization,
    pub evaluation: EvaluationConfig,
    /// Expressions kept in the hall of fame.
    pub hall_of_fame: usize,
    /// Iterations between checkpoints.
    pub checkpoint_every: usize,
    /// Multi-action policies: the anchor, the order of the rounds, fixed dimensions.
    pub anchoring: AnchoringConfig,
}

/// The tokens the generator samples from (inputs `s1..sn` are always added).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct LibraryConfig {
    pub ops: Vec<String>,
    pub constants: Vec<f64>,
}

/// DSP^o: fitting the constants of the best expression to the closed-loop reward.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct ConstantOptimization {
    pub enabled: bool,
    /// Episodes per objective evaluation, on seeds `train_seed + i`.
    pub episodes: usize,
    /// Objective evaluations CMA-ES may spend.
    pub evaluations: usize,
    /// The optimized constants must also do better on these episodes, seeds
    /// `validation_seed + i`, disjoint from training and evaluation.
    pub validation_episodes: usize,
    pub validation_seed: u64,
}

/// The held-out evaluation of the final policy.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct EvaluationConfig {
    pub episodes: usize,
    pub first_seed: u64,
}

impl Default for SearchConfig {
    fn default() -> Self {
        SearchConfig {
            seed: 0,
            restarts: 3,
            budget: 200_000,
            batch_size: 200,
            epsilon: 0.1,
            entropy_weight: 0.01,
            entropy_gamma: 0.85,
            learning_rate: 0.001,
            hidden: 32,
            library: LibraryConfig::default(),
            prior: PriorConfig {
                uniform_arity: true,
                // The reference code's form, chosen by measurement (docs/training.md).
                soft_length: Some(SoftLength { loc: 10.0, variance: 5.0, terminal_only_when_completing: true }),
                min_length: 4,
                max_length: 30,
                no_inverse_child: true,
                no_nested_trig: true,
                require_input: true,
            },
            train_episodes: 10,
            train_seed: 1_000_000,
            scale_rewards: true,
            constant_optimization: ConstantOptimization::default(),
            evaluation: EvaluationConfig::default(),
            hall_of_fame: 20,
            checkpoint_every: 25,
            anchoring: AnchoringConfig::default(),
        }
    }
}

impl Default for LibraryConfig {
    fn default() -> Self {
        LibraryConfig {
            ops: ["add", "sub", "mul", "div", "sin", "cos", "exp", "log"].iter().map(|s| s.to_string()).collect(),
            constants: vec![0.1, 1.0, 5.0],
        }
    }
}

impl Default for ConstantOptimization {
    fn default() -> Self {
        ConstantOptimization {
            enabled: true,
            episodes: 50,
            evaluations: 1500,
            validation_episodes: 100,
            validation_seed: 2_000_000,
        }
    }
}

impl Default for EvaluationConfig {
    fn default() -> Self {
        EvaluationConfig { episodes: 1000, first_seed: 0 }
    }
}

/// A configuration problem, named by its JSON path (or the flag it came from).
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct ConfigError {
    pub path: String,
    pub message: String,
}

impl std::fmt::Display for ConfigError {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(f, "{}: {}", self.path, self.message)
    }
}

impl std::error::Error for ConfigError {}

fn bad(path: &str, message: impl Into<String>) -> ConfigError {
    ConfigError { path: path.to_string(), message: message.into() }
}

impl SearchConfig {
    /// The defaults for `env_id`: the paper's per-environment values where it has them.
    pub fn for_env(env_id: &str) -> SearchConfig {
        let mut c = SearchConfig::default();
        if env_id.contains("LunarLander") {
            c.entropy_weight = 0.02;
        }
        // Box2D steps cost 100-1000 times a classic-control step, and a multi-action policy
        // takes a round per dimension: budgets measured to fit this 2-core machine in the
        // wall time docs/anchoring.md records (LunarLander 2 hours, BipedalWalker 4).
        if env_id.contains("LunarLander") {
            c.restarts = 2;
            c.budget = 60_000;
        }
        if env_id.contains("BipedalWalker") {
            c.restarts = 2;
            c.budget = 10_000;
            c.constant_optimization.episodes = 20;
            c.constant_optimization.evaluations = 400;
        }
        c
    }

    /// Reads a config file's JSON over `self`: the fields it has replace the current ones.
    pub fn merge_json(&self, text: &str) -> Result<SearchConfig, ConfigError> {
        let mut base = serde_json::to_value(self).map_err(|e| bad(".", e.to_string()))?;
        let patch: serde_json::Value = serde_json::from_str(text).map_err(|e| bad(".", e.to_string()))?;
        // serde reads a struct from an array too, by position: `[7, 1, 2000]` would set the
        // seed, restarts and budget. A config names its fields.
        if !patch.is_object() {
            return Err(bad(".", format!("a config is a JSON object of named fields, not {}", json_kind(&patch))));
        }
        merge(&mut base, patch, "")?;
        let de = base;
        let config: SearchConfig = serde_path_to_error::deserialize(de).map_err(|e| {
            let path = e.path().to_string();
            bad(if path.is_empty() || path == "?" { "." } else { &path }, e.into_inner().to_string())
        })?;
        Ok(config)
    }

    /// Checks every value's range, the library's tokens, and that no seed range wraps
    /// around or overlaps another.
    pub fn validate(&self) -> Result<(), ConfigError> {
        // Counts come from files and flags; beyond these limits a search would not end in any
        // reasonable time, and its buffers would exhaust memory before it started.
        let limits: [(&str, usize, usize, usize); 10] = [
            ("restarts", self.restarts, 1, LIMITS.restarts),
            ("batch_size", self.batch_size, 2, LIMITS.batch_size),
            ("budget", self.budget, 1, LIMITS.budget),
            ("train_episodes", self.train_episodes, 1, LIMITS.episodes),
            ("evaluation.episodes", self.evaluation.episodes, 1, LIMITS.episodes),
            ("constant_optimization.episodes", self.constant_optimization.episodes, 0, LIMITS.episodes),
            ("constant_optimization.evaluations", self.constant_optimization.evaluations, 0, LIMITS.evaluations),
            (
                "constant_optimization.validation_episodes",
                self.constant_optimization.validation_episodes,
                0,
                LIMITS.episodes,
            ),
            ("hall_of_fame", self.hall_of_fame, 1, LIMITS.hall_of_fame),
            ("checkpoint_every", self.checkpoint_every, 1, usize::MAX),
        ];
        for (path, value, min, max) in limits {
            if value < min || value > max {
                return Err(bad(path, format!("{value}: must be {min} to {max}")));
            }
        }
        if self.library.constants.len() > LIMITS.constants {
            return Err(bad("library.constants", format!("at most {} constants", LIMITS.constants)));
        }
        Library::new(&self.library.ops, &self.library.constants, 1).map_err(|e| bad("library", e.to_string()))?;
        if self.seed.checked_add(self.restarts as u64 - 1).is_none() {
            return Err(bad("seed", format!("{}: restart k uses seed + k, which passes 2^64 - 1", self.seed)));
        }
        if self.budget < self.batch_size {
            return Err(bad("budget", format!("{} is less than one batch ({})", self.budget, self.batch_size)));
        }
        if !(self.epsilon > 0.0 && self.epsilon <= 1.0) {
            return Err(bad("epsilon", format!("{}: must be in (0, 1]", self.epsilon)));
        }
        if !(self.entropy_weight >= 0.0 && self.entropy_weight.is_finite()) {
            return Err(bad("entropy_weight", "must be a finite number >= 0"));
        }
        if !(self.entropy_gamma > 0.0 && self.entropy_gamma <= 1.0) {
            return Err(bad("entropy_gamma", "must be in (0, 1]"));
        }
        if !(self.learning_rate > 0.0 && self.learning_rate.is_finite()) {
            return Err(bad("learning_rate", "must be a finite number > 0"));
        }
        if self.hidden == 0 || self.hidden > 1024 {
            return Err(bad("hidden", "must be 1 to 1024"));
        }
        let train =
            seed_range("train_seed", self.train_seed, self.train_episodes.max(self.constant_optimization.episodes))?;
        let eval = seed_range("evaluation.first_seed", self.evaluation.first_seed, self.evaluation.episodes)?;
        if train.start < eval.end && eval.start < train.end {
            return Err(bad("train_seed", format!("training seeds {train:?} overlap the evaluation seeds {eval:?}")));
        }
        let co = &self.constant_optimization;
        if co.enabled {
            let validation =
                seed_range("constant_optimization.validation_seed", co.validation_seed, co.validation_episodes)?;
            if validation.start < eval.end && eval.start < validation.end
                || validation.start < train.end && train.start < validation.end
            {
                return Err(bad(
                    "constant_optimization.validation_seed",
                    format!(
                        "validation seeds {validation:?} overlap the training {train:?} or evaluation seeds {eval:?}"
                    ),
                ));
            }
            if co.validation_episodes == 0 {
                return Err(bad("constant_optimization.validation_episodes", "must be at least 1"));
            }
        }
        let p = &self.prior;
        if p.min_length == 0 || p.min_length > p.max_length {
            return Err(bad(
                "prior.min_length",
                format!("{} must be between 1 and max_length ({})", p.min_length, p.max_length),
            ));
        }
        if p.max_length > 256 {
            return Err(bad("prior.max_length", "must be at most 256"));
        }
        if let Some(s) = &p.soft_length {
            if !(s.variance > 0.0 && s.variance.is_finite() && s.loc.is_finite()) {
                return Err(bad("prior.soft_length", "loc must be finite and variance > 0"));
            }
        }
        if self.constant_optimization.enabled
            && (self.constant_optimization.episodes == 0 || self.constant_optimization.evaluations == 0)
        {
            return Err(bad("constant_optimization", "episodes and evaluations must be at least 1"));
        }
        Ok(())
    }

    /// [`SearchConfig::validate`], and the library with the environment's inputs.
    pub fn validate_for(&self, spec: &EnvSpec) -> Result<(), ConfigError> {
        self.validate()?;
        Library::new(&self.library.ops, &self.library.constants, spec.observation_size)
            .map_err(|e| bad("library", e.to_string()))?;
        Ok(())
    }

    /// The seeds of the training episodes.
    pub fn train_seeds(&self) -> Vec<u64> {
        (0..self.train_episodes as u64).map(|i| self.train_seed + i).collect()
    }

    /// Iterations per run.
    pub fn iterations(&self) -> usize {
        self.budget / self.batch_size
    }
}

/// The largest counts a configuration may give.
pub struct Limits {
    pub restarts: usize,
    pub batch_size: usize,
    pub budget: usize,
    /// Episodes of any kind: training, evaluation, validation.
    pub episodes: usize,
    pub evaluations: usize,
    pub hall_of_fame: usize,
    pub constants: usize,
}

/// The limits [`SearchConfig::validate`] enforces.
pub const LIMITS: Limits = Limits {
    restarts: 1024,
    batch_size: 1_000_000,
    budget: 1_000_000_000_000,
    episodes: 10_000_000,
    evaluations: 100_000_000,
    hall_of_fame: 100_000,
    constants: 64,
};

/// The seeds `first..first + count`, or an error at `path` if they pass 2^64 - 1.
pub fn seed_range(path: &str, first: u64, count: usize) -> Result<std::ops::Range<u64>, ConfigError> {
    match first.checked_add(count as u64) {
        Some(end) => Ok(first..end),
        None => Err(bad(path, format!("{first}: {count} seeds from here pass 2^64 - 1"))),
    }
}

fn json_kind(value: &serde_json::Value) -> &'static str {
    match value {
        serde_json::Value::Null => "null",
        serde_json::Value::Bool(_) => "a boolean",
        serde_json::Value::Number(_) => "a number",
        serde_json::Value::String(_) => "a string",
        serde_json::Value::Array(_) => "an array",
        serde_json::Value::Object(_) => "an object",
    }
}

/// Recursively replaces fields of `base` with those of `patch`, rejecting keys `base` lacks.
fn merge(base: &mut serde_json::Value, patch: serde_json::Value, path: &str) -> Result<(), ConfigError> {
    use serde_json::Value;
    match (base, patch) {
        (Value::Object(b), Value::Object(p)) => {
            for (key, value) in p {
                let here = if path.is_empty() { key.clone() } else { format!("{path}.{key}") };
                match b.get_mut(&key) {
                    Some(slot) if slot.is_object() && value.is_object() => merge(slot, value, &here)?,
                    Some(slot) => *slot = value,
                    // An optional block that is off by default (null) accepts a whole object.
                    None => {
                        let known: Vec<&String> = b.keys().collect();
                        return Err(bad(
                            &here,
                            format!(
                                "unknown key; known keys here: {}",
                                known.iter().map(|k| k.as_str()).collect::<Vec<_>>().join(", ")
                            ),
                        ));
                    }
                }
            }
            Ok(())
        }
        (slot, value) => {
            *slot = value;
            Ok(())
        }
    }
}
