//! `dsp-train bench`: a fixed short workload, its figures printed.

use std::path::{Path, PathBuf};

use clap::Args;
use dsp_train::config::{Overrides, SearchConfig};
use dsp_train::env;

use super::search::{load_anchor, read_anchor_file, read_config_file, thread_pool};
use super::{CommandResult, Outcome};

#[derive(Args)]
pub struct BenchArgs {
    /// Environment of the search workload.
    #[arg(long, default_value = "Pendulum-v0")]
    env: String,
    /// JSON file with configuration values for the benched round (see docs/training.md), e.g.
    /// the stall rule. The workload's size is the bench's own: its restarts, budget and batch
    /// size replace the file's; constant optimization and early stopping are off.
    #[arg(long)]
    config: Option<PathBuf>,
    /// Multi-action: the dimensions in search order, every one not fixed; the bench runs the
    /// round of the first, e.g. `3,1,2`.
    #[arg(long)]
    order: Option<String>,
    /// Multi-action: fix a dimension, `DIM=anchor`, `DIM=zero` or `DIM=EXPR` (repeatable): to
    /// bench a later round of a search, fix the dimensions found before it.
    #[arg(long, allow_hyphen_values = true)]
    fix: Vec<String>,
    /// Multi-action: the anchor for the dimensions not yet symbolic: `builtin` (the shipped
    /// one), `none` (zeros), or a dsp-anchor-mlp/1 file.
    #[arg(long)]
    anchor: Option<String>,
    /// Worker threads of the search part, at least 1 (default: one per core); the steps per
    /// second are measured on one.
    #[arg(long, allow_negative_numbers = true)]
    threads: Option<usize>,
}

pub fn run(args: BenchArgs) -> CommandResult {
    env::lookup(&args.env)?;
    let file = read_config_file(args.config.as_deref())?;
    let flags = Overrides {
        anchor: args.anchor.clone(),
        order: args.order.clone(),
        fix: args.fix.clone(),
        ..Default::default()
    };
    let config = SearchConfig::resolve(&args.env, file.as_ref().map(|(n, t)| (n.as_str(), t.as_str())), &flags)?;
    // A user's anchor file is read where `search` reads it, and used in place.
    let given = read_anchor_file(&config.anchoring.anchor, args.anchor.is_some(), args.config.as_deref())?;
    let spec = env::make(&args.env)?.spec().clone();
    let anchor =
        load_anchor(&config.anchoring.anchor, given.as_deref(), &spec, Path::new(""))?.map(|(anchor, _)| anchor);
    let figures = thread_pool(args.threads)?.install(|| dsp_train::bench::run(&args.env, &config, anchor))?;
    say!("{figures}");
    Ok(Outcome::Done)
}
