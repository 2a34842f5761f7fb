//! The files of a search directory, written atomically: a temporary file in the same
//! directory, then a rename, so an interruption never leaves a half-written file.
//!
//! - `config.json`: the environment and the resolved configuration;
//! - `anchor.json`: the user's anchor file, when one was given;
//! - `rounds.json`: every finished round: the expression fixed, the held-out reward of the
//!   hybrid policy after it, the wall time;
//! - per round (in `round-K-aD/` for a multi-action policy, else at the top):
//!   - `checkpoint.bin`: every restart's state (postcard), to `--resume`;
//!   - `log.csv`: one row per iteration and restart;
//!   - `hall_of_fame.csv`: the best expressions of each restart;
//!   - `training.png`: the training curves;
//!   - `front.json`, `front.csv`, `front.png`: the round's front and finalists on the
//!     validation episodes (`dsp-train front` reads `front.json`);
//! - `policy.json`: the result (written by the caller).
//!
//! A checkpoint is bound to its configuration: both carry the configuration's fingerprint, and
//! a checkpoint resumes only under the configuration it was written with.

use std::path::{Path, PathBuf};

use dsp_train::config::SearchConfig;
use dsp_train::search::anchoring::RoundRecord;
use dsp_train::search::library::Library;
use dsp_train::search::run::RunState;
use dsp_train::search::validation::{FRONT_FORMAT, FrontFile, FrontRow};
use serde::{Deserialize, Serialize};

const CHECKPOINT_FORMAT: &str = "dsp-checkpoint/3";
pub const CHECKPOINT_FILE: &str = "checkpoint.bin";
pub const ANCHOR_FILE: &str = "anchor.json";
pub const ROUNDS_FILE: &str = "rounds.json";
pub const FRONT_FILE: &str = "front.json";
/// The best so far of an interrupted search that resumed a finished one: the finished
/// `policy.json` is not overwritten.
pub const INTERRUPTED_POLICY_FILE: &str = "policy-interrupted.json";

/// Whether `dir` holds a finished policy: a `policy.json` not marked interrupted.
pub fn has_finished_policy(dir: &Path) -> bool {
    std::fs::read_to_string(dir.join("policy.json"))
        .ok()
        .and_then(|text| serde_json::from_str::<serde_json::Value>(&text).ok())
        .is_some_and(|p| p["provenance"]["interrupted"] != serde_json::Value::Bool(true))
}

/// The directory of round `k` (from 0), searching dimension `dim` (from 0), of `rounds`.
pub fn round_dir(out: &Path, k: usize, dim: usize, rounds: usize) -> PathBuf {
    if rounds == 1 { out.to_path_buf() } else { out.join(format!("round-{}-a{}", k + 1, dim + 1)) }
}

pub fn write_rounds(dir: &Path, rounds: &[RoundRecord]) -> Result<(), String> {
    let text = serde_json::to_string_pretty(rounds).map_err(|e| e.to_string())?;
    write_text(&dir.join(ROUNDS_FILE), &format!("{text}\n"))
}

/// The finished rounds; none if the search has not finished one.
pub fn read_rounds(dir: &Path) -> Result<Vec<RoundRecord>, String> {
    let path = dir.join(ROUNDS_FILE);
    match std::fs::read_to_string(&path) {
        Ok(text) => serde_json::from_str(&text).map_err(|e| format!("{}: {e}", path.display())),
        Err(e) if e.kind() == std::io::ErrorKind::NotFound => Ok(Vec::new()),
        Err(e) => Err(format!("{}: {e}", path.display())),
    }
}

pub fn write_bytes(path: &Path, bytes: &[u8]) -> Result<(), String> {
    dsp_cli::write_atomically(path, bytes).map_err(|e| format!("{}: {e}", path.display()))
}

pub fn write_text(path: &Path, text: &str) -> Result<(), String> {
    write_bytes(path, text.as_bytes())
}

/// Checks that `path`, given by `flag`, can be written later: not a directory, in one that exists.
/// Commands that work for minutes before they write check their output first, so a mistyped
/// path fails at once instead of after the work.
pub fn check_output_path(flag: &str, path: &Path) -> Result<(), String> {
    let dir = path.parent().filter(|d| !d.as_os_str().is_empty()).unwrap_or(Path::new("."));
    if path.is_dir() {
        return Err(format!("{flag} {}: is a directory", path.display()));
    }
    if !dir.is_dir() {
        return Err(format!("{flag} {}: no such directory {}", path.display(), dir.display()));
    }
    Ok(())
}

/// The files and directories a search writes into its directory; `--force` removes these and
/// nothing else.
fn is_run_entry(name: &str) -> bool {
    const FILES: [&str; 12] = [
        "config.json",
        ANCHOR_FILE,
        ROUNDS_FILE,
        CHECKPOINT_FILE,
        "log.csv",
        "hall_of_fame.csv",
        "training.png",
        FRONT_FILE,
        "front.csv",
        "front.png",
        "policy.json",
        INTERRUPTED_POLICY_FILE,
    ];
    FILES.contains(&name)
        || name.strip_prefix("round-").is_some_and(|rest| {
            rest.split_once("-a").is_some_and(|(k, d)| {
                !k.is_empty()
                    && !d.is_empty()
                    && k.bytes().all(|b| b.is_ascii_digit())
                    && d.bytes().all(|b| b.is_ascii_digit())
            })
        })
}

/// A temporary file that `write_atomically` leaves behind when the process ends between
/// writing and renaming (a second signal's immediate exit): part of no search's output.
fn is_leftover_temporary(name: &str) -> bool {
    name.starts_with(".tmp")
}

/// What a new search into `dir` finds there: nothing (or no directory), or the names of what
/// is in the way (leftover temporary files aside).
pub fn occupants(dir: &Path) -> Result<Vec<String>, String> {
    match std::fs::read_dir(dir) {
        Ok(entries) => {
            let mut names = Vec::new();
            for entry in entries {
                let entry = entry.map_err(|e| format!("{}: {e}", dir.display()))?;
                let name = entry.file_name().to_string_lossy().into_owned();
                if !is_leftover_temporary(&name) {
                    names.push(name);
                }
            }
            names.sort();
            Ok(names)
        }
        Err(e) if e.kind() == std::io::ErrorKind::NotFound => Ok(Vec::new()),
        Err(e) if e.kind() == std::io::ErrorKind::NotADirectory => {
            Err(format!("{}: exists and is not a directory", dir.display()))
        }
        Err(e) => Err(format!("{}: {e}", dir.display())),
    }
}

/// Removes an earlier search's files from `dir` (for `--force`), and leftover temporary files,
/// leaving anything else. A symbolic link stays: the new search writes through it.
pub fn clear_run(dir: &Path) -> Result<(), String> {
    let Ok(entries) = std::fs::read_dir(dir) else { return Ok(()) };
    for entry in entries {
        let entry = entry.map_err(|e| format!("{}: {e}", dir.display()))?;
        let name = entry.file_name().to_string_lossy().into_owned();
        let path = dir.join(&name);
        let kind = entry.file_type().map_err(|e| format!("{}: {e}", path.display()))?;
        if kind.is_symlink() || !(is_run_entry(&name) || is_leftover_temporary(&name)) {
            continue;
        }
        let removed = if kind.is_dir() { std::fs::remove_dir_all(&path) } else { std::fs::remove_file(&path) };
        removed.map_err(|e| format!("{}: {e}", path.display()))?;
    }
    Ok(())
}

#[derive(Serialize, Deserialize)]
struct ConfigFile {
    env: String,
    /// The fingerprint of `env` and `config` the search was written with ([`fingerprint`], or
    /// [`fingerprint_covering_budgets`] for a search from before), as its checkpoints carry it.
    #[serde(default)]
    fingerprint: String,
    config: SearchConfig,
}

/// What a checkpoint must have been written under: a hash of the environment, every field of
/// the configuration but the budgets (`budget` and `anchoring.budgets`, which a resume may
/// raise; docs/training.md), and the anchor network's file (`anchor`, empty without one), whose
/// weights shape every reward.
pub fn fingerprint(env: &str, config: &SearchConfig, anchor: &str) -> Result<String, String> {
    let mut bound = config.clone();
    bound.anchoring.budgets.clear();
    fingerprint_covering_budgets(env, &bound, anchor)
}

/// The fingerprint as dsp wrote it while `anchoring.budgets` was part of it (before a resume
/// could raise a round's budget). The two agree on a configuration without round budgets; a
/// search started then resumes under the fingerprint it has, with its round budgets unchanged.
pub fn fingerprint_covering_budgets(env: &str, config: &SearchConfig, anchor: &str) -> Result<String, String> {
    use sha2::Digest;
    let mut bound = config.clone();
    bound.budget = 0;
    let text = serde_json::to_string(&(env, &bound)).map_err(|e| format!("config: {e}"))?;
    let mut hash = sha2::Sha256::new();
    hash.update(text.as_bytes());
    hash.update([0]);
    hash.update(anchor.as_bytes());
    Ok(hash.finalize().iter().take(16).map(|b| format!("{b:02x}")).collect())
}

pub fn write_config(dir: &Path, env: &str, config: &SearchConfig, fingerprint: &str) -> Result<(), String> {
    let file = ConfigFile { env: env.to_string(), fingerprint: fingerprint.to_string(), config: config.clone() };
    let text = serde_json::to_string_pretty(&file).map_err(|e| e.to_string())?;
    write_text(&dir.join("config.json"), &format!("{text}\n"))
}

/// The environment, configuration and fingerprint of the search in `dir`; the caller checks the
/// fingerprint once it has the anchor (a hand-edited config.json would otherwise resume
/// checkpoints it did not write).
pub fn read_config(dir: &Path) -> Result<(String, SearchConfig, String), String> {
    let path = dir.join("config.json");
    let text =
        std::fs::read_to_string(&path).map_err(|e| format!("{}: {e} (is this a search directory?)", path.display()))?;
    let value: serde_json::Value = serde_json::from_str(&text).map_err(|e| format!("{}: {e}", path.display()))?;
    if !value.is_object() {
        return Err(format!("{}: not a search's config.json (expected a JSON object)", path.display()));
    }
    let file: ConfigFile = serde_json::from_value(value).map_err(|e| format!("{}: {e}", path.display()))?;
    if file.fingerprint.is_empty() {
        return Err(format!(
            "{}: written by an older dsp, without the fingerprint that binds its checkpoints; start the search again with --force",
            path.display()
        ));
    }
    Ok((file.env, file.config, file.fingerprint))
}

#[derive(Serialize, Deserialize)]
struct Checkpoint {
    format: String,
    /// The fingerprint of the configuration the states were computed under (as config.json's).
    fingerprint: String,
    states: Vec<RunState>,
}

pub fn write_checkpoint(dir: &Path, fingerprint: &str, states: &[RunState]) -> Result<(), String> {
    let checkpoint =
        Checkpoint { format: CHECKPOINT_FORMAT.into(), fingerprint: fingerprint.to_string(), states: states.to_vec() };
    let bytes = postcard::to_stdvec(&checkpoint).map_err(|e| format!("checkpoint: {e}"))?;
    write_bytes(&dir.join(CHECKPOINT_FILE), &bytes)
}

/// The states of `dir`'s checkpoint, which must have been written under `fingerprint`.
pub fn read_checkpoint(dir: &Path, fingerprint: &str) -> Result<Vec<RunState>, String> {
    let path = dir.join(CHECKPOINT_FILE);
    let bytes = std::fs::read(&path).map_err(|e| format!("{}: {e}", path.display()))?;
    // The format string comes first, so that another version is named as such.
    let format = postcard::take_from_bytes::<String>(&bytes).map(|(f, _)| f).unwrap_or_default();
    if format != CHECKPOINT_FORMAT {
        return Err(format!("{}: format {format:?}, expected {CHECKPOINT_FORMAT:?}", path.display()));
    }
    let checkpoint: Checkpoint =
        postcard::from_bytes(&bytes).map_err(|e| format!("{}: not a dsp checkpoint ({e})", path.display()))?;
    if checkpoint.fingerprint != fingerprint {
        return Err(format!(
            "{}: written under another configuration than config.json's (fingerprint {}, config {fingerprint}); it cannot be resumed under this one",
            path.display(),
            checkpoint.fingerprint
        ));
    }
    let mut states = checkpoint.states;
    states.sort_by_key(|s| s.restart);
    if states.iter().enumerate().any(|(k, s)| s.restart != k) {
        return Err(format!(
            "{}: its restarts are not numbered 0 to {}",
            path.display(),
            states.len().saturating_sub(1)
        ));
    }
    Ok(states)
}

fn csv_field(text: &str) -> String {
    if text.contains([',', '"', '\n']) { format!("\"{}\"", text.replace('"', "\"\"")) } else { text.to_string() }
}

/// `log.csv` and `hall_of_fame.csv` from the restarts' states, and `training.png` if `plot`
/// (rendering it is the slow part, so checkpoints skip it).
pub fn write_records(dir: &Path, states: &[RunState], library: &Library, plot: bool) -> Result<(), String> {
    let mut log = String::from(
        "restart,iteration,expressions,best,quantile,mean,screened,entropy,mean_length,unique,evaluated,seconds\n",
    );
    for s in states {
        for l in &s.log {
            log.push_str(&format!(
                "{},{},{},{:?},{:?},{:?},{},{:.6},{:.3},{},{},{:.3}\n",
                s.restart,
                l.iteration,
                l.expressions,
                l.best,
                l.quantile,
                l.mean,
                l.screened,
                l.entropy,
                l.mean_length,
                l.unique,
                l.evaluated,
                l.seconds
            ));
        }
    }
    write_text(&dir.join("log.csv"), &log)?;
    let mut hall = String::from("restart,rank,reward,length,infix,prefix\n");
    for s in states {
        for (rank, e) in s.hall.entries.iter().enumerate() {
            let expr = library.expr(&e.tokens);
            hall.push_str(&format!(
                "{},{},{:?},{},{},{}\n",
                s.restart,
                rank + 1,
                e.reward,
                e.tokens.len(),
                csv_field(&dsp_codegen::infix::print(&expr)),
                csv_field(&expr.prefix_strings().join(" "))
            ));
        }
    }
    write_text(&dir.join("hall_of_fame.csv"), &hall)?;
    if !plot {
        return Ok(());
    }
    let series: Vec<dsp_train::plot::Series> = states
        .iter()
        .flat_map(|s| {
            let points = |f: fn(&dsp_train::search::run::IterationLog) -> f64| {
                s.log.iter().map(|l| (l.expressions as f64, f(l))).filter(|p| p.1.is_finite()).collect::<Vec<_>>()
            };
            [
                dsp_train::plot::Series {
                    label: format!("best {}", s.restart),
                    points: points(|l| l.best),
                    restart: s.restart,
                    style: dsp_train::plot::Style::Solid,
                },
                dsp_train::plot::Series {
                    label: format!("quantile {}", s.restart),
                    points: points(|l| l.quantile),
                    restart: s.restart,
                    style: dsp_train::plot::Style::Faint,
                },
            ]
        })
        .collect();
    let png = dsp_train::plot::line_chart("expressions", "reward", &series);
    write_bytes(&dir.join("training.png"), &png)
}

/// `front.json`, `front.csv` and `front.png` of a round, in its directory.
pub fn write_front(dir: &Path, front: &FrontFile) -> Result<(), String> {
    let json = serde_json::to_string_pretty(front).map_err(|e| e.to_string())?;
    write_text(&dir.join(FRONT_FILE), &format!("{json}\n"))?;
    let mut csv = String::from("kind,complexity,ops,train_reward,validation,chosen,expression\n");
    for r in &front.rows {
        csv.push_str(&format!(
            "{},{},{},{:?},{:?},{},{}\n",
            r.kind,
            r.complexity,
            r.ops,
            r.train_reward,
            r.validation,
            r.chosen,
            csv_field(&r.expression)
        ));
    }
    write_text(&dir.join("front.csv"), &csv)?;
    let point = |r: &FrontRow| (r.complexity as f64, r.validation);
    let mut series = vec![dsp_train::plot::Series {
        label: "front".into(),
        points: front.rows.iter().filter(|r| r.kind == "front" && r.validation.is_finite()).map(point).collect(),
        restart: 0,
        style: dsp_train::plot::Style::Solid,
    }];
    let others: Vec<(f64, f64)> =
        front.rows.iter().filter(|r| r.kind != "front" && !r.chosen && r.validation.is_finite()).map(point).collect();
    if !others.is_empty() {
        series.push(dsp_train::plot::Series {
            label: "other finalists".into(),
            points: others,
            restart: 2,
            style: dsp_train::plot::Style::Points,
        });
    }
    series.push(dsp_train::plot::Series {
        label: "chosen".into(),
        points: front.rows.iter().filter(|r| r.chosen && r.validation.is_finite()).map(point).collect(),
        restart: 1,
        style: dsp_train::plot::Style::Points,
    });
    let png = dsp_train::plot::line_chart("complexity (tokens after simplification)", "validation reward", &series);
    write_bytes(&dir.join("front.png"), &png)
}

/// A round directory's `front.json`.
pub fn read_front(dir: &Path) -> Result<FrontFile, String> {
    let path = dir.join(FRONT_FILE);
    let text = std::fs::read_to_string(&path).map_err(|e| format!("{}: {e}", path.display()))?;
    let front: FrontFile = serde_json::from_str(&text).map_err(|e| format!("{}: {e}", path.display()))?;
    if front.format != FRONT_FORMAT {
        return Err(format!("{}: format {:?}, expected {FRONT_FORMAT:?}", path.display(), front.format));
    }
    Ok(front)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_fingerprint_leaves_out_the_budgets_and_keeps_older_ones_without_round_budgets() {
        let plain = SearchConfig::default();
        let mut raised = plain.clone();
        raised.budget *= 2;
        raised.anchoring.budgets.insert(2, 40_000);
        let print = |c: &SearchConfig| fingerprint("Env-v0", c, "").unwrap();
        let covering = |c: &SearchConfig| fingerprint_covering_budgets("Env-v0", c, "").unwrap();
        assert_eq!(print(&plain), print(&raised));
        // What searches without round budgets were written with, then and now.
        assert_eq!(print(&plain), covering(&plain));
        assert_ne!(covering(&plain), covering(&raised));
        let mut other = plain.clone();
        other.seed += 1;
        assert_ne!(print(&plain), print(&other));
        assert_ne!(print(&plain), fingerprint("Env-v0", &plain, "{}").unwrap());
    }
}
