//! `dsp-train`: search for symbolic policies, evaluate them, record their trajectories.

use std::path::{Path, PathBuf};
use std::process::ExitCode;
use std::sync::atomic::{AtomicBool, AtomicUsize, Ordering};
use std::sync::{Arc, Mutex};
use std::time::Instant;

use clap::{Args, Parser, Subcommand, ValueEnum};
use dsp_codegen::{Expr, FloatType, PolicyFile};
use dsp_train::anchor::MlpAnchor;
use dsp_train::config::SearchConfig;
use dsp_train::env::{self, Env};
use dsp_train::evaluate;
use dsp_train::rollout::{ReturnStats, RuntimeController, run_episode};
use dsp_train::search::Search;
use dsp_train::search::anchoring::{self, Plan, RoundRecord};
use dsp_train::search::library::Library;
use dsp_train::search::run::{Observer, RunState};
use indicatif::{ProgressBar, ProgressStyle};

mod output;

#[derive(Parser)]
#[command(
    name = "dsp-train",
    version,
    about = "Deep Symbolic Policy: search for control policies that are short formulas"
)]
struct Cli {
    #[command(subcommand)]
    command: Command,
}

#[derive(Subcommand)]
enum Command {
    /// Search for a symbolic policy and write it, with its training record, into a directory.
    Search(SearchArgs),
    /// Mean, std, min and max return of a policy over held-out seeds.
    Eval(EvalArgs),
    /// Record one episode of a policy as CSV.
    Rollout(RolloutArgs),
    /// List the environments with their sizes and bounds.
    Envs,
    /// Expressions per second and environment steps per second on a fixed short workload.
    Bench(BenchArgs),
    /// Local stability of the closed loop at the equilibrium: eigenvalues with and without the
    /// policy, and a phase portrait.
    Stability(StabilityArgs),
}

#[derive(Args)]
struct StabilityArgs {
    /// A policy.json (or give --env and --expr).
    #[arg(required_unless_present = "expr", conflicts_with = "expr")]
    policy: Option<PathBuf>,
    #[arg(long)]
    env: Option<String>,
    /// The policy as an infix expression.
    #[arg(long, requires = "env", allow_hyphen_values = true)]
    expr: Vec<String>,
    /// Print the analysis as JSON.
    #[arg(long)]
    json: bool,
    /// Also simulate a grid of initial conditions and write the phase portrait here (PNG).
    #[arg(long)]
    portrait: Option<PathBuf>,
    /// Cells per side of the portrait's grid.
    #[arg(long, default_value_t = 41)]
    grid: usize,
}

#[derive(Args)]
struct SearchArgs {
    /// Environment id (see `dsp-train envs`).
    #[arg(long, required_unless_present = "resume")]
    env: Option<String>,
    /// Output directory (created if missing).
    #[arg(long, required_unless_present = "resume")]
    out: Option<PathBuf>,
    /// Continue the interrupted search in this directory.
    #[arg(long, conflicts_with_all = ["env", "out", "config"])]
    resume: Option<PathBuf>,
    /// Seed of the search.
    #[arg(long)]
    seed: Option<u64>,
    /// JSON file with configuration values (see docs/training.md).
    #[arg(long)]
    config: Option<PathBuf>,
    /// Expressions sampled per restart.
    #[arg(long)]
    budget: Option<usize>,
    /// Independent restarts; the best is kept.
    #[arg(long)]
    restarts: Option<usize>,
    /// Worker threads (default: all cores). Results do not depend on it.
    #[arg(long)]
    threads: Option<usize>,
    /// Skip constant optimization of the best expression.
    #[arg(long)]
    no_constant_optimization: bool,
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

#[derive(Clone, Copy, ValueEnum)]
enum Precision {
    F64,
    F32,
}

impl Precision {
    fn float(self) -> FloatType {
        match self {
            Precision::F64 => FloatType::F64,
            Precision::F32 => FloatType::F32,
        }
    }
}

#[derive(Args)]
struct EvalArgs {
    /// A policy.json (or give --env and --expr).
    #[arg(required_unless_present = "expr", conflicts_with = "expr")]
    policy: Option<PathBuf>,
    /// Environment: the policy's own by default.
    #[arg(long)]
    env: Option<String>,
    /// One infix expression per action dimension, e.g. "10*s3 + s4".
    #[arg(long, requires = "env", allow_hyphen_values = true)]
    expr: Vec<String>,
    #[arg(long, default_value_t = 1000)]
    episodes: usize,
    #[arg(long, default_value_t = 0)]
    first_seed: u64,
    /// Evaluate in f32 as an f32 firmware would.
    #[arg(long, value_enum, default_value_t = Precision::F64)]
    precision: Precision,
    /// Print the statistics as JSON.
    #[arg(long)]
    json: bool,
}

#[derive(Args)]
struct RolloutArgs {
    policy: PathBuf,
    #[arg(long)]
    seed: u64,
    /// Where to write the trajectory.
    #[arg(long)]
    csv: PathBuf,
    #[arg(long)]
    env: Option<String>,
    #[arg(long, value_enum, default_value_t = Precision::F64)]
    precision: Precision,
}

#[derive(Args)]
struct BenchArgs {
    /// Environment of the search workload.
    #[arg(long, default_value = "Pendulum-v0")]
    env: String,
}

fn main() -> ExitCode {
    let cli = match Cli::try_parse() {
        Ok(cli) => cli,
        Err(e) if !e.use_stderr() => {
            let _ = e.print();
            return ExitCode::SUCCESS;
        }
        Err(e) => {
            let text = e.to_string();
            eprintln!(
                "dsp-train: {} (see --help)",
                text.lines().next().unwrap_or("invalid arguments").trim_start_matches("error: ")
            );
            return ExitCode::from(2);
        }
    };
    let result = match cli.command {
        Command::Search(a) => search(a),
        Command::Eval(a) => eval(a),
        Command::Rollout(a) => rollout(a),
        Command::Envs => {
            envs();
            Ok(())
        }
        Command::Bench(a) => bench(a),
        Command::Stability(a) => stability(a),
    };
    match result {
        Ok(()) => ExitCode::SUCCESS,
        Err(message) => {
            eprintln!("dsp-train: {message}");
            ExitCode::FAILURE
        }
    }
}

fn thread_pool(threads: usize) -> Result<rayon::ThreadPool, String> {
    rayon::ThreadPoolBuilder::new().num_threads(threads).build().map_err(|e| format!("thread pool: {e}"))
}

/// Reports progress, writes checkpoints, and answers Ctrl-C.
struct Progress {
    bar: ProgressBar,
    out: PathBuf,
    interrupted: &'static AtomicBool,
    /// The latest state of every restart, for checkpoints and the best-so-far policy.
    states: Mutex<Vec<Option<RunState>>>,
    expressions: AtomicUsize,
    start: Instant,
    errors: Mutex<Vec<String>>,
    writing: Mutex<()>,
    library: Library,
}

impl Progress {
    fn new(
        dir: &Path,
        interrupted: &'static AtomicBool,
        states: &[RunState],
        config: &SearchConfig,
        library: &Library,
        label: String,
    ) -> Progress {
        let total: usize = states.iter().map(|s| config.iterations() - s.iteration.min(config.iterations())).sum();
        let bar = ProgressBar::new(total as u64);
        bar.set_style(
            ProgressStyle::with_template(&format!(
                "{label}{{elapsed_precise}} [{{bar:30}}] {{pos}}/{{len}} it  {{msg}}"
            ))
            .unwrap_or_else(|_| ProgressStyle::default_bar()),
        );
        Progress {
            bar,
            out: dir.to_path_buf(),
            interrupted,
            states: Mutex::new(states.iter().cloned().map(Some).collect()),
            expressions: AtomicUsize::new(0),
            start: Instant::now(),
            errors: Mutex::new(Vec::new()),
            writing: Mutex::new(()),
            library: library.clone(),
        }
    }
}

impl Observer for Progress {
    fn iteration(&self, state: &RunState, library: &Library) {
        self.bar.inc(1);
        let done = self.expressions.fetch_add(state.log.last().map_or(0, |_| 1), Ordering::Relaxed) + 1;
        let per_iteration = state.log.last().map_or(0, |l| l.expressions / l.iteration.max(1));
        let rate = (done * per_iteration) as f64 / self.start.elapsed().as_secs_f64().max(1e-9);
        if let Some(best) = state.best() {
            let formula = dsp_codegen::infix::print(&library.expr(&best.tokens));
            self.bar.set_message(format!(
                "{rate:.0} expr/s  restart {}  best {:.2}  a = {formula}",
                state.restart, best.reward
            ));
        }
    }

    fn checkpoint(&self, state: &RunState) {
        let all: Vec<RunState> = {
            let mut states = self.states.lock().unwrap_or_else(|e| e.into_inner());
            states[state.restart] = Some(state.clone());
            states.iter().flatten().cloned().collect()
        };
        // One writer at a time, without holding up the other restarts' progress reports.
        let _writing = self.writing.lock().unwrap_or_else(|e| e.into_inner());
        if let Err(e) = output::write_checkpoint(&self.out, &all)
            .and_then(|()| output::write_records(&self.out, &all, &self.library, false))
        {
            self.errors.lock().unwrap_or_else(|e| e.into_inner()).push(e);
        }
    }

    fn should_stop(&self) -> bool {
        self.interrupted.load(Ordering::Relaxed)
    }
}

fn search(args: SearchArgs) -> Result<(), String> {
    // The configuration: defaults for the environment, then the file, then the flags; or, on
    // resume, exactly what the interrupted search resolved.
    let (env_id, out, mut config, resuming) = match &args.resume {
        Some(dir) => {
            let (env_id, config) = output::read_config(dir)?;
            (env_id, dir.clone(), config, true)
        }
        None => {
            let env_id = args.env.clone().unwrap_or_default();
            env::lookup(&env_id).map_err(|e| e.to_string())?;
            let mut config = SearchConfig::for_env(&env_id);
            if let Some(path) = &args.config {
                let text = std::fs::read_to_string(path).map_err(|e| format!("{}: {e}", path.display()))?;
                config = config.merge_json(&text).map_err(|e| format!("{}: {e}", path.display()))?;
            }
            (env_id, args.out.clone().unwrap_or_default(), config, false)
        }
    };
    if let Some(seed) = args.seed {
        config.seed = seed;
    }
    if let Some(budget) = args.budget {
        config.budget = budget;
    }
    if let Some(restarts) = args.restarts {
        config.restarts = restarts;
    }
    if args.no_constant_optimization {
        config.constant_optimization.enabled = false;
    }
    let mut anchor_file = None;
    match args.anchor.as_deref() {
        None => {}
        Some(choice @ ("builtin" | "none")) => config.anchoring.anchor = choice.to_string(),
        Some(path) => {
            let text = std::fs::read_to_string(path).map_err(|e| format!("--anchor {path}: {e}"))?;
            MlpAnchor::from_json(&text).map_err(|e| format!("--anchor {path}: {e}"))?;
            config.anchoring.anchor = output::ANCHOR_FILE.to_string();
            anchor_file = Some(text);
        }
    }
    if let Some(order) = &args.order {
        config.anchoring.order = order
            .split(',')
            .map(|d| {
                d.trim().parse::<usize>().map_err(|_| format!("--order {order:?}: {d:?} is not a dimension number"))
            })
            .collect::<Result<_, _>>()?;
    }
    for fix in &args.fix {
        let (dim, value) =
            fix.split_once('=').ok_or_else(|| format!("--fix {fix:?}: expected DIM=EXPR|anchor|zero"))?;
        let dim: usize = dim.trim().parse().map_err(|_| format!("--fix {fix:?}: {dim:?} is not a dimension number"))?;
        config.anchoring.fixed.insert(dim, value.trim().to_string());
    }
    let registration = env::lookup(&env_id).map_err(|e| e.to_string())?;
    let spec = env::make(&env_id).map_err(|e| e.to_string())?.spec().clone();
    config.validate().map_err(|e| format!("config: {e}"))?;
    // Everything is checked before the first file is written.
    let anchor = load_anchor(&config.anchoring.anchor, anchor_file.as_deref(), &spec, &out)?;
    let plan = Plan::new(&spec, &config.anchoring, anchor).map_err(|e| format!("config: {e}"))?;
    std::fs::create_dir_all(&out).map_err(|e| format!("{}: {e}", out.display()))?;
    if let Some(text) = &anchor_file {
        output::write_text(&out.join(output::ANCHOR_FILE), text)?;
    }
    output::write_config(&out, &spec.qualified_id(), &config)?;
    let mut rounds = if resuming { output::read_rounds(&out)? } else { Vec::new() };
    plan.after(&rounds).map_err(|e| format!("{}: {e}", out.join(output::ROUNDS_FILE).display()))?;

    let interrupted: &'static AtomicBool = Box::leak(Box::new(AtomicBool::new(false)));
    ctrlc::set_handler(move || {
        if interrupted.swap(true, Ordering::SeqCst) {
            std::process::exit(130);
        }
        eprintln!("\ndsp-train: stopping after this iteration (Ctrl-C again to quit at once)");
    })
    .map_err(|e| format!("Ctrl-C handler: {e}"))?;
    // Threads are how the search runs, not what it finds: they are not part of the config.
    let pool = thread_pool(args.threads.unwrap_or(0))?;
    let n_rounds = plan.rounds.len();
    // Every round is recorded, the last one too; a search resumed after its last round only
    // has the final constant optimization left.
    let first = rounds.len().min(n_rounds - 1);
    for k in first..n_rounds {
        let dim = plan.rounds[k];
        let dir = output::round_dir(&out, k, dim, n_rounds);
        std::fs::create_dir_all(&dir).map_err(|e| format!("{}: {e}", dir.display()))?;
        let frame = plan.after(&rounds[..k.min(rounds.len())]).map_err(|e| e.to_string())?;
        let search = Search::round(registration, config.clone(), frame, dim).map_err(|e| e.to_string())?;
        if n_rounds > 1 {
            println!("round {}/{n_rounds}: dimension {} of {}", k + 1, dim + 1, spec.qualified_id());
        }
        let checkpoint = dir.join(output::CHECKPOINT_FILE);
        let mut states = if resuming && checkpoint.exists() {
            let states = output::read_checkpoint(&dir)?;
            if states.len() != config.restarts {
                return Err(format!(
                    "{}: the checkpoint has {} restarts, the config {}",
                    checkpoint.display(),
                    states.len(),
                    config.restarts
                ));
            }
            states
        } else {
            search.initial_states()
        };
        // A resumed round's wall time includes what it spent before the interruption: restarts run
        // in lockstep, so each one's logged time is the round's.
        let spent_before: f64 = states.iter().filter_map(|s| s.log.last()).map(|l| l.seconds).fold(0.0, f64::max);
        let started = Instant::now();
        let label = if n_rounds > 1 { format!("round {}/{n_rounds} a{}  ", k + 1, dim + 1) } else { String::new() };
        let progress = Progress::new(&dir, interrupted, &states, &config, &search.library, label);
        pool.install(|| search.run(&mut states, &progress));
        progress.bar.finish_and_clear();
        if let Some(e) = progress.errors.lock().unwrap_or_else(|e| e.into_inner()).first() {
            return Err(e.clone());
        }
        output::write_checkpoint(&dir, &states)?;
        output::write_records(&dir, &states, &search.library, true)?;
        let (restart, best) = search.best(&states).ok_or("stopped before any expression was evaluated")?;
        let best_expr = dsp_codegen::infix::print(&search.library.expr(&best.tokens));
        if interrupted.load(Ordering::Relaxed) {
            // The best so far stays on disk: the checkpoint and hall of fame of this round, the
            // rounds before it in rounds.json, and the policy itself once it is symbolic.
            if let Some(mut policy) = search.policy(&best.tokens) {
                policy.provenance = Some(dsp_codegen::Provenance {
                    dsp_version: env!("CARGO_PKG_VERSION").into(),
                    seed: Some(config.seed),
                    train_reward: Some(best.reward),
                    config: serde_json::to_value(&config).ok(),
                    extra: [("interrupted".to_string(), serde_json::Value::Bool(true))].into_iter().collect(),
                    ..Default::default()
                });
                output::write_text(&out.join("policy.json"), &policy.to_json())?;
                eprintln!("interrupted: best so far written to {}", out.join("policy.json").display());
            } else {
                eprintln!(
                    "interrupted in round {}/{n_rounds}: best so far a{} = {best_expr} (train reward {:.3}), in {}",
                    k + 1,
                    dim + 1,
                    best.reward,
                    dir.join("hall_of_fame.csv").display()
                );
            }
            eprintln!("continue with --resume {}", out.display());
            return Ok(());
        }
        let last = k + 1 == n_rounds;
        if k == rounds.len() {
            // The round's hybrid on held-out seeds: expressions so far, the anchor for the rest.
            let result = pool.install(|| search.round_result(&states)).map_err(|e| e.to_string())?;
            let record = RoundRecord {
                round: k + 1,
                dim: dim + 1,
                expr: best_expr.clone(),
                prefix: result.expr.prefix_strings(),
                train_reward: best.reward,
                restart,
                policy: result.hybrid.describe(),
                heldout: dsp_train::search::evaluation_of(&result.heldout, &config),
                wall_seconds: ((spent_before + started.elapsed().as_secs_f64()) * 10.0).round() / 10.0,
            };
            if n_rounds > 1 {
                println!(
                    "round {}/{n_rounds}: a{} = {best_expr}  train {:.3}  held-out {:.3} (std {:.3}) for {}",
                    k + 1,
                    dim + 1,
                    best.reward,
                    result.heldout.mean,
                    result.heldout.std,
                    record.policy
                );
            } else {
                println!(
                    "found a1 = {best_expr}  train {:.3}  held-out {:.3} (std {:.3})",
                    best.reward, result.heldout.mean, result.heldout.std
                );
            }
            rounds.push(record);
            output::write_rounds(&out, &rounds)?;
        }
        if last {
            if !plan.ends_symbolic() {
                println!(
                    "a dimension is fixed to the anchor, so the policy is not fully symbolic: the result is the last hybrid in {}",
                    out.join(output::ROUNDS_FILE).display()
                );
                return Ok(());
            }
            return finish(&search, &states, &rounds, &out, &pool, &spec);
        }
    }
    Ok(())
}

/// Constant optimization of the whole policy, held-out evaluation, policy.json.
fn finish(
    search: &Search,
    states: &[RunState],
    rounds: &[RoundRecord],
    out: &Path,
    pool: &rayon::ThreadPool,
    spec: &env::EnvSpec,
) -> Result<(), String> {
    let started = Instant::now();
    let finished = pool.install(|| search.finish(states)).map_err(|e| e.to_string())?;
    let mut policy = finished.policy;
    if let Some(p) = policy.provenance.as_mut() {
        // Every round's search and held-out evaluation, then this constant optimization and the final one.
        let wall: f64 = rounds.iter().map(|r| r.wall_seconds).sum::<f64>() + started.elapsed().as_secs_f64();
        p.extra.insert("wall_seconds".into(), serde_json::json!((wall * 10.0).round() / 10.0));
        if spec.action_size() > 1 {
            p.extra.insert("anchoring_rounds".into(), serde_json::to_value(rounds).map_err(|e| e.to_string())?);
        }
        if let Ok(now) = std::time::SystemTime::now().duration_since(std::time::UNIX_EPOCH) {
            p.extra.insert("created_unix".into(), now.as_secs().into());
        }
    }
    output::write_text(&out.join("policy.json"), &policy.to_json())?;
    for (i, formula) in policy.formulas().iter().enumerate() {
        println!("a{} = {formula}", i + 1);
    }
    println!(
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
    println!("wrote {}", out.join("policy.json").display());
    Ok(())
}

/// The anchor a config names: shipped for the environment, none, or the copy in `dir` (`given`
/// when the user's file has not been copied there yet).
fn load_anchor(
    choice: &str,
    given: Option<&str>,
    spec: &env::EnvSpec,
    dir: &Path,
) -> Result<Option<Arc<MlpAnchor>>, String> {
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
                ));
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
    Ok(Some(Arc::new(anchor)))
}

/// The policy to evaluate: a file, or expressions for an environment.
fn load_policy(
    path: Option<&Path>,
    env_override: Option<&str>,
    exprs: &[String],
) -> Result<(PolicyFile, String), String> {
    if let Some(path) = path {
        let text = std::fs::read_to_string(path).map_err(|e| format!("{}: {e}", path.display()))?;
        let policy = PolicyFile::from_json(&text).map_err(|e| format!("{}: {e}", path.display()))?;
        let env_id = match (env_override, &policy.env) {
            (Some(e), _) => e.to_string(),
            (None, Some(e)) => e.clone(),
            (None, None) => {
                return Err(format!("{}: the policy names no environment; give --env", path.display()));
            }
        };
        return Ok((policy, env_id));
    }
    let env_id = env_override.unwrap_or_default().to_string();
    let spec = env::make(&env_id).map_err(|e| e.to_string())?.spec().clone();
    if exprs.len() != spec.action_size() {
        return Err(format!(
            "{} has {} action dimensions: give --expr once for each",
            spec.qualified_id(),
            spec.action_size()
        ));
    }
    let actions = exprs
        .iter()
        .enumerate()
        .map(|(i, text)| {
            dsp_codegen::infix::parse(text, spec.observation_size)
                .map_err(|e| format!("--expr {} {text:?}: {e}", i + 1))
        })
        .collect::<Result<Vec<Expr>, String>>()?;
    let policy = PolicyFile::new(Some(spec.qualified_id()), spec.observation_size, spec.action_bounds.clone(), actions)
        .map_err(|e| e.to_string())?;
    Ok((policy, env_id))
}

fn eval(args: EvalArgs) -> Result<(), String> {
    let (policy, env_id) = load_policy(args.policy.as_deref(), args.env.as_deref(), &args.expr)?;
    let registration = env::lookup(&env_id).map_err(|e| e.to_string())?;
    if args.episodes == 0 {
        return Err("--episodes: must be at least 1".into());
    }
    let stats: ReturnStats =
        evaluate::evaluate(&policy, &registration, args.first_seed, args.episodes, args.precision.float())
            .map_err(|e| e.to_string())?;
    if args.json {
        let json = serde_json::json!({
            "env": registration.qualified_id(),
            "policy": policy.formulas(),
            "precision": args.precision.float().name(),
            "episodes": stats.episodes, "first_seed": args.first_seed,
            "mean": stats.mean, "std": stats.std, "min": stats.min, "max": stats.max,
        });
        println!("{json}");
    } else {
        for (i, f) in policy.formulas().iter().enumerate() {
            println!("a{} = {f}", i + 1);
        }
        println!(
            "{} {}: {} episodes from seed {}: mean {:.3}  std {:.3}  min {:.3}  max {:.3}",
            registration.qualified_id(),
            args.precision.float().name(),
            stats.episodes,
            args.first_seed,
            stats.mean,
            stats.std,
            stats.min,
            stats.max
        );
    }
    Ok(())
}

fn rollout(args: RolloutArgs) -> Result<(), String> {
    let (policy, env_id) = load_policy(Some(&args.policy), args.env.as_deref(), &[])?;
    let registration = env::lookup(&env_id).map_err(|e| e.to_string())?;
    evaluate::check_fits(&policy, &registration).map_err(|e| e.to_string())?;
    let mut env: Box<dyn Env> = env::make(&env_id).map_err(|e| e.to_string())?;
    let float = args.precision.float();
    let bytes = match float {
        FloatType::F32 => policy.to_bytecode::<f32>(),
        FloatType::F64 => policy.to_bytecode::<f64>(),
    }
    .map_err(|e| format!("the policy cannot run in {}: {e}", float.name()))?;
    let spec = env.spec().clone();
    let mut csv = String::from("step");
    for i in 0..spec.observation_size {
        csv.push_str(&format!(",s{}", i + 1));
    }
    for i in 0..spec.action_size() {
        csv.push_str(&format!(",a{}", i + 1));
    }
    csv.push_str(",reward,terminated,truncated\n");
    let mut record = |t: usize, obs: &[f64], act: &[f64], step: &env::Step, _next: &[f64]| {
        csv.push_str(&t.to_string());
        for v in obs.iter().chain(act) {
            csv.push_str(&format!(",{v:?}"));
        }
        csv.push_str(&format!(",{:?},{},{}\n", step.reward, step.terminated, step.truncated));
    };
    let episode = match float {
        FloatType::F32 => {
            let p = dsp_runtime::Policy::<f32>::decode(&bytes).map_err(|e| e.to_string())?;
            run_episode(env.as_mut(), &mut RuntimeController::new(p), args.seed, &mut record)
        }
        FloatType::F64 => {
            let p = dsp_runtime::Policy::<f64>::decode(&bytes).map_err(|e| e.to_string())?;
            run_episode(env.as_mut(), &mut RuntimeController::new(p), args.seed, &mut record)
        }
    };
    output::write_text(&args.csv, &csv)?;
    println!(
        "{} steps, return {:.3}{}; wrote {}",
        episode.steps,
        episode.total_reward,
        if episode.terminated { ", terminated" } else { "" },
        args.csv.display()
    );
    Ok(())
}

fn envs() {
    println!("{:<44} {:>4} {:>8} {:>6}  {:<11} summary", "id", "obs", "actions", "steps", "reference");
    for r in env::registry() {
        match r.make() {
            Some(e) => {
                let s = e.spec();
                let bounds: Vec<String> = s.action_bounds.iter().map(|(lo, hi)| format!("[{lo}, {hi}]")).collect();
                println!(
                    "{:<44} {:>4} {:>8} {:>6}  {:<11} {}; actions in {}",
                    r.qualified_id(),
                    s.observation_size,
                    s.action_size(),
                    s.max_episode_steps,
                    s.reference.name(),
                    s.summary,
                    bounds.join(" ")
                );
            }
            None => println!("{:<44} (needs `--features {}`)", r.qualified_id(), r.feature.unwrap_or("?")),
        }
    }
}

fn stability(args: StabilityArgs) -> Result<(), String> {
    use dsp_train::stability::{Eigenvalue, Linearization, analyze, phase_portrait};
    let (policy, env_id) = load_policy(args.policy.as_deref(), args.env.as_deref(), &args.expr)?;
    let a = analyze(&policy, &env_id).map_err(|e| e.to_string())?;
    let portrait = match &args.portrait {
        Some(path) => {
            if args.grid < 2 || args.grid > 400 {
                return Err("--grid: must be 2 to 400".into());
            }
            let p = phase_portrait(&policy, &env_id, args.grid).map_err(|e| e.to_string())?;
            let marker = (a.equilibrium[if a.equilibrium.len() == 4 { 2 } else { 0 }], 0.0);
            let png = dsp_train::plot::grid_map(
                p.axes[0],
                p.axes[1],
                &p.cells,
                marker,
                p.criterion.split(' ').next().unwrap_or(""),
            );
            output::write_bytes(path, &png)?;
            Some((p, path.clone()))
        }
        None => None,
    };
    let eig = |l: &Linearization| -> Vec<serde_json::Value> {
        l.eigenvalues.iter().map(|e: &Eigenvalue| serde_json::json!([e.re, e.im])).collect()
    };
    if args.json {
        let mut json = serde_json::json!({
            "env": env_id,
            "policy": policy.formulas(),
            "state": dsp_train::stability::Model::state_names(&a.model),
            "equilibrium": a.equilibrium,
            "equilibrium_description": a.equilibrium_description,
            "raw_action": a.raw_action, "action": a.action, "saturated": a.saturated,
            "residual": a.residual,
            "uncontrolled": {"jacobian": a.uncontrolled.jacobian, "eigenvalues": eig(&a.uncontrolled), "verdict": a.uncontrolled.verdict.name()},
            "controlled": {"jacobian": a.controlled.jacobian, "eigenvalues": eig(&a.controlled),
                "verdict": if a.at_equilibrium() { Some(a.controlled.verdict.name()) } else { None }},
        });
        if let Some(s) = &a.shifted {
            json["shifted_equilibrium"] = serde_json::json!({
                "state": s.state, "action": s.action,
                "controlled": {"jacobian": s.controlled.jacobian, "eigenvalues": eig(&s.controlled), "verdict": s.controlled.verdict.name()},
            });
        }
        if let Some((p, path)) = &portrait {
            json["portrait"] = serde_json::json!({"file": path.display().to_string(), "criterion": p.criterion, "fraction": p.fraction()});
        }
        println!("{json}");
        return Ok(());
    }
    let names = dsp_train::stability::Model::state_names(&a.model);
    println!("{env_id}: a = {}", policy.formulas()[0]);
    let state: Vec<String> = names.iter().zip(&a.equilibrium).map(|(n, v)| format!("{n} = {v:.6}")).collect();
    println!("equilibrium: {} ({})", a.equilibrium_description, state.join(", "));
    println!(
        "action there: {:.6}{}",
        a.action,
        if a.saturated && !a.raw_action.is_finite() {
            format!(
                " (raw {}: not finite, so the action is 0 (docs/semantics.md); the expression has no derivative here, so the linearization is the open loop's and says nothing about the policy's feedback nearby)",
                a.raw_action
            )
        } else if a.saturated {
            format!(
                " (raw {:.6}: saturated, the clip holds it constant so the policy gives no feedback to first order)",
                a.raw_action
            )
        } else {
            String::new()
        }
    );
    if !a.at_equilibrium() {
        println!(
            "note: under the policy this is not an equilibrium (dx/dt = {:?}); the linearization there describes the flow, not stability",
            a.residual
        );
    }
    let show = |label: &str, l: &Linearization, judged: bool| {
        let values: Vec<String> = l
            .eigenvalues
            .iter()
            .map(|e| {
                if e.im == 0.0 {
                    format!("{:.6}", e.re)
                } else {
                    format!("{:.6} {} {:.6}i", e.re, if e.im < 0.0 { '-' } else { '+' }, e.im.abs())
                }
            })
            .collect();
        let verdict = if judged { l.verdict.name() } else { "no verdict: not an equilibrium" };
        println!("{label:<13} eigenvalues {}  => {verdict}", values.join(", "));
    };
    show("uncontrolled", &a.uncontrolled, true);
    show("with policy", &a.controlled, a.at_equilibrium());
    match &a.shifted {
        Some(s) => {
            let state: Vec<String> = names.iter().zip(&s.state).map(|(n, v)| format!("{n} = {v:.6}")).collect();
            println!("the closed loop's equilibrium nearby: {} (action {:.6})", state.join(", "), s.action);
            show("there", &s.controlled, true);
        }
        None if !a.at_equilibrium() => {
            println!("the closed loop has no equilibrium within 0.5 of it (Newton's method)")
        }
        None => {}
    }
    if let Some((p, path)) = portrait {
        println!(
            "phase portrait: {:.1}% of a {}x{} grid of initial conditions {}; wrote {}",
            100.0 * p.fraction(),
            args.grid,
            args.grid,
            p.criterion,
            path.display()
        );
    }
    Ok(())
}

fn bench(args: BenchArgs) -> Result<(), String> {
    output::bench(&args.env)
}
