//! `dsp-train search`: a new search into a run directory, or `--resume` of one.
//!
//! Everything the flags, the config file and the directory say is checked before the first
//! file is written (docs/training.md, "Run directories"): a new search refuses a directory that
//! holds files unless `--force`, and a resumed one keeps the configuration it started with
//! (only budgets may be raised: `--budget N`, `--budget DIM=N`).

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::sync::Arc;

use clap::Args;
use dsp_train::anchor::MlpAnchor;
use dsp_train::config::{Overrides, SearchConfig, Selection};
use dsp_train::env;
use dsp_train::search::anchoring::{self, Plan, RoundRecord};
use dsp_train::search::library::Library;
use dsp_train::search::rounds::{Host, Outcome as SearchOutcome, Rounds, Stopped};
use dsp_train::search::run::{Observer, RunState, Stage};
use dsp_train::search::validation::FrontFile;
use dsp_train::search::{RoundResult, Search, SearchError};

use super::progress::{RunProgress, StageProgress};
use super::signals::StopRequest;
use super::{CommandResult, Failure, Outcome, files};

#[derive(Args)]
pub struct SearchArgs {
    /// Environment id (see `dsp-train envs`).
    #[arg(long, required_unless_present = "resume")]
    env: Option<String>,
    /// Output directory: created if missing; one that holds files needs --force.
    #[arg(long, required_unless_present = "resume")]
    out: Option<PathBuf>,
    /// Continue the interrupted search in this directory, under its configuration.
    #[arg(long, conflicts_with_all = ["env", "out", "config", "force"])]
    resume: Option<PathBuf>,
    /// Start over in an --out directory that holds an earlier search: its files are removed
    /// first (other files stay).
    #[arg(long)]
    force: bool,
    /// Seed of the search.
    #[arg(long, allow_negative_numbers = true)]
    seed: Option<u64>,
    /// JSON file with configuration values (see docs/training.md).
    #[arg(long)]
    config: Option<PathBuf>,
    /// Expressions sampled per restart, a multiple of the batch size (rounded down to one).
    /// `DIM=N` gives the round that searches action dimension DIM a budget of its own
    /// (repeatable). With --resume either may be raised: the runs continue to the new budget.
    #[arg(long, allow_negative_numbers = true, value_parser = parse_budget)]
    budget: Vec<BudgetArg>,
    /// Independent restarts; the best is kept.
    #[arg(long, allow_negative_numbers = true)]
    restarts: Option<usize>,
    /// Worker threads, at least 1 (default: one per core). Results do not depend on it.
    #[arg(long, allow_negative_numbers = true)]
    threads: Option<usize>,
    /// Skip constant optimization of the best expression.
    #[arg(long)]
    no_constant_optimization: bool,
    /// How the result is chosen among the validated finalists: `best` (the highest validation
    /// mean), `train` (the highest training reward, the reference's rule) or
    /// `simplest-within=PCT` (the simplest front member within PCT% of the reward range of the
    /// best).
    #[arg(long, value_parser = parse_selection)]
    select: Option<Selection>,
    /// Multi-action: the anchor for the dimensions not yet symbolic: `builtin` (the shipped
    /// one for the environment), `none` (zeros), or a dsp-anchor-mlp/1 file.
    #[arg(long, conflicts_with = "resume")]
    anchor: Option<String>,
    /// Multi-action: the dimensions in the order they are searched, e.g. `2,1,3,4`.
    #[arg(long, conflicts_with = "resume")]
    order: Option<String>,
    /// Multi-action: fix a dimension beforehand, `DIM=anchor`, `DIM=zero` or `DIM=EXPR`
    /// (repeatable), e.g. `--fix "2=s1 - 0.5"`.
    #[arg(long, conflicts_with = "resume", allow_hyphen_values = true)]
    fix: Vec<String>,
}

fn parse_selection(text: &str) -> Result<Selection, String> {
    text.parse()
}

/// One `--budget`: every round's (`N`) or one round's (`DIM=N`).
#[derive(Clone, Copy, Debug)]
enum BudgetArg {
    All(usize),
    Round { dim: usize, budget: usize },
}

fn parse_budget(text: &str) -> Result<BudgetArg, String> {
    let count = |s: &str| s.trim().parse::<usize>().map_err(|_| format!("{s:?} is not a number of expressions"));
    match text.split_once('=') {
        None => Ok(BudgetArg::All(count(text)?)),
        Some((dim, budget)) => {
            let dim = dim.trim().parse::<usize>().map_err(|_| format!("{dim:?} is not a dimension number"))?;
            Ok(BudgetArg::Round { dim, budget: count(budget)? })
        }
    }
}

/// The budget the `--budget` flags give every round, and the rounds' own; each at most once,
/// each rounded down to a multiple of `batch_size` (with a note).
fn budget_flags(args: &[BudgetArg], batch_size: usize) -> Result<BudgetFlags, Failure> {
    let mut flags = BudgetFlags::default();
    let mut round = |flag: String, budget: usize| {
        // Less than one batch (or a batch size of 0) is left for validation to refuse.
        let rounded = if budget < batch_size || batch_size == 0 { budget } else { budget / batch_size * batch_size };
        if rounded != budget {
            flags.notes.push(format!(
                "note: {flag} is not a multiple of the batch size {batch_size}: it is {rounded} expressions per restart ({} iterations)",
                rounded / batch_size
            ));
        }
        rounded
    };
    let mut all = None;
    let mut rounds = BTreeMap::new();
    for &arg in args {
        match arg {
            BudgetArg::All(budget) => {
                if all.replace(round(format!("--budget {budget}"), budget)).is_some() {
                    return Err("--budget: the budget of every round is given twice".into());
                }
            }
            BudgetArg::Round { dim, budget } => {
                if rounds.insert(dim, round(format!("--budget {dim}={budget}"), budget)).is_some() {
                    return Err(format!("--budget {dim}=...: dimension {dim}'s budget is given twice").into());
                }
            }
        }
    }
    flags.all = all;
    flags.rounds = rounds;
    Ok(flags)
}

/// What the `--budget` flags say, rounded to whole batches.
#[derive(Debug, Default)]
struct BudgetFlags {
    all: Option<usize>,
    rounds: BTreeMap<usize, usize>,
    notes: Vec<String>,
}

/// A resumed search's `config` with the `--budget` flags applied: each may only raise what it
/// names. Returns the dimensions whose own budget rose; `config` changed if any did or the
/// plain budget rose.
fn raise_budgets(config: &mut SearchConfig, flags: &BudgetFlags) -> Result<Vec<usize>, Failure> {
    let mut raised = Vec::new();
    // Each round against what it has been running to: its own budget, else the plain one
    // before this resume's raise.
    for (&dim, &budget) in &flags.rounds {
        let current = config.anchoring.budgets.get(&dim).copied().unwrap_or(config.budget);
        if budget < current {
            return Err(format!(
                "--budget {dim}={budget}: a resumed search's budgets can only be raised, and that round runs to {current}"
            )
            .into());
        }
        if budget > current {
            raised.push(dim);
        }
    }
    for &dim in &raised {
        config.anchoring.budgets.insert(dim, flags.rounds[&dim]);
    }
    if let Some(budget) = flags.all {
        if budget < config.budget {
            return Err(format!(
                "--budget {budget}: a resumed search's budget can only be raised (it is {})",
                config.budget
            )
            .into());
        }
        config.budget = budget;
    }
    Ok(raised)
}

#[cfg(feature = "mpi")]
impl SearchArgs {
    /// The worker thread pool `--threads` asks for.
    pub fn pool(&self) -> Result<rayon::ThreadPool, Failure> {
        thread_pool(self.threads)
    }
}

pub(super) fn thread_pool(threads: Option<usize>) -> Result<rayon::ThreadPool, Failure> {
    let threads = match threads {
        Some(0) => return Err("--threads 0: give at least 1, or leave it out for one thread per core".into()),
        Some(n) => n,
        // rayon's 0: one per core.
        None => 0,
    };
    Ok(rayon::ThreadPoolBuilder::new().num_threads(threads).build().map_err(|e| format!("thread pool: {e}"))?)
}

/// A search as the arguments and the directory define it, checked throughout.
struct Setup {
    env_id: String,
    out: PathBuf,
    config: SearchConfig,
    /// The user's anchor file's text, to copy into the directory.
    anchor_file: Option<String>,
    resuming: bool,
    /// Whether config.json must be (re)written: always for a new search; on resume, when a
    /// budget was raised.
    write_config: bool,
    /// On resume, the fingerprint config.json was written with.
    stored_fingerprint: Option<String>,
    /// On resume, the round budgets config.json holds, before any raise (an older fingerprint
    /// covers them).
    stored_budgets: BTreeMap<usize, usize>,
    /// On resume, the dimensions whose rounds `--budget DIM=N` raised.
    raised_rounds: Vec<usize>,
}

/// A new search: the defaults for the environment, then the config file, then the flags.
fn new_search(args: &SearchArgs) -> Result<Setup, Failure> {
    let env_id = args.env.clone().unwrap_or_default();
    env::lookup(&env_id)?;
    let file = read_config_file(args.config.as_deref())?;
    // The batch size the budgets are rounded to is the config file's, if it sets one.
    let batch_size =
        SearchConfig::resolve(&env_id, file.as_ref().map(|(n, t)| (n.as_str(), t.as_str())), &Overrides::default())?
            .batch_size;
    let budgets = budget_flags(&args.budget, batch_size)?;
    for note in &budgets.notes {
        tell!("{note}");
    }
    let flags = Overrides {
        seed: args.seed,
        budget: budgets.all,
        budgets: budgets.rounds,
        restarts: args.restarts,
        no_constant_optimization: args.no_constant_optimization,
        anchor: args.anchor.clone(),
        order: args.order.clone(),
        fix: args.fix.clone(),
        select: args.select,
    };
    let mut config = SearchConfig::resolve(&env_id, file.as_ref().map(|(n, t)| (n.as_str(), t.as_str())), &flags)?;
    // An anchor file, from --anchor (relative to the working directory) or named by the config
    // file (relative to it), is copied into the run directory, so that a resume finds the same
    // network there.
    let anchor_file = read_anchor_file(&config.anchoring.anchor, args.anchor.is_some(), args.config.as_deref())?;
    if anchor_file.is_some() {
        config.anchoring.anchor = files::ANCHOR_FILE.to_string();
    }
    let out = args.out.clone().unwrap_or_default();
    let occupants = files::occupants(&out)?;
    if !occupants.is_empty() && !args.force {
        let what = if occupants.iter().any(|n| n == "config.json") {
            "holds a search already: --resume it, or give --force to start over in it".to_string()
        } else {
            format!("is not empty ({}): give --force to write a search into it anyway", occupants.join(", "))
        };
        return Err(format!("--out {}: {what}", out.display()).into());
    }
    Ok(Setup {
        env_id,
        out,
        config,
        anchor_file,
        resuming: false,
        write_config: true,
        stored_fingerprint: None,
        stored_budgets: BTreeMap::new(),
        raised_rounds: Vec::new(),
    })
}

/// The `--config` file's name (for messages) and text.
pub(super) fn read_config_file(path: Option<&Path>) -> Result<Option<(String, String)>, Failure> {
    let Some(path) = path else { return Ok(None) };
    let text = std::fs::read_to_string(path).map_err(|e| format!("{}: {e}", path.display()))?;
    Ok(Some((path.display().to_string(), text)))
}

/// The text of the user's anchor file that `anchor` (a resolved `anchoring.anchor`) names, checked;
/// `None` for `builtin` and `none`. It is read from `--anchor` (`from_flag`) relative to the
/// working directory, or from the config file relative to that file, and an error names which.
pub(super) fn read_anchor_file(
    anchor: &str,
    from_flag: bool,
    config_file: Option<&Path>,
) -> Result<Option<String>, Failure> {
    if matches!(anchor, "builtin" | "none") {
        return Ok(None);
    }
    let (origin, base) = if from_flag {
        ("--anchor", Path::new(""))
    } else {
        ("anchoring.anchor", config_file.and_then(Path::parent).unwrap_or(Path::new("")))
    };
    let path = base.join(anchor);
    let fail = |e: &dyn std::fmt::Display| format!("{origin} {}: {e}", path.display());
    let text = std::fs::read_to_string(&path).map_err(|e| fail(&e))?;
    MlpAnchor::from_json(&text).map_err(|e| fail(&e))?;
    Ok(Some(text))
}

/// A resumed search: the directory's configuration, which no flag may change but a budget's raise.
fn resumed_search(args: &SearchArgs, dir: &Path) -> Result<Setup, Failure> {
    let (env_id, mut config, stored_fingerprint) = files::read_config(dir)?;
    let keep = |flag: &str, given: String, stored: String| -> Result<(), String> {
        if given == stored {
            Ok(())
        } else {
            Err(format!(
                "{flag} {given}: a resumed search keeps its configuration ({flag} {stored}); start a new search to change it"
            ))
        }
    };
    if let Some(seed) = args.seed {
        keep("--seed", seed.to_string(), config.seed.to_string())?;
    }
    if let Some(restarts) = args.restarts {
        keep("--restarts", restarts.to_string(), config.restarts.to_string())?;
    }
    if let Some(select) = args.select {
        keep("--select", select.to_string(), config.validation.select.to_string())?;
    }
    if args.no_constant_optimization && config.constant_optimization.enabled {
        return Err("--no-constant-optimization: a resumed search keeps its configuration (constant optimization on); start a new search to change it".into());
    }
    let flags = budget_flags(&args.budget, config.batch_size)?;
    for note in &flags.notes {
        tell!("{note}");
    }
    let stored = (config.budget, config.anchoring.budgets.clone());
    let raised_rounds = raise_budgets(&mut config, &flags)?;
    let write_config = (config.budget, &config.anchoring.budgets) != (stored.0, &stored.1);
    let stored_budgets = stored.1;
    Ok(Setup {
        env_id,
        out: dir.to_path_buf(),
        config,
        anchor_file: None,
        resuming: true,
        write_config,
        stored_fingerprint: Some(stored_fingerprint),
        stored_budgets,
        raised_rounds,
    })
}

pub fn run(args: SearchArgs) -> CommandResult {
    let setup = match &args.resume {
        Some(dir) => resumed_search(&args, dir)?,
        None => new_search(&args)?,
    };
    let Setup {
        env_id,
        out,
        mut config,
        anchor_file,
        resuming,
        write_config,
        stored_fingerprint,
        stored_budgets,
        raised_rounds,
    } = setup;
    let registration = env::lookup(&env_id)?;
    let spec = env::make(&env_id)?.spec().clone();

    config.validate().map_err(|e| format!("config: {e}"))?;
    let iterations = config.iterations();
    if config.budget % config.batch_size != 0 {
        tell!(
            "note: budget {} is not a multiple of the batch size {}: each restart samples {} expressions ({iterations} iterations)",
            config.budget,
            config.batch_size,
            iterations * config.batch_size
        );
        config.budget = iterations * config.batch_size;
    }
    let pool = thread_pool(args.threads)?;
    let (anchor, anchor_text) = match load_anchor(&config.anchoring.anchor, anchor_file.as_deref(), &spec, &out)? {
        Some((anchor, text)) => (Some(anchor), text),
        None => (None, String::new()),
    };
    config.validate_for(&spec, anchor.is_some()).map_err(|e| format!("config: {e}"))?;
    let plan = Plan::new(&spec, &config.anchoring, anchor).map_err(|e| format!("config: {e}"))?;
    // The anchor's weights are part of what a checkpoint was computed under.
    let mut fingerprint = files::fingerprint(&spec.qualified_id(), &config, &anchor_text)?;
    let mut budgets_fixed = false;
    if let Some(stored) = &stored_fingerprint {
        let mut as_stored = config.clone();
        as_stored.anchoring.budgets = stored_budgets.clone();
        if *stored != fingerprint
            && *stored == files::fingerprint_covering_budgets(&spec.qualified_id(), &as_stored, &anchor_text)?
        {
            // Started under the fingerprint that covered the round budgets: it keeps that one.
            if config.anchoring.budgets != stored_budgets {
                return Err(format!(
                    "{}: written by an earlier dsp, whose fingerprint covers anchoring.budgets, so a round's budget cannot be raised on resume (--budget N still raises the others)",
                    out.join("config.json").display()
                )
                .into());
            }
            fingerprint = stored.clone();
            budgets_fixed = true;
        }
        if *stored != fingerprint {
            return Err(format!(
                "{}: its content no longer matches the fingerprint it was written with (the configuration or the anchor network changed: {stored}, now {fingerprint}); a search resumes only under what it started with (start a new one with --force to change it)",
                out.join("config.json").display()
            )
            .into());
        }
    }
    let n_rounds = plan.rounds.len();
    let records = if resuming { files::read_rounds(&out)? } else { Vec::new() };
    plan.after(&records).map_err(|e| format!("{}: {e}", out.join(files::ROUNDS_FILE).display()))?;
    // Whether every restart of the last round stopped because it could not improve.
    let mut last_stopped_early = false;
    if resuming {
        // Every checkpoint there must be this configuration's, before anything is written.
        for (k, &dim) in plan.rounds.iter().enumerate() {
            let dir = files::round_dir(&out, k, dim, n_rounds);
            if dir.join(files::CHECKPOINT_FILE).exists() {
                let states = files::read_checkpoint(&dir, &fingerprint)?;
                if states.len() != config.restarts {
                    return Err(format!(
                        "{}: the checkpoint has {} restarts, the config {}",
                        dir.join(files::CHECKPOINT_FILE).display(),
                        states.len(),
                        config.restarts
                    )
                    .into());
                }
                last_stopped_early = k + 1 == n_rounds && states.iter().all(|s| s.stopped_early);
            }
        }
    }
    if resuming && records.len() == n_rounds && write_config && last_stopped_early {
        return Err(format!(
            "--budget: every restart of the last round stopped early, at the best reward it can reach (docs/training.md, \"Stopping a restart that cannot improve\"), so a raised budget has nothing to search ({})",
            out.display()
        )
        .into());
    }
    // A raised budget searches further only in the rounds it applies to: those not yet
    // recorded, and the last one once every round is.
    let last_dim = plan.rounds[n_rounds - 1] + 1;
    let last_has_own_budget = config.anchoring.budgets.contains_key(&last_dim);
    for &dim in &raised_rounds {
        let Some(k) = plan.rounds.iter().position(|&d| d + 1 == dim) else { continue };
        if k < records.len() && !(k == n_rounds - 1 && records.len() == n_rounds) {
            return Err(format!(
                "--budget {dim}={}: the round of dimension {dim} is recorded ({}), and the rounds after it were searched against its result, so it cannot search further",
                config.anchoring.budgets[&dim],
                out.join(files::ROUNDS_FILE).display()
            )
            .into());
        }
    }
    if resuming
        && records.len() == n_rounds
        && write_config
        && last_has_own_budget
        && !raised_rounds.contains(&last_dim)
    {
        let hint = if budgets_fixed {
            "; its round budgets cannot be raised (config.json from an earlier dsp)".to_string()
        } else {
            format!("; raise that one with --budget {last_dim}=N")
        };
        return Err(format!(
            "--budget {}: every round is recorded, and the last one (dimension {last_dim}) has a budget of its own ({}, anchoring.budgets), so a raised budget has nothing to search{hint}",
            config.budget, config.anchoring.budgets[&last_dim]
        )
        .into());
    }
    if resuming && records.len() == n_rounds && !write_config && files::has_finished_policy(&out) {
        let hint = match (last_has_own_budget, budgets_fixed) {
            (false, _) => "; raise --budget to search further".to_string(),
            (true, false) => format!("; raise --budget {last_dim}=N to search further"),
            (true, true) => "; its round budgets cannot be raised (config.json from an earlier dsp)".to_string(),
        };
        say!("the search in {} is finished (policy.json){hint}", out.display());
        return Ok(Outcome::Done);
    }
    // Everything is checked: now the directory.
    if args.force {
        files::clear_run(&out)?;
    }
    std::fs::create_dir_all(&out).map_err(|e| format!("{}: {e}", out.display()))?;
    if let Some(text) = &anchor_file {
        files::write_text(&out.join(files::ANCHOR_FILE), text)?;
    }
    if write_config {
        files::write_config(&out, &spec.qualified_id(), &config, &fingerprint)?;
    }
    let stop = StopRequest::install()?;

    // With MPI, the other ranks score with this one (docs/mpi.md).
    #[cfg(feature = "mpi")]
    let remote = super::mpi::MpiRemote::start(&spec.qualified_id(), &config, &anchor_text)?
        .map(|r| r as Arc<dyn dsp_train::remote::Remote>);
    #[cfg(not(feature = "mpi"))]
    let remote = None;
    let rounds = Rounds { registration, spec: spec.clone(), config, plan, remote };
    let mut host = CliHost { out, fingerprint, resuming, stop, rounds: n_rounds, progress: None, stages: None };
    // Threads are how the search runs, not what it finds: they are not part of the config.
    let outcome = pool.install(|| rounds.run(records, &mut host));
    if let Some(stages) = &host.stages {
        stages.finish();
    }
    let outcome = outcome?;
    let out = &host.out;
    match outcome {
        SearchOutcome::Finished(finished) => {
            let mut policy = finished.policy;
            if let (Some(p), Ok(now)) =
                (policy.provenance.as_mut(), std::time::SystemTime::now().duration_since(std::time::UNIX_EPOCH))
            {
                p.extra.insert("created_unix".into(), now.as_secs().into());
            }
            files::write_text(&out.join("policy.json"), &policy.to_json())?;
            for (i, formula) in policy.formulas().iter().enumerate() {
                say!("a{} = {formula}", i + 1);
            }
            say!(
                "train reward {:.3} (restart {}), held-out mean over {} episodes {:.3} (std {:.3}){}",
                finished.found.reward,
                finished.restart,
                finished.heldout_after.episodes,
                finished.heldout_after.mean,
                finished.heldout_after.std,
                if finished.optimization.as_ref().is_some_and(|o| o.improved) {
                    format!(", {:.3} before constant optimization", finished.heldout_before.mean)
                } else {
                    String::new()
                }
            );
            say!("wrote {}", out.join("policy.json").display());
            Ok(Outcome::Done)
        }
        SearchOutcome::Hybrid => {
            say!(
                "a dimension is fixed to the anchor, so the policy is not fully symbolic: the result is the last hybrid in {}",
                out.join(files::ROUNDS_FILE).display()
            );
            Ok(Outcome::Done)
        }
        SearchOutcome::Stopped(stopped) => {
            let Stopped { round, dim, best, policy } = *stopped;
            // The best so far stays on disk: the checkpoint and hall of fame of the round, the
            // rounds before it in rounds.json, and the policy itself once it is symbolic.
            match (policy, best) {
                (Some(mut policy), Some((best, _))) => {
                    policy.provenance = Some(interrupted_provenance(&rounds.config, best.reward));
                    // A finished policy from before this resume stays as it is.
                    let file =
                        if files::has_finished_policy(out) { files::INTERRUPTED_POLICY_FILE } else { "policy.json" };
                    files::write_text(&out.join(file), &policy.to_json())?;
                    let when = if round == n_rounds {
                        "before constant optimization and the held-out evaluation finished: the expression found is in"
                    } else {
                        "best so far written to"
                    };
                    tell!("interrupted: {when} {}", out.join(file).display());
                }
                (_, Some((best, expr))) => tell!(
                    "interrupted in round {}/{n_rounds}: best so far a{} = {expr} (train reward {:.3}), in {}",
                    round + 1,
                    dim + 1,
                    best.reward,
                    files::round_dir(out, round, dim, n_rounds).join("hall_of_fame.csv").display()
                ),
                (_, None) => tell!("interrupted before round {}/{n_rounds} scored an expression", round + 1),
            }
            tell!("continue with --resume {}", out.display());
            Ok(Outcome::Interrupted(host.stop.signal()))
        }
    }
}

/// The command line's side of a search: the run directory's files, the progress display, and
/// the stop request from signals.
struct CliHost {
    out: PathBuf,
    fingerprint: String,
    resuming: bool,
    stop: StopRequest,
    rounds: usize,
    /// The display and checkpoints of the round in progress.
    progress: Option<RunProgress>,
    /// The display of the steps after the runs.
    stages: Option<StageProgress>,
}

impl CliHost {
    fn round_dir(&self, k: usize, search: &Search) -> PathBuf {
        files::round_dir(&self.out, k, search.dim, self.rounds)
    }
}

fn fail(message: String) -> SearchError {
    SearchError::Host(message)
}

impl Observer for CliHost {
    fn iteration(&self, state: &RunState, library: &Library) {
        if let Some(p) = &self.progress {
            p.iteration(state, library);
        }
    }

    fn checkpoint(&self, state: &RunState) {
        if let Some(p) = &self.progress {
            p.checkpoint(state);
        }
    }

    fn should_stop(&self) -> bool {
        match (&self.progress, &self.stages) {
            (_, Some(s)) => s.should_stop(),
            (Some(p), None) => p.should_stop(),
            (None, None) => self.stop.requested(),
        }
    }

    fn stage(&self, stage: Stage) {
        match &self.stages {
            Some(s) => s.stage(stage),
            // A round's validation and constant fit, before the final steps' display exists:
            // the fit once as it starts, not after every CMA-ES generation.
            None => match stage {
                Stage::ConstantOptimization { evaluations, .. } if evaluations > 0 => {}
                _ => tell!("{}", super::progress::describe(stage)),
            },
        }
    }
}

impl Host for CliHost {
    fn round_started(&mut self, k: usize, rounds: usize, search: &Search, states: &[RunState]) {
        if rounds > 1 {
            say!("round {}/{rounds}: dimension {} of {}", k + 1, search.dim + 1, search.spec.qualified_id());
        }
        for state in states.iter().filter(|s| s.iteration == 0) {
            if let Some(w) = &state.warm_start {
                say!(
                    "warm start, restart {}: best fit {} (NRMSE {:.4} on {} samples, {} expressions); its {} best fits in closed loop: best {:.3} ({:.1} s)",
                    state.restart,
                    dsp_codegen::infix::print(&search.library.expr(&w.best)),
                    w.best_nrmse,
                    w.samples,
                    w.expressions,
                    w.seeded,
                    w.best_seeded_reward,
                    w.seconds
                );
            }
        }
        let label = if rounds > 1 { format!("round {}/{rounds} a{}  ", k + 1, search.dim + 1) } else { String::new() };
        let dir = self.round_dir(k, search);
        self.progress =
            Some(RunProgress::new(&dir, &self.fingerprint, &self.stop, states, &search.config, &search.library, label));
    }

    fn saved_states(&mut self, k: usize, search: &Search) -> Result<Option<Vec<RunState>>, SearchError> {
        let dir = self.round_dir(k, search);
        std::fs::create_dir_all(&dir).map_err(|e| fail(format!("{}: {e}", dir.display())))?;
        if self.resuming && dir.join(files::CHECKPOINT_FILE).exists() {
            return files::read_checkpoint(&dir, &self.fingerprint).map(Some).map_err(fail);
        }
        Ok(None)
    }

    fn runs_ended(&mut self, k: usize, search: &Search, states: &[RunState]) -> Result<(), SearchError> {
        if let Some(progress) = self.progress.take() {
            progress.bar.finish_and_clear();
            if let Some(e) = progress.errors.lock().unwrap_or_else(|e| e.into_inner()).first() {
                return Err(fail(e.clone()));
            }
        }
        let dir = self.round_dir(k, search);
        files::write_checkpoint(&dir, &self.fingerprint, states).map_err(fail)?;
        files::write_records(&dir, states, &search.library, true).map_err(fail)
    }

    fn round_recorded(&mut self, records: &[RoundRecord], result: &RoundResult) -> Result<(), SearchError> {
        let Some(record) = records.last() else { return Ok(()) };
        if let Some(f) = &record.constant_fit {
            say!(
                "round {}/{}: a{} = {} fitted: {:.3} -> {:.3} on {} episodes, validation {:.3} -> {:.3}, {}",
                record.round,
                self.rounds,
                record.dim,
                f.found,
                f.train_reward_before,
                f.train_reward_after,
                f.episodes,
                f.validation_before,
                f.validation_after,
                if f.improved { "kept" } else { "not kept" }
            );
        }
        if self.rounds > 1 {
            say!(
                "round {}/{}: a{} = {}  train {:.3}  held-out {:.3} (std {:.3}) for {}",
                record.round,
                self.rounds,
                record.dim,
                record.expr,
                record.train_reward,
                result.heldout.mean,
                result.heldout.std,
                record.policy
            );
        } else {
            say!(
                "found a{} = {}  train {:.3}  held-out {:.3} (std {:.3})",
                record.dim,
                record.expr,
                record.train_reward,
                result.heldout.mean,
                result.heldout.std
            );
        }
        files::write_rounds(&self.out, records).map_err(fail)
    }

    fn front(&mut self, k: usize, front: &FrontFile) -> Result<(), SearchError> {
        let dir = files::round_dir(&self.out, k, front.dim - 1, self.rounds);
        files::write_front(&dir, front).map_err(fail)
    }

    fn finishing(&mut self) {
        self.stages = Some(StageProgress::new(&self.stop));
    }
}

/// The provenance of a best-so-far policy written when a signal stopped the search.
fn interrupted_provenance(config: &SearchConfig, train_reward: f64) -> dsp_codegen::Provenance {
    dsp_codegen::Provenance {
        dsp_version: env!("CARGO_PKG_VERSION").into(),
        seed: Some(config.seed),
        train_reward: Some(train_reward),
        config: serde_json::to_value(config).ok(),
        extra: [("interrupted".to_string(), serde_json::Value::Bool(true))].into_iter().collect(),
        ..Default::default()
    }
}

/// The anchor a config names: shipped for the environment, none, or the copy in `dir` (`given`
/// when the user's file has not been copied there yet).
pub(super) fn load_anchor(
    choice: &str,
    given: Option<&str>,
    spec: &env::EnvSpec,
    dir: &Path,
) -> Result<Option<(Arc<MlpAnchor>, String)>, Failure> {
    let text = match choice {
        "none" => return Ok(None),
        "builtin" => match anchoring::builtin_anchor(&spec.qualified_id()) {
            Some(text) => text.to_string(),
            // A single action needs no anchor.
            None if spec.action_size() == 1 => return Ok(None),
            None => {
                return Err(format!(
                    "no anchor is shipped for {}: give --anchor FILE (dsp-anchor-mlp/1) or --anchor none",
                    spec.qualified_id()
                )
                .into());
            }
        },
        file => match given {
            Some(text) => text.to_string(),
            None => {
                let path = dir.join(file);
                std::fs::read_to_string(&path).map_err(|e| format!("{}: {e}", path.display()))?
            }
        },
    };
    let anchor = MlpAnchor::from_json(&text).map_err(|e| format!("anchor {choice}: {e}"))?;
    Ok(Some((Arc::new(anchor), text)))
}

#[cfg(test)]
mod tests {
    use super::*;

    fn flags(args: &[&str]) -> Result<BudgetFlags, Failure> {
        let parsed: Vec<BudgetArg> = args.iter().map(|a| parse_budget(a).unwrap()).collect();
        budget_flags(&parsed, 200)
    }

    fn message(result: Result<impl std::fmt::Debug, Failure>) -> String {
        match result {
            Err(e) => e.to_string(),
            Ok(v) => panic!("expected a refusal, got {v:?}"),
        }
    }

    #[test]
    fn budget_flags_are_rounded_to_whole_batches_and_given_once() {
        let f = flags(&["450", "2=1000", "3=390", "4=150"]).unwrap();
        assert_eq!((f.all, f.rounds.clone()), (Some(400), BTreeMap::from([(2, 1000), (3, 200), (4, 150)])));
        assert_eq!(f.notes.len(), 2, "{:?}", f.notes);
        let parsed = [parse_budget("450").unwrap()];
        assert_eq!(budget_flags(&parsed, 0).unwrap().all, Some(450), "a batch size of 0 is validation's to refuse");
        assert!(f.notes[0].contains("--budget 450 is not a multiple of the batch size 200: it is 400"));
        assert!(message(flags(&["2=400", "2=600"])).contains("dimension 2's budget is given twice"));
        assert!(message(flags(&["400", "600"])).contains("given twice"));
        assert!(parse_budget("x=400").unwrap_err().contains("\"x\" is not a dimension number"));
        assert!(parse_budget("2=-1").unwrap_err().contains("\"-1\" is not a number of expressions"));
    }

    #[test]
    fn a_resume_raises_budgets_and_never_lowers_one() {
        let mut stored = SearchConfig { budget: 1000, ..SearchConfig::default() };
        stored.anchoring.budgets.insert(3, 4000);
        let raise = |args: &[&str]| {
            let mut config = stored.clone();
            raise_budgets(&mut config, &flags(args).unwrap()).map(|raised| (raised, config))
        };
        // A round without its own budget runs to the plain one before this resume's raise.
        let (raised, config) = raise(&["2=1200", "1400"]).unwrap();
        assert_eq!(raised, vec![2]);
        assert_eq!((config.budget, config.anchoring.budgets.clone()), (1400, BTreeMap::from([(2, 1200), (3, 4000)])));
        // What it was already is no raise, and is not written as a budget of its own.
        let (raised, config) = raise(&["2=1000", "3=4000"]).unwrap();
        assert!(raised.is_empty());
        assert_eq!(config, stored);
        assert!(
            message(raise(&["3=2000"])).contains(
                "--budget 3=2000: a resumed search's budgets can only be raised, and that round runs to 4000"
            )
        );
        assert!(message(raise(&["2=800", "2000"])).contains("that round runs to 1000"));
        assert!(
            message(raise(&["800"]))
                .contains("--budget 800: a resumed search's budget can only be raised (it is 1000)")
        );
    }
}
