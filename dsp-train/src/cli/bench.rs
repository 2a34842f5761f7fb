//! `dsp-train bench`: a fixed short workload, its figures printed.

use clap::Args;

use super::{CommandResult, Outcome};

#[derive(Args)]
pub struct BenchArgs {
    /// Environment of the search workload.
    #[arg(long, default_value = "Pendulum-v0")]
    env: String,
}

pub fn run(args: BenchArgs) -> CommandResult {
    let figures = dsp_train::bench::run(&args.env)?;
    say!("{figures}");
    Ok(Outcome::Done)
}
