//! The commands of `dsp-train`, one module each: parse, validate, call the library, print.
//! Only this layer touches files, the terminal and signals.

pub mod bench;
pub mod envs;
pub mod eval;
pub mod files;
pub mod progress;
pub mod search;
pub mod signals;
pub mod stability;

/// Exit status of a usage error (clap's convention).
pub const EXIT_USAGE: u8 = 2;

/// How a command that did not fail ended.
pub enum Outcome {
    Done,
    /// Stopped by this signal after writing what it had (exit status 128 + signal).
    Interrupted(i32),
}

/// The result of a command: its outcome, or the one-line message of what went wrong.
pub type CommandResult = Result<Outcome, String>;
