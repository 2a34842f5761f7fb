//! `dsp-train refit`: a policy's constants fitted again with a budget of its own, under the
//! configuration its search recorded (or the environment's defaults), written as a new
//! policy.json.

use std::path::PathBuf;

use clap::Args;
use dsp_train::config::SearchConfig;
use dsp_train::env;
use dsp_train::evaluate;
use dsp_train::search::refit;

use super::eval::PolicySource;
use super::progress::StageProgress;
use super::search::{read_config_file, thread_pool};
use super::signals::StopRequest;
use super::{CommandResult, Outcome, files};

#[derive(Args)]
pub struct RefitArgs {
    #[command(flatten)]
    source: PolicySource,
    /// Where to write the result (written whether or not the fit improved; its provenance
    /// says which).
    #[arg(short = 'o', long = "output")]
    output: PathBuf,
    /// Objective evaluations CMA-ES may spend (each one the mean over the fitting episodes).
    #[arg(long, allow_negative_numbers = true)]
    evaluations: Option<usize>,
    /// Fitting episodes per evaluation, on the training seeds.
    #[arg(long, allow_negative_numbers = true)]
    episodes: Option<usize>,
    /// CMA-ES's initial step, relative to each constant (default: the search's recorded one,
    /// else 0.3).
    #[arg(long, allow_negative_numbers = true)]
    step: Option<f64>,
    /// CMA-ES's seed (default: the search's).
    #[arg(long, allow_negative_numbers = true)]
    seed: Option<u64>,
    /// JSON file with configuration values over the recorded ones (see docs/training.md).
    #[arg(long)]
    config: Option<PathBuf>,
    /// Worker threads, at least 1 (default: one per core). Results do not depend on it.
    #[arg(long, allow_negative_numbers = true)]
    threads: Option<usize>,
}

pub fn run(args: RefitArgs) -> CommandResult {
    let (policy, env_id) = args.source.load()?;
    let registration = env::lookup(&env_id)?;
    evaluate::check_fits(&policy, &registration)?;
    // The configuration the policy's search recorded, over the environment's defaults (a
    // recording from an older dsp may lack newer fields); then the config file, then the flags.
    let mut config = SearchConfig::for_env(&env_id);
    if let Some(recorded) = policy.provenance.as_ref().and_then(|p| p.config.as_ref()) {
        config = config
            .merge_json(&recorded.to_string())
            .map_err(|e| format!("the policy's recorded configuration (provenance.config): {e}"))?;
    }
    if let Some((name, text)) = read_config_file(args.config.as_deref())? {
        config = config.merge_json(&text).map_err(|e| format!("{name}: {e}"))?;
    }
    if let Some(n) = args.evaluations {
        config.constant_optimization.evaluations = n;
    }
    if let Some(n) = args.episodes {
        config.constant_optimization.episodes = n;
    }
    if let Some(step) = args.step {
        config.constant_optimization.step = step;
    }
    if let Some(seed) = args.seed {
        config.seed = seed;
    }
    config.constant_optimization.enabled = true;
    config.validate().map_err(|e| format!("config: {e}"))?;
    files::check_output_path("--output", &args.output)?;
    let pool = thread_pool(args.threads)?;
    let stop = StopRequest::install()?;
    let progress = StageProgress::new(&stop);
    let co = &config.constant_optimization;
    tell!(
        "refit: {} on {} fitting episodes from seed {}, at most {} evaluations from step {}; kept only if better there and on {} validation episodes",
        registration.qualified_id(),
        co.episodes,
        config.train_seed,
        co.evaluations,
        co.step,
        config.validation.episodes
    );
    let result = pool.install(|| refit::refit(&policy, registration, config.clone(), &progress));
    progress.finish();
    let Some(refitted) = result? else {
        tell!("stopped by {}: nothing written", stop.signal_name());
        return Ok(Outcome::Interrupted(stop.signal()));
    };
    files::write_text(&args.output, &refitted.policy.to_json())?;
    for (i, formula) in refitted.policy.formulas().iter().enumerate() {
        say!("a{} = {formula}", i + 1);
    }
    let (f0, f1) = refitted.fitting;
    let (v0, v1) = refitted.validation;
    let (h0, h1) = (&refitted.heldout_before, &refitted.heldout_after);
    say!(
        "{}: {} evaluations; fitting {f0:.3} -> {f1:.3}, validation {v0:.3} -> {v1:.3}",
        if refitted.improved {
            "kept the fitted constants"
        } else if f1 > f0 {
            "kept the constants it had (the fit did better on the fitting episodes, not on validation)"
        } else {
            "kept the constants it had (CMA-ES found nothing better on the fitting episodes)"
        },
        refitted.evaluations
    );
    say!(
        "held-out, {} episodes from seed {}: mean {:.3} (std {:.3}) -> {:.3} (std {:.3})",
        h1.episodes,
        config.evaluation.first_seed,
        h0.mean,
        h0.std,
        h1.mean,
        h1.std
    );
    if let Some(r) = &refitted.readable {
        let texts: Vec<String> = r.actions.iter().map(dsp_codegen::infix::print).collect();
        say!("readable ({} digits, validation {:.3}): {}", r.digits, r.validation, texts.join("; "));
    }
    say!("wrote {}", args.output.display());
    Ok(Outcome::Done)
}
