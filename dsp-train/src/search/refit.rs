//! A finished policy's constants fitted again, with a budget of their own: the search's last
//! step ([`Search::finish`]) run alone, on a policy.json rather than on a round's finalists.
//!
//! Constant optimization is the one step of a search whose budget a user most often wants to
//! change after the fact (docs/training.md, "Constant optimization"), and a resumed search keeps
//! its configuration; this starts CMA-ES from the constants the policy has, and keeps the result
//! only on the search's terms: better on the fitting episodes and on the validation episodes.

use dsp_codegen::PolicyFile;

use super::run::{Observer, Stage};
use super::{Readable, Search, SearchError, constants, evaluation_of};
use crate::config::SearchConfig;
use crate::env::Registration;
use crate::hybrid::Hybrid;
use crate::rollout::ReturnStats;

/// The outcome of [`refit`].
#[derive(Clone, Debug)]
pub struct Refitted {
    /// The policy after the refit: the fitted constants if they were kept, else the policy as
    /// given; its provenance has the refit appended to `refits`.
    pub policy: PolicyFile,
    /// Whether the fitted constants were kept.
    pub improved: bool,
    /// Mean return on the fitting episodes, before and after.
    pub fitting: (f64, f64),
    /// Mean return on the validation episodes, before and after.
    pub validation: (f64, f64),
    /// Objective evaluations CMA-ES spent.
    pub evaluations: usize,
    /// Held-out returns of the policy as given.
    pub heldout_before: ReturnStats,
    /// Held-out returns of the result (the same as `heldout_before` when nothing was kept).
    pub heldout_after: ReturnStats,
    /// The result's readable rewrite, when one keeps its validation mean.
    pub readable: Option<Readable>,
}

/// Fits the constants of every expression of `policy` (for the environment `registration`)
/// together, by CMA-ES from the constants it has, under `config`: its `constant_optimization`
/// (evaluations, episodes, step), `train_seed` (the fitting episodes' first seed), `seed` (CMA-ES's)
/// and `validation`. Reports each step to `observer`; `None` if it asked to stop (nothing is
/// half done: a second call redoes it all).
pub fn refit(
    policy: &PolicyFile,
    registration: Registration,
    config: SearchConfig,
    observer: &dyn Observer,
) -> Result<Option<Refitted>, SearchError> {
    let search = Search::round(registration, config, Hybrid::of_policy(policy), 0)?;
    let c = &search.config;
    if observer.should_stop() {
        return Ok(None);
    }
    let validation_before = search.validation_mean(policy)?;
    let Some(fit) = search.fit_constants(policy, validation_before, 0, 1, observer)? else { return Ok(None) };
    let improved = fit.optimized.improved;
    let mut result = if improved { constants::with_fitted(policy, &fit.optimized.exprs) } else { policy.clone() };
    if observer.should_stop() {
        return Ok(None);
    }
    observer.stage(Stage::HeldOut { episodes: c.evaluation.episodes });
    let heldout_before = search.heldout(policy)?;
    let heldout_after = if improved {
        observer.stage(Stage::HeldOutOptimized { episodes: c.evaluation.episodes });
        search.heldout(&result)?
    } else {
        heldout_before
    };
    let validation_after = if improved { fit.validation.1 } else { validation_before };
    if observer.should_stop() {
        return Ok(None);
    }
    let readable = search.readable(&result, validation_after, observer)?;
    let record = serde_json::json!({
        "episodes": c.constant_optimization.episodes,
        "first_seed": c.train_seed,
        "seed": c.seed,
        "budget": c.constant_optimization.evaluations,
        "step": c.constant_optimization.step,
        "evaluations": fit.optimized.evaluations,
        "train_reward_before": fit.optimized.before,
        "train_reward_after": fit.optimized.after,
        "validation_episodes": c.validation.episodes,
        "validation_first_seed": c.validation.first_seed,
        "validation_before": validation_before,
        "validation_after": fit.validation.1,
        "improved": improved,
        "expressions_before": policy.formulas(),
        "heldout_before": heldout_before.mean,
    });
    let mut provenance = result.provenance.take().unwrap_or_else(|| dsp_codegen::Provenance {
        dsp_version: env!("CARGO_PKG_VERSION").into(),
        config: serde_json::to_value(c).ok(),
        ..Default::default()
    });
    // "Before constant optimization" is the expression as found; a policy without that record
    // (written by hand) had no fit before this one.
    if provenance.heldout_before_constant_optimization.is_none() {
        provenance.heldout_before_constant_optimization = Some(evaluation_of(&heldout_before, c));
    }
    provenance.heldout = Some(evaluation_of(&heldout_after, c));
    let refits = provenance.extra.entry("refits".to_string()).or_insert_with(|| serde_json::json!([]));
    match refits.as_array_mut() {
        Some(list) => list.push(record),
        None => *refits = serde_json::json!([record]),
    }
    match &readable {
        Some(r) => {
            provenance.extra.insert("readable".into(), r.record());
        }
        // The old rewrite rounded the old constants.
        None if improved => {
            provenance.extra.remove("readable");
        }
        None => {}
    }
    result.provenance = Some(provenance);
    Ok(Some(Refitted {
        policy: result,
        improved,
        fitting: (fit.optimized.before, fit.optimized.after),
        validation: (validation_before, validation_after),
        evaluations: fit.optimized.evaluations,
        heldout_before,
        heldout_after,
        readable,
    }))
}
