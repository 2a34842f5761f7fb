//! The commands of `dsp-train`, one module each: parse, validate, call the library, print.
//! Only this layer touches files, the terminal and signals.

/// `println!` that cannot panic: a closed pipe or a hung-up terminal (after SIGHUP) must not
/// turn an orderly stop into a crash, so a failed write of a message is dropped.
macro_rules! say {
    ($($arg:tt)*) => {{
        use std::io::Write as _;
        let _ = writeln!(std::io::stdout(), $($arg)*);
    }};
}

/// `eprintln!` that cannot panic, for the same reason as [`say!`].
macro_rules! tell {
    ($($arg:tt)*) => {{
        use std::io::Write as _;
        let _ = writeln!(std::io::stderr(), $($arg)*);
    }};
}

pub mod bench;
pub mod envs;
pub mod eval;
pub mod files;
pub mod front;
#[cfg(feature = "mpi")]
pub mod mpi;
pub mod progress;
pub mod refit;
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

/// What went wrong in a command: a library's typed error or the command's own message, printed
/// as one line. `?` takes either (`String` converts too), so commands add context where the
/// library's message lacks it and pass the library's error on as it is otherwise.
pub type Failure = Box<dyn std::error::Error>;

/// The result of a command: its outcome, or what went wrong.
pub type CommandResult = Result<Outcome, Failure>;
