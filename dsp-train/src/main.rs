//! `dsp-train`: search for symbolic policies, evaluate them, record their trajectories.
//!
//! This file parses the arguments and maps each command's outcome to an exit code; each
//! command lives in its own module under `cli/`, a thin layer over the library.

use std::process::ExitCode;

use clap::{Parser, Subcommand};

#[macro_use]
mod cli;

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
    Search(cli::search::SearchArgs),
    /// Mean, std, min and max return of a policy over held-out seeds.
    Eval(cli::eval::EvalArgs),
    /// Record one episode of a policy as CSV.
    Rollout(cli::eval::RolloutArgs),
    /// List the environments with their sizes and bounds.
    Envs,
    /// Expressions per second and environment steps per second on a fixed short workload: the
    /// first round of the default configuration, or of the one given.
    Bench(cli::bench::BenchArgs),
    /// Local stability of the closed loop at the equilibrium: eigenvalues with and without the
    /// policy, and a phase portrait.
    Stability(cli::stability::StabilityArgs),
    /// A search's complexity front: the best expression at each complexity, on validation
    /// episodes; `--pick K -o FILE` writes one as a policy.json.
    Front(cli::front::FrontArgs),
    /// Fit a policy's constants again, with a budget of its own: CMA-ES from the constants it
    /// has, the result kept only if it does better on the fitting and validation episodes.
    Refit(cli::refit::RefitArgs),
}

/// `search`, on every rank under MPI: rank 0 searches, the others score for it.
#[cfg(feature = "mpi")]
fn search(args: cli::search::SearchArgs) -> cli::CommandResult {
    let mpi = cli::mpi::Mpi::initialize()?;
    let (rank, _) = mpi.rank_and_size();
    if rank > 0 {
        cli::signals::ignore_in_worker()?;
        cli::mpi::worker(&args.pool()?);
        return Ok(cli::Outcome::Done);
    }
    // MPI is finalized after the search, once the workers have been told to stop.
    let result = cli::search::run(args);
    drop(mpi);
    result
}

#[cfg(not(feature = "mpi"))]
fn search(args: cli::search::SearchArgs) -> cli::CommandResult {
    cli::search::run(args)
}

fn main() -> ExitCode {
    let cli = match Cli::try_parse() {
        Ok(cli) => cli,
        // --help and --version go to stdout with status 0; usage errors print clap's whole
        // message (which argument, the usage line) and exit with 2.
        Err(e) => {
            let _ = e.print();
            return ExitCode::from(if e.use_stderr() { cli::EXIT_USAGE } else { 0 });
        }
    };
    let result = match cli.command {
        Command::Search(a) => search(a),
        Command::Eval(a) => cli::eval::eval(a),
        Command::Rollout(a) => cli::eval::rollout(a),
        Command::Envs => cli::envs::run(),
        Command::Bench(a) => cli::bench::run(a),
        Command::Stability(a) => cli::stability::run(a),
        Command::Front(a) => cli::front::run(a),
        Command::Refit(a) => cli::refit::run(a),
    };
    match result {
        Ok(cli::Outcome::Done) => ExitCode::SUCCESS,
        Ok(cli::Outcome::Interrupted(signal)) => ExitCode::from(cli::signals::exit_status(signal)),
        Err(message) => {
            tell!("dsp-train: {message}");
            ExitCode::FAILURE
        }
    }
}
