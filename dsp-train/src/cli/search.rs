//! `dsp-train search`: a new search into a run directory, or `--resume` of one.
//!
//! Everything the flags, the config file and the directory say is checked before the first
//! file is written (docs/training.md, "Run directories"): a new search refuses a directory that
//! holds files unless `--force`, and a resumed one keeps the configuration it started with
//! (only `--budget` may be raised).

use std::path::{Path, PathBuf};
use std::sync::Arc;
use std::time::Instant;

use clap::Args;
use dsp_train::anchor::MlpAnchor;
use dsp_train::config::SearchConfig;
use dsp_train::env;
use dsp_train::search::Search;
use dsp_train::search::anchoring::{self, Plan, RoundRecord};
use dsp_train::search::run::RunState;

use super::progress::{RunProgress, StageProgress};
use super::signals::StopRequest;
use super::{CommandResult, Outcome, files};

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
    /// With --resume it may be raised: the runs continue to the new budget.
    #[arg(long, allow_negative_numbers = true)]
    budget: Option<usize>,
    /// Independent restarts; the best is kept.
    #[arg(long, allow_negative_numbers = true)]
    restarts: Option<usize>,
    /// Worker threads, at least 1 (default: one per core). Results do not depend on it.
    #[arg(long, allow_negative_numbers = true)]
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

fn thread_pool(threads: Option<usize>) -> Result<rayon::ThreadPool, String> {
    let threads = match threads {
        Some(0) => return Err("--threads 0: give at least 1, or leave it out for one thread per core".into()),
        Some(n) => n,
        // rayon's 0: one per core.
        None => 0,
    };
    rayon::ThreadPoolBuilder::new().num_threads(threads).build().map_err(|e| format!("thread pool: {e}"))
}

/// A search as the arguments and the directory define it, checked throughout.
struct Setup {
    env_id: String,
    out: PathBuf,
    config: SearchConfig,
    /// The user's anchor file's text, to copy into the directory.
    anchor_file: Option<String>,
    resuming: bool,
    /// Whether config.json must be (re)written: always for a new search; on resume, when the
    /// budget was raised.
    write_config: bool,
}

/// A new search: the defaults for the environment, then the config file, then the flags.
fn new_search(args: &SearchArgs) -> Result<Setup, String> {
    let env_id = args.env.clone().unwrap_or_default();
    env::lookup(&env_id).map_err(|e| e.to_string())?;
    let mut config = SearchConfig::for_env(&env_id);
    if let Some(path) = &args.config {
        let text = std::fs::read_to_string(path).map_err(|e| format!("{}: {e}", path.display()))?;
        config = config.merge_json(&text).map_err(|e| format!("{}: {e}", path.display()))?;
    }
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
            config.anchoring.anchor = files::ANCHOR_FILE.to_string();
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
        let shown = dsp_cli::excerpt(fix, dsp_cli::EXCERPT_CHARS);
        let (dim, value) =
            fix.split_once('=').ok_or_else(|| format!("--fix {shown}: expected DIM=EXPR|anchor|zero"))?;
        let dim: usize = dim.trim().parse().map_err(|_| format!("--fix {shown}: {dim:?} is not a dimension number"))?;
        config.anchoring.fixed.insert(dim, value.trim().to_string());
    }
    let out = args.out.clone().unwrap_or_default();
    let occupants = files::occupants(&out)?;
    if !occupants.is_empty() && !args.force {
        let what = if occupants.iter().any(|n| n == "config.json") {
            "holds a search already: --resume it, or give --force to start over in it".to_string()
        } else {
            format!("is not empty ({}): give --force to write a search into it anyway", occupants.join(", "))
        };
        return Err(format!("--out {}: {what}", out.display()));
    }
    Ok(Setup { env_id, out, config, anchor_file, resuming: false, write_config: true })
}

/// A resumed search: the directory's configuration, which no flag may change but a budget raise.
fn resumed_search(args: &SearchArgs, dir: &Path) -> Result<Setup, String> {
    let (env_id, mut config) = files::read_config(dir)?;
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
    if args.no_constant_optimization && config.constant_optimization.enabled {
        return Err("--no-constant-optimization: a resumed search keeps its configuration (constant optimization on); start a new search to change it".into());
    }
    let mut write_config = false;
    if let Some(budget) = args.budget {
        if budget < config.budget {
            return Err(format!(
                "--budget {budget}: a resumed search's budget can only be raised (it is {})",
                config.budget
            ));
        }
        write_config = budget != config.budget;
        config.budget = budget;
    }
    Ok(Setup { env_id, out: dir.to_path_buf(), config, anchor_file: None, resuming: true, write_config })
}

pub fn run(args: SearchArgs) -> CommandResult {
    let setup = match &args.resume {
        Some(dir) => resumed_search(&args, dir)?,
        None => new_search(&args)?,
    };
    let Setup { env_id, out, mut config, anchor_file, resuming, write_config } = setup;
    let registration = env::lookup(&env_id).map_err(|e| e.to_string())?;
    let spec = env::make(&env_id).map_err(|e| e.to_string())?.spec().clone();
    config.validate_for(&spec).map_err(|e| format!("config: {e}"))?;
    let iterations = config.iterations();
    if config.budget % config.batch_size != 0 {
        eprintln!(
            "note: budget {} is not a multiple of the batch size {}: each restart samples {} expressions ({iterations} iterations)",
            config.budget,
            config.batch_size,
            iterations * config.batch_size
        );
        config.budget = iterations * config.batch_size;
    }
    let pool = thread_pool(args.threads)?;
    let anchor = load_anchor(&config.anchoring.anchor, anchor_file.as_deref(), &spec, &out)?;
    let plan = Plan::new(&spec, &config.anchoring, anchor).map_err(|e| format!("config: {e}"))?;
    let fingerprint = files::fingerprint(&spec.qualified_id(), &config);
    let n_rounds = plan.rounds.len();
    let mut rounds = if resuming { files::read_rounds(&out)? } else { Vec::new() };
    plan.after(&rounds).map_err(|e| format!("{}: {e}", out.join(files::ROUNDS_FILE).display()))?;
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
                    ));
                }
            }
        }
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
        files::write_config(&out, &spec.qualified_id(), &config)?;
    }
    let stop = StopRequest::install()?;

    // Threads are how the search runs, not what it finds: they are not part of the config.
    // Every round is recorded, the last one too; a search resumed after its last round only
    // has the final constant optimization left.
    let first = rounds.len().min(n_rounds - 1);
    for k in first..n_rounds {
        let dim = plan.rounds[k];
        let dir = files::round_dir(&out, k, dim, n_rounds);
        std::fs::create_dir_all(&dir).map_err(|e| format!("{}: {e}", dir.display()))?;
        let frame = plan.after(&rounds[..k.min(rounds.len())]).map_err(|e| e.to_string())?;
        let search = Search::round(registration, config.clone(), frame, dim).map_err(|e| e.to_string())?;
        if n_rounds > 1 {
            println!("round {}/{n_rounds}: dimension {} of {}", k + 1, dim + 1, spec.qualified_id());
        }
        let checkpoint = dir.join(files::CHECKPOINT_FILE);
        let mut states = if resuming && checkpoint.exists() {
            files::read_checkpoint(&dir, &fingerprint)?
        } else {
            search.initial_states()
        };
        // A resumed round's wall time includes what it spent before the interruption: restarts run
        // in lockstep, so each one's logged time is the round's.
        let spent_before: f64 = states.iter().filter_map(|s| s.log.last()).map(|l| l.seconds).fold(0.0, f64::max);
        let started = Instant::now();
        let label = if n_rounds > 1 { format!("round {}/{n_rounds} a{}  ", k + 1, dim + 1) } else { String::new() };
        let progress = RunProgress::new(&dir, &fingerprint, &stop, &states, &config, &search.library, label);
        pool.install(|| search.run(&mut states, &progress));
        progress.bar.finish_and_clear();
        if let Some(e) = progress.errors.lock().unwrap_or_else(|e| e.into_inner()).first() {
            return Err(e.clone());
        }
        files::write_checkpoint(&dir, &fingerprint, &states)?;
        files::write_records(&dir, &states, &search.library, true)?;
        let (restart, best) = search.best(&states).ok_or("stopped before any expression was evaluated")?;
        let best_expr = dsp_codegen::infix::print(&search.library.expr(&best.tokens));
        if stop.requested() {
            // The best so far stays on disk: the checkpoint and hall of fame of this round, the
            // rounds before it in rounds.json, and the policy itself once it is symbolic.
            if let Some(mut policy) = search.policy(&best.tokens) {
                policy.provenance = Some(interrupted_provenance(&config, best.reward));
                files::write_text(&out.join("policy.json"), &policy.to_json())?;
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
            return Ok(Outcome::Interrupted(stop.signal()));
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
            files::write_rounds(&out, &rounds)?;
        }
        if last {
            if !plan.ends_symbolic() {
                println!(
                    "a dimension is fixed to the anchor, so the policy is not fully symbolic: the result is the last hybrid in {}",
                    out.join(files::ROUNDS_FILE).display()
                );
                return Ok(Outcome::Done);
            }
            return finish(&search, &states, &rounds, &out, &pool, &spec, &stop);
        }
    }
    Ok(Outcome::Done)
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

/// Constant optimization of the whole policy, held-out evaluation, policy.json.
fn finish(
    search: &Search,
    states: &[RunState],
    rounds: &[RoundRecord],
    out: &Path,
    pool: &rayon::ThreadPool,
    spec: &env::EnvSpec,
    stop: &StopRequest,
) -> CommandResult {
    let started = Instant::now();
    let progress = StageProgress::new(stop);
    let finished = pool.install(|| search.finish_observed(states, &progress));
    progress.finish();
    let Some(finished) = finished.map_err(|e| e.to_string())? else {
        // Stopped before the final policy was complete: the expression found is the best so far.
        let (_, best) = search.best(states).ok_or("no expression was evaluated")?;
        if let Some(mut policy) = search.policy(&best.tokens) {
            policy.provenance = Some(interrupted_provenance(&search.config, best.reward));
            files::write_text(&out.join("policy.json"), &policy.to_json())?;
            eprintln!(
                "interrupted before constant optimization and the held-out evaluation finished: the expression found is in {}",
                out.join("policy.json").display()
            );
        }
        eprintln!("continue with --resume {}", out.display());
        return Ok(Outcome::Interrupted(stop.signal()));
    };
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
    files::write_text(&out.join("policy.json"), &policy.to_json())?;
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
    Ok(Outcome::Done)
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
