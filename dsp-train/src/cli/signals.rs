//! SIGINT, SIGTERM and SIGHUP: the first asks the search to stop at the next iteration (or the
//! next step after the runs) and write what it has; a second SIGINT or SIGTERM ends the process
//! at once.
//!
//! A batch scheduler sends SIGTERM before it kills a job, and a closed terminal sends SIGHUP:
//! both get what Ctrl-C gets. A hangup often arrives twice (from the kernel to the foreground
//! group, and from the shell to its jobs), so SIGHUP never forces the immediate exit.

use std::sync::Arc;
use std::sync::atomic::{AtomicBool, AtomicUsize, Ordering};

use signal_hook::consts::{SIGHUP, SIGINT, SIGTERM};

/// The stop request, set by the first signal.
#[derive(Clone)]
pub struct StopRequest {
    requested: Arc<AtomicBool>,
    signal: Arc<AtomicUsize>,
}

impl StopRequest {
    /// Installs the handlers for the life of the process.
    pub fn install() -> Result<StopRequest, String> {
        let stop = StopRequest { requested: Arc::new(AtomicBool::new(false)), signal: Arc::new(AtomicUsize::new(0)) };
        for signal in [SIGINT, SIGTERM, SIGHUP] {
            let fail = |e: std::io::Error| format!("cannot handle signal {signal}: {e}");
            // The order matters: the shutdown handler runs first and sees the flag still unset
            // on the first signal; the second signal finds it set and exits.
            if signal != SIGHUP {
                signal_hook::flag::register_conditional_shutdown(
                    signal,
                    i32::from(exit_status(signal)),
                    Arc::clone(&stop.requested),
                )
                .map_err(fail)?;
            }
            signal_hook::flag::register_usize(signal, Arc::clone(&stop.signal), signal as usize).map_err(fail)?;
            signal_hook::flag::register(signal, Arc::clone(&stop.requested)).map_err(fail)?;
        }
        Ok(stop)
    }

    pub fn requested(&self) -> bool {
        self.requested.load(Ordering::SeqCst)
    }

    /// The signal that asked to stop (0 before one did).
    pub fn signal(&self) -> i32 {
        self.signal.load(Ordering::SeqCst) as i32
    }

    /// The signal's name, for messages.
    pub fn signal_name(&self) -> &'static str {
        match self.signal() {
            SIGINT => "SIGINT",
            SIGTERM => "SIGTERM",
            SIGHUP => "SIGHUP",
            _ => "a signal",
        }
    }
}

/// For an MPI worker rank: SIGINT, SIGTERM and SIGHUP are noted and otherwise ignored, so that
/// the worker goes on scoring until rank 0, which got the same signal, has written what it
/// has and tells it to stop.
#[cfg(feature = "mpi")]
pub fn ignore_in_worker() -> Result<(), String> {
    let noted = Arc::new(AtomicBool::new(false));
    for signal in [SIGINT, SIGTERM, SIGHUP] {
        signal_hook::flag::register(signal, Arc::clone(&noted))
            .map_err(|e| format!("cannot handle signal {signal}: {e}"))?;
    }
    Ok(())
}

/// The exit status of a process stopped by `signal`: 128 + its number, as shells report it
/// (130 after Ctrl-C).
pub fn exit_status(signal: i32) -> u8 {
    u8::try_from(128 + signal).unwrap_or(128)
}
