//! What a search shows while it runs, and the observer that checkpoints it and stops it.
//!
//! On a terminal: a progress bar, then a spinner per step after the runs. Elsewhere (a log
//! file, a batch job): a plain line per checkpoint and per step, since a bar draws nothing there.

use std::io::IsTerminal;
use std::path::{Path, PathBuf};
use std::sync::Mutex;
use std::sync::atomic::{AtomicBool, AtomicUsize, Ordering};
use std::time::{Duration, Instant};

use dsp_train::config::SearchConfig;
use dsp_train::search::library::Library;
use dsp_train::search::run::{Observer, RunState, Stage};
use indicatif::{ProgressBar, ProgressStyle};

use super::files;
use super::signals::StopRequest;

/// Tells once, on the first poll after a signal, that the search is stopping (above the bar, if
/// one is drawn).
fn announce_stop(stop: &StopRequest, announced: &AtomicBool, bar: &ProgressBar, what: &str) {
    if stop.requested() && !announced.swap(true, Ordering::SeqCst) {
        let again = if stop.signal_name() == "SIGHUP" { "" } else { " (send it again to quit at once)" };
        bar.suspend(|| tell!("dsp-train: {} received: stopping {what}{again}", stop.signal_name()));
    }
}

/// Reports a round's runs, writes their checkpoints, and answers a stop request.
pub struct RunProgress {
    pub bar: ProgressBar,
    terminal: bool,
    out: PathBuf,
    fingerprint: String,
    stop: StopRequest,
    announced: AtomicBool,
    /// The latest state of every restart, for checkpoints and the best-so-far policy.
    states: Mutex<Vec<Option<RunState>>>,
    iterations: usize,
    expressions: AtomicUsize,
    start: Instant,
    pub errors: Mutex<Vec<String>>,
    writing: Mutex<()>,
    library: Library,
    label: String,
}

impl RunProgress {
    pub fn new(
        dir: &Path,
        fingerprint: &str,
        stop: &StopRequest,
        states: &[RunState],
        config: &SearchConfig,
        library: &Library,
        label: String,
    ) -> RunProgress {
        let total: usize = states
            .iter()
            .filter(|s| !s.stopped_early)
            .map(|s| config.iterations() - s.iteration.min(config.iterations()))
            .sum();
        let terminal = std::io::stderr().is_terminal();
        let bar = if terminal { ProgressBar::new(total as u64) } else { ProgressBar::hidden() };
        bar.set_style(
            ProgressStyle::with_template(&format!(
                "{label}{{elapsed_precise}} [{{bar:30}}] {{pos}}/{{len}} it  {{msg}}"
            ))
            .unwrap_or_else(|_| ProgressStyle::default_bar()),
        );
        RunProgress {
            bar,
            terminal,
            out: dir.to_path_buf(),
            fingerprint: fingerprint.to_string(),
            stop: stop.clone(),
            announced: AtomicBool::new(false),
            states: Mutex::new(states.iter().cloned().map(Some).collect()),
            iterations: config.iterations(),
            expressions: AtomicUsize::new(0),
            start: Instant::now(),
            errors: Mutex::new(Vec::new()),
            writing: Mutex::new(()),
            library: library.clone(),
            label,
        }
    }

    fn rate(&self, state: &RunState) -> f64 {
        let done = self.expressions.load(Ordering::Relaxed);
        let per_iteration = state.log.last().map_or(0, |l| l.expressions / l.iteration.max(1));
        (done * per_iteration) as f64 / self.start.elapsed().as_secs_f64().max(1e-9)
    }

    fn best_text(&self, state: &RunState) -> String {
        match state.best() {
            Some(best) => {
                let formula = dsp_codegen::infix::print(&self.library.expr(&best.tokens));
                format!("best {:.2}  a = {formula}", best.reward)
            }
            None => "nothing scored yet".into(),
        }
    }
}

impl Observer for RunProgress {
    fn iteration(&self, state: &RunState, _library: &Library) {
        self.bar.inc(1);
        self.expressions.fetch_add(1, Ordering::Relaxed);
        if state.stopped_early {
            let left = self.iterations.saturating_sub(state.iteration) as u64;
            if let Some(length) = self.bar.length() {
                self.bar.set_length(length.saturating_sub(left));
            }
            let best = state.best().map_or(f64::NAN, |b| b.reward);
            self.bar.suspend(|| {
                tell!(
                    "{}restart {} stopped early after {} iterations: its best {best:.3} is the most the training episodes allow, and its front has not changed for {} iterations",
                    self.label,
                    state.restart,
                    state.iteration,
                    state.iteration - state.front_changed
                )
            });
        }
        if self.terminal {
            self.bar.set_message(format!(
                "{:.0} expr/s  restart {}  {}",
                self.rate(state),
                state.restart,
                self.best_text(state)
            ));
        }
    }

    fn checkpoint(&self, state: &RunState) {
        let all: Vec<RunState> = {
            let mut states = self.states.lock().unwrap_or_else(|e| e.into_inner());
            states[state.restart] = Some(state.clone());
            states.iter().flatten().cloned().collect()
        };
        if !self.terminal {
            tell!(
                "{}{:.0?} restart {} iteration {}/{}  {:.0} expr/s  {}",
                self.label,
                Duration::from_secs(self.start.elapsed().as_secs()),
                state.restart,
                state.iteration,
                self.iterations,
                self.rate(state),
                self.best_text(state)
            );
        }
        // One writer at a time, without holding up the other restarts' progress reports.
        let _writing = self.writing.lock().unwrap_or_else(|e| e.into_inner());
        if let Err(e) = files::write_checkpoint(&self.out, &self.fingerprint, &all)
            .and_then(|()| files::write_records(&self.out, &all, &self.library, false))
        {
            self.errors.lock().unwrap_or_else(|e| e.into_inner()).push(e);
        }
    }

    fn should_stop(&self) -> bool {
        announce_stop(&self.stop, &self.announced, &self.bar, "after this iteration");
        self.stop.requested()
    }
}

/// Reports the steps after the runs (constant optimization, held-out and validation episodes)
/// and answers a stop request between them.
pub struct StageProgress {
    spinner: ProgressBar,
    terminal: bool,
    stop: StopRequest,
    announced: AtomicBool,
    /// The last stage printed as a line (off a terminal, one line per stage and per tenth of
    /// the constant optimization).
    last_line: Mutex<Option<(Stage, usize)>>,
}

impl StageProgress {
    pub fn new(stop: &StopRequest) -> StageProgress {
        let terminal = std::io::stderr().is_terminal();
        let spinner = if terminal { ProgressBar::new_spinner() } else { ProgressBar::hidden() };
        spinner.set_style(
            ProgressStyle::with_template("{spinner} {elapsed_precise} {msg}")
                .unwrap_or_else(|_| ProgressStyle::default_spinner()),
        );
        spinner.enable_steady_tick(Duration::from_millis(200));
        StageProgress {
            spinner,
            terminal,
            stop: stop.clone(),
            announced: AtomicBool::new(false),
            last_line: Mutex::new(None),
        }
    }

    pub fn finish(&self) {
        self.spinner.finish_and_clear();
    }
}

pub fn describe(stage: Stage) -> String {
    match stage {
        Stage::HeldOut { episodes } => format!("held-out evaluation without the fitted constants: {episodes} episodes"),
        Stage::ConstantOptimization { candidate, of, evaluations, most } => {
            let which = if of > 1 { format!(" of candidate {candidate}/{of}") } else { String::new() };
            format!("constant optimization{which}: {evaluations} of at most {most} evaluations")
        }
        Stage::Validation { episodes } => format!("the optimized constants on {episodes} validation episodes"),
        Stage::HeldOutOptimized { episodes } => {
            format!("held-out evaluation of the optimized policy: {episodes} episodes")
        }
        Stage::WarmStart { episodes, expressions } => {
            format!(
                "warm start: {episodes} episodes of the anchor, then {expressions} expressions fitted to its actions"
            )
        }
        Stage::ValidatingFinalists { finalists, episodes } => {
            format!("{finalists} finalists on {episodes} validation episodes each")
        }
        Stage::Readable { digits, episodes } => {
            format!("the readable rewrite, constants to {digits} digits, on {episodes} validation episodes")
        }
    }
}

impl Observer for StageProgress {
    fn iteration(&self, _: &RunState, _: &Library) {}
    fn checkpoint(&self, _: &RunState) {}

    fn should_stop(&self) -> bool {
        announce_stop(&self.stop, &self.announced, &self.spinner, "before the next step");
        self.stop.requested()
    }

    fn stage(&self, stage: Stage) {
        let text = describe(stage);
        if self.terminal {
            self.spinner.set_message(text);
            return;
        }
        // Off a terminal: a line when a stage starts, and per tenth of the optimization.
        let step = match stage {
            Stage::ConstantOptimization { evaluations, most, .. } => evaluations * 10 / most.max(1),
            _ => 0,
        };
        let key = (std::mem::discriminant(&stage), step);
        let mut last = self.last_line.lock().unwrap_or_else(|e| e.into_inner());
        if last.map(|(s, k)| (std::mem::discriminant(&s), k)) != Some(key) {
            tell!("{text}");
            *last = Some((stage, step));
        }
    }
}
