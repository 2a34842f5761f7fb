//! `dsp-train eval` and `dsp-train rollout`: a policy's returns on held-out seeds, one
//! episode's trajectory; and reading the policy either takes.

use std::path::{Path, PathBuf};

use clap::{Args, ValueEnum};
use dsp_codegen::{Expr, FloatType, PolicyFile};
use dsp_train::env::{self, Env};
use dsp_train::evaluate;
use dsp_train::rollout::{ReturnStats, RuntimeController, run_episode};

use super::{CommandResult, Failure, Outcome, files};

#[derive(Clone, Copy, ValueEnum)]
pub enum Precision {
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

/// The policy a command takes: a policy.json, or expressions for an environment.
#[derive(Args)]
pub struct PolicySource {
    /// A policy.json (or give --env and --expr).
    #[arg(required_unless_present = "expr", conflicts_with = "expr")]
    policy: Option<PathBuf>,
    /// Environment: the policy's own by default.
    #[arg(long)]
    env: Option<String>,
    /// One infix expression per action dimension, e.g. "10*s3 + s4".
    #[arg(long, requires = "env", allow_hyphen_values = true)]
    expr: Vec<String>,
}

impl PolicySource {
    /// The policy and the environment it is for.
    pub fn load(&self) -> Result<(PolicyFile, String), Failure> {
        load_policy(self.policy.as_deref(), self.env.as_deref(), &self.expr)
    }
}

#[derive(Args)]
pub struct EvalArgs {
    #[command(flatten)]
    source: PolicySource,
    /// Episodes, on seeds first-seed, first-seed + 1, ...
    #[arg(long, default_value_t = 1000, allow_negative_numbers = true)]
    episodes: usize,
    #[arg(long, default_value_t = 0, allow_negative_numbers = true)]
    first_seed: u64,
    /// Evaluate in f32 as an f32 firmware would.
    #[arg(long, value_enum, default_value_t = Precision::F64)]
    precision: Precision,
    /// Print the statistics as JSON.
    #[arg(long)]
    json: bool,
    /// Also write each episode as a CSV row: seed, return, steps, terminated (to find the
    /// starts a policy loses).
    #[arg(long)]
    csv: Option<PathBuf>,
}

#[derive(Args)]
pub struct RolloutArgs {
    policy: PathBuf,
    #[arg(long, allow_negative_numbers = true)]
    seed: u64,
    /// Where to write the trajectory.
    #[arg(long)]
    csv: PathBuf,
    #[arg(long)]
    env: Option<String>,
    #[arg(long, value_enum, default_value_t = Precision::F64)]
    precision: Precision,
}

/// The policy to evaluate: a file, or expressions for an environment.
fn load_policy(
    path: Option<&Path>,
    env_override: Option<&str>,
    exprs: &[String],
) -> Result<(PolicyFile, String), Failure> {
    if let Some(path) = path {
        let text = std::fs::read_to_string(path).map_err(|e| format!("{}: {e}", path.display()))?;
        let policy = PolicyFile::from_json(&text).map_err(|e| format!("{}: {e}", path.display()))?;
        let env_id = match (env_override, &policy.env) {
            (Some(e), _) => e.to_string(),
            (None, Some(e)) => e.clone(),
            (None, None) => {
                return Err(format!("{}: the policy names no environment; give --env", path.display()).into());
            }
        };
        return Ok((policy, env_id));
    }
    let env_id = env_override.unwrap_or_default().to_string();
    let spec = env::make(&env_id)?.spec().clone();
    if exprs.len() != spec.action_size() {
        return Err(format!(
            "{} has {} action dimensions: give --expr once for each",
            spec.qualified_id(),
            spec.action_size()
        )
        .into());
    }
    let actions = exprs
        .iter()
        .enumerate()
        .map(|(i, text)| {
            dsp_codegen::infix::parse(text, spec.observation_size).map_err(|e| {
                format!(
                    "--expr {} {}: {e}",
                    i + 1,
                    dsp_codegen::infix::excerpt(text, dsp_codegen::infix::EXCERPT_CHARS)
                )
            })
        })
        .collect::<Result<Vec<Expr>, String>>()?;
    let policy =
        PolicyFile::new(Some(spec.qualified_id()), spec.observation_size, spec.action_bounds.clone(), actions)?;
    Ok((policy, env_id))
}

pub fn eval(args: EvalArgs) -> CommandResult {
    let (policy, env_id) = args.source.load()?;
    let registration = env::lookup(&env_id)?;
    let limit = dsp_train::config::LIMITS.episodes;
    if args.episodes == 0 || args.episodes > limit {
        return Err(format!("--episodes {}: must be 1 to {limit}", args.episodes).into());
    }
    let seeds: Vec<u64> = dsp_train::config::seed_range("--first-seed", args.first_seed, args.episodes)?.collect();
    if let Some(path) = &args.csv {
        files::check_output_path("--csv", path)?;
    }
    let episodes = evaluate::episodes(&policy, &registration, &seeds, args.precision.float())?;
    let returns: Vec<f64> = episodes.iter().map(|e| e.total_reward).collect();
    let stats = ReturnStats::of(&returns);
    if args.json {
        let json = serde_json::json!({
            "env": registration.qualified_id(),
            "policy": policy.formulas(),
            "precision": args.precision.float().name(),
            "episodes": stats.episodes, "first_seed": args.first_seed,
            "mean": stats.mean, "std": stats.std, "min": stats.min, "max": stats.max,
        });
        say!("{json}");
    } else {
        for (i, f) in policy.formulas().iter().enumerate() {
            say!("a{} = {f}", i + 1);
        }
        say!(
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
    // After the statistics are printed, so that a failed write loses only the rows.
    if let Some(path) = &args.csv {
        let mut csv = String::from("seed,return,steps,terminated\n");
        for (seed, e) in seeds.iter().zip(&episodes) {
            csv.push_str(&format!("{seed},{:?},{},{}\n", e.total_reward, e.steps, e.terminated));
        }
        files::write_text(path, &csv)?;
    }
    Ok(Outcome::Done)
}

pub fn rollout(args: RolloutArgs) -> CommandResult {
    let (policy, env_id) = load_policy(Some(&args.policy), args.env.as_deref(), &[])?;
    let registration = env::lookup(&env_id)?;
    evaluate::check_fits(&policy, &registration)?;
    let mut env: Box<dyn Env> = env::make(&env_id)?;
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
            let p = dsp_runtime::Policy::<f32>::decode(&bytes)?;
            run_episode(env.as_mut(), &mut RuntimeController::new(p), args.seed, &mut record)
        }
        FloatType::F64 => {
            let p = dsp_runtime::Policy::<f64>::decode(&bytes)?;
            run_episode(env.as_mut(), &mut RuntimeController::new(p), args.seed, &mut record)
        }
    };
    files::write_text(&args.csv, &csv)?;
    say!(
        "{} steps, return {:.3}{}; wrote {}",
        episode.steps,
        episode.total_reward,
        if episode.terminated { ", terminated" } else { "" },
        args.csv.display()
    );
    Ok(Outcome::Done)
}
