//! The search configuration: every default in one place, the paper's values unless a
//! measurement recorded in docs/training.md says otherwise.
//!
//! A config file (JSON) holds any subset of these fields; unknown keys are errors, named by
//! their JSON path.
//!
//! A leaf of the crate: it imports none of the crate's modules, and the search, the anchoring
//! rounds and the binary all read their settings from here.

use std::collections::BTreeMap;

use dsp_codegen::infix::{EXCERPT_CHARS, excerpt};
use dsp_codegen::{Expr, Term};
use dsp_envs::EnvSpec;
use dsp_runtime::Op;
use serde::{Deserialize, Serialize};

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
    /// Adam's step size for the generator's parameters.
    pub learning_rate: f64,
    /// LSTM units.
    pub hidden: usize,
    /// Priority queue training (the reference code's `pqt`): also train on the best samples
    /// seen so far; `None` (the default) trains on the batch alone.
    pub pqt: Option<PriorityQueueTraining>,
    /// The ops and constants the generator samples from.
    pub library: LibraryConfig,
    /// The priors and constraints on sampled expressions.
    pub prior: PriorConfig,
    /// Episodes per reward while training, on seeds `train_seed + i`, disjoint from the
    /// evaluation seeds.
    pub train_episodes: usize,
    /// The first training seed (see `train_episodes`); constant optimization also uses seeds
    /// from here.
    pub train_seed: u64,
    /// The samples each gradient step trains on scored again on more training episodes;
    /// `None` (the default) trains on the `train_episodes` rewards alone, as the reference
    /// does. Not written when absent, so that the fingerprints of searches started without it
    /// stay as they were.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub rescore: Option<Rescore>,
    /// Training episodes that stop making progress end early; `None` (the default) runs every
    /// training episode to its end, as the reference does.
    pub stall: Option<Stall>,
    /// Scale rewards to `(R - r_min)/(r_max - r_min)` with the environment's reference scale
    /// before the policy gradient, as the reference trainer does.
    pub scale_rewards: bool,
    /// DSP^o, fitting the best expression's constants after the search.
    pub constant_optimization: ConstantOptimization,
    /// The held-out evaluation of the final policy.
    pub evaluation: EvaluationConfig,
    /// The finalists re-scored on validation episodes, and the rule that picks among them.
    pub validation: ValidationConfig,
    /// A restart that cannot improve stops before its budget is spent.
    pub early_stop: EarlyStop,
    /// Expressions kept in the hall of fame.
    pub hall_of_fame: usize,
    /// Iterations between checkpoints.
    pub checkpoint_every: usize,
    /// Multi-action policies: the anchor, the order of the rounds, fixed dimensions.
    pub anchoring: AnchoringConfig,
    /// Each round's generator first trained to imitate the anchor (symbolic regression on the
    /// anchor's own trajectories), before the closed-loop search.
    pub warm_start: WarmStart,
}

/// A warm start from the anchor (docs/anchoring.md, "Warm start"): before a round's first
/// iteration, the round's frame (the anchor acting in the searched dimension) runs `episodes`
/// episodes on seeds `first_seed + i`; every step's observation and the anchor's action in that
/// dimension (clipped to its bounds) is a sample. Each restart's generator then runs `budget`
/// expressions of the same search on the reward `1 / (1 + NRMSE)` of a candidate's actions
/// against those samples: no environment steps. The closed-loop search continues from that
/// generator (a fresh optimizer, an empty hall of fame), and the regression's `seeded` best fits
/// are scored in closed loop first, entering the hall of fame and the front.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct WarmStart {
    /// Whether rounds start warm; needs an anchor.
    pub enabled: bool,
    /// Episodes of the anchor recorded.
    pub episodes: usize,
    /// Their first seed, disjoint from the training, validation and evaluation seeds.
    pub first_seed: u64,
    /// Expressions the regression samples per restart, a multiple of the batch size (rounded
    /// down, as the budget is).
    pub budget: usize,
    /// The regression's best fits (its hall of fame's first) scored in closed loop, at most
    /// `hall_of_fame`.
    pub seeded: usize,
}

impl Default for WarmStart {
    fn default() -> Self {
        WarmStart { enabled: false, episodes: 10, first_seed: 3_000_000, budget: 20_000, seeded: 20 }
    }
}

/// Ending a training episode that has stopped making progress (docs/training.md, "Stalled
/// episodes"), a departure from the reference: from its `window + 1`-th step on, once the
/// return of an episode's last `window` steps is at most `min_return`, the episode ends there
/// and its return so far counts. A walker that stands still would otherwise run its full 1600
/// steps for a reward near zero. Only the
/// search's training episodes end early: validation, constant optimization and the held-out
/// evaluation run every episode to its end, so the finalists are compared on whole episodes.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Stall {
    /// Steps the return is summed over, at least 1 and less than the environment's episode length.
    pub window: usize,
    /// The most that return may be for the episode to end; finite.
    pub min_return: f64,
    /// Multi-action: the dimensions (from 1) whose rounds end stalled episodes; absent, every
    /// round's. Where most candidates stand still, a cut return near 0 beats a fall and
    /// misleads the search (docs/training.md, "Stalled episodes"); where progress is the
    /// rare case, the first round's, it pays. Not written when absent, so that the
    /// fingerprints of searches started without it stay as they were.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub dims: Option<Vec<usize>>,
}

impl Stall {
    /// Whether the round that searches dimension `dim` (from 1) ends stalled episodes.
    pub fn applies_to(&self, dim: usize) -> bool {
        self.dims.as_ref().is_none_or(|dims| dims.contains(&dim))
    }
}

/// Rescoring the kept samples (docs/training.md, "Rescoring the kept samples"), a departure
/// from the reference: each iteration, the distinct samples at or above the batch's quantile
/// (those the gradient step trains on) are scored on `episodes` more training episodes, seeds
/// `train_seed + train_episodes + i`, and their reward becomes the mean over all
/// `train_episodes + episodes` episodes. The step then weights each by its rescored reward less
/// the lowest among them; whatever may enter the hall of fame or the front is rescored too, so
/// that they and the priority queue hold rescored rewards only. The kept samples are the
/// batch's best on few episodes, so their rewards are the ones most inflated by lucky starts;
/// more episodes correct that, and only for the few samples that matter. Off by default: on
/// Pendulum-v0 it lost (docs/training.md).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Rescore {
    /// Further training episodes per kept sample, at least 1.
    pub episodes: usize,
}

/// Priority queue training, as the reference code's `PQTPolicyOptimizer` and `train.py` do it:
/// each iteration the batch's best sample enters a queue of the `k` best distinct samples seen,
/// `batch_size` samples are drawn from the queue (uniformly, with replacement), and the loss is
/// `weight * mean(-log p(queue samples))` minus the entropy bonus on the batch's kept samples,
/// plus the risk-seeking policy gradient only if `use_pg`.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct PriorityQueueTraining {
    /// Capacity of the queue (`pqt_k`, 10).
    pub k: usize,
    /// Queue samples per iteration (`pqt_batch_size`, 1).
    pub batch_size: usize,
    /// Weight of their negative log-likelihood (`pqt_weight`, 200).
    pub weight: f64,
    /// Keep the policy gradient too (`pqt_use_pg`, false).
    pub use_pg: bool,
}

impl Default for PriorityQueueTraining {
    fn default() -> Self {
        PriorityQueueTraining { k: 10, batch_size: 1, weight: 200.0, use_pg: false }
    }
}

/// The tokens the generator samples from (inputs `s1..sn` are always added).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct LibraryConfig {
    /// The runtime ops by name (`add`, `sin`, ...; dsp-runtime's op table), each at most once.
    pub ops: Vec<String>,
    /// The constant tokens, each finite and listed at most once.
    pub constants: Vec<f64>,
}

/// DSP^o: fitting the constants of the best expression to the closed-loop reward.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct ConstantOptimization {
    /// Whether constant optimization runs at all (`--no-constant-optimization` turns it off).
    pub enabled: bool,
    /// Episodes per objective evaluation, on seeds `train_seed + i`.
    pub episodes: usize,
    /// Objective evaluations CMA-ES may spend. The optimized constants are kept only if they
    /// also do better on the validation episodes ([`ValidationConfig`]).
    pub evaluations: usize,
    /// How many finalists get their constants fitted under `validation.select = best`: the
    /// chosen one and the next best on validation; the best result on validation is kept.
    pub candidates: usize,
    /// CMA-ES's initial step, relative to each constant (a constant `c` first moves by about
    /// `step * max(|c|, 0.1)`). The default is sized for constants as the generator samples
    /// them, which may be far from their best; `dsp-train refit --step` sets another. Not
    /// written when it is the default, so configurations recorded before it existed keep their
    /// fingerprints.
    #[serde(skip_serializing_if = "ConstantOptimization::is_default_step")]
    pub step: f64,
    /// In a multi-action search, whether each round fits its expression's constants within the
    /// round's frame (the other dimensions as the frame has them) before the next round starts,
    /// on these episodes and this budget, kept on the same terms as the final fit; the last
    /// round of a plan that ends fully symbolic is left to the final fit. The later rounds then
    /// search against the fitted dimensions, closer to the policy the final fit makes. Needs
    /// `enabled`. Off by default; not written when off, so that configurations recorded before
    /// it existed keep their fingerprints.
    #[serde(skip_serializing_if = "std::ops::Not::not")]
    pub each_round: bool,
}

impl ConstantOptimization {
    /// CMA-ES's initial step when none is configured.
    pub const DEFAULT_STEP: f64 = 0.3;

    fn is_default_step(step: &f64) -> bool {
        *step == Self::DEFAULT_STEP
    }
}

/// Validation: the search's finalists (every restart's hall of fame and the complexity front,
/// then the constant-optimized candidate) scored on episodes that neither training nor the
/// held-out evaluation uses, and the one kept chosen on those scores. The reference code
/// selects on the training reward instead (docs/training.md, "Selection").
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct ValidationConfig {
    /// Validation episodes per finalist, on seeds `first_seed + i`.
    pub episodes: usize,
    /// The first validation seed, disjoint from the training and evaluation seeds.
    pub first_seed: u64,
    /// The rule that picks the result among the validated finalists.
    pub select: Selection,
}

/// How a search's result is chosen among its validated finalists.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum Selection {
    /// The best validation mean (ties: the lower complexity): `best`.
    Best,
    /// The best training reward, as the reference code selects (ties: the shorter, then the
    /// earlier restart); validation only decides on the optimized constants: `train`.
    Train,
    /// The front member of the lowest complexity whose validation mean is within this many
    /// percent of the reward range (the environment's reward scale) of the best finalist's:
    /// `simplest-within=PCT`.
    SimplestWithin(f64),
}

impl std::fmt::Display for Selection {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            Selection::Best => write!(f, "best"),
            Selection::Train => write!(f, "train"),
            Selection::SimplestWithin(pct) => write!(f, "simplest-within={pct}"),
        }
    }
}

impl std::str::FromStr for Selection {
    type Err = String;

    fn from_str(text: &str) -> Result<Selection, String> {
        let text = text.trim();
        match text {
            "best" => return Ok(Selection::Best),
            "train" => return Ok(Selection::Train),
            _ => {}
        }
        let expected = || {
            format!(
                "{}: expected `best`, `train` or `simplest-within=PCT` (PCT a percentage from 0 to 100)",
                excerpt(text, EXCERPT_CHARS)
            )
        };
        let pct = text.strip_prefix("simplest-within=").ok_or_else(expected)?;
        let pct: f64 = pct.trim().trim_end_matches('%').parse().map_err(|_| expected())?;
        if !(0.0..=100.0).contains(&pct) {
            return Err(expected());
        }
        Ok(Selection::SimplestWithin(pct))
    }
}

impl Serialize for Selection {
    fn serialize<S: serde::Serializer>(&self, serializer: S) -> Result<S::Ok, S::Error> {
        serializer.collect_str(self)
    }
}

impl<'de> Deserialize<'de> for Selection {
    fn deserialize<D: serde::Deserializer<'de>>(deserializer: D) -> Result<Selection, D::Error> {
        let text = String::deserialize(deserializer)?;
        text.parse().map_err(serde::de::Error::custom)
    }
}

/// Stopping a restart that cannot improve: once its best training reward equals the most any
/// expression can score on the training episodes (the environment's bound on the return, such
/// as CartPole's 1000), it goes on only until its front has not changed for `patience`
/// iterations, so that shorter expressions reaching the bound, and the front's simpler
/// members, still have a chance.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct EarlyStop {
    /// Whether a restart may stop early at all.
    pub enabled: bool,
    /// Iterations without a change to the restart's front after which a solved restart stops.
    pub patience: usize,
}

impl Default for EarlyStop {
    fn default() -> Self {
        EarlyStop { enabled: true, patience: 20 }
    }
}

/// The held-out evaluation of the final policy.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct EvaluationConfig {
    /// How many held-out episodes the final policy is scored on.
    pub episodes: usize,
    /// The first evaluation seed: episodes run on `first_seed + i`, disjoint from the training
    /// and validation seeds.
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
            pqt: None,
            library: LibraryConfig::default(),
            prior: PriorConfig {
                uniform_arity: true,
                // dsp's form with the reference code's sigma^2 and terminal rule, chosen by
                // measurement against the paper's and the reference code's forms
                // (docs/training.md).
                soft_length: Some(SoftLength {
                    loc: 10.0,
                    variance: 5.0,
                    terminal_only_when_completing: true,
                    form: SoftLengthForm::Dsp,
                }),
                min_length: 4,
                max_length: 30,
                no_inverse_child: true,
                no_nested_trig: true,
                require_input: true,
            },
            train_episodes: 10,
            train_seed: 1_000_000,
            rescore: None,
            stall: None,
            scale_rewards: true,
            constant_optimization: ConstantOptimization::default(),
            evaluation: EvaluationConfig::default(),
            validation: ValidationConfig::default(),
            early_stop: EarlyStop::default(),
            hall_of_fame: 20,
            checkpoint_every: 25,
            anchoring: AnchoringConfig::default(),
            warm_start: WarmStart::default(),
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
            candidates: 1,
            step: Self::DEFAULT_STEP,
            each_round: false,
        }
    }
}

impl Default for ValidationConfig {
    fn default() -> Self {
        ValidationConfig { episodes: 1000, first_seed: 2_000_000, select: Selection::Best }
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
    /// Where the problem is: a JSON path (`prior.min_length`, prefixed by the file's name when
    /// it came from a file) or a flag (`--fix`).
    pub path: String,
    /// What is wrong there.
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
        // A qualified id (`gym-0.15.4:Pendulum-v0`) gets its environment's defaults too.
        let (_, env_id) = crate::env::split_id(env_id);
        let mut c = SearchConfig::default();
        if env_id.contains("LunarLander") {
            c.entropy_weight = 0.02;
        }
        // Constants fitted on 50 episodes overfit them on Pendulum. At the same episode steps,
        // 200 episodes did better than 50 on every seed of 3, and 400 episodes x 750
        // evaluations better than 200 x 1500 on the mean, held-out and on validation
        // (docs/training.md, "Constant optimization").
        if env_id.starts_with("Pendulum-") {
            c.constant_optimization.episodes = 400;
            c.constant_optimization.evaluations = 750;
        }
        // MountainCar's policies can fail on one or two starts in a thousand (the car never
        // climbs out before the 999 steps end): 1000 validation episodes often show no
        // failure at all, 5000 rank such policies below those that never fail. Half the
        // budget pays for them and lost nothing measured: 99.14 held-out on seeds 0, 1 and 2
        // in 121-138 s, against 99.14, 99.15, 98.96 in 229-253 s (docs/training.md,
        // "Selection").
        if env_id.starts_with("MountainCarContinuous-") {
            c.budget = 100_000;
            c.validation.episodes = 5000;
        }
        // Box2D steps cost 100-1000 times a classic-control step, and a multi-action policy
        // takes a round per dimension: budgets measured to fit this 2-core machine in the
        // wall time docs/anchoring.md records (LunarLander 2 hours, BipedalWalker 4).
        if env_id.contains("LunarLander") {
            c.restarts = 2;
            c.budget = 60_000;
        }
        // The Bullet pendulums' episodes run 1000 steps: 27 expressions per second on 2 threads
        // for the swing-up, so 2 x 50,000 expressions take about an hour.
        if env_id.contains("Swingup") || env_id.contains("DoublePendulum") {
            c.restarts = 2;
            c.budget = 50_000;
        }
        // Hopper's episodes run up to 1000 Bullet steps (12,000 steps/s alone, 19 expressions
        // per second in the bench, close to the walker's rates): the walker's budget.
        if env_id.contains("BipedalWalker") || env_id.contains("Hopper") {
            c.restarts = 2;
            c.budget = 10_000;
            c.constant_optimization.episodes = 20;
            c.constant_optimization.evaluations = 400;
            // 50 gradient steps per restart at this budget: at four times the reference's
            // learning rate the generator leaves its prior, and the first rounds of both
            // environments did better on every seed of 3, held-out and at equal search time
            // (docs/training.md, "Batch size and learning rate for a short budget").
            c.learning_rate = 0.004;
        }
        // Validation episodes per finalist, chosen so that validating a round's finalists
        // (up to 20 per restart and the front) takes a few percent of the round's time at
        // these budgets (docs/training.md, "Selection").
        if env_id.contains("LunarLander") {
            c.validation.episodes = 300;
        }
        if env_id.contains("BipedalWalker") || env_id.contains("Hopper") {
            c.validation.episodes = 100;
        }
        if env_id.contains("Swingup") || env_id.contains("DoublePendulum") {
            c.validation.episodes = 200;
        }
        c
    }

    /// A new search's configuration, resolved in one place: the defaults for `env_id`, then the
    /// config file's fields (`file`: its name, for messages, and its text), then the flags.
    /// Check the result with [`SearchConfig::validate_for`] before using it.
    pub fn resolve(env_id: &str, file: Option<(&str, &str)>, flags: &Overrides) -> Result<SearchConfig, ConfigError> {
        let mut config = SearchConfig::for_env(env_id);
        if let Some((name, text)) = file {
            config = config.merge_json(text).map_err(|e| bad(&format!("{name}: {}", e.path), e.message))?;
        }
        if let Some(seed) = flags.seed {
            config.seed = seed;
        }
        if let Some(budget) = flags.budget {
            config.budget = budget;
        }
        if let Some(restarts) = flags.restarts {
            config.restarts = restarts;
        }
        config.anchoring.budgets.extend(&flags.budgets);
        if flags.no_constant_optimization {
            config.constant_optimization.enabled = false;
        }
        if let Some(select) = flags.select {
            config.validation.select = select;
        }
        if let Some(anchor) = &flags.anchor {
            config.anchoring.anchor = anchor.clone();
        }
        if let Some(order) = &flags.order {
            config.anchoring.order = order
                .split(',')
                .map(|d| {
                    d.trim().parse::<usize>().map_err(|_| bad("--order", format!("{d:?} is not a dimension number")))
                })
                .collect::<Result<_, _>>()?;
        }
        for fix in &flags.fix {
            let (dim, value) = fix.split_once('=').ok_or_else(|| {
                bad("--fix", format!("{}: expected DIM=EXPR|anchor|zero", excerpt(fix, EXCERPT_CHARS)))
            })?;
            let dim: usize =
                dim.trim().parse().map_err(|_| bad("--fix", format!("{dim:?} is not a dimension number")))?;
            config.anchoring.fixed.insert(dim, value.trim().to_string());
        }
        Ok(config)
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
        let limits: [(&str, usize, usize, usize); 15] = [
            ("restarts", self.restarts, 1, LIMITS.restarts),
            ("batch_size", self.batch_size, 2, LIMITS.batch_size),
            ("budget", self.budget, 1, LIMITS.budget),
            ("train_episodes", self.train_episodes, 1, LIMITS.episodes),
            ("evaluation.episodes", self.evaluation.episodes, 1, LIMITS.episodes),
            ("constant_optimization.episodes", self.constant_optimization.episodes, 0, LIMITS.episodes),
            ("constant_optimization.evaluations", self.constant_optimization.evaluations, 0, LIMITS.evaluations),
            ("constant_optimization.candidates", self.constant_optimization.candidates, 1, LIMITS.hall_of_fame),
            ("validation.episodes", self.validation.episodes, 1, LIMITS.episodes),
            ("early_stop.patience", self.early_stop.patience, 0, LIMITS.budget),
            ("hall_of_fame", self.hall_of_fame, 1, LIMITS.hall_of_fame),
            ("checkpoint_every", self.checkpoint_every, 1, usize::MAX),
            // Every step of every recorded episode is kept in memory.
            ("warm_start.episodes", self.warm_start.episodes, 1, LIMITS.warm_start_episodes),
            ("warm_start.budget", self.warm_start.budget, 1, LIMITS.budget),
            ("warm_start.seeded", self.warm_start.seeded, 0, self.hall_of_fame),
        ];
        for (path, value, min, max) in limits {
            if value < min || value > max {
                return Err(bad(path, format!("{value}: must be {min} to {max}")));
            }
        }
        let step = self.constant_optimization.step;
        if !(step > 0.0 && step <= 10.0) {
            return Err(bad("constant_optimization.step", format!("{step}: must be above 0 and at most 10")));
        }
        if self.library.constants.len() > LIMITS.constants {
            return Err(bad("library.constants", format!("at most {} constants", LIMITS.constants)));
        }
        check_library(&self.library.ops, &self.library.constants, 1).map_err(|e| bad("library", e.to_string()))?;
        if self.seed.checked_add(self.restarts as u64 - 1).is_none() {
            return Err(bad("seed", format!("{}: restart k uses seed + k, which passes 2^64 - 1", self.seed)));
        }
        if self.budget < self.batch_size {
            return Err(bad("budget", format!("{} is less than one batch ({})", self.budget, self.batch_size)));
        }
        for (dim, &budget) in &self.anchoring.budgets {
            if budget == 0 || budget > LIMITS.budget || budget % self.batch_size != 0 {
                return Err(bad(
                    &format!("anchoring.budgets.{dim}"),
                    format!(
                        "{budget}: must be a multiple of the batch size ({}) up to {}",
                        self.batch_size, LIMITS.budget
                    ),
                ));
            }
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
        if let Some(stall) = &self.stall {
            if stall.window == 0 || stall.window > LIMITS.episode_steps {
                return Err(bad("stall.window", format!("{}: must be 1 to {}", stall.window, LIMITS.episode_steps)));
            }
            if !stall.min_return.is_finite() {
                return Err(bad("stall.min_return", "must be a finite number"));
            }
            if stall.dims.as_ref().is_some_and(Vec::is_empty) {
                return Err(bad("stall.dims", "names no dimension: leave stall out to end no episode early"));
            }
        }
        if let Some(r) = &self.rescore {
            if r.episodes == 0 || r.episodes > LIMITS.episodes {
                return Err(bad("rescore.episodes", format!("{}: must be 1 to {}", r.episodes, LIMITS.episodes)));
            }
        }
        if let Some(q) = &self.pqt {
            if q.k == 0 || q.k > LIMITS.hall_of_fame {
                return Err(bad("pqt.k", format!("{}: must be 1 to {}", q.k, LIMITS.hall_of_fame)));
            }
            if q.batch_size == 0 || q.batch_size > LIMITS.batch_size {
                return Err(bad("pqt.batch_size", format!("{}: must be 1 to {}", q.batch_size, LIMITS.batch_size)));
            }
            if !(q.weight >= 0.0 && q.weight.is_finite()) {
                return Err(bad("pqt.weight", "must be a finite number >= 0"));
            }
        }
        // Constant optimization fits on training seeds too, as many as it has episodes.
        let fit_episodes = if self.constant_optimization.enabled { self.constant_optimization.episodes } else { 0 };
        let rescored = self.train_episodes + self.rescore.as_ref().map_or(0, |r| r.episodes);
        let train = seed_range("train_seed", self.train_seed, rescored.max(fit_episodes))?;
        let eval = seed_range("evaluation.first_seed", self.evaluation.first_seed, self.evaluation.episodes)?;
        if train.start < eval.end && eval.start < train.end {
            return Err(bad("train_seed", format!("training seeds {train:?} overlap the evaluation seeds {eval:?}")));
        }
        let validation = seed_range("validation.first_seed", self.validation.first_seed, self.validation.episodes)?;
        if validation.start < eval.end && eval.start < validation.end
            || validation.start < train.end && train.start < validation.end
        {
            return Err(bad(
                "validation.first_seed",
                format!("validation seeds {validation:?} overlap the training {train:?} or evaluation seeds {eval:?}"),
            ));
        }
        if self.warm_start.enabled {
            let w = &self.warm_start;
            if w.budget < self.batch_size {
                return Err(bad(
                    "warm_start.budget",
                    format!("{} is less than one batch ({})", w.budget, self.batch_size),
                ));
            }
            let warm = seed_range("warm_start.first_seed", w.first_seed, w.episodes)?;
            if [&train, &eval, &validation].iter().any(|r| warm.start < r.end && r.start < warm.end) {
                return Err(bad(
                    "warm_start.first_seed",
                    format!(
                        "warm start seeds {warm:?} overlap the training {train:?}, validation {validation:?} or evaluation seeds {eval:?}"
                    ),
                ));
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
        if self.constant_optimization.each_round && !self.constant_optimization.enabled {
            return Err(bad(
                "constant_optimization.each_round",
                "needs constant optimization, which is off (constant_optimization.enabled)",
            ));
        }
        Ok(())
    }

    /// [`SearchConfig::validate`], and what depends on the environment: the library over its
    /// inputs, and the anchoring rounds over its action dimensions (`has_anchor`: whether the
    /// search has an anchor network).
    pub fn validate_for(&self, spec: &EnvSpec, has_anchor: bool) -> Result<(), ConfigError> {
        self.validate()?;
        check_library(&self.library.ops, &self.library.constants, spec.observation_size)
            .map_err(|e| bad("library", e.to_string()))?;
        if let Some(stall) = &self.stall {
            if stall.window >= spec.max_episode_steps {
                return Err(bad(
                    "stall.window",
                    format!(
                        "{}: an episode of {} runs at most {} steps, so a window this long never ends one",
                        stall.window,
                        spec.qualified_id(),
                        spec.max_episode_steps
                    ),
                ));
            }
        }
        let order = self.anchoring.resolve(spec, has_anchor)?;
        if let Some(dims) = self.stall.as_ref().and_then(|s| s.dims.as_ref()) {
            let n = spec.action_size();
            if let Some(dim) = unsearched(dims.iter().copied(), &order.rounds, n) {
                return Err(bad("stall.dims", unsearched_reason(dim, n, spec)));
            }
        }
        // A warm start imitates the anchor in the searched dimension; without one (a
        // single-action environment, `anchor: none`) there is nothing to imitate.
        if self.warm_start.enabled && (!has_anchor || order.rounds.is_empty()) {
            return Err(bad("warm_start.enabled", "a warm start imitates the anchor, but the search has none"));
        }
        Ok(())
    }

    /// The seeds of the training episodes.
    pub fn train_seeds(&self) -> Vec<u64> {
        (0..self.train_episodes as u64).map(|i| self.train_seed + i).collect()
    }

    /// The seeds of the episodes that rescore the kept samples: the `rescore.episodes` after
    /// the training ones (empty without `rescore`).
    pub fn rescore_seeds(&self) -> Vec<u64> {
        let n = self.rescore.as_ref().map_or(0, |r| r.episodes) as u64;
        let first = self.train_seed + self.train_episodes as u64;
        (0..n).map(|i| first + i).collect()
    }

    /// Iterations per run.
    pub fn iterations(&self) -> usize {
        self.budget / self.batch_size
    }
}

/// How a multi-action search is organized (the `anchoring` block of the config).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct AnchoringConfig {
    /// `builtin` (the shipped anchor for the environment), `none` (unsearched dimensions are
    /// zero), or the name of an anchor file in the search directory (the binary copies the
    /// user's file there, so a resumed search uses the same network).
    pub anchor: String,
    /// Action dimensions (from 1) in the order they are searched; empty: every dimension not
    /// fixed, in ascending order.
    pub order: Vec<usize>,
    /// Dimensions (from 1) fixed beforehand: `anchor`, `zero`, or an infix expression.
    pub fixed: BTreeMap<usize, String>,
    /// Expressions per restart in the round that searches a dimension (from 1), instead of
    /// `budget`; a multiple of the batch size. Rounds differ in cost and difficulty by orders
    /// of magnitude: a dimension whose candidates topple the agent at once scores hundreds of
    /// them a second and may need many more gradient steps than one scored at a few a second.
    /// `--budget DIM=N` sets one; a resume may raise one (docs/anchoring.md), and a raised
    /// plain `--budget` reaches only the rounds without one. Not written when empty, so that
    /// configurations without it serialize as they did before it existed.
    #[serde(skip_serializing_if = "BTreeMap::is_empty")]
    pub budgets: BTreeMap<usize, usize>,
}

impl Default for AnchoringConfig {
    fn default() -> Self {
        AnchoringConfig {
            anchor: "builtin".into(),
            order: Vec::new(),
            fixed: BTreeMap::new(),
            budgets: BTreeMap::new(),
        }
    }
}

/// The soft length prior: the logit adjustment `-(t - loc)^2 / (2 sigma^2)` at position `t`
/// for terminals before `loc` and operators after it, in one of two forms ([`SoftLengthForm`]).
#[derive(Clone, Copy, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(deny_unknown_fields)]
pub struct SoftLength {
    /// The position (1-based) where the penalty is zero: binary tokens after it and terminals
    /// before it are penalized; finite.
    pub loc: f64,
    /// sigma^2.
    pub variance: f64,
    /// [`SoftLengthForm::Dsp`] only: penalize terminals only where one would complete the
    /// expression (the reference code's rule), instead of every terminal before `loc` (the
    /// paper's text). The reference form always does the former.
    pub terminal_only_when_completing: bool,
    /// Which form; absent in a config file means [`SoftLengthForm::Dsp`].
    #[serde(default)]
    pub form: SoftLengthForm,
}

/// Where the soft length prior counts from and which tokens it penalizes after `loc`.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum SoftLengthForm {
    /// dsp's first form: `t` is the token's 1-based position (the paper's text); nothing at
    /// `t = loc`; after `loc` only binary operators are penalized.
    #[default]
    Dsp,
    /// The reference code's (DSO, `dso/prior.py`, `SoftLengthPrior`): `t` is the number of
    /// tokens sampled so far, and the first token gets no adjustment (the prior has no initial
    /// term); before `loc`, terminals that would complete the expression; from `loc` on, every
    /// operator, unary and binary.
    Reference,
}

/// Which priors and constraints apply, with their parameters.
#[derive(Clone, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(deny_unknown_fields)]
pub struct PriorConfig {
    /// Add -log(n_k) to every token of arity k (n_k tokens of that arity).
    pub uniform_arity: bool,
    /// The soft length prior; `None` applies none.
    pub soft_length: Option<SoftLength>,
    /// Expressions have `min_length..=max_length` tokens.
    pub min_length: usize,
    /// See `min_length`; at most 256.
    pub max_length: usize,
    /// The child of a unary op is not its inverse (no `log(exp(x))`).
    pub no_inverse_child: bool,
    /// No trigonometric op below another (`sin(1 + cos(x))`).
    pub no_nested_trig: bool,
    /// At least one input: no constant may complete an expression without one.
    pub require_input: bool,
}

/// A dimension fixed beforehand, as [`AnchoringConfig::fixed`] gives it.
#[derive(Clone, Debug, PartialEq)]
pub enum Fixed {
    /// The dimension is the anchor network's action.
    Anchor,
    /// An expression; `zero` is the constant 0, so that the policy stays fully symbolic.
    Expr(Expr),
}

/// The rounds an [`AnchoringConfig`] asks for in an environment.
#[derive(Clone, Debug, PartialEq)]
pub struct RoundOrder {
    /// The dimension (from 0) searched in each round.
    pub rounds: Vec<usize>,
    /// Per dimension, what it is fixed to beforehand, if anything.
    pub fixed: Vec<Option<Fixed>>,
}

fn bad_anchoring(path: &str, message: impl Into<String>) -> ConfigError {
    bad(&format!("anchoring.{path}"), message)
}

/// The first of `dims` (from 1) that no round searches (`rounds`: the searched dimensions,
/// from 0, of `n`), if any: keys of settings per round must name a round.
fn unsearched(mut dims: impl Iterator<Item = usize>, rounds: &[usize], n: usize) -> Option<usize> {
    dims.find(|&d| d == 0 || d > n || !rounds.contains(&(d - 1)))
}

/// Why [`unsearched`] refused `dim`.
fn unsearched_reason(dim: usize, n: usize, spec: &EnvSpec) -> String {
    let why = if dim == 0 || dim > n {
        format!("{} has dimensions 1 to {n}", spec.qualified_id())
    } else {
        "it is fixed, so it is not searched".to_string()
    };
    format!("dimension {dim}: {why}")
}

impl AnchoringConfig {
    /// The rounds and fixed dimensions for `spec`, checked: dimensions in range, each searched
    /// once or fixed, fixed expressions valid, `anchor` only where the search has one.
    pub fn resolve(&self, spec: &EnvSpec, has_anchor: bool) -> Result<RoundOrder, ConfigError> {
        let config = self;
        let n = spec.action_size();
        let mut sources: Vec<Option<Fixed>> = vec![None; n];
        for (&dim, text) in &config.fixed {
            if dim == 0 || dim > n {
                return Err(bad_anchoring(
                    "fixed",
                    format!("dimension {dim}: {} has dimensions 1 to {n}", spec.qualified_id()),
                ));
            }
            let source = match text.trim() {
                "anchor" if !has_anchor => {
                    return Err(bad_anchoring(
                        &format!("fixed.{dim}"),
                        "fixed to the anchor, but the search has no anchor",
                    ));
                }
                "anchor" => Fixed::Anchor,
                // As an expression, so that the final policy stays fully symbolic.
                "zero" => Fixed::Expr(
                    Expr::new(vec![Term::Const(0.0)], spec.observation_size)
                        .map_err(|e| bad_anchoring("fixed", e.to_string()))?,
                ),
                expr => Fixed::Expr(
                    dsp_codegen::infix::parse(expr, spec.observation_size)
                        .map_err(|e| bad_anchoring(&format!("fixed.{dim}"), format!("{expr:?}: {e}")))?,
                ),
            };
            sources[dim - 1] = Some(source);
        }
        let rounds: Vec<usize> = if config.order.is_empty() {
            (0..n).filter(|d| sources[*d].is_none()).collect()
        } else {
            let mut seen = vec![false; n];
            for &dim in &config.order {
                if dim == 0 || dim > n {
                    return Err(bad_anchoring(
                        "order",
                        format!("dimension {dim}: {} has dimensions 1 to {n}", spec.qualified_id()),
                    ));
                }
                if config.fixed.contains_key(&dim) {
                    return Err(bad_anchoring("order", format!("dimension {dim} is fixed, so it is not searched")));
                }
                if std::mem::replace(&mut seen[dim - 1], true) {
                    return Err(bad_anchoring("order", format!("dimension {dim} appears twice")));
                }
            }
            if let Some(missing) = (0..n).find(|d| !seen[*d] && sources[*d].is_none()) {
                return Err(bad_anchoring(
                    "order",
                    format!("dimension {} is neither searched nor fixed: add it to the order or fix it", missing + 1),
                ));
            }
            config.order.iter().map(|d| d - 1).collect()
        };
        if rounds.is_empty() {
            return Err(bad_anchoring("fixed", "every dimension is fixed: there is nothing to search"));
        }
        if let Some(dim) = unsearched(config.budgets.keys().copied(), &rounds, n) {
            return Err(bad_anchoring("budgets", unsearched_reason(dim, n, spec)));
        }
        Ok(RoundOrder { rounds, fixed: sources })
    }
}

/// What the command line may set over the defaults and the config file.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct Overrides {
    /// `--seed`: replaces [`SearchConfig::seed`].
    pub seed: Option<u64>,
    /// `--budget N`: replaces [`SearchConfig::budget`].
    pub budget: Option<usize>,
    /// `--budget DIM=N`: entries of [`AnchoringConfig::budgets`], over the config file's.
    pub budgets: BTreeMap<usize, usize>,
    /// `--restarts`: replaces [`SearchConfig::restarts`].
    pub restarts: Option<usize>,
    /// `--no-constant-optimization`: turns [`ConstantOptimization::enabled`] off.
    pub no_constant_optimization: bool,
    /// `builtin`, `none`, or the path of a `dsp-anchor-mlp/1` file (the command line copies it
    /// into the search directory and names the copy here).
    pub anchor: Option<String>,
    /// Dimensions in search order, `2,1,3`.
    pub order: Option<String>,
    /// Dimensions fixed beforehand, each `DIM=EXPR|anchor|zero`.
    pub fix: Vec<String>,
    /// `--select`: replaces [`ValidationConfig::select`].
    pub select: Option<Selection>,
}

/// Why ops and constants are not a library.
#[derive(Clone, Debug, PartialEq, thiserror::Error)]
pub enum LibraryError {
    /// An op name the runtime's op table does not have.
    #[error("unknown op {name:?}; known: {known}")]
    UnknownOp {
        /// The name as given.
        name: String,
        /// Every op name of the table, comma-separated.
        known: String,
    },
    /// An op appears twice in `ops`; it holds the name.
    #[error("op {0:?} is listed twice")]
    DuplicateOp(String),
    /// A constant is NaN or infinite.
    #[error("constant {0} is not finite")]
    NonFiniteConstant(f64),
    /// A constant appears twice (the same bits) in `constants`.
    #[error("constant {0} is listed twice")]
    DuplicateConstant(f64),
    /// The environment's observation size, as the number of inputs, is 0 or more than 255.
    #[error("{0} inputs: a library has 1 to 255")]
    Inputs(usize),
    /// No op of arity 1 or more: no expression could combine anything.
    #[error("the library has no operator")]
    NoOperator,
    /// Ops, constants and inputs together are more than 250 tokens; it holds their number.
    #[error("{0} tokens: a library has at most 250")]
    TooManyTokens(usize),
}

/// Checks the library `ops` and `consts` over `n_inputs` inputs: the one check, which
/// `Library::new` (`search/library.rs`) relies on too.
pub fn check_library(ops: &[String], consts: &[f64], n_inputs: usize) -> Result<(), LibraryError> {
    let mut seen = Vec::new();
    for name in ops {
        let Some(op) = Op::from_name(name) else {
            let known: Vec<&str> = Op::ALL.iter().map(|o| o.name()).collect();
            return Err(LibraryError::UnknownOp { name: name.clone(), known: known.join(", ") });
        };
        if seen.contains(&op) {
            return Err(LibraryError::DuplicateOp(name.clone()));
        }
        seen.push(op);
    }
    for &c in consts {
        if !c.is_finite() {
            return Err(LibraryError::NonFiniteConstant(c));
        }
        if consts.iter().filter(|&&d| d.to_bits() == c.to_bits()).count() > 1 {
            return Err(LibraryError::DuplicateConstant(c));
        }
    }
    if n_inputs == 0 || n_inputs > 255 {
        return Err(LibraryError::Inputs(n_inputs));
    }
    if seen.iter().all(|op| op.arity() == 0) {
        return Err(LibraryError::NoOperator);
    }
    let tokens = ops.len() + consts.len() + n_inputs;
    if tokens > 250 {
        return Err(LibraryError::TooManyTokens(tokens));
    }
    Ok(())
}

/// The largest counts a configuration may give.
pub struct Limits {
    /// The most [`SearchConfig::restarts`].
    pub restarts: usize,
    /// The most [`SearchConfig::batch_size`].
    pub batch_size: usize,
    /// The most [`SearchConfig::budget`].
    pub budget: usize,
    /// Episodes of any kind: training, evaluation, validation.
    pub episodes: usize,
    /// The most [`ConstantOptimization::evaluations`].
    pub evaluations: usize,
    /// The most [`SearchConfig::hall_of_fame`].
    pub hall_of_fame: usize,
    /// The most [`LibraryConfig::constants`].
    pub constants: usize,
    /// The longest [`Stall::window`], in steps.
    pub episode_steps: usize,
    /// The most [`WarmStart::episodes`].
    pub warm_start_episodes: usize,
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
    episode_steps: 1_000_000,
    warm_start_episodes: 10_000,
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

/// Objects of the config keyed by dimension number, not by field name: a file's object
/// replaces the current one whole (serde then checks its values), its keys checked here so that
/// a bad one is named.
const KEYED_BY_DIMENSION: &[&str] = &["anchoring.fixed", "anchoring.budgets"];

/// Fields not serialized at their default, so that configurations recorded before they existed
/// keep their fingerprints: `base` lacks them then, and a file may still set them.
const UNSERIALIZED_AT_DEFAULT: &[&str] =
    &["rescore", "constant_optimization.step", "constant_optimization.each_round", "stall.dims"];

/// Recursively replaces fields of `base` with those of `patch`, rejecting keys `base` lacks
/// (but for [`UNSERIALIZED_AT_DEFAULT`]).
fn merge(base: &mut serde_json::Value, patch: serde_json::Value, path: &str) -> Result<(), ConfigError> {
    use serde_json::Value;
    match (base, patch) {
        (Value::Object(b), Value::Object(p)) => {
            for (key, value) in p {
                let here = if path.is_empty() { key.clone() } else { format!("{path}.{key}") };
                // Inserted even where `base` lacks it: an empty map may be left unserialized.
                if KEYED_BY_DIMENSION.contains(&here.as_str()) {
                    if let Some(k) = value.as_object().and_then(|m| m.keys().find(|k| k.parse::<usize>().is_err())) {
                        return Err(bad(&here, format!("{} is not a dimension number", excerpt(k, EXCERPT_CHARS))));
                    }
                    b.insert(key, value);
                    continue;
                }
                match b.get_mut(&key) {
                    Some(slot) if slot.is_object() && value.is_object() => merge(slot, value, &here)?,
                    // An optional block that is off by default (null) accepts a whole object.
                    Some(slot) => *slot = value,
                    None if UNSERIALIZED_AT_DEFAULT.contains(&here.as_str()) => {
                        b.insert(key, value);
                    }
                    None => {
                        let unserialized = UNSERIALIZED_AT_DEFAULT
                            .iter()
                            .map(|full| full.rsplit_once('.').unwrap_or(("", full)))
                            .filter(|(parent, name)| *parent == path && !b.contains_key(*name))
                            .map(|(_, name)| name);
                        let known: Vec<&str> = b.keys().map(String::as_str).chain(unserialized).collect();
                        return Err(bad(&here, format!("unknown key; known keys here: {}", known.join(", "))));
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

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_qualified_id_gets_its_environments_defaults() {
        for (plain, qualified) in [
            ("Pendulum-v0", "gym-0.15.4:Pendulum-v0"),
            ("LunarLanderContinuous-v3", "gymnasium-1:LunarLanderContinuous-v3"),
        ] {
            assert_eq!(SearchConfig::for_env(qualified), SearchConfig::for_env(plain));
        }
        assert_eq!(SearchConfig::for_env("gym-0.15.4:Pendulum-v0").constant_optimization.episodes, 400);
        assert_eq!(SearchConfig::for_env("gym-0.15.4:Pendulum-v0").constant_optimization.evaluations, 750);
        assert_eq!(SearchConfig::for_env("InvertedPendulumSwingupBulletEnv-v0").constant_optimization.episodes, 50);
    }

    /// A recorded configuration is fingerprinted (a resume must match it): the step and
    /// `each_round` are written only when not at their defaults, so runs recorded before they
    /// existed still resume.
    #[test]
    fn fields_left_unserialized_at_their_default_are_still_read_from_a_file() {
        let default = serde_json::to_value(SearchConfig::default()).unwrap();
        assert!(default["constant_optimization"].get("step").is_none(), "{default}");
        let config = SearchConfig::default().merge_json(r#"{"constant_optimization": {"step": 0.05}}"#).unwrap();
        assert_eq!(config.constant_optimization.step, 0.05);
        let written = serde_json::to_value(&config).unwrap();
        assert_eq!(written["constant_optimization"]["step"], 0.05);
        assert_eq!(SearchConfig::default().merge_json(&written.to_string()).unwrap(), config);
        // So is `each_round` when off.
        assert!(default["constant_optimization"].get("each_round").is_none(), "{default}");
        let each = SearchConfig::default().merge_json(r#"{"constant_optimization": {"each_round": true}}"#).unwrap();
        assert!(each.constant_optimization.each_round);
        assert_eq!(serde_json::to_value(&each).unwrap()["constant_optimization"]["each_round"], true);
        let mut off = each.clone();
        off.constant_optimization.enabled = false;
        let e = off.validate().unwrap_err();
        assert_eq!(
            (e.path.as_str(), e.message.as_str()),
            (
                "constant_optimization.each_round",
                "needs constant optimization, which is off (constant_optimization.enabled)"
            )
        );
        // A stall rule already on, without dimensions, takes them from a file.
        let stalled = SearchConfig::default().merge_json(r#"{"stall": {"window": 100, "min_return": 1}}"#).unwrap();
        let limited = stalled.merge_json(r#"{"stall": {"dims": [1]}}"#).unwrap();
        assert_eq!(limited.stall.unwrap().dims, Some(vec![1]));
        let e = SearchConfig::default().merge_json(r#"{"constant_optimization": {"steps": 1}}"#).unwrap_err();
        assert_eq!(
            e.to_string(),
            "constant_optimization.steps: unknown key; known keys here: enabled, episodes, evaluations, candidates, step, each_round"
        );
    }

    #[test]
    fn rescoring_needs_episodes_on_seeds_of_its_own() {
        let rescored = |text: &str| SearchConfig::default().merge_json(text).unwrap().validate();
        let e = rescored(r#"{"rescore": {"episodes": 0}}"#).unwrap_err();
        assert_eq!(e.to_string(), "rescore.episodes: 0: must be 1 to 10000000");
        // Training seeds 1990..2009 with the rescoring's: the last ten are validation seeds.
        let e = rescored(
            r#"{"train_seed": 1990, "rescore": {"episodes": 10}, "constant_optimization": {"episodes": 1},
            "evaluation": {"first_seed": 0, "episodes": 1000}, "validation": {"first_seed": 2000}}"#,
        )
        .unwrap_err();
        assert!(e.to_string().contains("1990..2010"), "{e}");
        let config = SearchConfig::default().merge_json(r#"{"rescore": {"episodes": 3}}"#).unwrap();
        assert_eq!(config.rescore_seeds(), [1_000_010, 1_000_011, 1_000_012]);
        assert_eq!(SearchConfig::default().rescore_seeds(), Vec::<u64>::new());
    }

    #[test]
    fn a_config_file_fixes_dimensions_by_number() {
        // The form docs/anchoring.md gives.
        let text = r#"{"anchoring": {"anchor": "none", "order": [2, 1], "fixed": {"3": "s1"}}}"#;
        let config = SearchConfig::default().merge_json(text).unwrap();
        assert_eq!(config.anchoring.anchor, "none");
        assert_eq!(config.anchoring.order, vec![2, 1]);
        assert_eq!(config.anchoring.fixed, BTreeMap::from([(3, "s1".to_string())]));
    }

    #[test]
    fn a_files_fixed_dimensions_replace_the_current_ones() {
        let mut base = SearchConfig::default();
        base.anchoring.fixed.insert(2, "zero".into());
        let config = base.merge_json(r#"{"anchoring": {"fixed": {"1": "anchor"}}}"#).unwrap();
        assert_eq!(config.anchoring.fixed, BTreeMap::from([(1, "anchor".to_string())]));
    }

    #[test]
    fn a_fixed_dimension_that_is_not_a_number_is_named() {
        let e = SearchConfig::default().merge_json(r#"{"anchoring": {"fixed": {"first": "s1"}}}"#).unwrap_err();
        assert_eq!(e.path, "anchoring.fixed");
        assert_eq!(e.message, "\"first\" is not a dimension number");
    }

    #[test]
    fn a_misspelt_field_is_still_refused() {
        let e = SearchConfig::default().merge_json(r#"{"anchoring": {"fixd": {"1": "s1"}}}"#).unwrap_err();
        assert_eq!(e.path, "anchoring.fixd");
        assert!(e.message.starts_with("unknown key"), "{}", e.message);
    }

    #[test]
    fn a_config_file_gives_dimensions_budgets_of_their_own() {
        let config = SearchConfig::default().merge_json(r#"{"anchoring": {"budgets": {"2": 40000}}}"#).unwrap();
        assert_eq!(config.anchoring.budgets, BTreeMap::from([(2, 40_000)]));
        config.validate().unwrap();
        let e = SearchConfig::default().merge_json(r#"{"anchoring": {"budgets": {"two": 400}}}"#).unwrap_err();
        assert_eq!((e.path.as_str(), e.message.as_str()), ("anchoring.budgets", "\"two\" is not a dimension number"));
        // Without per-dimension budgets the serialized configuration is what it was before they
        // existed, so the fingerprints of earlier searches still match.
        let text = serde_json::to_string(&SearchConfig::default()).unwrap();
        assert!(!text.contains("budgets"), "{text}");
        let back: SearchConfig = serde_json::from_str(&serde_json::to_string(&config).unwrap()).unwrap();
        assert_eq!(back, config);
    }
}
