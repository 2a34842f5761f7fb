//! `dsp-train envs`: the registered environments with their sizes, bounds and references.

use dsp_train::env;

use super::{CommandResult, Outcome};

pub fn run() -> CommandResult {
    say!("{:<44} {:>4} {:>8} {:>6}  {:<11} summary", "id", "obs", "actions", "steps", "reference");
    for r in env::registry() {
        match r.make() {
            Some(e) => {
                let s = e.spec();
                let bounds: Vec<String> = s.action_bounds.iter().map(|(lo, hi)| format!("[{lo}, {hi}]")).collect();
                say!(
                    "{:<44} {:>4} {:>8} {:>6}  {:<11} {}; actions in {}",
                    r.qualified_id(),
                    s.observation_size,
                    s.action_size(),
                    s.max_episode_steps,
                    s.reference.map_or("none", |r| r.name()),
                    s.summary,
                    bounds.join(" ")
                );
            }
            None => say!("{:<44} (needs `--features {}`)", r.qualified_id(), r.feature.unwrap_or("?")),
        }
    }
    Ok(Outcome::Done)
}
